#include "io/json_artifact.hpp"

#include <stdexcept>

#include "io/text.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"

namespace gs::io {
namespace fs = std::filesystem;

nlohmann::json read_artifact(const fs::path& path, const std::string& schema, int version) {
  const std::string text = detail::read_bytes(path);
  nlohmann::json doc;
  try {
    doc = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    // parse_error, and out_of_range for a number beyond a double (1e1110).
    throw InputError(path, std::string("not valid JSON: ") + e.what());
  }
  if (!doc.is_object()) throw InputError(path, "not a JSON artifact: the top level is not an object");
  const auto s = doc.find("schema");
  if (s == doc.end() || !s->is_string())
    throw InputError(path, "has no \"schema\" name (expected \"" + schema + "\")");
  if (s->get<std::string>() != schema)
    throw InputError(path, "is a \"" + s->get<std::string>() + "\" artifact, expected \"" + schema +
                               "\"");
  const auto v = doc.find("version");
  if (v == doc.end() || !v->is_number_integer())
    throw InputError(path, "has no integer \"version\" (expected " + std::to_string(version) + ")");
  if (v->get<long long>() != version)
    throw InputError(path, "\"" + schema + "\" version " + std::to_string(v->get<long long>()) +
                               ", this build reads version " + std::to_string(version));
  return doc;
}

void write_artifact(const fs::path& path, nlohmann::json doc, const std::string& schema,
                    int version) {
  if (!doc.is_object())
    throw std::invalid_argument(path.string() + ": a JSON artifact must be an object");
  doc["schema"] = schema;
  doc["version"] = version;
  write_file_atomic(path, doc.dump(2) + "\n");
}

}  // namespace gs::io

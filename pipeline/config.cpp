#include "pipeline/config.hpp"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <fstream>

namespace gs::config {

std::string format_double(double value) {
  char buf[32];
  for (int precision = 6; precision <= 17; ++precision) {
    std::snprintf(buf, sizeof buf, "%.*g", precision, value);
    if (std::strtod(buf, nullptr) == value) break;
  }
  std::string s = buf;
  // Keep it a YAML float: "2" would read back as an int in other tools.
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
  return s;
}

std::string type_name(const bool&) { return "a boolean (true/false)"; }
std::string type_name(const int&) { return "an integer"; }
std::string type_name(const double&) { return "a number"; }
std::string type_name(const std::string&) { return "a string"; }
std::string type_name(const std::vector<double>&) { return "a list of numbers"; }
std::string type_name(const std::vector<int>&) { return "a list of integers"; }
std::string type_name(const std::vector<std::string>&) { return "a list of strings"; }

std::string YamlWriter::scalar(const std::string& v) {
  std::string s = "\"";
  for (char c : v) {
    if (c == '"' || c == '\\') s += '\\';
    s += c;
  }
  return s + "\"";
}

const std::vector<std::string>& known_sections() {
  static const std::vector<std::string> names = {
      "simulate", "deskew",       "odometry",     "keyframe-export", "ground-fit", "associate",
      "optimize", "loop-close",   "calibrate", "assemble-map", "evaluate",        "report",     "info",
      "import",   "session"};
  return names;
}

YAML::Node read_section(const std::filesystem::path& file, const std::string& section) {
  std::ifstream in(file);
  if (!in) throw ConfigError(file.string() + ": cannot open config file");
  YAML::Node root;
  try {
    root = YAML::Load(in);
  } catch (const YAML::Exception& e) {
    throw ConfigError(file.string() + ": not valid YAML: " + e.what());
  }
  if (!root || root.IsNull()) return YAML::Node();
  if (!root.IsMap()) throw ConfigError(file.string() + ": must be a map of stage sections");
  const auto& names = known_sections();
  for (const auto& kv : root) {
    const std::string k = kv.first.as<std::string>();
    if (std::find(names.begin(), names.end(), k) == names.end())
      throw ConfigError(file.string() + ": unknown section '" + k + "'");
  }
  return root[section];
}

YAML::Node sets_node(const std::vector<std::string>& sets, const std::string& section) {
  YAML::Node root(YAML::NodeType::Map);
  for (const std::string& s : sets) {
    const auto eq = s.find('=');
    if (eq == std::string::npos || eq == 0)
      throw ConfigError("--set '" + s + "': expected key=value");
    std::string key = s.substr(0, eq);
    const std::string prefix = section + ".";
    if (key.rfind(prefix, 0) == 0) key = key.substr(prefix.size());
    YAML::Node value;
    try {
      value = YAML::Load(s.substr(eq + 1));
    } catch (const YAML::Exception& e) {
      throw ConfigError("--set '" + s + "': value is not valid YAML");
    }
    // Walk "a.b.c" down to the leaf, creating maps on the way.
    std::vector<YAML::Node> chain{root};
    size_t start = 0;
    while (true) {
      const auto dot = key.find('.', start);
      const std::string part = key.substr(start, dot == std::string::npos ? dot : dot - start);
      if (part.empty()) throw ConfigError("--set '" + s + "': empty key component");
      if (dot == std::string::npos) {
        chain.back()[part] = value;
        break;
      }
      YAML::Node next = chain.back()[part];
      if (!next.IsMap()) {
        chain.back()[part] = YAML::Node(YAML::NodeType::Map);
        next = chain.back()[part];
      }
      chain.push_back(next);
      start = dot + 1;
    }
  }
  return root;
}

}  // namespace gs::config

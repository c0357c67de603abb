// JSON artifacts: every one carries a `schema` name and a `version`, checked
// on read.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "pipeline/json_int.hpp"  // gs::json_int, gs::json_ints: range-checked integer fields

namespace gs::io {

// Reads a JSON artifact and checks its schema name and version; InputError
// naming the file otherwise.
nlohmann::json read_artifact(const std::filesystem::path& path, const std::string& schema,
                             int version);
// Writes atomically, with "schema" and "version" set.
void write_artifact(const std::filesystem::path& path, nlohmann::json doc,
                    const std::string& schema, int version);

}  // namespace gs::io

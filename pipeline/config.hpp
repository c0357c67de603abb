// Stage configuration: one struct per stage, defaults in the struct, YAML
// overrides, unknown keys rejected with their full path.
//
// A config struct lists its fields once, in a visit() member:
//
//   struct OdometryConfig {
//     double max_range_m = 100.0;    // points farther away are dropped [m]
//     std::string mode = "auto";     // deskew mode
//     IcpConfig icp;                 // registration
//     template <class V> void visit(V& v) {
//       v("max_range_m", max_range_m, "points farther away are dropped [m]");
//       v.choice("mode", mode, {"auto", "imu", "cv", "off"}, "deskew mode");
//       v.section("icp", icp, "registration");
//     }
//   };
//
// The same visit() reads YAML (type-checked, unknown keys are errors), writes
// the effective config as commented YAML and as JSON (for qa.json), and
// checks `--set key=value` against the struct: the struct is the schema.
#pragma once

#include <yaml-cpp/yaml.h>

#include <filesystem>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "pipeline/errors.hpp"

namespace gs::config {

// Shortest decimal text that reads back as the same double.
std::string format_double(double value);
std::string type_name(const bool&);
std::string type_name(const int&);
std::string type_name(const double&);
std::string type_name(const std::string&);
std::string type_name(const std::vector<double>&);
std::string type_name(const std::vector<int>&);
std::string type_name(const std::vector<std::string>&);

// Reads the fields present in a YAML map into a struct; every key of the map
// must be a field. `path` is the dotted prefix used in messages, `source` the
// file (or "--set") the values came from.
class Reader {
 public:
  Reader(YAML::Node node, std::string path, std::string source)
      : node_(std::move(node)), path_(std::move(path)), source_(std::move(source)) {
    if (node_ && !node_.IsNull() && !node_.IsMap())
      throw ConfigError(source_ + ": '" + path_ + "' must be a map of keys to values");
  }

  template <class T>
  void operator()(const char* key, T& value, const char*) {
    seen_.insert(key);
    if (!node_ || node_.IsNull() || !node_[key]) return;
    const YAML::Node v = node_[key];
    try {
      if (v.IsMap() || v.IsNull()) throw YAML::Exception(YAML::Mark(), "");
      value = v.as<T>();
    } catch (const YAML::Exception&) {
      throw ConfigError(source_ + ": '" + full(key) + "' must be " + type_name(value) +
                        ", got '" + text(v) + "'");
    }
  }

  void choice(const char* key, std::string& value, std::initializer_list<const char*> allowed,
              const char* comment) {
    (*this)(key, value, comment);
    for (const char* a : allowed)
      if (value == a) return;
    std::string list;
    for (const char* a : allowed) list += std::string(list.empty() ? "" : ", ") + a;
    throw ConfigError(source_ + ": '" + full(key) + "' must be one of {" + list + "}, got '" +
                      value + "'");
  }

  template <class S>
  void section(const char* key, S& sub, const char*) {
    seen_.insert(key);
    if (!node_ || node_.IsNull() || !node_[key]) return;
    Reader r(node_[key], full(key), source_);
    sub.visit(r);
    r.finish();
  }

  // Every key of the map must have been visited.
  void finish() const {
    if (!node_ || !node_.IsMap()) return;
    for (const auto& kv : node_) {
      const std::string k = kv.first.as<std::string>();
      if (!seen_.count(k)) throw ConfigError(source_ + ": unknown key '" + full(k) + "'");
    }
  }

 private:
  std::string full(const std::string& key) const { return path_.empty() ? key : path_ + "." + key; }
  static std::string text(const YAML::Node& v) {
    YAML::Emitter e;
    e << YAML::Flow << v;
    return e.c_str();
  }
  YAML::Node node_;
  std::string path_, source_;
  std::set<std::string> seen_;
};

// Writes a struct as commented YAML, one `key: value  # comment` a line.
class YamlWriter {
 public:
  explicit YamlWriter(int indent) : indent_(indent) {}
  template <class T>
  void operator()(const char* key, const T& value, const char* comment) {
    line(key, scalar(value), comment);
  }
  void choice(const char* key, const std::string& value, std::initializer_list<const char*>,
              const char* comment) {
    line(key, scalar(value), comment);
  }
  template <class S>
  void section(const char* key, const S& sub, const char* comment) {
    out_ << std::string(indent_, ' ') << key << ":  # " << comment << "\n";
    YamlWriter w(indent_ + 2);
    const_cast<S&>(sub).visit(w);
    out_ << w.str();
  }
  std::string str() const { return out_.str(); }

 private:
  void line(const char* key, const std::string& value, const char* comment) {
    out_ << std::string(indent_, ' ') << key << ": " << value << "  # " << comment << "\n";
  }
  static std::string scalar(bool v) { return v ? "true" : "false"; }
  static std::string scalar(int v) { return std::to_string(v); }
  static std::string scalar(double v) { return format_double(v); }
  static std::string scalar(const std::string& v);
  template <class T>
  static std::string scalar(const std::vector<T>& v) {
    std::string s = "[";
    for (size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + scalar(v[i]);
    return s + "]";
  }
  int indent_;
  std::ostringstream out_;
};

// Writes a struct as JSON (the effective config in qa.json).
class JsonWriter {
 public:
  template <class T>
  void operator()(const char* key, const T& value, const char*) {
    json_[key] = value;
  }
  void choice(const char* key, const std::string& value, std::initializer_list<const char*>,
              const char*) {
    json_[key] = value;
  }
  template <class S>
  void section(const char* key, const S& sub, const char*) {
    JsonWriter w;
    const_cast<S&>(sub).visit(w);
    json_[key] = w.json_;
  }
  nlohmann::json json_ = nlohmann::json::object();
};

// Where a stage's configuration comes from: an optional YAML file with one
// section per stage, and `--set key=value` overrides (key with or without the
// section prefix).
struct Source {
  std::filesystem::path file;      // empty: struct defaults only
  std::vector<std::string> sets;   // "key=value", applied after the file
};

// The names a config file may hold at its top level: one section per stage.
const std::vector<std::string>& known_sections();

// The YAML node of `section` in the file (null when absent). Checks that the
// file parses and that its top-level keys are known sections.
YAML::Node read_section(const std::filesystem::path& file, const std::string& section);

// The `--set` overrides as a YAML map relative to the section.
YAML::Node sets_node(const std::vector<std::string>& sets, const std::string& section);

template <class C>
void read_into(C& config, const YAML::Node& node, const std::string& path,
               const std::string& source) {
  Reader r(node, path, source);
  config.visit(r);
  r.finish();
}

// Struct defaults, then the file's section, then --set.
template <class C>
C load(const Source& source, const std::string& section) {
  C config;
  if (!source.file.empty())
    read_into(config, read_section(source.file, section), section, source.file.string());
  if (!source.sets.empty()) read_into(config, sets_node(source.sets, section), section, "--set");
  return config;
}

// The effective config as a YAML file with the stage's section.
template <class C>
std::string to_yaml(const C& config, const std::string& section) {
  YamlWriter w(2);
  const_cast<C&>(config).visit(w);
  return section + ":\n" + w.str();
}

template <class C>
nlohmann::json to_json(const C& config) {
  JsonWriter w;
  const_cast<C&>(config).visit(w);
  return w.json_;
}

}  // namespace gs::config

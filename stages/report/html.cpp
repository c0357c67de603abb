#include "stages/report/html.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>

#include "stages/report/svg.hpp"

namespace gs::report::internal {
using nlohmann::json;

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

std::string num(double v, int decimals) {
  if (!std::isfinite(v)) return "–";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

// A count or figure as read from JSON: integers without decimals.
std::string figure(double v) {
  if (std::isfinite(v) && v == std::round(v) && std::abs(v) < 1e15) return num(v, 0);
  return std::abs(v) >= 100 ? num(v, 1) : num(v, 4);
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const double i = p * double(v.size() - 1);
  const size_t a = size_t(i);
  const size_t b = std::min(a + 1, v.size() - 1);
  return v[a] + (i - double(a)) * (v[b] - v[a]);
}

// ---- HTML helpers: every text goes through escape(). ----

std::string table(const std::vector<std::string>& head, const std::vector<std::vector<Cell>>& rows,
                  const std::string& cls) {
  std::string o = "<table" + (cls.empty() ? std::string() : " class=\"" + cls + "\"") + "><thead><tr>";
  for (const auto& h : head) o += "<th>" + escape(h) + "</th>";
  o += "</tr></thead><tbody>\n";
  for (const auto& row : rows) {
    o += "<tr>";
    for (const auto& c : row)
      o += (c.cls.empty() ? "<td>" : "<td class=\"" + c.cls + "\">") + escape(c.text) + "</td>";
    o += "</tr>\n";
  }
  return o + "</tbody></table>\n";
}

std::string note(const std::string& text) { return "<p class=\"note\">" + escape(text) + "</p>\n"; }

std::string figure_html(const std::string& svg, const std::string& caption) {
  return "<figure>" + svg + "<figcaption>" + escape(caption) + "</figcaption></figure>\n";
}

std::string section(const std::string& id, const std::string& title, const std::string& content) {
  return "<section id=\"" + escape(id) + "\"><h2>" + escape(title) + "</h2>\n" + content + "</section>\n";
}

double number_or(const json& j, const char* key, double fallback) {
  if (!j.is_object()) return fallback;
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? it->get<double>() : fallback;
}

}  // namespace gs::report::internal

// The report's building blocks: figures formatted for the page (num,
// figure, percentile) and the HTML pieces every section is made of (table,
// note, figure_html, section). Internal to the report stage.
#pragma once

#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

namespace gs::report::internal {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string lower(std::string s);

std::string num(double v, int decimals = 3);

// A count or figure as read from JSON: integers without decimals.
std::string figure(double v);

double percentile(std::vector<double> v, double p);

// ---- HTML helpers: every text goes through escape(). ----

struct Cell {
  std::string text;
  std::string cls;  // CSS class of the <td>; "" for none
  Cell(std::string t, std::string c = "") : text(std::move(t)), cls(std::move(c)) {}
  Cell(const char* t) : text(t) {}
};

std::string table(const std::vector<std::string>& head, const std::vector<std::vector<Cell>>& rows,
                  const std::string& cls = "");

std::string note(const std::string& text);

std::string figure_html(const std::string& svg, const std::string& caption);

std::string section(const std::string& id, const std::string& title, const std::string& content);

double number_or(const nlohmann::json& j, const char* key, double fallback);

}  // namespace gs::report::internal

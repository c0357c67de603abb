#include "stages/report/report.hpp"

#include <algorithm>
#include <cmath>
#include <ctime>
#include <nlohmann/json.hpp>

#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "stages/report/builder.hpp"
#include "stages/report/html.hpp"
#include "stages/report/svg.hpp"
#include "stages/report/verdict.hpp"

namespace gs::report {
namespace fs = std::filesystem;
using nlohmann::json;

namespace internal {

namespace {

std::string bytes(double b) {
  const char* units[] = {"B", "KiB", "MiB", "GiB", "TiB"};
  int u = 0;
  while (b >= 1024.0 && u < 4) b /= 1024.0, ++u;
  return u == 0 ? num(b, 0) + " B" : num(b, 1) + " " + units[u];
}

std::string utc_now() {
  std::time_t now = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%d %H:%M:%S UTC", std::gmtime(&now));
  return buf;
}

// A JSON value for display, with long arrays (rasters, per-scan lists) elided.
json elide(const json& j) {
  if (j.is_array() && j.size() > 24) return "[… " + std::to_string(j.size()) + " values]";
  if (j.is_array() || j.is_object()) {
    json out = j;
    for (auto it = out.begin(); it != out.end(); ++it) *it = elide(*it);
    return out;
  }
  return j;
}

const char* kStyle = R"CSS(
:root { --fg: #111827; --muted: #6b7280; --line: #e5e7eb; --bg: #f9fafb; }
* { box-sizing: border-box; }
body { margin: 0; font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: var(--fg); background: var(--bg); }
header { background: #1f2937; color: #f9fafb; padding: 18px 32px 14px; }
header h1 { margin: 0 0 4px; font-size: 22px; font-weight: 600; }
header p { margin: 0; color: #d1d5db; font-size: 13px; }
nav { background: #fff; border-bottom: 1px solid var(--line); padding: 8px 32px; position: sticky; top: 0; }
nav a { color: #1d4ed8; text-decoration: none; margin-right: 18px; font-size: 13px; }
main { max-width: 1360px; margin: 0 auto; padding: 8px 24px 48px; }
section { background: #fff; border: 1px solid var(--line); border-radius: 8px; padding: 4px 20px 16px; margin: 18px 0; }
h2 { font-size: 18px; font-weight: 600; margin: 14px 0 10px; }
h3 { font-size: 15px; margin: 4px 0 6px; }
h4 { font-size: 13px; margin: 8px 0 4px; color: var(--muted); font-weight: 600; }
table { border-collapse: collapse; margin: 6px 0 10px; font-size: 13px; }
th, td { padding: 4px 10px; border-bottom: 1px solid var(--line); text-align: left; vertical-align: top; }
th { background: #f3f4f6; font-weight: 600; }
tbody tr:nth-child(even) { background: #fafafa; }
table.numeric td:not(.name), td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.mono { font-family: ui-monospace, monospace; font-size: 12px; color: var(--muted); }
td.good { color: #15803d; font-weight: 600; }
td.warn { color: #b45309; font-weight: 600; }
td.bad { color: #b91c1c; font-weight: 700; background: #fef2f2; }
td.muted { color: #9ca3af; }
td.name { font-weight: 600; }
table.paper { color: #6b7280; font-style: italic; }
.note { color: var(--muted); font-style: italic; }
.warning { background: #fffbeb; border-left: 4px solid #f59e0b; padding: 4px 10px; margin: 4px 0; }
.flag { background: #fef2f2; border-left: 4px solid #dc2626; padding: 4px 10px; margin: 4px 0; color: #7f1d1d; }
.flags { background: #fef2f2; border: 1px solid #fecaca; border-radius: 6px; padding: 8px 14px; color: #7f1d1d; }
.flags ul { margin: 4px 0 0; padding-left: 20px; }
header p.verdict { margin-top: 8px; font-size: 15px; font-weight: 600; color: #f9fafb; }
header p.verdict.good { color: #86efac; }
header p.verdict.bad { color: #fca5a5; }
.ok-banner { background: #f0fdf4; border: 1px solid #bbf7d0; border-radius: 6px; padding: 8px 14px; color: #166534; }
.figs { display: flex; flex-wrap: wrap; gap: 16px; }
figure { margin: 6px 0; }
figcaption { color: var(--muted); font-size: 12px; max-width: 600px; margin-top: 2px; }
svg.plot { display: block; background: #fff; }
.card { border: 1px solid var(--line); border-radius: 6px; padding: 8px 14px; margin: 10px 0; }
.badge { font-size: 11px; padding: 1px 8px; border-radius: 10px; vertical-align: middle; margin-left: 6px; }
.badge.good { background: #dcfce7; color: #166534; }
.badge.bad { background: #fee2e2; color: #991b1b; }
.meta { color: var(--muted); font-size: 12px; margin: 0 0 2px; }
.timing { font-size: 13px; margin: 0 0 6px; font-variant-numeric: tabular-nums; }
.cols { display: flex; flex-wrap: wrap; gap: 24px; }
details { margin: 4px 0; }
summary { cursor: pointer; color: #1d4ed8; font-size: 13px; }
pre { background: #f3f4f6; padding: 8px; border-radius: 4px; font-size: 12px; overflow-x: auto; max-height: 360px; }
)CSS";

}  // namespace

// Ground fits failed on more than the set share of key-frames.
std::string Builder::details_section() {
  std::string o;
  for (const auto& s : stages_) {
    o += "<div class=\"card\" id=\"" + escape(s.anchor()) + "\"><h3>" + escape(s.label());
    if (s.doc.is_null()) {
      o += " <span class=\"badge bad\">incomplete</span></h3>" +
           note(s.error.empty() ? "unreadable" : s.error) + "</div>\n";
      continue;
    }
    const json& d = s.doc;
    o += " <span class=\"badge good\">" + escape(d.value("status", std::string("?"))) + "</span></h3>\n";
    const json timing = d.value("timing", json::object());
    const double wall = number_or(timing, "wall_s", kNaN), cpu = number_or(timing, "cpu_s", kNaN);
    o += "<p class=\"meta\">" +
         escape("started " + d.value("started_at", std::string("?")) + " · groundslam " +
                d.value("version_groundslam", std::string("?")) + " · " +
                std::to_string(d.value("threads", 0)) + " threads · config " +
                (d.value("config_file", std::string()).empty() ? std::string("built-in defaults")
                                                                : d["config_file"].get<std::string>())) +
         "</p>\n";
    o += "<p class=\"timing\">" +
         escape("wall " + num(wall, 2) + " s · CPU " + num(cpu, 2) + " s" +
                (wall > 0 ? " (" + num(cpu / wall, 2) + " × wall)" : std::string()) + " · peak RSS " +
                num(number_or(d, "peak_rss_mib", kNaN), 1) + " MiB") +
         "</p>\n";
    // Flags and warnings first: they are what a person looks for.
    for (const auto& f : flags_)
      if (f.stage == s.label())
        o += "<p class=\"flag\">" + escape("threshold: " + f.message) + "</p>\n";
    for (const auto& w : d.value("warnings", json::array()))
      if (w.is_string()) o += "<p class=\"warning\">" + escape(w.get<std::string>()) + "</p>\n";
    o += "<div class=\"cols\">";
    std::vector<std::vector<Cell>> counts;
    const json count_values = d.value("counts", json::object());  // named: items() must not outlive it
    for (const auto& [k, v] : count_values.items())
      if (v.is_number()) counts.push_back({k, Cell(figure(v.get<double>()), "num")});
    o += "<div><h4>counts</h4>" + (counts.empty() ? note("none") : table({"count", "value"}, counts)) + "</div>";
    std::vector<std::vector<Cell>> inputs;
    for (const auto& in : d.value("inputs", json::array()))
      inputs.push_back({in.value("role", std::string()), rel(in.value("path", std::string())),
                        Cell(bytes(number_or(in, "bytes", 0)) +
                                 (in.contains("files") ? " in " + figure(number_or(in, "files", 0)) + " files" : ""),
                             "num"),
                        Cell(in.value("hash", std::string()), "mono")});
    // Long input lists (a file per key-frame) fold away: the first few stay in sight.
    constexpr size_t kShownInputs = 8;
    std::string in_html;
    if (inputs.empty()) {
      in_html = note("none");
    } else if (inputs.size() <= kShownInputs + 2) {
      in_html = table({"role", "path", "size", "hash"}, inputs);
    } else {
      const std::vector<std::vector<Cell>> first(inputs.begin(), inputs.begin() + kShownInputs);
      in_html = table({"role", "path", "size", "hash"}, first) + "<details><summary>" +
                escape("all " + std::to_string(inputs.size()) + " inputs") + "</summary>" +
                table({"role", "path", "size", "hash"}, inputs) + "</details>";
    }
    o += "<div><h4>inputs</h4>" + in_html + "</div>";
    o += "</div>\n";
    std::vector<std::vector<Cell>> outputs;
    for (const auto& out : d.value("outputs", json::array()))
      outputs.push_back({rel(out.value("path", std::string())), Cell(bytes(number_or(out, "bytes", 0)), "num")});
    if (!outputs.empty())
      o += "<details><summary>" + escape("outputs (" + std::to_string(outputs.size()) + ")") +
           "</summary>" + table({"path", "size"}, outputs) + "</details>\n";
    o += "<details><summary>effective config</summary><pre>" +
         escape(d.value("config", json::object()).dump(2)) + "</pre></details>\n";
    const json quality = d.value("quality", json::object());
    if (!quality.empty())
      o += "<details><summary>quality</summary><pre>" + escape(elide(quality).dump(2)) +
           "</pre></details>\n";
    o += "</div>\n";
  }
  if (stages_.empty()) o = note("No stage has run in this work dir yet.");
  return section("stages", "Stage details", o);
}

// The page's first word: can the map be trusted, by the verdict's checks.
std::string Builder::verdict_line() const {
  size_t failed = 0;
  for (const Check& c : checks_) failed += c.passed ? 0 : 1;
  if (checks_.empty())
    return "<p class=\"verdict\">No check of the verdict applies: no stage has written its figures.</p>";
  if (failed == 0)
    return "<p class=\"verdict good\">" +
           escape(strf("The map can be trusted: all %zu checks of the verdict pass.", checks_.size())) + "</p>";
  return "<p class=\"verdict bad\">" +
         escape(strf("Do not trust this map: %zu of %zu checks of the verdict fail (in red below).", failed,
                     checks_.size())) +
         "</p>";
}

std::string Builder::overview() {
  std::vector<std::vector<Cell>> rows;
  auto flags_of = [&](const StageQa& s) {
    return std::count_if(flags_.begin(), flags_.end(),
                         [&](const Flag& f) { return f.stage == s.label(); });
  };
  std::vector<std::string> listed;
  auto row = [&](const StageQa& s) {
    if (s.doc.is_null()) {
      rows.push_back({Cell(s.label(), "name"), Cell("incomplete", "bad"), "–", "–", "–", "–", "–", "–"});
      return;
    }
    const json timing = s.doc.value("timing", json::object());
    const size_t warnings = s.doc.value("warnings", json::array()).size();
    const auto f = flags_of(s);
    rows.push_back({Cell(s.label(), "name"), Cell(s.doc.value("status", std::string("?")), "good"),
                    Cell(num(number_or(timing, "wall_s", kNaN), 2), "num"),
                    Cell(num(number_or(timing, "cpu_s", kNaN), 2), "num"),
                    Cell(num(number_or(s.doc, "peak_rss_mib", kNaN), 1), "num"),
                    Cell(std::to_string(s.doc.value("inputs", json::array()).size()), "num"),
                    Cell(std::to_string(warnings), warnings ? "warn num" : "num"),
                    Cell(std::to_string(f), f ? "bad num" : "num")});
  };
  for (const auto& stage : kChain) {
    bool found = false;
    for (const auto& s : stages_)
      if (s.stage == stage) row(s), found = true;
    if (!found) rows.push_back({Cell(stage, "name"), Cell("not run", "muted"), "", "", "", "", "", ""});
  }
  for (const auto& s : stages_)
    if (std::find(kChain.begin(), kChain.end(), s.stage) == kChain.end()) row(s);
  std::string o;
  if (flags_.empty()) {
    o += "<p class=\"ok-banner\">No figure crosses the report's thresholds.</p>\n";
  } else {
    o += "<div class=\"flags\"><strong>" +
         escape(std::to_string(flags_.size()) + " threshold" + (flags_.size() > 1 ? "s" : "") +
                " crossed") +
         "</strong><ul>";
    for (const auto& f : flags_) o += "<li>" + escape(f.stage + ": " + f.message) + "</li>";
    o += "</ul></div>\n";
  }
  std::vector<std::vector<Cell>> check_rows;
  for (const Check& c : checks_)
    check_rows.push_back({Cell(c.name, "name"), c.stage, Cell(c.passed ? "pass" : "FAIL", c.passed ? "good" : "bad"),
                          c.figure, Cell(rel(c.file), "mono")});
  if (!check_rows.empty()) {
    o += "<h3>Verdict</h3>\n";
    o += table({"check", "stage", "result", "figure and threshold", "from"}, check_rows, "checks");
  }
  o += table({"stage", "status", "wall [s]", "CPU [s]", "peak RSS [MiB]", "inputs", "warnings", "flags"},
             rows, "overview");
  o += note("Thresholds: the verdict's as listed; ICP residual spike above " +
            num(config_.icp_residual_spike_factor, 1) + " × median; ground thicker than " +
            num(config_.max_floor_thickness_m, 3) + " m (report.* in the config).");
  return section("overview", "Overview", o);
}

std::string Builder::build(std::vector<Flag>& flags) {
  load_qa();
  load_trajectories();
  checks_ = run_checks(config_, work_, session_);
  for (const Check& c : checks_)
    if (!c.passed) flag(c.stage, c.name + ": " + c.figure);
  // Sections that raise flags come before the overview that lists them.
  const std::string trajectories = trajectories_section();
  const std::string odometry = odometry_section();
  const std::string accuracy = accuracy_section();
  const std::string ablation = ablation_section();
  std::string side_view;
  const std::string ground = section("ground", "Ground residual map", rasters_sections(side_view));
  const std::string floors = section("floors", "Floors: side views, and each floor from above", side_view);
  const std::string loops = loops_section();
  const std::string details = details_section();
  const std::string head = overview();

  std::string html = "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n";
  html += "<title>" + escape("groundslam report — " + work_.filename().string()) + "</title>\n";
  html += "<style>" + std::string(kStyle) + "</style>\n</head>\n<body>\n";
  html += "<header><h1>groundslam report</h1><p>" +
          escape("work dir " + work_.string() +
                 (session_.empty() ? std::string() : " · session " + session_.string()) +
                 " · generated " + utc_now()) +
          "</p>" + verdict_line() + "</header>\n";
  html += "<nav>";
  for (const auto& [id, label] :
       std::vector<std::pair<std::string, std::string>>{{"overview", "Overview"},
                                                        {"trajectories", "Trajectories"},
                                                        {"odometry", "Odometry"},
                                                        {"accuracy", "Accuracy"},
                                                        {"ablation", "Ablation"},
                                                        {"ground", "Ground residual"},
                                                        {"floors", "Floors"},
                                                        {"loops", "Loops"},
                                                        {"stages", "Stage details"}})
    html += "<a href=\"#" + id + "\">" + escape(label) + "</a>";
  html += "</nav>\n<main>\n";
  html += head + trajectories + odometry + accuracy + ablation + ground + floors + loops + details;
  html += "</main>\n</body>\n</html>\n";

  qa_.count("stages", double(std::count_if(stages_.begin(), stages_.end(),
                                           [](const StageQa& s) { return !s.doc.is_null(); })));
  qa_.count("trajectories", double(variants_.size()));
  qa_.count("plots", plots_);
  qa_.count("flags", double(flags_.size()));
  json f = json::array();
  for (const auto& x : flags_) f.push_back({{"stage", x.stage}, {"message", x.message}});
  qa_.quality()["flags"] = f;
  qa_.quality()["sections"] = sections_;
  json checks = json::array();
  for (const Check& c : checks_)
    checks.push_back({{"stage", c.stage}, {"check", c.name}, {"passed", c.passed}, {"figure", c.figure}, {"file", c.file}});
  qa_.quality()["checks"] = checks;
  qa_.quality()["trusted"] = trusted(checks_);
  flags = flags_;
  return html;
}

}  // namespace internal

void ReportConfig::validate() const {
  if (!(icp_residual_spike_factor > 1.0))
    throw ConfigError("report.icp_residual_spike_factor must be above 1");
  if (!(max_failed_ground_share >= 0.0 && max_failed_ground_share <= 1.0))
    throw ConfigError("report.max_failed_ground_share must be in [0, 1]");
  if (!(max_rejected_loop_share >= 0.0 && max_rejected_loop_share <= 1.0))
    throw ConfigError("report.max_rejected_loop_share must be in [0, 1]");
  if (!(max_floor_thickness_m > 0.0)) throw ConfigError("report.max_floor_thickness_m must be positive");
  if (!(max_bowl_m > 0.0)) throw ConfigError("report.max_bowl_m must be positive");
  if (!(max_odometry_failed_share >= 0.0 && max_odometry_failed_share <= 1.0))
    throw ConfigError("report.max_odometry_failed_share must be in [0, 1]");
  if (!(max_nis_per_dof > 0.0)) throw ConfigError("report.max_nis_per_dof must be positive");
  if (!(max_edge_nees_per_dof > 0.0)) throw ConfigError("report.max_edge_nees_per_dof must be positive");
  if (!(max_ate_path_share > 0.0)) throw ConfigError("report.max_ate_path_share must be positive");
  if (!(max_rejected_prior_share >= 0.0 && max_rejected_prior_share <= 1.0))
    throw ConfigError("report.max_rejected_prior_share must be in [0, 1]");
}

std::string build_html(const ReportConfig& config, const fs::path& work, const fs::path& session,
                       Qa& qa, std::vector<Flag>& flags) {
  return internal::Builder(config, work, session, qa).build(flags);
}

void run(const ReportConfig& config, StageContext& ctx, const fs::path& session) {
  config.validate();
  std::vector<Flag> flags;
  const fs::path s = session.empty() ? fs::path() : fs::absolute(session).lexically_normal();
  const std::string html = build_html(config, ctx.work, s, ctx.qa, flags);
  const fs::path out = ctx.out / "index.html";
  write_file_atomic(out, html);
  ctx.qa.output(out);
  // The verdict for make map's summary: the same checks as the page's, then
  // the page's other thresholds crossed ("flag" lines: worth a look, not a verdict).
  const std::vector<Check> checks = run_checks(config, ctx.work, s);
  std::string text = verdict_text(checks);
  for (const Flag& f : flags) {
    const bool from_check = std::any_of(checks.begin(), checks.end(), [&](const Check& c) {
      return !c.passed && f.stage == c.stage && f.message == c.name + ": " + c.figure;
    });
    if (!from_check) text += "flag " + f.stage + ": " + f.message + "\n";
  }
  const fs::path verdict = ctx.out / "verdict.txt";
  write_file_atomic(verdict, text);
  ctx.qa.output(verdict);
}

}  // namespace gs::report

#include "stages/report/svg.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace gs::report {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}
std::string px(double v) { return fmt("%.1f", v); }

struct Rgb {
  double r, g, b;
};

std::string hex(const Rgb& c) {
  auto byte = [](double v) { return int(std::lround(std::clamp(v, 0.0, 1.0) * 255.0)); };
  char buf[8];
  std::snprintf(buf, sizeof buf, "#%02x%02x%02x", byte(c.r), byte(c.g), byte(c.b));
  return buf;
}

// Piecewise-linear interpolation between equally spaced colour stops.
template <size_t N>
std::string interpolate(const std::array<Rgb, N>& stops, double t) {
  if (!std::isfinite(t)) t = 0.0;
  t = std::clamp(t, 0.0, 1.0) * double(N - 1);
  const size_t i = std::min(size_t(t), N - 2);
  const double f = t - double(i);
  const Rgb& a = stops[i];
  const Rgb& b = stops[i + 1];
  return hex({a.r + f * (b.r - a.r), a.g + f * (b.g - a.g), a.b + f * (b.b - a.b)});
}

// A tick step of 1, 2 or 5 × 10^k giving about `target` ticks over `span`.
double nice_step(double span, int target) {
  const double raw = span / std::max(target, 1);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / mag;
  return (f < 1.5 ? 1.0 : f < 3.5 ? 2.0 : f < 7.5 ? 5.0 : 10.0) * mag;
}

std::string tick_label(double v, double step) {
  if (std::abs(v) < step * 1e-6) v = 0.0;  // no "-0" or "1e-17"
  if (std::abs(v) >= 1e6) return fmt("%.3g", v);
  const int decimals = std::max(0, int(-std::floor(std::log10(step) + 1e-9)));
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

std::vector<double> ticks(double lo, double hi, double step) {
  std::vector<double> t;
  for (double v = std::ceil(lo / step - 1e-9) * step; v <= hi + step * 1e-9; v += step) t.push_back(v);
  return t;
}

// Average of the non-empty cells in k×k blocks: keeps big rasters light.
Raster downsample(const Raster& r, int k) {
  if (k <= 1) return r;
  Raster d;
  d.width = (r.width + k - 1) / k;
  d.height = (r.height + k - 1) / k;
  d.x0 = r.x0;
  d.y0 = r.y0;
  d.cell = r.cell * k;
  d.values.assign(size_t(d.width) * d.height, std::nullopt);
  for (int row = 0; row < d.height; ++row)
    for (int col = 0; col < d.width; ++col) {
      double sum = 0.0;
      int n = 0;
      for (int rr = row * k; rr < std::min(r.height, (row + 1) * k); ++rr)
        for (int cc = col * k; cc < std::min(r.width, (col + 1) * k); ++cc)
          if (const auto& v = r.values[size_t(rr) * r.width + cc]) {
            sum += *v;
            ++n;
          }
      if (n) d.values[size_t(row) * d.width + col] = sum / n;
    }
  return d;
}

uint32_t crc32(const std::string& bytes) {
  static const std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t n = 0; n < 256; ++n) {
      uint32_t c = n;
      for (int k = 0; k < 8; ++k) c = c & 1 ? 0xedb88320u ^ (c >> 1) : c >> 1;
      t[n] = c;
    }
    return t;
  }();
  uint32_t c = 0xffffffffu;
  for (unsigned char b : bytes) c = table[(c ^ b) & 0xff] ^ (c >> 8);
  return c ^ 0xffffffffu;
}

void put_u32(std::string& out, uint32_t v) {
  for (int shift = 24; shift >= 0; shift -= 8) out += char((v >> shift) & 0xff);
}

// A PNG chunk: length, type, data, CRC of type and data (PNG spec, section 5.3).
void png_chunk(std::string& out, const std::string& type, const std::string& data) {
  put_u32(out, uint32_t(data.size()));
  out += type + data;
  put_u32(out, crc32(type + data));
}

// A zlib stream of stored (uncompressed) deflate blocks (RFC 1950, 1951):
// no compression library needed; palette images stay small enough.
std::string zlib_stored(const std::string& data) {
  std::string out = "\x78\x01";
  uint32_t a = 1, b = 0;  // Adler-32
  for (unsigned char c : data) a = (a + c) % 65521, b = (b + a) % 65521;
  size_t at = 0;
  do {
    const size_t n = std::min<size_t>(65535, data.size() - at);
    out += char(at + n == data.size() ? 1 : 0);
    out += char(n & 0xff), out += char(n >> 8), out += char(~n & 0xff), out += char((~n >> 8) & 0xff);
    out.append(data, at, n);
    at += n;
  } while (at < data.size());
  put_u32(out, (b << 16) | a);
  return out;
}

std::string base64(const std::string& bytes) {
  static const char* digits = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  for (size_t i = 0; i < bytes.size(); i += 3) {
    const uint32_t v = uint32_t(uint8_t(bytes[i])) << 16 |
                       (i + 1 < bytes.size() ? uint32_t(uint8_t(bytes[i + 1])) << 8 : 0) |
                       (i + 2 < bytes.size() ? uint32_t(uint8_t(bytes[i + 2])) : 0);
    out += digits[(v >> 18) & 63];
    out += digits[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? digits[(v >> 6) & 63] : '=';
    out += i + 2 < bytes.size() ? digits[v & 63] : '=';
  }
  return out;
}

}  // namespace

std::string raster_png(const Raster& r, ColourMap map, double lo, double hi) {
  // 8-bit palette: index 0 is transparent (empty cells), 1..255 the map over [lo, hi].
  constexpr int kLevels = 255;
  std::string palette, alpha(1, '\0');
  palette += std::string(3, '\0');
  for (int i = 0; i < kLevels; ++i) {
    const std::string c = colour(map, (i + 0.5) / kLevels);  // "#rrggbb"
    for (int k = 0; k < 3; ++k) palette += char(std::stoi(c.substr(1 + 2 * k, 2), nullptr, 16));
  }
  const double span = hi - lo > 0 ? hi - lo : 1.0;
  std::string rows;
  rows.reserve(size_t(r.width + 1) * r.height);
  for (int row = r.height - 1; row >= 0; --row) {  // PNG rows run top down; raster row 0 is the bottom
    rows += '\0';                                  // filter: none
    for (int col = 0; col < r.width; ++col) {
      const auto& v = r.values[size_t(row) * r.width + col];
      const int level = std::clamp(int(std::floor((v.value_or(0.0) - lo) / span * kLevels)), 0, kLevels - 1);
      rows += v ? char(1 + level) : '\0';
    }
  }
  std::string ihdr;
  put_u32(ihdr, uint32_t(r.width));
  put_u32(ihdr, uint32_t(r.height));
  ihdr += std::string("\x08\x03\x00\x00\x00", 5);  // 8 bits, palette, deflate, no filter set, no interlace
  std::string png = "\x89PNG\r\n\x1a\n";
  png_chunk(png, "IHDR", ihdr);
  png_chunk(png, "PLTE", palette);
  png_chunk(png, "tRNS", alpha);
  png_chunk(png, "IDAT", zlib_stored(rows));
  png_chunk(png, "IEND", "");
  return png;
}

std::string escape(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (char c : text) switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&#39;"; break;
      default: out += c;
    }
  return out;
}

std::string viridis(double t) {
  static const std::array<Rgb, 9> stops = {{{0.267, 0.005, 0.329},
                                            {0.279, 0.175, 0.483},
                                            {0.230, 0.322, 0.546},
                                            {0.173, 0.449, 0.558},
                                            {0.128, 0.567, 0.551},
                                            {0.153, 0.680, 0.504},
                                            {0.361, 0.785, 0.388},
                                            {0.668, 0.862, 0.196},
                                            {0.993, 0.906, 0.144}}};
  return interpolate(stops, t);
}

std::string diverging(double t) {
  // ColorBrewer RdBu, reversed: negative blue, zero white, positive red.
  static const std::array<Rgb, 5> stops = {{{0.129, 0.400, 0.675},
                                            {0.573, 0.773, 0.871},
                                            {0.969, 0.969, 0.969},
                                            {0.957, 0.647, 0.510},
                                            {0.698, 0.094, 0.169}}};
  return interpolate(stops, t);
}

std::string grey(double t) {
  static const std::array<Rgb, 2> stops = {{{0.965, 0.969, 0.973}, {0.612, 0.639, 0.686}}};
  return interpolate(stops, t);
}

std::string colour(ColourMap map, double t) {
  return map == ColourMap::viridis ? viridis(t) : map == ColourMap::diverging ? diverging(t) : grey(t);
}

std::string series_colour(size_t i) {
  static const char* palette[] = {"#1f77b4", "#d62728", "#2ca02c", "#ff7f0e",
                                  "#9467bd", "#8c564b", "#e377c2", "#17becf"};
  return palette[i % 8];
}

Plot::Plot(std::string x_label, std::string y_label, int width, int height)
    : x_label_(std::move(x_label)), y_label_(std::move(y_label)), width_(width), height_(height) {}

void Plot::line(const std::vector<double>& x, const std::vector<double>& y,
                const std::string& colour, const std::string& label, bool dashed, double stroke) {
  series_.push_back({Kind::line, x, y, colour, label, dashed, stroke});
}

void Plot::scatter(const std::vector<double>& x, const std::vector<double>& y,
                   const std::string& colour, const std::string& label, double radius) {
  series_.push_back({Kind::scatter, x, y, colour, label, false, radius});
}

void Plot::segments(const std::vector<std::array<double, 4>>& s, const std::string& colour,
                    const std::string& label, bool dashed, double stroke) {
  Series series{Kind::segments, {}, {}, colour, label, dashed, stroke};
  for (const auto& e : s) {
    series.x.insert(series.x.end(), {e[0], e[2]});
    series.y.insert(series.y.end(), {e[1], e[3]});
  }
  series_.push_back(std::move(series));
}

void Plot::raster(const Raster& r, ColourMap map, double lo, double hi, const std::string& unit) {
  // One byte a cell in the page's PNG: cap the cell count so the page stays light.
  const double cells = double(r.width) * r.height;
  const int k = int(std::ceil(std::sqrt(cells / 400000.0)));
  raster_ = RasterLayer{downsample(r, k), map, lo, hi, unit};
}

std::string Plot::svg() const {
  // Data bounds.
  double x_lo = std::numeric_limits<double>::infinity(), x_hi = -x_lo, y_lo = x_lo, y_hi = -x_lo;
  auto extend = [&](double x, double y) {
    if (!std::isfinite(x) || !std::isfinite(y)) return;
    x_lo = std::min(x_lo, x), x_hi = std::max(x_hi, x);
    y_lo = std::min(y_lo, y), y_hi = std::max(y_hi, y);
  };
  for (const auto& s : series_)
    for (size_t i = 0; i < std::min(s.x.size(), s.y.size()); ++i) extend(s.x[i], s.y[i]);
  if (raster_) {
    const Raster& r = raster_->r;
    extend(r.x0, r.y0);
    extend(r.x0 + r.width * r.cell, r.y0 + r.height * r.cell);
  }
  if (!(x_lo <= x_hi)) x_lo = 0.0, x_hi = 1.0, y_lo = 0.0, y_hi = 1.0;
  auto widen = [](double& lo, double& hi, bool pad) {
    const double span = hi - lo;
    if (span <= 1e-12 * std::max(1.0, std::abs(lo))) {
      const double h = std::max(0.5, std::abs(lo) * 0.05);
      lo -= h, hi += h;
    } else if (pad) {
      lo -= 0.04 * span, hi += 0.04 * span;
    }
  };
  widen(x_lo, x_hi, !raster_);  // a raster fills the plot area edge to edge
  widen(y_lo, y_hi, !raster_);

  // Legend entries laid out in rows above the plot area.
  const double char_w = 6.6, row_h = 18.0;
  struct Entry {
    const Series* s;
    double x, y;
  };
  std::vector<Entry> legend;
  const double legend_left = 64.0, legend_right = width_ - 16.0;
  double lx = legend_left, ly = 14.0;
  for (const auto& s : series_) {
    if (s.label.empty()) continue;
    const double w = 28.0 + char_w * double(s.label.size()) + 12.0;
    if (lx + w > legend_right && lx > legend_left) lx = legend_left, ly += row_h;
    legend.push_back({&s, lx, ly});
    lx += w;
  }

  // Plot area.
  const double ml = 64.0, mr = raster_ ? 96.0 : 16.0, mb = 46.0;
  const double mt = legend.empty() ? 14.0 : ly + 14.0;
  const double pw = width_ - ml - mr;
  double ph = height_ - mt - mb;
  if (equal_aspect_ && fit_height_)
    ph = std::clamp(pw * (y_hi - y_lo) / (x_hi - x_lo), 140.0, double(height_) - mt - mb);
  const int height = int(std::ceil(mt + ph + mb));
  if (equal_aspect_) {
    const double scale = std::max((x_hi - x_lo) / pw, (y_hi - y_lo) / ph);
    const double cx = 0.5 * (x_lo + x_hi), cy = 0.5 * (y_lo + y_hi);
    x_lo = cx - 0.5 * scale * pw, x_hi = cx + 0.5 * scale * pw;
    y_lo = cy - 0.5 * scale * ph, y_hi = cy + 0.5 * scale * ph;
  }
  auto X = [&](double x) { return (x - x_lo) / (x_hi - x_lo) * pw; };  // inside the plot area
  auto Y = [&](double y) { return ph - (y - y_lo) / (y_hi - y_lo) * ph; };

  std::string o;
  o += "<svg xmlns=\"http://www.w3.org/2000/svg\" class=\"plot\" width=\"" + std::to_string(width_) +
       "\" height=\"" + std::to_string(height) + "\" viewBox=\"0 0 " + std::to_string(width_) + " " +
       std::to_string(height) + "\" font-family=\"system-ui, sans-serif\" font-size=\"11\">\n";
  o += "<rect x=\"" + px(ml) + "\" y=\"" + px(mt) + "\" width=\"" + px(pw) + "\" height=\"" + px(ph) +
       "\" fill=\"" + std::string(raster_ ? "#e5e7eb" : "#ffffff") + "\"/>\n";

  // Grid and tick labels.
  const double x_step = nice_step(x_hi - x_lo, std::max(2, int(pw / 90.0)));
  const double y_step = nice_step(y_hi - y_lo, std::max(2, int(ph / 60.0)));
  o += "<g stroke=\"#e5e7eb\" stroke-width=\"1\">";
  for (double t : ticks(x_lo, x_hi, x_step))
    o += "<line x1=\"" + px(ml + X(t)) + "\" y1=\"" + px(mt) + "\" x2=\"" + px(ml + X(t)) + "\" y2=\"" +
         px(mt + ph) + "\"/>";
  for (double t : ticks(y_lo, y_hi, y_step))
    o += "<line x1=\"" + px(ml) + "\" y1=\"" + px(mt + Y(t)) + "\" x2=\"" + px(ml + pw) + "\" y2=\"" +
         px(mt + Y(t)) + "\"/>";
  o += "</g>\n<g fill=\"#4b5563\">";
  for (double t : ticks(x_lo, x_hi, x_step))
    o += "<text x=\"" + px(ml + X(t)) + "\" y=\"" + px(mt + ph + 15) + "\" text-anchor=\"middle\">" +
         escape(tick_label(t, x_step)) + "</text>";
  for (double t : ticks(y_lo, y_hi, y_step))
    o += "<text x=\"" + px(ml - 6) + "\" y=\"" + px(mt + Y(t) + 4) + "\" text-anchor=\"end\">" +
         escape(tick_label(t, y_step)) + "</text>";
  o += "</g>\n";
  o += "<text x=\"" + px(ml + pw / 2) + "\" y=\"" + px(height - 8.0) +
       "\" text-anchor=\"middle\" fill=\"#111827\" font-size=\"12\">" + escape(x_label_) + "</text>\n";
  o += "<text transform=\"translate(14 " + px(mt + ph / 2) +
       ") rotate(-90)\" text-anchor=\"middle\" fill=\"#111827\" font-size=\"12\">" + escape(y_label_) +
       "</text>\n";

  // Data, clipped to the plot area by a nested <svg>.
  o += "<svg x=\"" + px(ml) + "\" y=\"" + px(mt) + "\" width=\"" + px(pw) + "\" height=\"" + px(ph) +
       "\" overflow=\"hidden\">\n";
  if (raster_) {
    const RasterLayer& L = *raster_;
    const Raster& r = L.r;
    // One palette PNG, drawn cell for cell (no smoothing between cells).
    o += "<image x=\"" + px(X(r.x0)) + "\" y=\"" + px(Y(r.y0 + r.height * r.cell)) + "\" width=\"" +
         px(X(r.x0 + r.width * r.cell) - X(r.x0)) + "\" height=\"" + px(Y(r.y0) - Y(r.y0 + r.height * r.cell)) +
         "\" preserveAspectRatio=\"none\" style=\"image-rendering:pixelated\" href=\"data:image/png;base64," +
         base64(raster_png(r, L.map, L.lo, L.hi)) + "\"/>\n";
  }
  for (const auto& s : series_) {
    const std::string dash = s.dashed ? " stroke-dasharray=\"6 4\"" : "";
    const size_t n = std::min(s.x.size(), s.y.size());
    if (s.kind == Kind::line) {
      // One polyline per run of finite points; points closer than 0.4 px to
      // the last one drawn are dropped (long runs stay light).
      std::string pts;
      double last_x = kNaN, last_y = kNaN;
      auto flush = [&] {
        if (!pts.empty())
          o += "<polyline fill=\"none\" stroke=\"" + s.colour + "\" stroke-width=\"" + px(s.size) +
               "\" stroke-linejoin=\"round\"" + dash + " points=\"" + pts + "\"/>\n";
        pts.clear();
        last_x = last_y = kNaN;
      };
      for (size_t i = 0; i < n; ++i) {
        if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) {
          flush();
          continue;
        }
        const double x = X(s.x[i]), y = Y(s.y[i]);
        if (i + 1 < n && std::hypot(x - last_x, y - last_y) < 0.4) continue;
        pts += px(x) + "," + px(y) + " ";
        last_x = x, last_y = y;
      }
      flush();
    } else if (s.kind == Kind::scatter) {
      o += "<g fill=\"" + s.colour + "\">";
      double last_x = kNaN, last_y = kNaN;
      for (size_t i = 0; i < n; ++i) {
        if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
        const double x = X(s.x[i]), y = Y(s.y[i]);
        if (std::hypot(x - last_x, y - last_y) < 0.5) continue;
        o += "<circle cx=\"" + px(x) + "\" cy=\"" + px(y) + "\" r=\"" + px(s.size) + "\"/>";
        last_x = x, last_y = y;
      }
      o += "</g>\n";
    } else {
      o += "<g stroke=\"" + s.colour + "\" stroke-width=\"" + px(s.size) + "\"" + dash +
           " stroke-linecap=\"round\">";
      for (size_t i = 0; i + 1 < n; i += 2)
        if (std::isfinite(s.x[i] + s.y[i] + s.x[i + 1] + s.y[i + 1]))
          o += "<line x1=\"" + px(X(s.x[i])) + "\" y1=\"" + px(Y(s.y[i])) + "\" x2=\"" +
               px(X(s.x[i + 1])) + "\" y2=\"" + px(Y(s.y[i + 1])) + "\"/>";
      o += "</g>\n";
    }
  }
  o += "</svg>\n";
  o += "<rect x=\"" + px(ml) + "\" y=\"" + px(mt) + "\" width=\"" + px(pw) + "\" height=\"" + px(ph) +
       "\" fill=\"none\" stroke=\"#9ca3af\"/>\n";

  // Colour bar.
  if (raster_) {
    const RasterLayer& L = *raster_;
    const double bx = ml + pw + 14, bw = 14;
    const int steps = 64;
    o += "<g shape-rendering=\"crispEdges\">";
    for (int i = 0; i < steps; ++i) {
      const double t = (i + 0.5) / steps;
      const std::string c = colour(L.map, t);
      o += "<rect x=\"" + px(bx) + "\" y=\"" + px(mt + ph * (1.0 - double(i + 1) / steps)) +
           "\" width=\"" + px(bw) + "\" height=\"" + px(ph / steps + 0.5) + "\" fill=\"" + c + "\"/>";
    }
    o += "</g><rect x=\"" + px(bx) + "\" y=\"" + px(mt) + "\" width=\"" + px(bw) + "\" height=\"" +
         px(ph) + "\" fill=\"none\" stroke=\"#9ca3af\"/>\n";
    const double lo = L.lo, hi = L.hi > L.lo ? L.hi : L.lo + 1.0;
    const double step = nice_step(hi - lo, 5);
    o += "<g fill=\"#4b5563\">";
    for (double t : ticks(lo, hi, step)) {
      const double y = mt + ph * (1.0 - (t - lo) / (hi - lo));
      o += "<text x=\"" + px(bx + bw + 4) + "\" y=\"" + px(y + 4) + "\">" +
           escape(tick_label(t, step)) + "</text>";
    }
    o += "</g>\n<text transform=\"translate(" + px(width_ - 8.0) + " " + px(mt + ph / 2) +
         ") rotate(-90)\" text-anchor=\"middle\" fill=\"#111827\" font-size=\"12\">" +
         escape(L.unit) + "</text>\n";
  }

  // Legend.
  for (const auto& e : legend) {
    const Series& s = *e.s;
    if (s.kind == Kind::scatter)
      o += "<circle cx=\"" + px(e.x + 11) + "\" cy=\"" + px(e.y) + "\" r=\"4\" fill=\"" + s.colour + "\"/>";
    else
      o += "<line x1=\"" + px(e.x) + "\" y1=\"" + px(e.y) + "\" x2=\"" + px(e.x + 22) + "\" y2=\"" +
           px(e.y) + "\" stroke=\"" + s.colour + "\" stroke-width=\"2.5\"" +
           (s.dashed ? " stroke-dasharray=\"6 4\"" : "") + "/>";
    o += "<text x=\"" + px(e.x + 28) + "\" y=\"" + px(e.y + 4) + "\" fill=\"#111827\" font-size=\"12\">" +
         escape(s.label) + "</text>\n";
  }
  o += "</svg>\n";
  return o;
}

}  // namespace gs::report

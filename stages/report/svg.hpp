// A tiny SVG plotting helper for the report: axes with "nice" ticks,
// polylines, scatter points, line segments, rasters with a colour bar, and a
// legend. It writes inline SVG (no scripts, no external resources; a raster is
// an inline data: PNG), so the page stays self-contained.
#pragma once

#include <array>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace gs::report {

// Escapes text for HTML/SVG content and attribute values (& < > " ').
std::string escape(std::string_view text);

// "#rrggbb" of a colour map at t in [0, 1] (clamped).
std::string viridis(double t);    // sequential: dark blue → green → yellow
std::string diverging(double t);  // blue → white (0.5) → red, for signed values
std::string grey(double t);       // light → dark grey: a map under coloured marks
// A categorical colour for series i (colour-blind friendly, repeats after 8).
std::string series_colour(size_t i);

// A grid of values on a regular raster (see report.hpp for the JSON form).
// Cell (col, row) covers x0 + col·cell .. x0 + (col+1)·cell horizontally and
// y0 + row·cell .. vertically: row 0 is the bottom row. Empty cells are nullopt.
struct Raster {
  int width = 0, height = 0;
  double x0 = 0.0, y0 = 0.0, cell = 1.0;
  std::vector<std::optional<double>> values;  // row-major, width·height
};

enum class ColourMap { viridis, diverging, grey };
// "#rrggbb" of `map` at t in [0, 1].
std::string colour(ColourMap map, double t);
// The raster as an 8-bit palette PNG, one pixel a cell, row 0 at the bottom
// of the image: palette index 0 is transparent (empty cells), 1..255 the map
// over [lo, hi]. Uncompressed (stored deflate blocks): no zlib needed.
std::string raster_png(const Raster& r, ColourMap map, double lo, double hi);

class Plot {
 public:
  Plot(std::string x_label, std::string y_label, int width = 600, int height = 380);
  // Same metres per pixel on both axes (maps, top and side views).
  void equal_aspect() { equal_aspect_ = true; }
  // With equal_aspect(): shrink the height to the data's aspect (wide maps
  // and side views get no empty bands above and below).
  void fit_height() { fit_height_ = true; }

  void line(const std::vector<double>& x, const std::vector<double>& y, const std::string& colour,
            const std::string& label, bool dashed = false, double stroke = 1.6);
  void scatter(const std::vector<double>& x, const std::vector<double>& y,
               const std::string& colour, const std::string& label, double radius = 2.5);
  // Straight segments {x1, y1, x2, y2}, one legend entry for all of them.
  void segments(const std::vector<std::array<double, 4>>& s, const std::string& colour,
                const std::string& label, bool dashed = false, double stroke = 1.6);
  // A raster coloured over [lo, hi] with a colour bar titled `unit` on the right.
  void raster(const Raster& r, ColourMap map, double lo, double hi, const std::string& unit);

  bool empty() const { return series_.empty() && !raster_; }
  std::string svg() const;

 private:
  enum class Kind { line, scatter, segments };
  struct Series {
    Kind kind;
    std::vector<double> x, y;  // segments: x = {x1, x2, ...}, y = {y1, y2, ...} pairwise
    std::string colour, label;
    bool dashed = false;
    double size = 1.6;  // stroke width or radius
  };
  struct RasterLayer {
    Raster r;
    ColourMap map;
    double lo, hi;
    std::string unit;
  };
  std::string x_label_, y_label_;
  int width_, height_;
  bool equal_aspect_ = false, fit_height_ = false;
  std::vector<Series> series_;
  std::optional<RasterLayer> raster_;
};

}  // namespace gs::report

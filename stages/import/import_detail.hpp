// Internals shared by the bag and PCD-folder importers (not part of the
// stage's API): per-point time conventions, the staging folder, extrinsics.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "io/session.hpp"
#include "stages/import/import.hpp"

namespace gs::import::detail {

// Above this magnitude a per-point time is a clock time, not an offset: no
// sweep lasts a day, and every clock in use (Unix epoch, GPS) is far beyond.
constexpr double kAbsoluteTimeMin_s = 1e5;

// Seconds per unit of a time field. "auto": float fields are seconds
// (Velodyne's float32 `time`), integer fields nanoseconds (Ouster's uint32 `t`).
double seconds_per_unit(const std::string& unit, bool is_float);

// The time field among `names`: `configured` when given (empty result when
// absent), else the first of time, t, timestamp, offset_time, time_offset.
std::string find_time_field(const std::vector<std::string>& names, const std::string& configured);

// A sweep's per-point times as the native format wants them: offsets [s]
// from the scan's stamp, none negative.
struct SweepTimes {
  std::vector<float> offset_s;  // one per point, >= 0
  double stamp_s = 0.0;         // the scan's stamp after any shift
  double shift_s = 0.0;         // how far the stamp moved back (<= 0); 0: unchanged
  bool absolute = false;        // the field held clock times
};

// `value_s`: per-point times in seconds as the field holds them. Relative
// values are offsets from `stamp_s`; absolute ones are clock times (offsets
// computed against `stamp_s`). When the earliest point lies before the stamp
// (drivers that stamp the sweep's end, with negative offsets) the stamp moves
// back to that point, so the stamp is the sweep start. InputError naming
// `where` when the times span more than `max_sweep_s` (a wrong unit) or
// absolute times lie more than that from the stamp (another clock).
SweepTimes sweep_times(const std::vector<double>& value_s, double stamp_s,
                       const std::string& reference, double max_sweep_s, const std::string& where);

// A stamp written as a number (file names, stamps files): seconds, or
// nanoseconds when the integer part has 14 digits or more (about 1.7e18 for
// today's epoch nanoseconds against 1.7e9 for seconds). False if not a number.
bool parse_stamp(const std::string& text, double& stamp_s);

// The median rate [Hz] of a stamp series, to 1e-6 Hz (0 with fewer than two stamps).
double median_rate_hz(const std::vector<double>& stamps_s);

// Extrinsics YAML: T_base_lidar and/or T_base_imu, each
// {translation_m: [x, y, z], quaternion_xyzw: [x, y, z, w]}, at the top level
// or under `extrinsics:` (as in session.yaml). InputError naming the file and
// key otherwise.
void read_extrinsics(const std::filesystem::path& yaml_file, io::SessionMeta& meta);

// The folder an import writes into: OUT.tmp.<pid> beside OUT, removed on
// destruction unless committed; commit() renames it to OUT.
class StagingDir {
 public:
  StagingDir(const std::filesystem::path& out, bool replace);
  ~StagingDir();
  StagingDir(const StagingDir&) = delete;
  StagingDir& operator=(const StagingDir&) = delete;
  const std::filesystem::path& path() const { return tmp_; }
  void commit();

 private:
  std::filesystem::path out_, tmp_;
  bool replace_ = false, committed_ = false;
};

// "%06d.pcd": the native name of scan `index`.
std::string scan_name(size_t index);

}  // namespace gs::import::detail

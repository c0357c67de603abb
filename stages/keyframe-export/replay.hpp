// The scan replay's machinery of keyframe-export: the scans prepared for the
// sliding map by worker threads ahead of the replay (ScanPrefetch), the local
// maps written by a thread of their own (LocalMapWriter), and the clocks the
// replay's timing is taken with. Internal to the stage (replay.cpp); the
// replay itself, the map's move and maintenance, is run() in keyframe_export.cpp.
#pragma once

#include <Eigen/Core>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <deque>
#include <exception>
#include <filesystem>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "io/local_map.hpp"
#include "io/scan_reader.hpp"
#include "pipeline/sliding_map.hpp"
#include "stages/keyframe-export/keyframe_export.hpp"

namespace gs::keyframe_export {

using Clock = std::chrono::steady_clock;
double seconds(Clock::time_point a, Clock::time_point b);
// CPU time of the calling thread [s].
double thread_cpu_s();

// Where the replay's time went [s]: the main thread's share (waiting for a
// prepared scan, moving, maintaining, copying key-frame maps out, waiting for
// the writer) and the workers' busy time (summed over the workers).
struct ReplayTiming {
  double wall_s = 0, wait_read_s = 0, move_s = 0, maintain_s = 0, copy_s = 0, wait_write_s = 0;
  double main_cpu_s = 0;  // the main thread's CPU time: the critical path on an idle machine
  double read_s = 0, prepare_s = 0, write_s = 0;
};

// A scan as maintain() takes it.
struct PreparedScan {
  std::vector<Eigen::Vector3d> points;       // downsampled at scan_voxel_m, in range
  std::vector<Eigen::Matrix3d> covariances;  // their sensor covariances
  std::string error;                         // the reading's failure, if any
};

// Scans read (decompressed, compensated), range-filtered, downsampled and
// given their sensor covariances (SlidingMap::prepare_scan, thread-safe) by
// `workers` threads, at most `window` ahead of the one next() hands out, in
// scan order; next() prepares the scan itself when no worker has taken it
// yet (so the caller never idles, and 0 workers is the serial replay). The
// points are those maintain(scan, noise) would prepare.
class ScanPrefetch {
 public:
  ScanPrefetch(const io::ScanReader& reader, const SlidingMapConfig& map_config, const ReplaySettings& settings,
               int workers, size_t window);
  ~ScanPrefetch();
  // The next scan in order; InputError when it could not be read.
  PreparedScan next();
  // Summed over the workers [s]: reading (decoding, compensation, range
  // filter), and downsampling with the sensor covariances.
  double read_s() const { return read_s_; }
  double prepare_s() const { return prepare_s_; }

 private:
  void work();
  // Prepares scan k into its slot.
  void prepare(size_t k);
  const io::ScanReader& reader_;
  const SlidingMap preparer_;  // its config only: prepare_scan
  const ReplaySettings& settings_;
  const size_t window_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::vector<std::optional<PreparedScan>> slots_;  // scan k in slot k % window
  size_t claimed_ = 0, taken_ = 0;
  bool stop_ = false;
  double read_s_ = 0, prepare_s_ = 0;
  std::vector<std::thread> threads_;
};

// Local maps written by a thread of their own (the flush to disk of each
// file takes longer than the map's update on a loaded disk), a few queued at
// most. A failed write is rethrown by the next push() or by finish().
class LocalMapWriter {
 public:
  LocalMapWriter(io::PcdEncoding encoding, io::LocalMapLayout layout);
  ~LocalMapWriter();
  // Queues a copy of the map; returns the time it waited for room [s].
  double push(const std::filesystem::path& file, const std::vector<Eigen::Vector3d>& points,
              const std::vector<Eigen::Matrix3d>& covariances);
  // Waits for every queued map to be written.
  void finish();
  double busy_s() const { return busy_s_; }  // after finish()

 private:
  static constexpr size_t kQueue = 4;
  struct Job {
    std::filesystem::path file;
    std::vector<Eigen::Vector3d> points;
    std::vector<Eigen::Matrix3d> covariances;
  };
  void work();
  const io::PcdEncoding encoding_;
  const io::LocalMapLayout layout_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::deque<Job> jobs_;
  std::vector<Job> spent_;  // written, their buffers kept for the next push()
  bool busy_ = false, stop_ = false;
  std::exception_ptr error_;
  double busy_s_ = 0;
  std::thread thread_;  // last: started once the rest is built
};

}  // namespace gs::keyframe_export

// The scan replay's worker threads: scans prepared ahead of the replay, local
// maps written behind it (replay.hpp).
#include "stages/keyframe-export/replay.hpp"

#include <omp.h>

#include <algorithm>
#include <ctime>

#include "pipeline/errors.hpp"

namespace gs::keyframe_export {
namespace fs = std::filesystem;

namespace {

// Scan points as the map takes them: in range, in double.
std::vector<Eigen::Vector3d> scan_points(const PointCloud& cloud, const ReplaySettings& s) {
  std::vector<Eigen::Vector3d> points;
  points.reserve(cloud.size());
  const double min2 = s.min_range_m * s.min_range_m, max2 = s.max_range_m * s.max_range_m;
  for (const Eigen::Vector3f& p : cloud.xyz) {
    const double r2 = double(p.squaredNorm());
    if (r2 < min2 || (s.max_range_m > 0 && r2 > max2)) continue;
    points.push_back(p.cast<double>());
  }
  return points;
}

}  // namespace

double seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }
double thread_cpu_s() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

// ---------------------------------------------------------------------------
// ScanPrefetch.

ScanPrefetch::ScanPrefetch(const io::ScanReader& reader, const SlidingMapConfig& map_config,
                           const ReplaySettings& settings, int workers, size_t window)
    : reader_(reader), preparer_(map_config), settings_(settings), window_(std::max<size_t>(window, 1)),
      slots_(window_) {
  for (int w = 0; w < workers; ++w) threads_.emplace_back([this] { work(); });
}

ScanPrefetch::~ScanPrefetch() {
  {
    const std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  changed_.notify_all();
  for (std::thread& t : threads_) t.join();
}

PreparedScan ScanPrefetch::next() {
  std::unique_lock<std::mutex> lock(mutex_);
  std::optional<PreparedScan>& slot = slots_[taken_ % window_];
  if (claimed_ == taken_) {  // no worker has it: the caller prepares it rather than wait
    ++claimed_;
    lock.unlock();
    prepare(taken_);
    lock.lock();
  }
  changed_.wait(lock, [&] { return slot.has_value(); });
  PreparedScan scan = std::move(*slot);
  slot.reset();
  ++taken_;
  lock.unlock();
  changed_.notify_all();
  if (!scan.error.empty()) throw InputError(scan.error);
  return scan;
}

void ScanPrefetch::work() {
  omp_set_num_threads(1);  // the threads are the parallelism (as in the old reading loop, whose regions nested)
  for (;;) {
    size_t k;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      changed_.wait(lock, [&] { return stop_ || claimed_ >= reader_.size() || claimed_ < taken_ + window_; });
      if (stop_ || claimed_ >= reader_.size()) return;
      k = claimed_++;
    }
    prepare(k);
  }
}

void ScanPrefetch::prepare(size_t k) {
  const auto t0 = Clock::now();
  auto t1 = t0;
  PreparedScan scan;
  try {
    const std::vector<Eigen::Vector3d> in_range = scan_points(reader_.read(k), settings_);
    t1 = Clock::now();
    preparer_.prepare_scan(in_range, settings_.noise, scan.points, scan.covariances);
  } catch (const std::exception& e) {
    scan.error = e.what();
  }
  const auto t2 = Clock::now();
  {
    const std::lock_guard<std::mutex> lock(mutex_);
    slots_[k % window_] = std::move(scan);
    read_s_ += seconds(t0, t1);
    prepare_s_ += seconds(t1, t2);
  }
  changed_.notify_all();
}

// ---------------------------------------------------------------------------
// LocalMapWriter.

LocalMapWriter::LocalMapWriter(io::PcdEncoding encoding, io::LocalMapLayout layout)
    : encoding_(encoding), layout_(layout), thread_([this] { work(); }) {}

LocalMapWriter::~LocalMapWriter() {
  {
    const std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
    jobs_.clear();  // a failure is unwinding: what is not written stays unwritten
  }
  changed_.notify_all();
  if (thread_.joinable()) thread_.join();
}

double LocalMapWriter::push(const fs::path& file, const std::vector<Eigen::Vector3d>& points,
                            const std::vector<Eigen::Matrix3d>& covariances) {
  const auto t0 = Clock::now();
  std::unique_lock<std::mutex> lock(mutex_);
  changed_.wait(lock, [&] { return jobs_.size() < kQueue || error_; });
  if (error_) std::rethrow_exception(error_);
  const double waited = seconds(t0, Clock::now());
  // A spent job's buffers, when there is one: no fresh pages to fault in.
  Job job;
  if (!spent_.empty()) {
    job = std::move(spent_.back());
    spent_.pop_back();
  }
  lock.unlock();
  job.file = file;
  job.points.assign(points.begin(), points.end());
  job.covariances.assign(covariances.begin(), covariances.end());
  lock.lock();
  jobs_.push_back(std::move(job));
  lock.unlock();
  changed_.notify_all();
  return waited;
}

void LocalMapWriter::finish() {
  {
    std::unique_lock<std::mutex> lock(mutex_);
    changed_.wait(lock, [&] { return (jobs_.empty() && !busy_) || error_; });
    stop_ = true;
  }
  changed_.notify_all();
  thread_.join();
  if (error_) std::rethrow_exception(error_);
}

void LocalMapWriter::work() {
  omp_set_num_threads(1);
  for (;;) {
    Job job;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      changed_.wait(lock, [&] { return stop_ || !jobs_.empty(); });
      if (jobs_.empty()) return;  // stopped
      job = std::move(jobs_.front());
      jobs_.pop_front();
      busy_ = true;
    }
    const auto t0 = Clock::now();
    std::exception_ptr error;
    try {
      io::write_local_map(job.file, job.points, job.covariances, layout_, encoding_);
    } catch (...) {
      error = std::current_exception();
    }
    {
      const std::lock_guard<std::mutex> lock(mutex_);
      busy_ = false;
      busy_s_ += seconds(t0, Clock::now());
      spent_.push_back(std::move(job));
      if (error && !error_) error_ = error;
    }
    changed_.notify_all();
    if (error) return;
  }
}

}  // namespace gs::keyframe_export

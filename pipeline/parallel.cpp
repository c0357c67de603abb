#include "pipeline/parallel.hpp"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <exception>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

namespace gs::parallel {
namespace {

// One loop. Helpers that wake late hold it by shared_ptr and find no chunk
// left; `fn` is only called for a claimed chunk, and the caller returns only
// once every claimed chunk is done, so a late helper never calls a dead fn.
struct Job {
  const std::function<void(int)>* fn = nullptr;
  int chunks = 0;
  std::atomic<int> next{0};  // the next chunk to claim
  std::atomic<int> done{0};  // chunks finished
  std::mutex error_mutex;
  std::exception_ptr error;  // the first exception a chunk threw
};

void run_chunks(Job& job) {
  for (int c; (c = job.next.fetch_add(1, std::memory_order_relaxed)) < job.chunks;) {
    try {
      (*job.fn)(c);
    } catch (...) {
      std::lock_guard<std::mutex> lock(job.error_mutex);
      if (!job.error) job.error = std::current_exception();
    }
    job.done.fetch_add(1, std::memory_order_release);
  }
}

class Pool {
 public:
  ~Pool() { resize(1); }

  void resize(int threads) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
    for (std::thread& t : helpers_) t.join();
    helpers_.clear();
    stop_ = false;
    threads_ = std::max(1, threads);
    for (int i = 1; i < threads_; ++i) helpers_.emplace_back([this] { helper_loop(); });
  }

  int threads() const { return threads_; }

  // False when no helper exists or another thread's loop is running.
  bool try_run(Job& job, const std::shared_ptr<Job>& shared) {
    if (helpers_.empty() || busy_.exchange(true, std::memory_order_acquire)) return false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      job_ = shared;
      ++generation_;
    }
    wake_.notify_all();
    run_chunks(job);
    // Only chunks a helper has claimed and not finished are waited for.
    while (job.done.load(std::memory_order_acquire) < job.chunks) std::this_thread::yield();
    {
      std::lock_guard<std::mutex> lock(mutex_);
      job_.reset();
    }
    busy_.store(false, std::memory_order_release);
    return true;
  }

 private:
  void helper_loop() {
    uint64_t seen = 0;
    for (;;) {
      std::shared_ptr<Job> job;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
        if (stop_) return;
        seen = generation_;
        job = job_;
      }
      if (job) run_chunks(*job);
    }
  }

  std::mutex mutex_;
  std::condition_variable wake_;
  std::shared_ptr<Job> job_;  // the running loop, null between loops
  uint64_t generation_ = 0;   // counts loops, so a helper wakes once per loop
  bool stop_ = false;
  std::atomic<bool> busy_{false};
  int threads_ = 1;
  std::vector<std::thread> helpers_;
};

Pool& pool() {
  static Pool p;
  return p;
}

}  // namespace

void set_threads(int threads) { pool().resize(threads); }
int threads() { return pool().threads(); }

void for_chunks(int chunks, const std::function<void(int)>& fn) {
  if (chunks <= 0) return;
  if (chunks >= 2) {
    auto job = std::make_shared<Job>();
    job->fn = &fn;
    job->chunks = chunks;
    if (pool().try_run(*job, job)) {
      if (job->error) std::rethrow_exception(job->error);
      return;
    }
  }
  for (int c = 0; c < chunks; ++c) fn(c);
}

void for_range(size_t n, size_t min_chunk, const std::function<void(size_t, size_t)>& fn) {
  min_chunk = std::max<size_t>(1, min_chunk);
  if (n < 2 * min_chunk || threads() < 2) {
    if (n > 0) fn(0, n);
    return;
  }
  // About 16 chunks a thread: small enough that a helper preempted inside
  // one holds little work, large enough that claiming costs nothing.
  const size_t target = size_t(16) * size_t(threads());
  const size_t len = std::max(min_chunk, (n + target - 1) / target);
  const int chunks = int((n + len - 1) / len);
  for_chunks(chunks, [&](int c) { fn(size_t(c) * len, std::min(n, size_t(c + 1) * len)); });
}

}  // namespace gs::parallel

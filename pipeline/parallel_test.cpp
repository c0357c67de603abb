#include "pipeline/parallel.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <numeric>
#include <stdexcept>
#include <thread>
#include <vector>

namespace gs {
namespace {

// Each test sets the pool and puts it back to one thread (serial).
struct Pool {
  explicit Pool(int threads) { parallel::set_threads(threads); }
  ~Pool() { parallel::set_threads(1); }
};

TEST(Parallel, EveryChunkRunsOnceAtAnyThreadCount) {
  for (const int threads : {1, 2, 4}) {
    Pool pool(threads);
    EXPECT_EQ(parallel::threads(), threads);
    for (int rep = 0; rep < 50; ++rep) {
      std::vector<std::atomic<int>> runs(97);
      parallel::for_chunks(97, [&](int c) { runs[c].fetch_add(1); });
      for (const auto& r : runs) ASSERT_EQ(r.load(), 1) << threads << " threads";
    }
  }
}

TEST(Parallel, RangeCoversEveryItemOnceInChunksOfAtLeastTheMinimum) {
  Pool pool(3);
  for (const size_t n : {size_t(0), size_t(1), size_t(100), size_t(10007)}) {
    std::vector<int> hits(n, 0);
    std::atomic<size_t> smallest{n};
    std::atomic<int> calls{0};
    parallel::for_range(n, 64, [&](size_t begin, size_t end) {
      ++calls;
      if (end < n) smallest = std::min(smallest.load(), end - begin);  // the last chunk may be short
      for (size_t i = begin; i < end; ++i) ++hits[i];
    });
    EXPECT_EQ(std::accumulate(hits.begin(), hits.end(), size_t(0)), n);
    for (const int h : hits) ASSERT_EQ(h, 1);
    EXPECT_GE(smallest.load(), n < 128 ? n : size_t(64));
    if (n >= 128) {
      EXPECT_GT(calls.load(), 1);  // split
    } else if (n > 0) {
      EXPECT_EQ(calls.load(), 1);  // below 2 × the minimum: one call
    }
  }
}

TEST(Parallel, AnExceptionReachesTheCallerAfterEveryChunk) {
  Pool pool(2);
  std::atomic<int> ran{0};
  EXPECT_THROW(parallel::for_chunks(64,
                                    [&](int c) {
                                      ++ran;
                                      if (c == 5) throw std::runtime_error("chunk 5");
                                    }),
               std::runtime_error);
  EXPECT_EQ(ran.load(), 64);
  // The pool is usable afterwards.
  std::atomic<int> again{0};
  parallel::for_chunks(8, [&](int) { ++again; });
  EXPECT_EQ(again.load(), 8);
}

// The caller never waits for a helper that has not started: with the
// helper held inside another thread's loop (the pool busy), a second
// thread's loop runs serially and completes.
TEST(Parallel, ASecondCallerWhileThePoolIsBusyRunsItsLoopItself) {
  Pool pool(2);
  std::atomic<bool> inside{false}, release{false};
  std::thread first([&] {
    parallel::for_chunks(2, [&](int) {
      inside = true;
      while (!release) std::this_thread::yield();
    });
  });
  while (!inside) std::this_thread::yield();
  std::vector<int> order;
  parallel::for_chunks(5, [&](int c) { order.push_back(c); });  // serial: no data race on order
  EXPECT_EQ(order, (std::vector<int>{0, 1, 2, 3, 4}));
  release = true;
  first.join();
}

// Nested loops (a chunk that itself loops) run the inner loop serially.
TEST(Parallel, NestedLoopsComplete) {
  Pool pool(2);
  std::atomic<int> total{0};
  parallel::for_chunks(4, [&](int) { parallel::for_chunks(10, [&](int) { ++total; }); });
  EXPECT_EQ(total.load(), 40);
}

}  // namespace
}  // namespace gs

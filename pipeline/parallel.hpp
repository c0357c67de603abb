#pragma once
// Data-parallel loops that degrade gracefully on a shared machine.
//
// An OpenMP `parallel for` ends at a barrier that every thread of its team
// must reach, including the threads that found no work: when the scheduler
// has given one of them to another process, the loop waits for it, a
// scheduler quantum (milliseconds) on each of the ~25 loops an ICP scan runs.
// That made the odometry 3× slower at 2 threads than at 1 beside a
// background compile (issue #19). Here the calling thread claims chunks like
// the helpers do and returns as soon as every chunk is done: a helper the
// scheduler has not run yet never delays the loop, it only misses the work
// (the property of Cilk's and TBB's loops). Which chunks exist depends only
// on the loop, never on who ran them, so results are the same at any thread
// count.
#include <cstddef>
#include <functional>

namespace gs::parallel {

// The process-wide pool: threads - 1 helper threads (the caller is the
// other). The stage runtime sets it from --threads; 1 means serial. Not
// while a loop runs on another thread (set it before starting threads).
void set_threads(int threads);
int threads();

// fn(c) for every chunk c in [0, chunks), on the caller and the helpers.
// Serial when the pool has no helpers, for fewer than 2 chunks, or when the
// pool is busy with another thread's loop (a read-ahead thread's loop then
// runs on that thread alone). An exception thrown by fn is rethrown here
// once every chunk has finished.
void for_chunks(int chunks, const std::function<void(int)>& fn);

// fn(begin, end) over [0, n) in chunks of at least min_chunk items (serial
// below 2 × min_chunk items): for loops whose items are independent.
void for_range(size_t n, size_t min_chunk, const std::function<void(size_t, size_t)>& fn);

}  // namespace gs::parallel

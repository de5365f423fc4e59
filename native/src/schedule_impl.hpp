// linearization = "reference": the table along the reference (mirrors riapc/control/schedule.py compute).
//
// The reference is cut into chunks of Schedule::kChunk samples at fixed boundaries.  Each chunk is
// computed by one worker controller of the same kind and settings (linearization "state", no
// reference): reset at the chunk's first sample (so that sample solves the DARE exactly), then its
// own bounded gain update (update_model) at every sample of the chunk, warm-started from the
// previous sample.  Chunks are independent, so the table does not depend on the number of threads
// nor on which thread took which chunk.  Workers take chunks from an atomic counter; each writes
// only its chunks' rows.
#pragma once

#include <algorithm>
#include <atomic>
#include <chrono>
#include <exception>
#include <mutex>
#include <system_error>
#include <thread>
#include <vector>

namespace riapc {
namespace impl {

template <int N>
class ControllerImpl;

template <int N>
std::shared_ptr<const Schedule> compute_schedule(Kind kind, const Linearizer& lin, const Settings& s,
                                                 const Reference& ref, int threads) {
  const auto t_start = std::chrono::steady_clock::now();
  Settings ws = s;
  ws.linearization_reference = false;  // the workers are "state" controllers
  auto table = std::make_shared<Schedule>();
  Schedule& t = *table;
  const int n = lin.nv();
  const int g = (kind == Kind::iapc || kind == Kind::riapc) ? 2 : 1;
  const auto N_ = static_cast<std::size_t>(ref.n_samples);
  const auto nx = static_cast<std::size_t>(2 * n);
  t.n_samples = ref.n_samples;
  t.n = n;
  t.g = g;
  t.has_P = s.robust_surface_riccati;
  t.A.assign(N_ * nx * nx, 0.0);
  t.B.assign(N_ * nx * n, 0.0);
  t.K.assign(N_ * g * n * nx, 0.0);
  t.P.assign(t.has_P ? N_ * nx * nx : 0, 0.0);
  t.residual.assign(N_, 0.0);
  t.flagged.assign(N_, 0);
  const long chunks = (ref.n_samples + Schedule::kChunk - 1) / Schedule::kChunk;
  long T = threads > 0 ? threads : static_cast<long>(std::max(1u, std::thread::hardware_concurrency()));
  T = std::max<long>(1, std::min<long>(T, chunks));
  std::atomic<long> next{0};
  std::vector<std::exception_ptr> errors(static_cast<std::size_t>(chunks));
  std::exception_ptr init_error;
  std::mutex init_mutex;
  auto work = [&]() {
    // One worker per thread: its own Pinocchio data (a Linearizer on a copy of the model).
    std::unique_ptr<ControllerImpl<N>> w;
    try {
      w = std::make_unique<ControllerImpl<N>>(
          kind, std::make_shared<Linearizer>(lin.model(), ws.sample_time, ws.discretization), ws, nullptr);
    } catch (...) {
      const std::lock_guard<std::mutex> lock(init_mutex);
      init_error = std::current_exception();
      return;
    }
    for (long c; (c = next.fetch_add(1)) < chunks;) {
      try {
        w->reset();
        const long end = std::min<long>((c + 1) * Schedule::kChunk, ref.n_samples);
        for (long k = c * Schedule::kChunk; k < end; ++k)
          w->table_row(ref.q.data() + k * n, ref.qd.data() + k * n, ref.tau.data() + k * n, t, k);
      } catch (...) {
        errors[static_cast<std::size_t>(c)] = std::current_exception();
      }
    }
  };
  if (T == 1) {
    work();
  } else {
    // A thread that cannot be created (std::system_error, e.g. EAGAIN inside a host's
    // ExitInitializationMode) must not terminate the process: stop adding threads, take chunks on
    // the calling thread too, then join.  The chunks come from the atomic counter, so the table is
    // the same whichever threads computed it.
    std::vector<std::thread> pool;
    pool.reserve(static_cast<std::size_t>(T));
    bool short_pool = false;
    for (long i = 0; i < T; ++i) {
      try {
        pool.emplace_back(work);
      } catch (const std::system_error&) {
        short_pool = true;
        break;
      }
    }
    if (short_pool) work();
    for (auto& th : pool) th.join();
    T = static_cast<long>(pool.size()) + (short_pool ? 1 : 0);
  }
  if (init_error) std::rethrow_exception(init_error);
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);  // the first chunk's error (deterministic)
  t.threads = static_cast<int>(T);
  t.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return table;
}

}  // namespace impl
}  // namespace riapc

// bench_deadline: the C++ iterator's overhead per frame under a virtual clock.
//
// usage: bench_deadline [FRAMES] [REPEATS]
// Two consumers, as in benchmarks/bench_deadline.py: "waiting" needs no time,
// so every request waits for the camera (the sleep path); "overloaded" works
// 2.5 frame periods per frame, so most frames are dropped (the drop path).
// Prints one line per consumer: name frames delivered dropped ns_per_frame
// (best of REPEATS; frames = the selection, delivered + dropped).
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>

#include "deadline_iterator.hpp"

namespace ss = slamsqueeze;

namespace {

struct Result {
  std::size_t delivered = 0, dropped = 0;
  double seconds = 0.0;
};

Result run_once(std::int64_t frames, double rate, double work) {
  ss::VirtualClock clock;
  ss::DeadlineOptions o;
  o.capacity = 2;
  o.now = clock.now_fn();
  o.sleep_until = clock.sleep_until_fn();
  const auto t0 = std::chrono::steady_clock::now();
  ss::DeadlineIterator it(frames, rate, std::move(o));
  std::int64_t checksum = 0;
  while (const auto d = it.next()) {
    checksum += d->index;
    clock.advance(work);
  }
  const auto t1 = std::chrono::steady_clock::now();
  if (checksum < 0) std::abort();  // keeps the loop observable
  return {it.log().size(), it.dropped().size(), std::chrono::duration<double>(t1 - t0).count()};
}

}  // namespace

int main(int argc, char** argv) {
  const std::int64_t frames = argc > 1 ? std::atoll(argv[1]) : 1000000;
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 5;
  if (frames <= 0 || repeats <= 0) {
    std::fprintf(stderr, "usage: bench_deadline [FRAMES>0] [REPEATS>0]\n");
    return 2;
  }
  const double rate = 20.0;
  const struct {
    const char* name;
    double work;
  } consumers[] = {{"waiting", 0.0}, {"overloaded", 2.5 / rate}};
  for (const auto& c : consumers) {
    Result best;
    best.seconds = 1e300;
    for (int r = 0; r < repeats; ++r) {
      const Result x = run_once(frames, rate, c.work);
      if (x.seconds < best.seconds) best = x;
    }
    std::printf("%s %lld %zu %zu %.1f\n", c.name, static_cast<long long>(frames), best.delivered, best.dropped,
                best.seconds * 1e9 / static_cast<double>(frames));
  }
  return 0;
}

// The deadline iterator: camera frames at a fixed rate through a finite buffer.
//
// C++17, header-only, standard library only. This is the twin of
// pytest_slamsqueeze/deadline.py (SLAMSqueezeBench, "Real-Time Deadlines"):
// a C++ SLAM system's frame loop can use the same frame-delivery rules as the
// Python runner. Both compute every time with the same double operations in
// the same order (an arrival is `start + double(i - warmup) / rate`), so under
// a virtual clock they give bit-identical times and identical drop sets.
// Build with -ffp-contract=off (the Makefile does) so no compiler fuses them.
//
// Arrivals are computed from the clock at each request, never by a thread, so
// a throttled process still sees the camera's schedule.
#pragma once

#include <chrono>
#include <cmath>
#include <cstdint>
#include <deque>
#include <functional>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

namespace slamsqueeze {

enum class DropPolicy { drop_oldest, drop_newest };

inline DropPolicy parse_policy(std::string_view name) {
  if (name == "drop_oldest") return DropPolicy::drop_oldest;
  if (name == "drop_newest") return DropPolicy::drop_newest;
  throw std::invalid_argument("policy must be one of drop_oldest, drop_newest, got '" + std::string(name) + "'");
}

inline const char* policy_name(DropPolicy p) {
  return p == DropPolicy::drop_oldest ? "drop_oldest" : "drop_newest";
}

// One frame handed to the system. `arrival` is NaN for warmup frames, which
// have no place on the camera's schedule; `handoff - request` is the wait.
struct Delivery {
  std::int64_t index;
  double arrival;
  double handoff;
  double request;
};

// A delivered frame in the drop log. `next_request` (when the system asked
// for the following frame, i.e. finished this one) is NaN until that request.
struct LogEntry {
  std::int64_t index;
  double arrival;
  double handoff;
  double next_request;
  double request;
};

// A dropped frame. `time` is camera time: the arrival of the frame that
// overflowed the buffer, when a real driver would have discarded a frame.
struct Drop {
  std::int64_t index;
  double arrival;
  double time;
};

using NowFn = std::function<double()>;
using SleepUntilFn = std::function<void(double)>;

// Seconds on std::chrono::steady_clock (CLOCK_MONOTONIC on Linux, like
// Python's time.monotonic).
inline double steady_now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// Sleeps until steady_now() >= t; loops because sleep_for may wake early.
inline void steady_sleep_until(double t) {
  for (double dt = t - steady_now(); dt > 0.0; dt = t - steady_now())
    std::this_thread::sleep_for(std::chrono::duration<double>(dt));
}

// A clock that moves only when told to, for simulations and tests. Its
// sleep_until lands exactly on the awaited time, which a relative sleep
// cannot promise in floating point.
class VirtualClock {
 public:
  explicit VirtualClock(double start = 0.0) : now_(start) {}
  double now() const { return now_; }
  void advance(double seconds) {
    if (!(seconds >= 0.0)) throw std::invalid_argument("cannot advance a virtual clock by a negative or NaN time");
    now_ += seconds;
  }
  void sleep_until(double t) {
    if (t > now_) now_ = t;
  }
  NowFn now_fn() {
    return [this] { return now_; };
  }
  SleepUntilFn sleep_until_fn() {
    return [this](double t) { sleep_until(t); };
  }

 private:
  double now_;
};

struct DeadlineOptions {
  std::int64_t capacity = 2;
  DropPolicy policy = DropPolicy::drop_oldest;
  std::int64_t warmup = 0;
  NowFn now = steady_now;
  SleepUntilFn sleep_until = steady_sleep_until;
  std::function<void(const Drop&)> on_drop;          // called as each drop happens
  std::function<void(const Delivery&)> on_deliver;   // called at each hand-off
};

// Hands frames 0..n_frames-1 to a system as a camera at rate_hz would.
// Each next() is one request. Warmup frames are handed over at once and never
// dropped. The camera clock starts at the first request after warmup; frame
// i arrives at start + (i - warmup) / rate_hz. At a request, every frame that
// has arrived enters the buffer in index order (on a full buffer drop_oldest
// discards the oldest buffered frame, drop_newest the arriving one); then the
// oldest buffered frame is handed over, or, with an empty buffer, the next
// frame once it arrives. std::nullopt marks the end of the stream.
class DeadlineIterator {
 public:
  DeadlineIterator(std::int64_t n_frames, double rate_hz, DeadlineOptions options = {})
      : n_(n_frames), rate_(rate_hz), opt_(std::move(options)) {
    if (!(rate_hz > 0.0) || !std::isfinite(rate_hz))
      throw std::invalid_argument("rate_hz must be finite and > 0, got " + std::to_string(rate_hz));
    if (opt_.capacity < 1)
      throw std::invalid_argument("capacity must be an integer >= 1, got " + std::to_string(opt_.capacity));
    if (opt_.warmup < 0)
      throw std::invalid_argument("warmup must be an integer >= 0, got " + std::to_string(opt_.warmup));
    if (n_frames < 0)
      throw std::invalid_argument("n_frames must be an integer >= 0, got " + std::to_string(n_frames));
    if (!opt_.now || !opt_.sleep_until) throw std::invalid_argument("now and sleep_until must be callable");
  }

  std::optional<Delivery> next() {
    const double now = opt_.now();
    if (!log_.empty() && std::isnan(log_.back().next_request)) log_.back().next_request = now;
    if (next_ < opt_.warmup && next_ < n_) return deliver(next_++, kNaN, now, now);
    if (next_ >= n_ && buffer_.empty()) return std::nullopt;
    if (!started_) {
      started_ = true;
      start_ = now;
    }
    admit(now);
    if (!buffer_.empty()) {
      const auto [index, arrival] = buffer_.front();
      buffer_.pop_front();
      return deliver(index, arrival, now, now);
    }
    const std::int64_t index = next_;
    const double arrival = arrival_of(index);
    opt_.sleep_until(arrival);
    double handoff = opt_.now();
    while (handoff < arrival) {  // a sleep_until that woke early
      opt_.sleep_until(arrival);
      handoff = opt_.now();
    }
    next_ = index + 1;
    return deliver(index, arrival, now, handoff);
  }

  // When frame `index` reaches the buffer; NaN for warmup or before the clock starts.
  double arrival(std::int64_t index) const {
    return (index < opt_.warmup || !started_) ? kNaN : arrival_of(index);
  }
  std::optional<double> start_time() const { return started_ ? std::optional<double>(start_) : std::nullopt; }
  bool done() const { return next_ >= n_ && buffer_.empty(); }
  double frame_loss() const { return n_ ? static_cast<double>(dropped_.size()) / static_cast<double>(n_) : 0.0; }
  const std::vector<LogEntry>& log() const { return log_; }
  const std::vector<Drop>& dropped() const { return dropped_; }
  std::int64_t n_frames() const { return n_; }
  double rate_hz() const { return rate_; }
  const DeadlineOptions& options() const { return opt_; }

 private:
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

  double arrival_of(std::int64_t index) const { return start_ + static_cast<double>(index - opt_.warmup) / rate_; }

  void admit(double now) {
    for (; next_ < n_; ++next_) {
      const double arrival = arrival_of(next_);
      if (arrival > now) break;
      if (static_cast<std::int64_t>(buffer_.size()) < opt_.capacity) {
        buffer_.emplace_back(next_, arrival);
      } else if (opt_.policy == DropPolicy::drop_oldest) {
        const auto old = buffer_.front();
        buffer_.pop_front();
        buffer_.emplace_back(next_, arrival);
        drop(old.first, old.second, arrival);
      } else {
        drop(next_, arrival, arrival);
      }
    }
  }

  void drop(std::int64_t index, double arrival, double t) {
    dropped_.push_back({index, arrival, t});
    if (opt_.on_drop) opt_.on_drop(dropped_.back());
  }

  Delivery deliver(std::int64_t index, double arrival, double request, double handoff) {
    log_.push_back({index, arrival, handoff, kNaN, request});
    const Delivery d{index, arrival, handoff, request};
    if (opt_.on_deliver) opt_.on_deliver(d);
    return d;
  }

  std::int64_t n_;
  double rate_;
  DeadlineOptions opt_;
  std::deque<std::pair<std::int64_t, double>> buffer_;
  std::int64_t next_ = 0;  // the first frame neither buffered nor handed over
  bool started_ = false;
  double start_ = 0.0;
  std::vector<LogEntry> log_;
  std::vector<Drop> dropped_;
};

struct SimResult {
  std::vector<std::int64_t> delivered;
  std::vector<std::int64_t> dropped;
};

// Runs the iterator on a virtual clock: the system requests at time 0 and
// works processing[k] seconds on the k-th delivered frame (0 once they run
// out) before its next request.
inline SimResult simulate(double rate_hz, std::int64_t capacity, DropPolicy policy, std::int64_t warmup,
                          std::int64_t n_frames, const std::vector<double>& processing) {
  for (double p : processing)
    if (!(p >= 0.0) || !std::isfinite(p)) throw std::invalid_argument("processing times must be finite and >= 0");
  VirtualClock clock(0.0);
  DeadlineOptions opt;
  opt.capacity = capacity;
  opt.policy = policy;
  opt.warmup = warmup;
  opt.now = clock.now_fn();
  opt.sleep_until = clock.sleep_until_fn();
  DeadlineIterator it(n_frames, rate_hz, std::move(opt));
  SimResult r;
  std::size_t k = 0;
  while (const auto d = it.next()) {
    r.delivered.push_back(d->index);
    clock.advance(k < processing.size() ? processing[k++] : 0.0);
  }
  r.dropped.reserve(it.dropped().size());
  for (const Drop& x : it.dropped()) r.dropped.push_back(x.index);
  return r;
}

}  // namespace slamsqueeze

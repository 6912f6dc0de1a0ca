// Self-test of deadline_iterator.hpp on hand-worked cases (the same ones
// tests/test_deadline.py works through in its comments). Exit code 0 and
// "ok: N checks" when all pass; otherwise every failed check is printed.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

#include "deadline_iterator.hpp"

namespace ss = slamsqueeze;
using Indices = std::vector<std::int64_t>;

namespace {

int checks = 0, failures = 0;

void check(bool ok, const std::string& what) {
  ++checks;
  if (!ok) {
    ++failures;
    std::printf("FAIL: %s\n", what.c_str());
  }
}

std::string show(const Indices& v) {
  std::string s = "[";
  for (std::size_t i = 0; i < v.size(); ++i) s += (i ? "," : "") + std::to_string(v[i]);
  return s + "]";
}

void check_indices(const Indices& got, const Indices& want, const std::string& what) {
  check(got == want, what + ": got " + show(got) + ", want " + show(want));
}

void check_eq(double got, double want, const std::string& what) {
  const bool ok = (std::isnan(got) && std::isnan(want)) || got == want;
  check(ok, what + ": got " + std::to_string(got) + ", want " + std::to_string(want));
}

void check_throws(const std::function<void()>& f, const std::string& what) {
  bool threw = false;
  try {
    f();
  } catch (const std::invalid_argument&) {
    threw = true;
  }
  check(threw, what + " should throw std::invalid_argument");
}

ss::DeadlineOptions virtual_opts(ss::VirtualClock& c, std::int64_t capacity, ss::DropPolicy policy,
                                 std::int64_t warmup) {
  ss::DeadlineOptions o;
  o.capacity = capacity;
  o.policy = policy;
  o.warmup = warmup;
  o.now = c.now_fn();
  o.sleep_until = c.sleep_until_fn();
  return o;
}

const auto kOldest = ss::DropPolicy::drop_oldest;
const auto kNewest = ss::DropPolicy::drop_newest;

void test_drop_oldest() {
  // 10 Hz, capacity 2, 6 frames arriving at 0, .1, .2, .3, .4, .5; the system
  // works 0.35 s on frame 0. At 0.35 frames 1, 2, 3 have arrived: 3 finds the
  // buffer full and pushes out 1 (drop time 0.3). 2 and 3 are handed over at
  // 0.35; then the buffer is empty and 4, 5 are awaited (hand-off = arrival).
  ss::VirtualClock c;
  ss::DeadlineIterator it(6, 10.0, virtual_opts(c, 2, kOldest, 0));
  const std::vector<double> work{0.35};
  Indices got;
  std::size_t k = 0;
  while (auto d = it.next()) {
    got.push_back(d->index);
    c.advance(k < work.size() ? work[k++] : 0.0);
  }
  check_indices(got, {0, 2, 3, 4, 5}, "drop_oldest delivered");
  check(it.dropped().size() == 1, "drop_oldest one drop");
  if (it.dropped().size() == 1) {
    check(it.dropped()[0].index == 1, "drop_oldest drops frame 1");
    check_eq(it.dropped()[0].arrival, 1.0 / 10.0, "frame 1 arrival");
    check_eq(it.dropped()[0].time, 3.0 / 10.0, "frame 1 drop time = frame 3 arrival");
  }
  const auto& log = it.log();
  check(log.size() == 5, "drop_oldest log size");
  if (log.size() == 5) {
    const double handoff[] = {0.0, 0.35, 0.35, 0.4, 0.5};
    const double request[] = {0.0, 0.35, 0.35, 0.35, 0.4};
    const double next_request[] = {0.35, 0.35, 0.35, 0.4, 0.5};
    for (int i = 0; i < 5; ++i) {
      check_eq(log[i].handoff, handoff[i], "handoff " + std::to_string(i));
      check_eq(log[i].request, request[i], "request " + std::to_string(i));
      check_eq(log[i].next_request, next_request[i], "next_request " + std::to_string(i));
    }
    check_eq(log[3].arrival, 4.0 / 10.0, "frame 4 arrival");
  }
  check(it.start_time() && *it.start_time() == 0.0, "clock starts at the first request");
  check_eq(it.frame_loss(), 1.0 / 6.0, "frame loss");
}

void test_drop_newest() {
  // Same run as above, drop_newest: frame 3 is the one discarded (at 0.3).
  const auto r = ss::simulate(10.0, 2, kNewest, 0, 6, {0.35});
  check_indices(r.delivered, {0, 1, 2, 4, 5}, "drop_newest delivered");
  check_indices(r.dropped, {3}, "drop_newest dropped");
}

void test_warmup() {
  // 10 Hz, capacity 2, warmup 2, 6 frames; work 1.0, 0.5, 0.25, then 0.
  // Requests at 0 and 1.0 get warmup frames 0 and 1 at once. The clock starts
  // at the request at 1.5: frame i arrives at 1.5 + (i-2)/10, so 2 at 1.5,
  // 3 at 1.6, 4 at 1.7, 5 at 1.8. At 1.75, 3 and 4 are buffered; 5 is awaited.
  ss::VirtualClock c;
  ss::DeadlineIterator it(6, 10.0, virtual_opts(c, 2, kOldest, 2));
  const std::vector<double> work{1.0, 0.5, 0.25};
  Indices got;
  std::size_t k = 0;
  while (auto d = it.next()) {
    got.push_back(d->index);
    c.advance(k < work.size() ? work[k++] : 0.0);
  }
  check_indices(got, {0, 1, 2, 3, 4, 5}, "warmup delivered");
  check(it.dropped().empty(), "warmup no drops");
  check(it.start_time() && *it.start_time() == 1.5, "clock starts after warmup");
  const auto& log = it.log();
  if (log.size() == 6) {
    check(std::isnan(log[0].arrival) && std::isnan(log[1].arrival), "warmup arrivals are NaN");
    check_eq(log[1].handoff, 1.0, "warmup frame 1 handed over at its request");
    check_eq(log[2].arrival, 1.5, "frame 2 arrives at start");
    check_eq(log[5].handoff, 1.5 + 3.0 / 10.0, "frame 5 awaited");
  }
  // Without warmup the same work loses frames 1, 2, 3 during the 1.0 s.
  const auto r = ss::simulate(10.0, 2, kOldest, 0, 6, {1.0, 0.5, 0.25});
  check_indices(r.delivered, {0, 4, 5}, "no warmup delivered");
  check_indices(r.dropped, {1, 2, 3}, "no warmup dropped");
}

void test_ties_capacity_one() {
  // 4 Hz (exact binary times), capacity 1, 5 frames at 0, .25, .5, .75, 1.
  // Work 0.5 each: the request at 0.5 sees frame 2 arrive exactly then (tie
  // counts as arrived); with drop_oldest 2 replaces 1; at 1.0, 4 replaces 3.
  auto r = ss::simulate(4.0, 1, kOldest, 0, 5, {0.5, 0.5, 0.5});
  check_indices(r.delivered, {0, 2, 4}, "tie drop_oldest delivered");
  check_indices(r.dropped, {1, 3}, "tie drop_oldest dropped");
  r = ss::simulate(4.0, 1, kNewest, 0, 5, {0.5, 0.5, 0.5});
  check_indices(r.delivered, {0, 1, 3}, "tie drop_newest delivered");
  check_indices(r.dropped, {2, 4}, "tie drop_newest dropped");
  // Work exactly one period: each request meets its frame's arrival, no wait.
  ss::VirtualClock c;
  ss::DeadlineIterator it(4, 4.0, virtual_opts(c, 1, kOldest, 0));
  while (auto d = it.next()) {
    check_eq(d->handoff, d->request, "tie: handed over at the request");
    check_eq(d->handoff, d->arrival, "tie: request equals arrival");
    c.advance(0.25);
  }
  check(it.dropped().empty(), "tie: no drops");
}

void test_waiting_and_end() {
  // A consumer that needs no time waits for every frame: hand-off = arrival.
  ss::VirtualClock c(100.0);
  ss::DeadlineIterator it(3, 4.0, virtual_opts(c, 2, kOldest, 0));
  std::vector<double> handoffs;
  while (auto d = it.next()) handoffs.push_back(d->handoff);
  check(handoffs == std::vector<double>({100.0, 100.25, 100.5}), "waiting hand-offs");
  check_eq(c.now(), 100.5, "clock slept exactly to the last arrival");
  check(!it.next().has_value(), "end of stream stays ended");
  check_eq(it.log().back().next_request, 100.5, "last next_request is the end request");
  check(it.done(), "done");
  ss::VirtualClock c0;
  ss::DeadlineIterator empty(0, 10.0, virtual_opts(c0, 2, kOldest, 3));
  check(!empty.next().has_value(), "no frames: immediate end");
  check(!empty.start_time().has_value(), "no timed frames: clock never starts");
  // Warmup longer than the selection: every frame is warmup.
  const auto r = ss::simulate(10.0, 1, kOldest, 5, 3, {9.0, 9.0});
  check_indices(r.delivered, {0, 1, 2}, "all-warmup delivered");
  check(r.dropped.empty(), "all-warmup no drops");
}

void test_callbacks() {
  ss::VirtualClock c;
  auto o = virtual_opts(c, 2, kOldest, 0);
  std::vector<std::string> events;
  o.on_drop = [&](const ss::Drop& d) { events.push_back("drop " + std::to_string(d.index)); };
  o.on_deliver = [&](const ss::Delivery& d) { events.push_back("deliver " + std::to_string(d.index)); };
  ss::DeadlineIterator it(6, 10.0, o);
  bool first = true;
  while (it.next()) {
    c.advance(first ? 0.35 : 0.0);
    first = false;
  }
  const std::vector<std::string> want{"deliver 0", "drop 1", "deliver 2", "deliver 3", "deliver 4", "deliver 5"};
  check(events == want, "callbacks stream drops and deliveries in order");
}

void test_validation() {
  ss::VirtualClock c;
  check_throws([&] { ss::DeadlineIterator(5, 0.0, virtual_opts(c, 2, kOldest, 0)); }, "rate 0");
  check_throws([&] { ss::DeadlineIterator(5, -1.0, virtual_opts(c, 2, kOldest, 0)); }, "negative rate");
  check_throws([&] { ss::DeadlineIterator(5, INFINITY, virtual_opts(c, 2, kOldest, 0)); }, "infinite rate");
  check_throws([&] { ss::DeadlineIterator(5, NAN, virtual_opts(c, 2, kOldest, 0)); }, "NaN rate");
  check_throws([&] { ss::DeadlineIterator(5, 10.0, virtual_opts(c, 0, kOldest, 0)); }, "capacity 0");
  check_throws([&] { ss::DeadlineIterator(5, 10.0, virtual_opts(c, 2, kOldest, -1)); }, "negative warmup");
  check_throws([&] { ss::DeadlineIterator(-1, 10.0, virtual_opts(c, 2, kOldest, 0)); }, "negative frames");
  check_throws([] { ss::parse_policy("drop_random"); }, "unknown policy");
  check_throws([] { ss::simulate(10.0, 2, kOldest, 0, 5, {-0.1}); }, "negative processing time");
  check(ss::parse_policy("drop_newest") == kNewest, "parse_policy");
}

void test_steady_clock() {
  // The real clock: 200 Hz, a consumer sleeping 12 ms per frame must lose
  // frames, and no frame can be handed over before it arrived.
  ss::DeadlineOptions o;
  o.capacity = 2;
  ss::DeadlineIterator it(40, 200.0, o);
  while (auto d = it.next()) {
    check(!(d->handoff < d->arrival), "steady clock: hand-off >= arrival");
    std::this_thread::sleep_for(std::chrono::milliseconds(12));
  }
  check(!it.dropped().empty(), "steady clock: a slow consumer loses frames");
  check(it.log().size() + it.dropped().size() == 40, "steady clock: every frame delivered or dropped");
}

}  // namespace

int main() {
  test_drop_oldest();
  test_drop_newest();
  test_warmup();
  test_ties_capacity_one();
  test_waiting_and_end();
  test_callbacks();
  test_validation();
  test_steady_clock();
  if (failures) {
    std::printf("%d of %d checks failed\n", failures, checks);
    return 1;
  }
  std::printf("ok: %d checks\n", checks);
  return 0;
}

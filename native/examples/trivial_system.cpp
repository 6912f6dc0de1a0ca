// The smallest C++ system on the runner contract, and the template for a real one.
//
// It "tracks" every frame by working a configurable time and reporting a pose
// made from the frame's stamp, so the runner's own behaviour (deadline, drops,
// files, signals) can be compared with the Python runner's on the same spec
// (tests/test_native_runner.py runs tests/trivial_system.py, its Python twin).
// Options (SystemSpec.options):
//   busy_s    CPU-busy seconds per frame (default 0)
//   phase_hz  after busy_s, keep busy until the time since the first frame is
//             (k + 0.5) / phase_hz for some k: the next request then lands half
//             a camera period from any arrival, so drop sets do not depend on
//             microseconds of scheduling
//   fail_at   throw at this frame index (tests the error path)
//   start_busy_s  CPU-busy seconds in start(), as a real system's vocabulary load (tests the start gate)
//   first_stamp  poses are x = stamp - first_stamp (default: the sequence's first stamp)
// Build: make -C native   (needs nlohmann-json3-dev)
#include <time.h>

#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "slamsqueeze_runner.hpp"  // -I native/, or find_package(SlamsqueezeRunner) (examples/CMakeLists.txt)

namespace ss = slamsqueeze;

class TrivialSystem : public ss::System {
 public:
  void start(const ss::RunSpec& spec, const ss::Sequence& sequence) override {
    busy_s_ = spec.options.value("busy_s", 0.0);
    phase_hz_ = spec.options.value("phase_hz", 0.0);
    fail_at_ = spec.options.value("fail_at", std::int64_t{-1});
    first_stamp_ = spec.options.value("first_stamp", sequence.frames.front().stamp);
    const double cpu_until = cpu_now() + spec.options.value("start_busy_s", 0.0);
    while (cpu_now() < cpu_until) {
    }  // CPU time, not wall time: under a cap it takes longer, as a real start-up would
  }

  ss::TrackOutput track(const ss::FrameRef& frame, const std::vector<ss::ImuSample>& imu) override {
    if (frame.index == fail_at_) throw std::runtime_error("asked to fail at frame " + std::to_string(frame.index));
    const double now = ss::steady_now();
    if (std::isnan(t0_)) t0_ = now;
    double until = now + busy_s_;
    if (phase_hz_ > 0.0) until = t0_ + (std::ceil((until - t0_) * phase_hz_ - 0.5) + 0.5) / phase_hz_;
    while (ss::steady_now() < until) {
    }  // busy, as a real system's tracking would be
    imu_samples_ += imu.size();
    ss::TrackOutput out;
    out.pose_valid = true;
    out.state = "OK";
    out.xyz = {frame.stamp - first_stamp_, 0.0, 0.0};
    trajectory_.push_back({frame.stamp, {out.xyz, out.quat_wxyz}});
    return out;
  }

  void finish(const std::string& trajectory_path) override { ss::write_tum(trajectory_path, trajectory_); }

  ss::json info() override { return {{"system", "trivial"}, {"imu_samples", imu_samples_}}; }

 private:
  static double cpu_now() {
    timespec ts{};
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
  }

  double busy_s_ = 0.0, phase_hz_ = 0.0, first_stamp_ = 0.0;
  double t0_ = std::nan("");
  std::int64_t fail_at_ = -1;
  std::size_t imu_samples_ = 0;
  std::vector<std::pair<double, std::pair<std::array<double, 3>, std::array<double, 4>>>> trajectory_;
};

int main(int argc, char** argv) {
  TrivialSystem system;
  return ss::run(argc, argv, system);
}

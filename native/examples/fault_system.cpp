// A C++ system made for faults, on the runner contract: the twin of tests/crashing_system.py's FaultSystem.
//
// It reports the ground truth as its poses (so a clean run's ATE is 0) and fails on request, so the
// orchestrator's classification of a crash, a hang or an OOM kill can be checked on the C++ runner as it is
// on the Python one (tests/test_fault_table.py runs the same fault table through both, on the host and in a
// container). Options (SystemSpec.options, FaultSystem.prepare's):
//   fault        segfault (a write through a null pointer), abort (std::abort), sigkill, oom (allocate and
//                touch allocate_mb MB), hang (sleeps for ever in track()), spawn-and-hang (forks a child that
//                sleeps for ever, then hangs itself), exception (throws std::runtime_error); none: no fault
//   at           the frame index it happens at (default 10)
//   allocate_mb  what oom allocates (default 300)
//   work_ms      CPU time per frame, in ms (default 2)
//   groundtruth  a TUM file whose nearest pose in time each frame reports (default: the origin)
// Each delivered frame's PNG images are checked in load_frame() as a decoder would read them first (the
// signature, then every chunk's length and CRC-32 up to IEND), so a corrupt image fails the run with the
// Python readers' words ("image PATH is unreadable or corrupt", a DatasetError) at the same frame.
// Build: make -C native faults   (needs nlohmann-json3-dev)
#include <signal.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "slamsqueeze_runner.hpp"  // -I native/, or find_package(SlamsqueezeRunner) (examples/CMakeLists.txt)

namespace ss = slamsqueeze;

namespace {

using Pose = std::pair<std::array<double, 3>, std::array<double, 4>>;  // xyz, quaternion wxyz

[[noreturn]] void hang() {
  for (;;) std::this_thread::sleep_for(std::chrono::hours(1));  // a SIGTERM only sets the runner's flag
}

double cpu_now() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

std::uint32_t crc32(const std::string& bytes, std::size_t at, std::size_t n) {
  std::uint32_t c = 0xFFFFFFFFu;
  for (std::size_t i = at; i < at + n; ++i) {
    c ^= static_cast<unsigned char>(bytes[i]);
    for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
  }
  return c ^ 0xFFFFFFFFu;
}

std::uint32_t be32(const std::string& b, std::size_t at) {
  std::uint32_t v = 0;
  for (std::size_t i = at; i < at + 4; ++i) v = (v << 8) | static_cast<unsigned char>(b[i]);
  return v;
}

// options[key] where it is a string; "" where it is missing or null (FaultSystem's fault=None).
std::string text(const ss::json& options, const char* key) {
  const auto it = options.find(key);
  return it != options.end() && it->is_string() ? it->get<std::string>() : std::string();
}

// Whether `b` is a whole PNG: the signature, IHDR first, each chunk inside the file with its CRC right, IEND.
bool whole_png(const std::string& b) {
  if (b.compare(0, 8, "\x89PNG\r\n\x1a\n") != 0) return false;
  for (std::size_t at = 8; at + 12 <= b.size();) {
    const std::uint32_t len = be32(b, at);
    if (len > b.size() - at - 12) return false;
    const std::string type = b.substr(at + 4, 4);
    if ((at == 8) != (type == "IHDR") || crc32(b, at + 4, 4 + len) != be32(b, at + 8 + len)) return false;
    if (type == "IEND") return true;
    at += 12 + len;
  }
  return false;
}

}  // namespace

class FaultSystem : public ss::System {
 public:
  void start(const ss::RunSpec& spec, const ss::Sequence& /*sequence*/) override {
    fault_ = text(spec.options, "fault");
    at_ = spec.options.value("at", std::int64_t{10});
    allocate_mb_ = spec.options.value("allocate_mb", 300.0);
    work_s_ = spec.options.value("work_ms", 2.0) / 1000.0;
    const std::string gt = text(spec.options, "groundtruth");
    if (!gt.empty()) read_groundtruth(gt);
  }

  bool load_frame(const ss::FrameRef& frame) override {
    for (const auto& [camera, path] : frame.paths) {
      std::ifstream in(path, std::ios::binary);
      const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
      if (!in) throw ss::DatasetError("image " + path + " is missing");
      if (!whole_png(bytes)) throw ss::DatasetError("image " + path + " is unreadable or corrupt");
    }
    return true;
  }

  ss::TrackOutput track(const ss::FrameRef& frame, const std::vector<ss::ImuSample>& /*imu*/) override {
    if (!fault_.empty() && frame.index >= at_) inject();
    for (const double until = cpu_now() + work_s_; cpu_now() < until;) {
    }
    ss::TrackOutput out;
    out.pose_valid = true;
    out.state = "OK";
    if (!gt_.empty()) {  // the nearest stamp, as FaultSystem's argmin
      const auto it = std::lower_bound(gt_.begin(), gt_.end(), frame.stamp,
                                       [](const auto& p, double t) { return p.first < t; });
      auto best = it;
      if (it == gt_.end() || (it != gt_.begin() && frame.stamp - (it - 1)->first <= it->first - frame.stamp)) --best;
      out.xyz = best->second.first;
      out.quat_wxyz = best->second.second;
    }
    trajectory_.push_back({frame.stamp, {out.xyz, out.quat_wxyz}});
    return out;
  }

  void finish(const std::string& trajectory_path) override { ss::write_tum(trajectory_path, trajectory_); }

  ss::json info() override { return {{"system", "faults"}}; }

 private:
  void inject() {
    if (fault_ == "segfault") {
      volatile int* volatile nowhere = nullptr;  // both volatile: the store is neither dropped nor made a trap
      *nowhere = 1;
    } else if (fault_ == "abort") {
      std::abort();
    } else if (fault_ == "sigkill") {
      ::kill(::getpid(), SIGKILL);
    } else if (fault_ == "oom") {
      ballast_.assign(static_cast<std::size_t>(allocate_mb_ * (1 << 20)), 1);  // every page written: resident
    } else if (fault_ == "hang") {
      hang();
    } else if (fault_ == "spawn-and-hang") {
      if (::fork() == 0) hang();  // the child keeps the runner's SIGTERM handler: only SIGKILL ends it
      hang();
    } else if (fault_ == "exception") {
      throw std::runtime_error("injected fault at frame " + std::to_string(at_));
    }
  }

  void read_groundtruth(const std::string& path) {
    std::ifstream in(path);
    if (!in) throw std::runtime_error("cannot read the ground truth " + path);
    std::string line;
    while (std::getline(in, line)) {
      if (line.empty() || line[0] == '#') continue;
      std::istringstream fields(line);
      double t, x, y, z, qx, qy, qz, qw;
      if (fields >> t >> x >> y >> z >> qx >> qy >> qz >> qw) gt_.push_back({t, {{x, y, z}, {qw, qx, qy, qz}}});
    }
    std::sort(gt_.begin(), gt_.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  }

  std::string fault_;
  std::int64_t at_ = 10;
  double allocate_mb_ = 300.0, work_s_ = 0.002;
  std::vector<char> ballast_;
  std::vector<std::pair<double, Pose>> gt_;
  std::vector<std::pair<double, Pose>> trajectory_;
};

int main(int argc, char** argv) {
  FaultSystem system;
  return ss::run(argc, argv, system);
}

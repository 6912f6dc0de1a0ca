// The runner contract for C++ SLAM systems: one run spec in, the same files out.
//
// C++17, header-only; needs nlohmann/json (Debian: nlohmann-json3-dev) and
// deadline_iterator.hpp beside it. This is the twin of
// pytest_slamsqueeze/run/runner.py: a C++ system implements `System` and its
// main() is `return slamsqueeze::run(argc, argv, my_system);`. The program is
// started as `RUNNER... SPEC.json` (SystemSpec.runner) in the run folder and
//   - reads spec.json (core/spec.py: system, dataset, deadline, out_dir),
//   - lists the dataset's frames exactly as the Python readers do
//     (datasets/euroc.py for euroc and synthetic, datasets/tum.py for tum):
//     same pairing, same selection (first/count), same stamps (ns / 1e9),
//   - hands the frames to the system through deadline_iterator.hpp on
//     CLOCK_MONOTONIC (std::chrono::steady_clock), warm-up included, or every
//     frame on request when the deadline is disabled,
//   - gives each delivered frame the IMU samples with stamp in
//     (previous delivered frame's stamp, this frame's stamp] (the first frame:
//     from one camera period before it), as runner.py does,
//   - writes events.csv, poses_live.txt (line-flushed, appended),
//     trajectory.txt (the system's finish()) and status.json (atomically:
//     status.json.part, then rename) with runner.py's columns and formats,
//   - where the spec has "start_gate": true, writes "ready" once the system is
//     started and then waits, idle, for the file `go` in the run folder (the
//     orchestrator applies the CPU cap in between, so start-up runs uncapped
//     and every frame runs capped); no go within 60 s fails the run,
//   - answers `RUNNER --contract` with one JSON line (the contract version and
//     that it waits for go), so the orchestrator gates only runners that can,
//   - on SIGTERM/SIGINT stops at the next frame boundary (or inside the
//     iterator's wait), records "terminated by SIGTERM" and exits 143; an
//     exception from the system or the dataset is recorded as "Type: what"
//     and exits 3; a malformed command line exits 2.
// The orchestrator, metrics, tables and JUnit cannot tell which runner ran.
//
// Build flags: -std=c++17 -ffp-contract=off (see deadline_iterator.hpp).
#pragma once

#include <cxxabi.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <csignal>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <typeinfo>
#include <utility>
#include <vector>

#include "deadline_iterator.hpp"

namespace slamsqueeze {

namespace fs = std::filesystem;
using json = nlohmann::json;

constexpr int kExitUsage = 2;
constexpr int kExitSystemError = 3;
constexpr int kExitTerminated = 143;
constexpr int kRunnerContract = 2;  // 2: the start gate (runner.py's CONTRACT)
constexpr const char* kGoFile = "go";  // core/spec.py GO_FILE
constexpr double kGoTimeoutS = 60.0;  // runner.py GO_TIMEOUT_S
constexpr const char* kEventsHeader = "event,index,stamp,arrival_s,time_s,state,pose_valid\n";

// ------------------------------------------------------------------ the spec

struct DeadlineSpec {
  bool enabled = true;
  std::optional<double> rate_hz;  // none: the dataset's nominal rate
  std::int64_t capacity = 2;
  std::string policy = "drop_oldest";
  std::int64_t warmup = 0;
};

struct RunSpec {
  std::string run_id;
  std::string system_name;
  std::string sensor;
  json options = json::object();  // the adapter's prepare() output
  std::string dataset_kind;
  std::string dataset_path;
  std::int64_t first = 0;
  std::optional<std::int64_t> count;
  bool preload = false;
  DeadlineSpec deadline;
  std::string out_dir;
  bool start_gate = false;
  json raw;  // the whole spec, for anything else a system wants
};

inline RunSpec parse_spec(const json& j) {
  RunSpec s;
  s.raw = j;
  s.run_id = j.at("run_id").get<std::string>();
  const json& sys = j.at("system");
  s.system_name = sys.at("name").get<std::string>();
  s.sensor = sys.at("sensor").get<std::string>();
  if (sys.contains("options") && !sys["options"].is_null()) s.options = sys["options"];
  const json& ds = j.at("dataset");
  s.dataset_kind = ds.at("kind").get<std::string>();
  s.dataset_path = ds.at("path").get<std::string>();
  s.first = ds.value("first", std::int64_t{0});
  if (ds.contains("count") && !ds["count"].is_null()) s.count = ds["count"].get<std::int64_t>();
  s.preload = ds.value("preload", false);
  const json& d = j.at("deadline");
  s.deadline.enabled = d.value("enabled", true);
  if (d.contains("rate_hz") && !d["rate_hz"].is_null()) s.deadline.rate_hz = d["rate_hz"].get<double>();
  s.deadline.capacity = d.value("capacity", std::int64_t{2});
  s.deadline.policy = d.value("policy", std::string("drop_oldest"));
  s.deadline.warmup = d.value("warmup", std::int64_t{0});
  s.out_dir = j.at("out_dir").get<std::string>();
  s.start_gate = j.value("start_gate", false);
  return s;
}

inline RunSpec read_spec(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read run spec " + path);
  return parse_spec(json::parse(in));
}

// ------------------------------------------------------------------ datasets

class DatasetError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// One camera frame of the whole sequence (index counts from 0 over the sequence,
// as FrameRef.index in Python). paths: cam0/cam1 (ASL) or rgb/depth (TUM).
struct FrameRef {
  std::int64_t index = 0;
  double stamp = 0.0;  // seconds (ns / 1e9, as the Python readers compute it)
  std::map<std::string, std::string> paths;
  std::int64_t stamp_ns = 0;  // the recorded stamp in ns (TUM: seconds * 1e9, rounded)
};

// t [s], then gyro [rad/s] and accelerometer [m/s^2], as datasets' imu() columns.
struct ImuSample {
  double t;
  std::array<double, 3> gyro;
  std::array<double, 3> acc;
  std::int64_t t_ns;  // the recorded stamp in ns
};

struct Sequence {
  std::string kind;
  fs::path root;         // the sequence folder (mav0's parent, or the TUM folder)
  fs::path mav0;         // ASL only
  double rate_hz = 0.0;  // the nominal camera rate (Calibration.rate_hz)
  std::vector<FrameRef> frames;
  bool has_imu = false;
  std::vector<ImuSample> imu;  // filled by load_imu()

  // Frames first .. first + count - 1 (all remaining when count is empty).
  std::vector<FrameRef> select(std::int64_t first, std::optional<std::int64_t> count) const {
    const auto n = static_cast<std::int64_t>(frames.size());
    if (first < 0 || first >= n)
      throw DatasetError(root.string() + ": first frame " + std::to_string(first) + " is outside 0.." +
                         std::to_string(n - 1));
    const std::int64_t stop = count ? std::min(n, first + *count) : n;
    return {frames.begin() + first, frames.begin() + stop};
  }
  void load_imu();
};

namespace detail {

inline std::string strip(const std::string& s) {
  const char* ws = " \t\r\n\f\v";
  const auto b = s.find_first_not_of(ws);
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(ws) - b + 1);
}

inline std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::string cur;
  std::istringstream in(s);
  while (std::getline(in, cur, sep)) out.push_back(cur);
  if (!s.empty() && s.back() == sep) out.emplace_back();
  return out;
}

inline std::vector<std::string> split_ws(const std::string& s) {
  std::vector<std::string> out;
  std::istringstream in(s);
  for (std::string tok; in >> tok;) out.push_back(tok);
  return out;
}

// (line number, stripped text) of each non-empty, non-comment line (base.index_lines).
inline std::vector<std::pair<int, std::string>> index_lines(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw DatasetError("file not found: " + path.string());
  std::vector<std::pair<int, std::string>> out;
  int lineno = 0;
  for (std::string line; std::getline(in, line);) {
    ++lineno;
    std::string text = strip(line);
    if (!text.empty() && text[0] != '#') out.emplace_back(lineno, std::move(text));
  }
  return out;
}

inline std::int64_t parse_ns(const std::string& tok, const fs::path& path, int lineno) {
  const std::string t = strip(tok);
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(t.c_str(), &end, 10);
  if (t.empty() || *end != '\0' || errno)
    throw DatasetError(path.string() + ":" + std::to_string(lineno) + ": timestamp '" + t + "' is not an integer (ns)");
  return v;
}

inline double parse_double(const std::string& tok, const fs::path& path, int lineno) {
  const std::string t = strip(tok);
  char* end = nullptr;
  const double v = std::strtod(t.c_str(), &end);
  if (t.empty() || *end != '\0')
    throw DatasetError(path.string() + ":" + std::to_string(lineno) + ": '" + t + "' is not a number");
  return v;
}

// The value of a top-level `key: value` line of a YAML file (comments stripped), if any.
inline std::optional<std::string> yaml_scalar(const fs::path& path, const std::string& key) {
  std::ifstream in(path);
  for (std::string line; std::getline(in, line);) {
    const std::string t = strip(line);
    if (t.rfind(key, 0) != 0) continue;
    std::string rest = strip(t.substr(key.size()));
    if (rest.empty() || rest[0] != ':') continue;
    rest = rest.substr(1);
    const auto hash = rest.find('#');
    if (hash != std::string::npos) rest = rest.substr(0, hash);
    return strip(rest);
  }
  return std::nullopt;
}

struct Row {
  std::int64_t stamp_ns;
  fs::path path;
};

// data.csv of one ASL camera: the rows whose image exists in data/ (euroc.read_camera_index).
inline std::vector<Row> read_camera_index(const fs::path& folder) {
  const fs::path csv = folder / "data.csv";
  const fs::path data = folder / "data";
  if (!fs::is_directory(data)) throw DatasetError("folder not found: " + data.string());
  std::set<std::string> present;
  for (const auto& e : fs::directory_iterator(data)) present.insert(e.path().filename().string());
  std::vector<Row> rows;
  std::optional<std::int64_t> last;
  for (const auto& [lineno, text] : index_lines(csv)) {
    auto parts = split(text, ',');
    for (auto& p : parts) p = strip(p);
    if (parts.size() < 2 || parts[1].empty())
      throw DatasetError(csv.string() + ":" + std::to_string(lineno) + ": expected 'timestamp [ns],filename'");
    const std::int64_t stamp = parse_ns(parts[0], csv, lineno);
    if (last && stamp <= *last)
      throw DatasetError(csv.string() + ":" + std::to_string(lineno) + ": timestamp " + std::to_string(stamp) +
                         " is not after the previous one");
    last = stamp;
    if (present.count(parts[1])) rows.push_back({stamp, data / parts[1]});
  }
  return rows;
}

// euroc.pair_stereo: left/right rows whose stamps agree within tol_ns, in time order.
inline std::vector<std::pair<Row, Row>> pair_stereo(const std::vector<Row>& left, const std::vector<Row>& right,
                                                    std::int64_t tol_ns = 2'000'000) {
  std::vector<std::pair<Row, Row>> pairs;
  std::size_t j = 0;
  for (const Row& row : left) {
    while (j < right.size() && right[j].stamp_ns < row.stamp_ns - tol_ns) ++j;
    std::optional<std::size_t> best;
    for (std::size_t k = j; k < right.size() && right[k].stamp_ns <= row.stamp_ns + tol_ns; ++k) {
      if (!best || std::llabs(right[k].stamp_ns - row.stamp_ns) < std::llabs(right[*best].stamp_ns - row.stamp_ns))
        best = k;
    }
    if (best) {
      pairs.emplace_back(row, right[*best]);
      j = *best + 1;
    }
  }
  return pairs;
}

inline double ns_to_s(std::int64_t ns) { return static_cast<double>(ns) / 1e9; }

inline Sequence open_asl(const std::string& kind, const fs::path& path) {
  if (!fs::exists(path)) throw DatasetError("dataset folder not found: " + path.string());
  Sequence seq;
  seq.kind = kind;
  if (fs::is_directory(path / "mav0" / "cam0")) {
    seq.mav0 = path / "mav0";
  } else if (fs::is_directory(path / "cam0")) {
    seq.mav0 = path;
  } else {
    throw DatasetError(path.string() + ": not an ASL/EuRoC folder (no mav0/cam0 or cam0 inside)");
  }
  seq.root = seq.mav0.filename() == "mav0" ? seq.mav0.parent_path() : seq.mav0;
  const fs::path cam0_yaml = seq.mav0 / "cam0" / "sensor.yaml";
  const auto rate = yaml_scalar(cam0_yaml, "rate_hz");
  if (!rate) throw DatasetError(cam0_yaml.string() + ": missing rate_hz");
  seq.rate_hz = parse_double(*rate, cam0_yaml, 0);
  const auto cam0 = read_camera_index(seq.mav0 / "cam0");
  if (fs::is_directory(seq.mav0 / "cam1")) {
    const auto pairs = pair_stereo(cam0, read_camera_index(seq.mav0 / "cam1"));
    if (pairs.empty()) throw DatasetError(seq.mav0.string() + ": no frame has images in both cam0 and cam1");
    for (std::size_t i = 0; i < pairs.size(); ++i)
      seq.frames.push_back({static_cast<std::int64_t>(i), ns_to_s(pairs[i].first.stamp_ns),
                            {{"cam0", pairs[i].first.path.string()}, {"cam1", pairs[i].second.path.string()}},
                            pairs[i].first.stamp_ns});
  } else {
    if (cam0.empty()) throw DatasetError((seq.mav0 / "cam0").string() + ": no image listed in data.csv exists");
    for (std::size_t i = 0; i < cam0.size(); ++i)
      seq.frames.push_back(
          {static_cast<std::int64_t>(i), ns_to_s(cam0[i].stamp_ns), {{"cam0", cam0[i].path.string()}}, cam0[i].stamp_ns});
  }
  seq.has_imu = fs::is_regular_file(seq.mav0 / "imu0" / "sensor.yaml") &&
                fs::is_regular_file(seq.mav0 / "imu0" / "data.csv");
  return seq;
}

// tum.read_file_list: `timestamp filename` lines as (stamp, filename).
inline std::vector<std::pair<double, std::string>> read_file_list(const fs::path& path) {
  std::vector<std::pair<double, std::string>> out;
  for (const auto& [lineno, text] : index_lines(path)) {
    const auto parts = split_ws(text);
    if (parts.size() < 2) throw DatasetError(path.string() + ":" + std::to_string(lineno) + ": expected 'timestamp filename'");
    const double stamp = parse_double(parts[0], path, lineno);
    if (!out.empty() && stamp <= out.back().first)
      throw DatasetError(path.string() + ":" + std::to_string(lineno) + ": timestamp is not after the previous one");
    out.emplace_back(stamp, parts[1]);
  }
  return out;
}

// tum.associate (TUM's associate.py): greedy on the smallest difference, strictly under max_difference.
inline std::vector<std::pair<std::size_t, std::size_t>> associate(const std::vector<double>& first,
                                                                  const std::vector<double>& second,
                                                                  double max_difference = 0.02) {
  std::vector<std::tuple<double, double, double, std::size_t, std::size_t>> candidates;
  for (std::size_t i = 0; i < first.size(); ++i) {
    const auto lo = std::lower_bound(second.begin(), second.end(), first[i] - max_difference) - second.begin();
    const auto hi = std::upper_bound(second.begin(), second.end(), first[i] + max_difference) - second.begin();
    for (auto j = static_cast<std::size_t>(lo); j < static_cast<std::size_t>(hi); ++j) {
      const double diff = std::abs(first[i] - second[j]);
      if (diff < max_difference) candidates.emplace_back(diff, first[i], second[j], i, j);
    }
  }
  std::sort(candidates.begin(), candidates.end());
  std::set<std::size_t> used_i, used_j;
  std::vector<std::pair<std::size_t, std::size_t>> pairs;
  for (const auto& c : candidates) {
    const auto i = std::get<3>(c), j = std::get<4>(c);
    if (!used_i.count(i) && !used_j.count(j)) {
      used_i.insert(i);
      used_j.insert(j);
      pairs.emplace_back(i, j);
    }
  }
  std::sort(pairs.begin(), pairs.end());
  return pairs;
}

inline Sequence open_tum(const fs::path& path) {
  if (!fs::is_directory(path)) throw DatasetError("dataset folder not found: " + path.string());
  Sequence seq;
  seq.kind = "tum";
  seq.root = path;
  seq.rate_hz = 30.0;
  const fs::path override_yaml = path / "calibration.yaml";
  if (fs::is_regular_file(override_yaml))
    if (const auto rate = yaml_scalar(override_yaml, "rate_hz")) seq.rate_hz = parse_double(*rate, override_yaml, 0);
  const auto rgb = read_file_list(path / "rgb.txt");
  const auto depth = read_file_list(path / "depth.txt");
  std::vector<double> a, b;
  for (const auto& r : rgb) a.push_back(r.first);
  for (const auto& d : depth) b.push_back(d.first);
  const auto pairs = associate(a, b);
  if (pairs.empty()) throw DatasetError(path.string() + ": no rgb frame has a depth frame within 0.02 s");
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    const auto [i, j] = pairs[k];
    seq.frames.push_back({static_cast<std::int64_t>(k), rgb[i].first,
                          {{"rgb", (path / rgb[i].second).string()}, {"depth", (path / depth[j].second).string()}},
                          static_cast<std::int64_t>(std::llround(rgb[i].first * 1e9))});
  }
  return seq;
}

}  // namespace detail

// euroc.read_imu_csv: (N) samples in time order; a repeated stamp is skipped, an earlier one is an error.
inline void Sequence::load_imu() {
  imu.clear();
  if (!has_imu) return;
  const fs::path csv = mav0 / "imu0" / "data.csv";
  std::optional<std::int64_t> last;
  for (const auto& [lineno, text] : detail::index_lines(csv)) {
    const auto parts = detail::split(text, ',');
    if (parts.size() < 7)
      throw DatasetError(csv.string() + ":" + std::to_string(lineno) + ": expected 7 comma-separated columns");
    const std::int64_t stamp = detail::parse_ns(parts[0], csv, lineno);
    ImuSample s{};
    for (int k = 0; k < 3; ++k) s.gyro[k] = detail::parse_double(parts[1 + k], csv, lineno);
    for (int k = 0; k < 3; ++k) s.acc[k] = detail::parse_double(parts[4 + k], csv, lineno);
    if (last && stamp <= *last) {
      if (stamp == *last) continue;
      throw DatasetError(csv.string() + ":" + std::to_string(lineno) + ": timestamp before the previous sample");
    }
    last = stamp;
    s.t = detail::ns_to_s(stamp);
    s.t_ns = stamp;
    imu.push_back(s);
  }
}

// datasets.open_dataset for the kinds a C++ runner reads: euroc, synthetic (ASL too), tum.
inline Sequence open_dataset(const std::string& kind, const std::string& path) {
  if (kind == "euroc" || kind == "synthetic") return detail::open_asl(kind, path);
  if (kind == "tum") return detail::open_tum(path);
  throw DatasetError("the C++ runner cannot read dataset kind '" + kind + "' (it reads euroc, synthetic, tum)");
}

// ------------------------------------------------------------------ output files

inline std::string fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

// One TUM line, as core/trajectory.format_tum_line: "t x y z qx qy qz qw", 9 decimals.
inline std::string format_tum_line(double stamp, const std::array<double, 3>& xyz, const std::array<double, 4>& q_wxyz) {
  char buf[256];
  std::snprintf(buf, sizeof buf, "%.9f %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", stamp, xyz[0], xyz[1], xyz[2], q_wxyz[1],
                q_wxyz[2], q_wxyz[3], q_wxyz[0]);
  return buf;
}

// A file appended to one line at a time, each line flushed as it is written.
class LineFile {
 public:
  explicit LineFile(const fs::path& path) : fh_(std::fopen(path.c_str(), "a")) {
    if (!fh_) throw std::runtime_error("cannot open " + path.string() + ": " + std::strerror(errno));
  }
  ~LineFile() { close(); }
  LineFile(const LineFile&) = delete;
  LineFile& operator=(const LineFile&) = delete;
  void write(const std::string& line) {
    if (!fh_) return;
    std::fputs(line.c_str(), fh_);
    std::fflush(fh_);
  }
  void close() {
    if (fh_) std::fclose(fh_);
    fh_ = nullptr;
  }

 private:
  std::FILE* fh_;
};

// events.csv, as runner.EventLog: NaN (or no value) leaves a field empty.
class EventLog {
 public:
  explicit EventLog(const fs::path& path) : fresh_(!fs::exists(path)), file_(path) {
    if (fresh_) file_.write(kEventsHeader);
  }
  void write(const std::string& event, std::optional<std::int64_t> index = {}, double stamp = kNaN,
             double arrival = kNaN, double t = kNaN, const std::string& state = "", const std::string& pose_valid = "") {
    std::string line = event + ",";
    if (index) line += std::to_string(*index);
    line += "," + (std::isnan(stamp) ? std::string() : fmt("%.9f", stamp));
    line += "," + (std::isnan(arrival) ? std::string() : fmt("%.6f", arrival));
    line += "," + (std::isnan(t) ? std::string() : fmt("%.6f", t));
    line += "," + state + "," + pose_valid + "\n";
    file_.write(line);
  }
  void close() { file_.close(); }

 private:
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  bool fresh_ = false;
  LineFile file_;
};

// Writes a TUM trajectory (what finish() saves) with format_tum_line.
inline void write_tum(const fs::path& path, const std::vector<std::pair<double, std::pair<std::array<double, 3>, std::array<double, 4>>>>& poses) {
  std::ofstream out(path, std::ios::trunc);
  for (const auto& [t, pose] : poses) out << format_tum_line(t, pose.first, pose.second);
  if (!out) throw std::runtime_error("cannot write " + path.string());
}

// ------------------------------------------------------------------ the system

// What one frame produced: the world pose of the body (the frame the dataset's
// ground truth is given in), as the Python adapter's TrackOutput.
struct TrackOutput {
  bool pose_valid = false;
  std::string state;
  std::array<double, 3> xyz{0.0, 0.0, 0.0};
  std::array<double, 4> quat_wxyz{1.0, 0.0, 0.0, 0.0};
};

// A SLAM system, as run/adapter.py's SystemAdapter runner half. Everything here
// runs inside the caps; what the pytest side prepared is in spec.options.
class System {
 public:
  virtual ~System() = default;
  // Load the system (vocabulary, settings); the camera clock (and, with a start gate, the CPU cap) starts after it.
  virtual void start(const RunSpec& spec, const Sequence& sequence) = 0;
  // With spec.dataset.preload: read these frames into memory now (before the clock).
  virtual void preload(const std::vector<FrameRef>& /*frames*/) {}
  // One delivered frame with the IMU samples since the previous delivered frame.
  // The system reads the frame's images itself (frame.paths), as the Python runner does before track().
  virtual TrackOutput track(const FrameRef& frame, const std::vector<ImuSample>& imu) = 0;
  // A system-specific tracking failure seen so far (lost for good, map reset), or none.
  virtual std::optional<std::string> failure() { return std::nullopt; }
  // Stop and save the trajectory the system keeps (TUM format, body poses) at trajectory_path.
  virtual void finish(const std::string& trajectory_path) = 0;
  // Facts recorded with the run (settings, versions) in status.json's "info".
  virtual json info() { return json::object(); }
};

// ------------------------------------------------------------------ the run

namespace detail {

inline std::atomic<int>& pending_signal() {
  static std::atomic<int> sig{0};
  return sig;
}

inline void on_term_signal(int signum) { pending_signal().store(signum); }

struct Terminated {
  int signum;
};

inline void check_terminated() {
  if (const int s = pending_signal().load()) throw Terminated{s};
}

inline std::string signal_name(int s) {
  if (s == SIGTERM) return "SIGTERM";
  if (s == SIGINT) return "SIGINT";
  return "signal " + std::to_string(s);
}

// The iterator's wait, in slices, so a SIGTERM during it ends the run at once.
inline void interruptible_sleep_until(double t) {
  for (double dt = t - steady_now(); dt > 0.0; dt = t - steady_now()) {
    check_terminated();
    std::this_thread::sleep_for(std::chrono::duration<double>(std::min(dt, 0.01)));
  }
  check_terminated();
}

// Waits for the orchestrator's go (the CPU cap is then in force); polled every half millisecond, as
// runner.await_go, so the first frame waits one orchestrator poll and no more.
inline void await_go(const fs::path& go, double timeout_s) {
  const double give_up = steady_now() + timeout_s;
  while (!fs::exists(go)) {
    check_terminated();
    if (steady_now() > give_up) {
      char after[32];
      std::snprintf(after, sizeof after, "%g", timeout_s);
      throw std::runtime_error("no go from the orchestrator (" + go.string() + ") " + after + " s after ready");
    }
    std::this_thread::sleep_for(std::chrono::microseconds(500));
  }
}

inline std::string type_name(const std::exception& e) {
  int status = 0;
  const char* mangled = typeid(e).name();
  std::unique_ptr<char, void (*)(void*)> name(abi::__cxa_demangle(mangled, nullptr, nullptr, &status), std::free);
  return status == 0 && name ? name.get() : mangled;
}

inline void write_status(const fs::path& out, const nlohmann::ordered_json& status) {
  const fs::path tmp = out / "status.json.part";
  {
    std::ofstream f(tmp, std::ios::trunc);
    f << status.dump(2);
  }
  fs::rename(tmp, out / "status.json");
}

}  // namespace detail

// IMU samples with previous < t <= stamp from a sorted list (runner.py's chunk).
inline std::vector<ImuSample> imu_between(const std::vector<ImuSample>& imu, double previous, double stamp) {
  const auto lo = std::upper_bound(imu.begin(), imu.end(), previous, [](double v, const ImuSample& s) { return v < s.t; });
  const auto hi = std::upper_bound(imu.begin(), imu.end(), stamp, [](double v, const ImuSample& s) { return v < s.t; });
  return lo < hi ? std::vector<ImuSample>(lo, hi) : std::vector<ImuSample>();
}

// runner.run: the whole run of `spec` with `system`; returns the exit code.
inline int run_spec(const RunSpec& spec, System& system) {
  const fs::path out(spec.out_dir);
  fs::create_directories(out);
  EventLog events(out / "events.csv");
  nlohmann::ordered_json status;
  status["run_id"] = spec.run_id;
  status["pid"] = static_cast<long>(::getpid());
  LineFile poses(out / "poses_live.txt");
  int code = 0;
  try {
    Sequence sequence = open_dataset(spec.dataset_kind, spec.dataset_path);
    const std::vector<FrameRef> frames = sequence.select(spec.first, spec.count);
    const bool inertial = spec.sensor.size() >= 8 && spec.sensor.compare(spec.sensor.size() - 8, 8, "inertial") == 0;
    if (inertial) sequence.load_imu();
    detail::check_terminated();
    system.start(spec, sequence);
    if (spec.preload) system.preload(frames);
    detail::check_terminated();
    events.write("ready", {}, NAN, NAN, steady_now());
    if (spec.start_gate) detail::await_go(out / kGoFile, kGoTimeoutS);
    const auto n = static_cast<std::int64_t>(frames.size());
    std::optional<DeadlineIterator> it;
    if (spec.deadline.enabled) {
      DeadlineOptions opt;
      opt.capacity = spec.deadline.capacity;
      opt.policy = parse_policy(spec.deadline.policy);
      opt.warmup = spec.deadline.warmup;
      opt.sleep_until = detail::interruptible_sleep_until;
      opt.on_drop = [&](const Drop& d) { events.write("drop", d.index, frames[d.index].stamp, d.arrival, d.time); };
      it.emplace(n, spec.deadline.rate_hz.value_or(sequence.rate_hz), std::move(opt));
    }
    std::int64_t next_sequential = 0;
    double previous_stamp = frames[0].stamp - 1.0 / std::max(sequence.rate_hz, 1e-9);
    for (;;) {
      detail::check_terminated();
      std::optional<Delivery> delivery;
      if (it) {
        delivery = it->next();
      } else if (next_sequential < n) {
        const double now = steady_now();
        delivery = Delivery{next_sequential++, std::numeric_limits<double>::quiet_NaN(), now, now};
      }
      if (!delivery) break;
      const FrameRef& frame = frames[delivery->index];
      events.write("deliver", delivery->index, frame.stamp, delivery->arrival, delivery->handoff);
      const auto chunk = inertial ? imu_between(sequence.imu, previous_stamp, frame.stamp) : std::vector<ImuSample>();
      previous_stamp = frame.stamp;
      const TrackOutput result = system.track(frame, chunk);
      events.write("done", delivery->index, frame.stamp, NAN, steady_now(), result.state, result.pose_valid ? "1" : "0");
      if (result.pose_valid) poses.write(format_tum_line(frame.stamp, result.xyz, result.quat_wxyz));
    }
    events.write("end", {}, NAN, NAN, steady_now());
    system.finish((out / "trajectory.txt").string());
    detail::check_terminated();
    const auto failure = system.failure();
    status["failure"] = failure ? json(*failure) : json(nullptr);
    status["info"] = system.info();
  } catch (const detail::Terminated& t) {
    status["error"] = "terminated by " + detail::signal_name(t.signum);
    code = kExitTerminated;
  } catch (const std::exception& e) {
    status["error"] = detail::type_name(e) + ": " + e.what();
    code = kExitSystemError;
  } catch (...) {
    status["error"] = "unknown C++ exception";
    code = kExitSystemError;
  }
  events.close();
  poses.close();
  detail::write_status(out, status);
  return code;
}

// A C++ runner's main(): `RUNNER SPEC.json`.
inline int run(int argc, char** argv, System& system) {
  if (argc == 2 && std::string(argv[1]) == "--contract") {
    std::printf("{\"runner_contract\": %d, \"start_gate\": true}\n", kRunnerContract);
    return 0;
  }
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s SPEC.json\n", argc > 0 ? argv[0] : "runner");
    return kExitUsage;
  }
  struct sigaction sa {};
  sa.sa_handler = detail::on_term_signal;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = 0;  // no SA_RESTART: a blocking wait returns and the run stops
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
  RunSpec spec;
  try {
    spec = read_spec(argv[1]);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: bad run spec %s: %s\n", argv[0], argv[1], e.what());
    return 1;
  }
  return run_spec(spec, system);
}

}  // namespace slamsqueeze

// deadline_sim: the C++ twin of `slamsqueeze deadline-sim`.
//
// Same input grammar, same output, same exit codes as the Python command, so
// the two iterators can be compared frame for frame (tests/test_deadline.py).
//   stdin:  RATE CAPACITY POLICY WARMUP FRAMES, then one processing time per line
//   stdout: "delivered I0 I1 ..." and "dropped J0 J1 ..."
//   --batch: many cases, each starting at its header line (a line of 5 fields)
// Malformed input: a message naming the line on stderr, exit code 2.
#include <cerrno>
#include <cstdint>
#include <cstdlib>
#include <iostream>
#include <iterator>
#include <string>
#include <string_view>
#include <vector>

#include "deadline_iterator.hpp"

namespace {

using slamsqueeze::DropPolicy;

constexpr const char* kHeader = "RATE CAPACITY POLICY WARMUP FRAMES";
constexpr const char* kUsage =
    "usage: deadline_sim [--batch]\n"
    "stdin: a line 'RATE CAPACITY POLICY WARMUP FRAMES', then one processing time in seconds per line\n"
    "stdout: 'delivered I0 I1 ...' and 'dropped J0 J1 ...'\n";

struct InputError {
  std::size_t line;
  std::string message;
};

struct Case {
  double rate;
  std::int64_t capacity;
  DropPolicy policy;
  std::int64_t warmup;
  std::int64_t frames;
  std::vector<double> processing;
};

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }
bool is_digit(char c) { return c >= '0' && c <= '9'; }

std::vector<std::string_view> split_fields(std::string_view line) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_space(line[i])) ++i;
    std::size_t j = i;
    while (j < line.size() && !is_space(line[j])) ++j;
    if (j > i) out.push_back(line.substr(i, j - i));
    i = j;
  }
  return out;
}

// [+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)? -- the Python side's regex.
bool is_decimal(std::string_view s) {
  std::size_t i = 0, n = s.size();
  if (i < n && (s[i] == '+' || s[i] == '-')) ++i;
  std::size_t int_digits = 0, frac_digits = 0;
  while (i < n && is_digit(s[i])) ++i, ++int_digits;
  if (i < n && s[i] == '.') {
    ++i;
    while (i < n && is_digit(s[i])) ++i, ++frac_digits;
  }
  if (int_digits + frac_digits == 0) return false;
  if (i < n && (s[i] == 'e' || s[i] == 'E')) {
    ++i;
    if (i < n && (s[i] == '+' || s[i] == '-')) ++i;
    std::size_t exp_digits = 0;
    while (i < n && is_digit(s[i])) ++i, ++exp_digits;
    if (exp_digits == 0) return false;
  }
  return i == n;
}

// NaN unless `s` is a plain decimal; strtod rounds correctly, as Python's float() does.
double parse_decimal(std::string_view s) {
  if (!is_decimal(s)) return std::numeric_limits<double>::quiet_NaN();
  const std::string z(s);
  return std::strtod(z.c_str(), nullptr);
}

std::int64_t parse_int(std::string_view tok, const char* name, std::int64_t minimum, std::size_t line) {
  bool ok = !tok.empty();
  std::int64_t v = 0;
  for (char c : tok) {
    if (!is_digit(c) || v > (std::numeric_limits<std::int64_t>::max() - (c - '0')) / 10) {
      ok = false;
      break;
    }
    v = v * 10 + (c - '0');
  }
  if (!ok || v < minimum)
    throw InputError{line, std::string(name) + " must be an integer >= " + std::to_string(minimum) + ", got '" +
                               std::string(tok) + "'"};
  return v;
}

Case parse_header(const std::vector<std::string_view>& f, std::size_t line) {
  if (f.size() != 5)
    throw InputError{line, std::string("expected '") + kHeader + "', got " + std::to_string(f.size()) + " fields"};
  Case c;
  c.rate = parse_decimal(f[0]);
  if (!(c.rate > 0.0) || !std::isfinite(c.rate))
    throw InputError{line, "RATE must be a finite number > 0, got '" + std::string(f[0]) + "'"};
  c.capacity = parse_int(f[1], "CAPACITY", 1, line);
  if (f[2] == "drop_oldest") {
    c.policy = DropPolicy::drop_oldest;
  } else if (f[2] == "drop_newest") {
    c.policy = DropPolicy::drop_newest;
  } else {
    throw InputError{line, "POLICY must be drop_oldest or drop_newest, got '" + std::string(f[2]) + "'"};
  }
  c.warmup = parse_int(f[3], "WARMUP", 0, line);
  c.frames = parse_int(f[4], "FRAMES", 0, line);
  return c;
}

std::vector<Case> parse_input(std::string_view data, bool batch) {
  std::vector<Case> cases;
  std::size_t number = 0, pos = 0;
  while (pos <= data.size()) {
    std::size_t end = data.find('\n', pos);
    if (end == std::string_view::npos) end = data.size();
    const std::string_view raw = data.substr(pos, end - pos);
    pos = end + 1;
    ++number;
    const auto fields = split_fields(raw);
    if (fields.empty()) continue;
    if (cases.empty() || (batch && fields.size() != 1)) {
      cases.push_back(parse_header(fields, number));
      continue;
    }
    if (fields.size() != 1)
      throw InputError{number,
                       "expected one processing time in seconds, got " + std::to_string(fields.size()) + " fields"};
    const double p = parse_decimal(fields[0]);
    if (!(p >= 0.0) || !std::isfinite(p))
      throw InputError{number,
                       "processing time must be a finite number >= 0, got '" + std::string(fields[0]) + "'"};
    cases.back().processing.push_back(p);
  }
  if (cases.empty() && !batch) throw InputError{1, std::string("missing header '") + kHeader + "'"};
  return cases;
}

void append_line(std::string& out, const char* word, const std::vector<std::int64_t>& indices) {
  out += word;
  for (std::int64_t i : indices) {
    out += ' ';
    out += std::to_string(i);
  }
  out += '\n';
}

}  // namespace

int main(int argc, char** argv) {
  bool batch = false;
  for (int a = 1; a < argc; ++a) {
    const std::string_view arg = argv[a];
    if (arg == "--batch") {
      batch = true;
    } else if (arg == "-h" || arg == "--help") {
      std::cout << kUsage;
      return 0;
    } else {
      std::cerr << "deadline_sim: unknown argument '" << arg << "'\n" << kUsage;
      return 2;
    }
  }
  std::ios::sync_with_stdio(false);
  const std::string data{std::istreambuf_iterator<char>(std::cin), std::istreambuf_iterator<char>()};
  std::vector<Case> cases;
  try {
    cases = parse_input(data, batch);
  } catch (const InputError& e) {
    std::cerr << "deadline-sim: line " << e.line << ": " << e.message << "\n";
    return 2;
  }
  std::string out;
  for (const Case& c : cases) {
    const auto r = slamsqueeze::simulate(c.rate, c.capacity, c.policy, c.warmup, c.frames, c.processing);
    append_line(out, "delivered", r.delivered);
    append_line(out, "dropped", r.dropped);
  }
  std::cout << out;
  std::cout.flush();
  return std::cout ? 0 : 1;
}

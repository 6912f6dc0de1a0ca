# The C++ deadline iterator and runner contract are header-only; this builds the
# deadline simulation command, benchmark and self-test, and the trivial example
# system on the runner contract:  make -C native [BUILD=dir] [deadline|runners|faults|test]
# (faults: the C++ fault system of tests/test_fault_table.py, examples/fault_system.cpp)
# -ffp-contract=off keeps the compiler from fusing the arrival arithmetic, so
# times stay bit-identical to the Python iterator on every architecture.
# The runner targets need nlohmann/json (Debian: nlohmann-json3-dev).
CXX ?= g++
CXXFLAGS ?= -O2
CXXFLAGS += -std=c++17 -Wall -Wextra -Wpedantic -ffp-contract=off
BUILD ?= build

PROGRAMS = $(BUILD)/deadline_sim $(BUILD)/bench_deadline $(BUILD)/test_deadline
RUNNERS = $(BUILD)/trivial_system $(BUILD)/test_runner
FAULTS = $(BUILD)/fault_system

.PHONY: all deadline runners faults test clean
all: $(PROGRAMS) $(RUNNERS) $(FAULTS)
deadline: $(PROGRAMS)
runners: $(RUNNERS)
faults: $(FAULTS)

$(BUILD)/%: %.cpp deadline_iterator.hpp | $(BUILD)
	$(CXX) $(CXXFLAGS) -o $@ $< $(LDFLAGS)

$(BUILD)/trivial_system $(BUILD)/fault_system: $(BUILD)/%: examples/%.cpp slamsqueeze_runner.hpp deadline_iterator.hpp | $(BUILD)
	$(CXX) $(CXXFLAGS) -I. -o $@ $< $(LDFLAGS)

$(BUILD)/test_runner: test_runner.cpp slamsqueeze_runner.hpp deadline_iterator.hpp | $(BUILD)
	$(CXX) $(CXXFLAGS) -o $@ $< $(LDFLAGS)

$(BUILD):
	mkdir -p $@

test: $(BUILD)/test_deadline $(BUILD)/test_runner
	$(BUILD)/test_deadline
	$(BUILD)/test_runner

clean:
	rm -f $(PROGRAMS) $(RUNNERS) $(FAULTS)

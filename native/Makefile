# The C++ deadline iterator is header-only; this builds its simulation
# command, benchmark and self-test:  make -C native [BUILD=dir] [test]
# -ffp-contract=off keeps the compiler from fusing the arrival arithmetic, so
# times stay bit-identical to the Python iterator on every architecture.
CXX ?= g++
CXXFLAGS ?= -O2
CXXFLAGS += -std=c++17 -Wall -Wextra -Wpedantic -ffp-contract=off
BUILD ?= build

PROGRAMS = $(BUILD)/deadline_sim $(BUILD)/bench_deadline $(BUILD)/test_deadline

.PHONY: all test clean
all: $(PROGRAMS)

$(BUILD)/%: %.cpp deadline_iterator.hpp | $(BUILD)
	$(CXX) $(CXXFLAGS) -o $@ $< $(LDFLAGS)

$(BUILD):
	mkdir -p $@

test: $(BUILD)/test_deadline
	$(BUILD)/test_deadline

clean:
	rm -f $(PROGRAMS)

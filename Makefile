# SHASTRA — top-level build.
#   make               build ./shastra (-O2, warnings on; compiles on all cores)
#   make test          install missing Debian packages, build, run every Catch2 test
#   make test-long     also the slow stress cases (tagged [long])
#   make demo          install, build, render the embedded Shepp-Logan phantom to demo.png
#   make bench         benchmarks in bench/ (not tests), printed as tables
#   make paper         doc/paper.md: the paper's figures re-rendered, its timing table and RLE claim measured (minutes)
#   make fuzz          libFuzzer on the message decoders and the render server for FUZZ_SECONDS each (default 60)
#   make install PREFIX=/usr/local
# BUILD=dir keeps objects apart (e.g. for a second checkout or a helper's build).

# Compiles run in parallel on every core unless -j is given (make -j1 for one at a time); the
# sub-makes of test, demo and bench share the top-level make's job slots.
ifeq ($(MAKELEVEL),0)
ifeq ($(filter -j%,$(MAKEFLAGS)),)
MAKEFLAGS += -j$(shell nproc 2>/dev/null || echo 1)
endif
endif

CXX      ?= g++
BUILD    ?= build
PREFIX   ?= /usr/local
OPT      ?= -O2
CXXFLAGS ?= -g
WERROR   := $(if $(filter true,$(CI)),-Werror,)
# -ffp-contract=off: no fused multiply-add, so images are byte-identical on every x86-64 host
# (render servers on different machines must agree with the client to the bit).
override CXXFLAGS += -std=c++20 $(OPT) -Wall -Wextra $(WERROR) -ffp-contract=off -pthread \
  -I. -I/usr/include/tirpc -I/usr/include/nifti -I/usr/include/gdcm-3.0 -MMD -MP
LDLIBS   := -ltirpc -lzstd -lssl -lcrypto -lpng -lexpat -llz4 -lz -lnifti2 -lznz -lgdcmMSFF -lgdcmDSED -lgdcmDICT -lgdcmIOD -lgdcmCommon \
  -lboost_serialization -lXm -lXt -lXext -lX11 -pthread

LIB_DIRS := base volume xs xdr renderd kernel session poly poly/gui tools
LIB_SRCS := $(wildcard $(addsuffix /*.cc,$(LIB_DIRS)))
LIB_OBJS := $(LIB_SRCS:%.cc=$(BUILD)/%.o)
TEST_SRCS := $(wildcard tests/*.cc)
TEST_OBJS := $(TEST_SRCS:%.cc=$(BUILD)/%.o)
BENCH_SRCS := $(wildcard bench/*.cc)
BENCH_BINS := $(BENCH_SRCS:bench/%.cc=$(BUILD)/bench/%)

.PHONY: all test test-long demo bench paper fuzz install deps clean
all: shastra

deps:
	@scripts/deps.sh

$(BUILD)/%.o: %.cc
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) $(ISA_FLAGS) -c $< -o $@

# The ray caster's batch kernel once more for AVX2 CPUs, chosen at run time (volume/cast_batch.h).
# No -mfma: a fused multiply-add would change the bytes.
ifeq ($(shell uname -m),x86_64)
$(BUILD)/volume/cast_avx2.o: ISA_FLAGS := -mavx2 -O3
endif
# The caster's hot loops at -O3 (GCC 12's -O2 keeps their short per-axis loops as loops over
# arrays in memory): 14% fewer instructions a frame, the same bytes (no fast-math; FP contraction
# stays off).
$(BUILD)/volume/renderer.o $(BUILD)/volume/block_distance.o $(BUILD)/volume/composite.o $(BUILD)/volume/cast_sse2.o: ISA_FLAGS := -O3

# PMIx's header for the cluster launch (kernel/launch.cc loads libpmix itself, when it is needed).
PMIX_CFLAGS := $(shell pkg-config --cflags pmix 2>/dev/null)
$(BUILD)/kernel/launch.o: ISA_FLAGS := $(PMIX_CFLAGS)

$(BUILD)/libshastra.a: $(LIB_OBJS)
	@rm -f $@
	ar rcs $@ $^

shastra: $(BUILD)/main.o $(BUILD)/libshastra.a
	$(CXX) $(CXXFLAGS) -o $@ $^ $(LDLIBS)

$(BUILD)/shastra_test: $(TEST_OBJS) $(BUILD)/libshastra.a
	$(CXX) $(CXXFLAGS) -o $@ $^ $(LDLIBS)

$(BUILD)/bench/%: bench/%.cc $(BUILD)/libshastra.a
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -o $@ $< $(BUILD)/libshastra.a $(LDLIBS)

# The test binary runs from the repository root (tests find ./shastra and ../shared/data there).
# Catch2's XML report is the source of the closing "N passed, N failed" line.
TEST_ARGS ?= ~[long]
test: deps
	@$(MAKE) --no-print-directory shastra $(BUILD)/shastra_test
	@scripts/run-tests.sh $(BUILD)/shastra_test "$(TEST_ARGS)"

test-long:
	@$(MAKE) --no-print-directory test TEST_ARGS=

# The main job on the embedded default: a generated Shepp-Logan head, a cutaway, soft tissue and
# bone shaded. DEMO_SIZE and DEMO_DIR let the test suite run the same recipe small and elsewhere.
DEMO_SIZE ?= 256x256x256
DEMO_DIR  ?= .
demo: deps
	@$(MAKE) --no-print-directory shastra
	./shastra phantom --kind shepp-logan --size $(DEMO_SIZE) --type u16 -o $(DEMO_DIR)/demo-phantom.nrrd
	./shastra info $(DEMO_DIR)/demo-phantom.nrrd
	./shastra render $(DEMO_DIR)/demo-phantom.nrrd -o $(DEMO_DIR)/demo.png --size 512x512 --tf ct-soft \
	  --shading gradient --azimuth 30 --elevation 20 --zoom 1.3 --cutaway box:50%,0%,50%,100%,50%,100% --stats
	@echo "demo: wrote $(DEMO_DIR)/demo.png (open it with any image viewer)"

# The paper reproduced: doc/paper.md with its figures, charts and tables (minutes; progress on
# stderr). PAPER_ARGS=--quick for a smoke test.
paper: deps
	@scripts/deps.sh --paper
	@$(MAKE) --no-print-directory shastra $(BUILD)/bench/model_bench
	@scripts/paper.sh $(PAPER_ARGS)

bench: deps
	@scripts/deps.sh --bench
	@$(MAKE) --no-print-directory shastra $(BENCH_BINS)
	@scripts/run-bench.sh $(BUILD)

# libFuzzer (clang 14 with -fsanitize=fuzzer,address,undefined), FUZZ_SECONDS (default 60) per
# target: frame_fuzz (the record reader and every message decoder) and renderd_fuzz (sequences of
# cell requests through the render server's PrepareCell / admit / RenderPreparedCell with a small
# cache). FUZZ_TARGET=name runs only that one.
FUZZ_SECONDS ?= 60
comma := ,
FUZZ_TARGETS := frame_fuzz renderd_fuzz
FUZZ_TARGET  ?= $(FUZZ_TARGETS)
FUZZ_FLAGS := -std=c++20 -O1 -g -fsanitize=fuzzer,address,undefined -ffp-contract=off -I. -I/usr/include/tirpc \
  -I/usr/include/nifti -I/usr/include/gdcm-3.0
FUZZ_OBJ_FLAGS := $(subst -fsanitize=fuzzer,-fsanitize=fuzzer-no-link,$(FUZZ_FLAGS))
FUZZ_LIB_SRCS_frame_fuzz := xdr/xdr.cc xdr/messages.cc xdr/codec.cc base/status.cc
FUZZ_LIB_SRCS_renderd_fuzz := $(FUZZ_LIB_SRCS_frame_fuzz) renderd/server.cc renderd/protocol.cc base/log.cc \
  volume/renderer.cc volume/block_distance.cc volume/composite.cc volume/block_grid.cc volume/bricked_records.cc volume/cast_sse2.cc volume/cast_avx2.cc volume/gradients.cc volume/transfer_function.cc \
  volume/view.cc volume/partition.cc volume/volume.cc volume/io_util.cc volume/nrrd.cc volume/metaimage.cc volume/vtk.cc volume/vti.cc \
  volume/nifti.cc volume/dicom.cc volume/dicom_geometry.cc base/subprocess.cc renderd/source.cc volume/mapped.cc volume/voxel_view.cc \
  base/files.cc base/env.cc base/flags.cc base/populate.cc volume/body.cc
# volume/ (the caster, readers) is checked by the sanitizers but not traced for coverage, at -O2:
# the fuzzers steer by the decoders' and the server's branches, and a cast costs 50 times less.
$(BUILD)/fuzz/obj/%.o: %.cc
	@mkdir -p $(dir $@)
	clang++ $(if $(filter volume/%,$<),$(subst -O1,-O2 -mllvm -inline-threshold=225,$(subst -fsanitize=fuzzer-no-link$(comma),-fsanitize=,$(FUZZ_OBJ_FLAGS))),$(FUZZ_OBJ_FLAGS)) \
	  $(if $(filter volume/cast_avx2.cc,$<),-mavx2) -MMD -MP -c $< -o $@
-include $(wildcard $(BUILD)/fuzz/obj/*/*.d)
fuzz_objs = $(patsubst %.cc,$(BUILD)/fuzz/obj/%.o,$(FUZZ_LIB_SRCS_$(1)))
$(BUILD)/fuzz/frame_fuzz: fuzz/frame_fuzz.cc $(call fuzz_objs,frame_fuzz)
$(BUILD)/fuzz/renderd_fuzz: fuzz/renderd_fuzz.cc $(call fuzz_objs,renderd_fuzz)
$(addprefix $(BUILD)/fuzz/,$(FUZZ_TARGETS)):
	@mkdir -p $(dir $@)
	clang++ $(FUZZ_FLAGS) -o $@ $^ -ltirpc -lzstd -lcrypto -lnifti2 -lznz -lexpat -llz4 -lz -lgdcmMSFF -lgdcmDSED -lgdcmDICT \
	  -lgdcmIOD -lgdcmCommon -pthread
fuzz: deps $(addprefix $(BUILD)/fuzz/,$(FUZZ_TARGET))
	@for t in $(FUZZ_TARGET); do \
	  mkdir -p $(BUILD)/fuzz/corpus-$$t $(BUILD)/fuzz/seeds-$$t $(BUILD)/fuzz/artifacts-$$t; \
	  if [ $$t = frame_fuzz ]; then $(BUILD)/fuzz/$$t --write-seeds $(BUILD)/fuzz/seeds-$$t || exit 1; fi; \
	  UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 $(BUILD)/fuzz/$$t -max_total_time=$(FUZZ_SECONDS) -max_len=65536 -timeout=10 \
	    -artifact_prefix=$(BUILD)/fuzz/artifacts-$$t/ \
	    $(BUILD)/fuzz/corpus-$$t $(BUILD)/fuzz/seeds-$$t || exit 1; \
	done

install: shastra
	install -d $(DESTDIR)$(PREFIX)/bin $(DESTDIR)$(PREFIX)/share/man/man1 \
	  $(DESTDIR)$(PREFIX)/share/man/man5 $(DESTDIR)$(PREFIX)/share/man/man8
	install -m 755 shastra $(DESTDIR)$(PREFIX)/bin/shastra
	for f in man/*.1; do [ -e "$$f" ] && install -m 644 "$$f" $(DESTDIR)$(PREFIX)/share/man/man1/ || true; done
	for f in man/*.5; do [ -e "$$f" ] && install -m 644 "$$f" $(DESTDIR)$(PREFIX)/share/man/man5/ || true; done
	for f in man/*.8; do [ -e "$$f" ] && install -m 644 "$$f" $(DESTDIR)$(PREFIX)/share/man/man8/ || true; done

clean:
	rm -rf $(BUILD) shastra

-include $(LIB_OBJS:.o=.d) $(TEST_OBJS:.o=.d) $(BUILD)/main.d $(BENCH_BINS:=.d)

# trajkit: make setup | make demo | make test | make sdd-parquet SDD_ROOT=... | make bench
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
TRAJKIT_DATA ?= $(if $(wildcard ../shared/data),../shared/data,)
SDD_ROOT ?= $(if $(TRAJKIT_DATA),$(TRAJKIT_DATA)/sdd,)
OUT ?= out

.PHONY: setup demo test lint sdd-parquet bench clean

$(BIN)/.installed: pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then \
	  echo "setup: libusb-1.0 (needed by open3d) is missing; installing it with apt-get"; \
	  (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq >/dev/null && apt-get install -y -qq libusb-1.0-0 >/dev/null)) \
	  || echo "setup: could not install libusb-1.0-0; install it by hand (open3d needs it)"; \
	fi
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,ray]'  # ray: trajkit run --executor ray, tested in CI
	$(BIN)/python -m trajkit.models.kernels.fused  # build the fused C++ roll-outs now (g++; the torch path if it fails)
	touch $@

setup: $(BIN)/.installed

demo: setup
	$(BIN)/trajkit demo --out $(OUT)/demo

# the suite on every core (pytest-xdist; one torch thread per worker, tests/conftest.py), a test file per worker so
# its module fixtures are built once; TEST_WORKERS=0 runs it in this process
TEST_WORKERS ?= auto
test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=15

lint: setup
	$(BIN)/ruff check .

SDD_VIDEOS ?=  # default: the paper's subset where present under SDD_ROOT, else every video there
sdd-parquet: setup
	@test -n "$(SDD_ROOT)" || { echo "set SDD_ROOT=/path/to/sdd (the folder holding H_SDD.txt)"; exit 2; }
	$(BIN)/trajkit run sdd --root $(SDD_ROOT) --out $(OUT)/sdd $(if $(SDD_VIDEOS),--scenes $(SDD_VIDEOS),) $(SDD_ARGS)

bench: setup
	$(BIN)/python bench/sdd_pipeline.py

clean:
	rm -rf $(OUT) .pytest_cache

# --- ARATH: simulate a herd bag (default scenario: 40 cows, 16 beams, 120 s), fuse it into the canonical table ---
ARATH_BAG ?= $(OUT)/arath-bags/herd.bag
ARATH_SIM_ARGS ?= --cows 40 --duration 120 --seed 0
.PHONY: arath-parquet
arath-parquet: setup
	$(BIN)/trajkit simulate herd --out $(ARATH_BAG) $(ARATH_SIM_ARGS)
	$(BIN)/trajkit fuse-lidar --bag $(ARATH_BAG) --out $(OUT)/arath
	$(BIN)/trajkit eval-tracks --bag $(ARATH_BAG) --tracks $(OUT)/arath --report $(OUT)/arath/eval.md

# --- vehicle-crowd data (DUT, CITR): the vehicle is the controlled agent ---
.PHONY: dut-parquet citr-parquet
DUT_ROOT ?= $(if $(TRAJKIT_DATA),$(TRAJKIT_DATA)/dut,)
CITR_ROOT ?= $(if $(TRAJKIT_DATA),$(TRAJKIT_DATA)/citr,)
dut-parquet: setup
	@test -n "$(DUT_ROOT)" || { echo "set DUT_ROOT=/path/to/dut (the folder holding trajectories_filtered/)"; exit 2; }
	$(BIN)/trajkit run dut --root $(DUT_ROOT) --out $(OUT)/dut
citr-parquet: setup
	@test -n "$(CITR_ROOT)" || { echo "set CITR_ROOT=/path/to/citr (the folder holding trajectories_filtered/)"; exit 2; }
	$(BIN)/trajkit run citr --root $(CITR_ROOT) --out $(OUT)/citr

# --- ETH/UCY (the standard pedestrian benchmark, 2.5 Hz) ---
.PHONY: eth-ucy-parquet
ETH_UCY_ROOT ?= $(if $(TRAJKIT_DATA),$(TRAJKIT_DATA)/eth_ucy,)
eth-ucy-parquet: setup
	@test -n "$(ETH_UCY_ROOT)" || { echo "set ETH_UCY_ROOT=/path/to/eth_ucy (the folder holding eth/ and ucy/)"; exit 2; }
	$(BIN)/trajkit run eth_ucy --root $(ETH_UCY_ROOT) --out $(OUT)/eth_ucy

# --- the real-data tables of docs/results.md (DUT, CITR with the ablation; ETH/UCY leave-one-out); hours on 2 cores ---
.PHONY: real-data-results
real-data-results: dut-parquet citr-parquet eth-ucy-parquet
	BIN=$(BIN) OUT=$(OUT) bash bench/real_data_results.sh all

# --- model zoo ---
.PHONY: bench-zoo
bench-zoo: setup
	$(BIN)/trajkit bench --models all --quick --data $(OUT)/sdd --out $(OUT)/bench
	$(BIN)/python bench/latency.py --threads 1 --data $(OUT)/sdd

# --- the trained zoo (issue 24): a resumable training campaign, days on 2 cores; `trajkit campaign status` says where
# it stands. The tables it reads (tables that are missing are skipped, the other runs go on) ---
.PHONY: campaign campaign-tables
CAMPAIGN ?= bench/campaigns/zoo.toml
campaign-tables: dut-parquet citr-parquet arath-parquet  # and out/sdd: make sdd-parquet SDD_ROOT=...
	test -f $(OUT)/herd_manoeuvres/herd_truth.parquet || $(BIN)/trajkit simulate herd-truth --routes manoeuvres \
		--seeds 12 --duration 90 --out $(OUT)/herd_manoeuvres
campaign: setup
	$(BIN)/trajkit campaign run $(CAMPAIGN)

# --- a GPU machine (bench/gpu_check.sh, bench/gpu_train.sh): its image lacks pydantic; these wheels (Python 3.12,
# this venv's versions) travel in the device call's carry as .whl, with the tables the scripts read ---
.PHONY: gpu-wheels
GPU_WHEELS := pydantic pydantic_core annotated_types typing_inspection typing_extensions
gpu-wheels: setup
	rm -rf .whl && $(BIN)/python -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
	  --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
	  --platform manylinux2014_x86_64 -d .whl $$($(BIN)/python -c "from importlib.metadata import version; \
	  print(' '.join(f'{p}=={version(p)}' for p in '$(GPU_WHEELS)'.split()))")

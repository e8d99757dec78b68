# Two commands on a fresh clone:  make paper   (the five flights + Table I)   and   make test
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SPEED ?= max
# pytest-xdist workers for make test: two more than the cores (JOBS=0 runs the suite in this
# process). Lockstep flights stand still while they wait, but the free-running and timeout tests
# wait on the wall clock, several at once; the extra workers fill those waits. On 2 cores,
# measured alternately: 109.5 and 113.0 s of pytest with 4 workers, 116.9 and 124.1 s with 3
# (2026-12-24; 143-152 s with 3 and 175-181 s with 2 in a slower hour of the host).
JOBS ?= $(shell echo $$(( $$(nproc 2>/dev/null || echo 1) + 2 )))

.PHONY: paper test lint bench clean

$(BIN)/sitl-harness: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

# The editable install leaves our own modules uncompiled, and with PYTHONDONTWRITEBYTECODE=1
# (set on this machine) every fake autopilot and mission process would compile them again:
# ~0.1 s of CPU each. Up to date, this is a stat per file.
COMPILE := $(BIN)/python -m compileall -q src fake_autopilot
# The fake's step modules compiled to C by mypyc (fake_autopilot/native.py): the same flight,
# bit for bit, at about half the fake's CPU. Built once per change of those modules (~85 s; a
# no-op while fresh); NATIVE=0 skips the build, SITL_NATIVE=0 at run time ignores a build.
NATIVE ?= 1
NATIVE_BUILD := $(if $(filter 1,$(NATIVE)),$(BIN)/python -m fake_autopilot.native_build build,true)

paper: $(BIN)/sitl-harness
	$(COMPILE)
	$(NATIVE_BUILD)
	$(BIN)/sitl-harness scenario run --all --sim-speed $(SPEED) --out runs/paper

test: $(BIN)/sitl-harness
	$(COMPILE)
	$(NATIVE_BUILD)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/pytest -n $(JOBS) --dist worksteal

bench: $(BIN)/sitl-harness
	$(NATIVE_BUILD)
	$(BIN)/python bench/bench_physics.py
	$(BIN)/python bench/bench_speed.py
	$(BIN)/python bench/bench_five_flights.py
	$(BIN)/python bench/bench_soak.py --runs 240 --workers 3

clean:
	rm -rf $(VENV) runs fake_autopilot/_native

# The README's two commands: `make train` (set up + run the main job) and `make test` (set up + run the tests).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup train test test-slow science benchmark lint clean

$(STAMP): setup.cfg pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) (Debian: apt-get install python3.11 python3.11-venv)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned: an unpinned torch would pull a multi-GB CUDA build
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[test,eval,dev,sweep]"
	touch $(STAMP)

setup: $(STAMP)

train: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) train.py --algo td3_alix --env dmc-cheetah-run --demo --seed 0

# the suites run in parallel, one pytest-xdist worker per core (at most 4), each test and every run it
# starts on one thread: small convolutions on an oversubscribed CPU run many times slower with more
JOBS   ?= $(shell n=$$(nproc 2>/dev/null || echo 2); [ $$n -gt 4 ] && n=4; echo $$n)
PYTEST := MUJOCO_GL=$${MUJOCO_GL:-egl} OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q -n $(JOBS) --dist worksteal

test: $(STAMP)
	$(PYTEST)

test-slow: $(STAMP)
	$(PYTEST) -m slow

science: $(STAMP)
	$(PYTEST) -m science

benchmark: $(STAMP)
	$(PY) benchmarks/bench_layers.py

lint: $(STAMP)
	$(VENV)/bin/ruff check sb3_alix tests benchmarks train.py
	$(VENV)/bin/ruff format --check sb3_alix tests benchmarks train.py

clean:
	rm -rf $(VENV) build *.egg-info

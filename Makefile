# One command each: `make run` (set up + the main job), `make test` (set up + the tests).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: setup run test lint bench clean

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, pinned: a bare `torch` requirement would pull a multi-GB CUDA build.
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e ".[dev,sweep,sb3,tensorboard,torchrl]"
	# the map's numba kernels, compiled once and cached (else a first run's `add` times it)
	$(BIN)/python -c "from mapreplay.memory.warm import compile_kernels as c; print(f'numba kernels ready ({c():.0f} s)')"
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/mapreplay compare --env InvertedPendulum-v5 --activation-threshold 0.96 --max-timesteps 50000 --seed 0

# The tests run hermetic: HOME and TMPDIR are new empty folders, made here and removed after, so a
# test that needs what an earlier run left behind (a Ray folder, a cache, a config) fails here too.
# The set-up above keeps the user's HOME, so pip finds its configuration as before.
test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples scripts
	$(BIN)/ruff format --check src tests benchmarks examples scripts
	@home=$$(mktemp -d) && tmp=$$(mktemp -d) && \
	echo "make test: HOME=$$home TMPDIR=$$tmp (new, empty; removed afterwards)" && \
	env -u XDG_CONFIG_HOME -u XDG_CACHE_HOME -u XDG_DATA_HOME -u XDG_STATE_HOME -u RAY_TMPDIR \
	    -u MPLCONFIGDIR HOME="$$home" TMPDIR="$$tmp" $(BIN)/python -m pytest $(PYTEST_ARGS); \
	rc=$$?; rm -rf "$$home" "$$tmp"; exit $$rc

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples scripts
	$(BIN)/ruff format --check src tests benchmarks examples scripts
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_memory.py

# numba caches each kernel beside its source, keyed on that file alone: a kernel whose callee (in
# another file) was edited keeps its old compiled code until its own cache goes (benchmarks/README.md)
clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
	find src -name '*.nbi' -delete -o -name '*.nbc' -delete

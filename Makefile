# The two set-up commands of the README: `make demo` and `make test`.
# Both create .venv (if missing), install the package into it, then run.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
RUNTIME := $(VENV)/.installed-runtime
# numba's compiled kernels: one folder per environment (legtrack's own default for this venv),
# filled once by `legtrack warmup` at install, so no later command compiles anything (`make demo`
# compiles the kernels of track and demo only, in one process per core; `make install`/`make test`
# the rest too).
export NUMBA_CACHE_DIR ?= $(CURDIR)/$(VENV)/var/cache/legtrack-numba
export MPLBACKEND := Agg

.PHONY: demo test bench install clean

# The demo needs the package alone; the tests and benchmarks also need the extras.
# --no-compile: no byte-compiling of every installed file (a third of the install's CPU);
# Python compiles the modules it imports, once, as they are first used, and where it writes no
# bytecode itself (PYTHONDONTWRITEBYTECODE) `legtrack warmup` writes that of the modules the
# commands import. Where $(PY) has a pip of 22.3 or later, that pip installs into the new venv
# (`pip --python`), pip itself included (unpacked, not byte-compiled): the venv is made without
# ensurepip's own install of pip and setuptools (5 s of CPU). Otherwise the venv's bundled pip
# installs, upgraded first when it is older than 21.3 (editable installs from pyproject.toml).
OUTER_PIP := $(shell $(PY) -c "import sys, pip; sys.exit(tuple(map(int, pip.__version__.split('.')[:2])) < (22, 3))" 2>/dev/null && echo yes)
$(RUNTIME): pyproject.toml
ifeq ($(OUTER_PIP),yes)
	$(PY) -m venv --without-pip $(VENV)
	$(PY) -m pip --python $(BIN)/python install --quiet --no-compile pip -e .
else
	$(PY) -m venv $(VENV)
	$(BIN)/python -c "import sys, pip; sys.exit(tuple(map(int, pip.__version__.split('.')[:2])) < (21, 3))" \
		|| $(BIN)/pip install --quiet --no-compile --upgrade pip
	$(BIN)/pip install --quiet --no-compile -e .
endif
	$(BIN)/legtrack warmup --scope track   # the kernels of track and demo; the rest at install below
	touch $(RUNTIME)

$(STAMP): $(RUNTIME)
	$(BIN)/pip install --quiet -e ".[test,bench,dask]"
	$(BIN)/pip install --quiet -e ".[opensim]" || echo "note: the opensim extra cannot be installed here; the tests that need it are skipped"
	$(BIN)/pip install --quiet -e ".[live]" || echo "note: the live extra (pylsl) cannot be installed here; the LSL tests are skipped"
	$(BIN)/legtrack warmup   # every kernel: the live and orientation ones too (the others load from the cache)
	touch $(STAMP)

install: $(STAMP)

demo: $(RUNTIME)
	$(BIN)/legtrack demo --out demo_output

test: $(STAMP)
	$(BIN)/python -m pytest tests

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) .numba_cache demo_output .pytest_cache

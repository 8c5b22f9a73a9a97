# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# The first of these that is Python >= 3.11 (override: make PYTHON=/path/to/python).
PYTHON ?= $(firstword $(foreach p,python3.13 python3.12 python3.11 python3,\
  $(shell command -v $(p) >/dev/null 2>&1 && $(p) -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null && echo $(p))))
VENV := .venv
BIN := $(VENV)/bin
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
APT_PACKAGES := libsuitesparse-dev libopenblas0-pthread

.PHONY: setup demo test test-all lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@[ -n "$(PYTHON)" ] || { echo "make: no Python >= 3.11 found (tried python3.13, python3.12, python3.11, python3); set PYTHON=..." >&2; exit 1; }
	@dpkg -s $(APT_PACKAGES) >/dev/null 2>&1 || \
	  ( $(SUDO) apt-get install -y -q $(APT_PACKAGES) || \
	    ( $(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q $(APT_PACKAGES) ) )
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[train,dask,test,render,view,domains,cholespy,cholmod,fast,mesh,contact]"
	touch $@

demo: setup
	$(BIN)/nnwarp demo

# One test process per core, each with one BLAS thread (two BLAS threads per process
# on two cores oversubscribe them: 164 s in one process, 83-96 s in two; work stealing
# evens out the tail: 82 s).
PYTEST := OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/pytest -q -n auto --dist worksteal

test: setup
	$(PYTEST)

test-all: setup  # also the slow tests (fault injection, long runs)
	$(PYTEST) -m "slow or not slow"

lint: setup
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) out build src/*.egg-info

# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
APT_PACKAGES := libsuitesparse-dev libopenblas0-pthread

.PHONY: setup demo test test-all lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@dpkg -s $(APT_PACKAGES) >/dev/null 2>&1 || \
	  ( $(SUDO) apt-get install -y -q $(APT_PACKAGES) || \
	    ( $(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q $(APT_PACKAGES) ) )
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[train,dask,test,render,view,domains,cholespy,fast]"
	touch $@

demo: setup
	$(BIN)/nnwarp demo

test: setup
	$(BIN)/pytest -q

test-all: setup  # also the slow tests (fault injection, long runs)
	$(BIN)/pytest -q -m "slow or not slow"

lint: setup
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) out build src/*.egg-info

# fenicsx_mpm: set-up, demo, tests.
#   make demo   - set up .venv (once) and run the main demo at its small default size
#   make test   - set up .venv (once) and run the test suite serially and on 2 MPI ranks
# With an existing DOLFINx 0.11 (conda-forge, Docker): make test EXTRAS=test,demos VENV_FLAGS=--system-site-packages

VENV ?= .venv
EXTRAS ?= dolfinx,test,demos,lint
VENV_FLAGS ?=
comma := ,
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
NP ?= 2
OUT ?= out

.PHONY: setup demo test test-serial test-mpi lint bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $$(scripts/find-python.sh) -m venv $(VENV_FLAGS) $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	@touch $@

demo: $(STAMP)
	$(PY) demos/demo_uniaxial_stretch.py --out $(OUT)/uniaxial_stretch

test: test-serial test-mpi

test-serial: $(STAMP)
	$(PY) -m pytest -q

test-mpi: $(STAMP)
	$(VENV)/bin/mpiexec -n $(NP) $(PY) -m mpi4py -m pytest -q -p no:cacheprovider

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

bench: $(STAMP)
	$(PY) bench/search.py --quick --out $(OUT)/bench_search.json

clean:
	rm -rf $(VENV) $(OUT)

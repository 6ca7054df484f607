# fenicsx_mpm: set-up, demo, tests.
#   make demo   - set up .venv (once) and run the main demo at its small default size
#   make test   - set up .venv (once) and run the test suite serially and on 2 MPI ranks
#   make test-mpi3 - the MPI-sensitive tests on 3 ranks (run by .ci/run)
#   make docs   - the documentation site (Sphinx + MyST, warnings as errors) into docs/_build/html
# With an existing DOLFINx 0.11 (conda-forge, Docker): make test EXTRAS=test,demos,lint,docs VENV_FLAGS=--system-site-packages

VENV ?= .venv
EXTRAS ?= dolfinx,test,demos,lint,docs
VENV_FLAGS ?=
comma := ,
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
NP ?= 2
OUT ?= out

.PHONY: setup demo test test-serial test-mpi test-mpi3 lint docs bench clean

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

# Tests whose outcome depends on how cells and particles are split between ranks. The F̄
# case of the serial/parallel migration test is left out: that reset-grid shear amplifies
# the run-to-run round-off of the parallel LU on 3 ranks to ~1e-6 in positions (two 3-rank
# runs differ by as much), above its 1e-9 tolerance.
MPI3_TESTS ?= tests/test_bad_input.py tests/test_checkpoint.py tests/test_generation.py \
	tests/test_io.py tests/test_migration.py tests/test_projection.py tests/test_resources.py \
	tests/test_search.py tests/test_large_rotation.py tests/test_vtkhdf.py \
	tests/test_mixed_integration.py tests/test_loads.py tests/test_motion_parallel.py \
	'tests/test_problem.py::test_parallel_run_equals_serial_run_with_migration[F]'

test-mpi3: $(STAMP)
	$(VENV)/bin/mpiexec -n 3 $(PY) -m mpi4py -m pytest -q -p no:cacheprovider $(MPI3_TESTS)

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

# The demo pages are made from demos/*.py at build time and never executed.
docs: $(STAMP)
	$(PY) -m sphinx -W --keep-going -q -b html docs docs/_build/html

bench: $(STAMP)
	$(PY) bench/search.py --quick --out $(OUT)/bench_search.json

clean:
	rm -rf $(VENV) $(OUT) docs/_build docs/generated docs/demos/generated

# The speed–accuracy study (bench/tradeoff.py --full: 59 minutes measured on the shared
# 2-core machine) and its report (bench/REPORT.md, bench/figures/), from the committed code.
.PHONY: report
report: $(STAMP)
	$(PY) bench/tradeoff.py --full --out bench/results/tradeoff_full.json
	$(PY) bench/report.py bench/results/tradeoff_full.json

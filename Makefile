# gravelfoam: every target installs what it needs, idempotently.
#   make case   - set up, then generate, run and post-process the default scene pair (coupled
#                 CFD-DEM, each beside its quiescent-water twin)
#   make case-quiescent - the same pair in quiescent water only, each run to rest
#   make test   - set up (LIGGGHTS too where it can), then run the whole test suite
#   make bench  - speed-against-error benchmarks (bench/)
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
VENV_STAMP := $(VENV)/.installed
SCENES ?= scenes/quick_spheres.toml scenes/quick_gravel.toml
SCENES_QUIESCENT ?= scenes/quick_spheres_quiescent.toml scenes/quick_gravel_quiescent.toml
OUT ?= out
# scenes at once (0 = one per core) and packing seeds per scene (an ensemble when > 1)
JOBS ?= 0
SEEDS ?= 1
PYTEST_ARGS ?=

.PHONY: setup venv openfoam liggghts case case-quiescent test bench bench-dem bench-scaling bench-mpi bench-mpi-wait bench-gpu lint format clean

setup: venv openfoam

# One install at a time (two makes in two terminals of a fresh checkout): an flock (util-linux)
# on build/venv.lock; the second make waits, then finds the stamp newer than its prerequisites.
# The stamp is touched only after the install completed.
$(VENV_STAMP): pyproject.toml constraints.txt
	@mkdir -p build
	@exec 9>build/venv.lock; \
	if command -v flock >/dev/null 2>&1 && ! flock -n 9; then \
	  echo "venv: another make is installing $(VENV) (lock build/venv.lock): waiting for it" >&2; \
	  flock 9; \
	fi; \
	if [ -f $@ ] && [ -z "$$(find $^ -newer $@)" ]; then \
	  echo "venv: $(VENV) is up to date (installed meanwhile)"; exit 0; \
	fi; \
	set -ex; \
	test -x $(PY) || $(PYTHON) -m venv $(VENV); \
	$(PY) -m pip install --quiet --upgrade pip; \
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'; \
	touch $@

venv: $(VENV_STAMP)

# OpenFOAM (Debian package), its matching source headers + wmake, and the coupled solver.
openfoam: venv
	$(PY) -m coupling.foam.install

# LIGGGHTS 3.8 (Debian package), the DEM peer of the speed benchmark only.
liggghts:
	@command -v liggghts >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liggghts; \
	  else echo "LIGGGHTS is missing: run 'sudo apt-get install -y liggghts'" >&2; exit 1; fi; }

case: setup
	$(VENV)/bin/gravelfoam case $(SCENES) --out $(OUT) --jobs $(JOBS) --seeds $(SEEDS)

case-quiescent: venv
	$(VENV)/bin/gravelfoam case $(SCENES_QUIESCENT) --out $(OUT) --jobs $(JOBS) --seeds $(SEEDS)

# LIGGGHTS is the peer of the DEM's comparison tests (tests/test_liggghts_peer.py): installed
# when it can be (root), else those tests are skipped, with the reason in pytest's summary
test: setup
	@$(MAKE) --no-print-directory liggghts || echo "make test: LIGGGHTS not installed, its peer tests will be skipped" >&2
	$(PY) -m pytest $(PYTEST_ARGS)

bench: setup liggghts
	$(PY) bench/run_all.py

bench-scaling: setup
	$(PY) bench/scaling.py

# the coupled fluid on 1 and 2 MPI ranks, about 200,000 cells (docs/bench/coupled_mpi.md)
bench-mpi: setup
	$(PY) bench/coupled_mpi.py

# CPU time of MPI ranks waiting in a collective: the cost of a gathered exchange
# (docs/bench/mpi_idle_wait.md); mpicc comes with Debian's libopenmpi-dev
bench-mpi-wait: venv
	@command -v mpicc >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libopenmpi-dev; \
	  else echo "mpicc is missing: run 'sudo apt-get install -y libopenmpi-dev'" >&2; exit 1; fi; }
	$(PY) bench/mpi_idle_wait.py

bench-dem: venv liggghts
	$(PY) bench/bench_dem.py

# GPU DEM speed (dem.cuda): needs an NVIDIA GPU and numba-cuda; prints "no GPU" otherwise
bench-gpu: venv
	$(PY) bench/bench_gpu.py

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: venv
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf build $(OUT) .pytest_cache

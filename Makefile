# Quick start: `make demo` and `make test`; each sets itself up on a fresh machine.
# The Python environment lives in .venv (made with the machine's python3); the extension is
# built by maturin into it. Rust comes from the machine's cargo.

PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
DEPS   := $(VENV)/.deps-installed
export VIRTUAL_ENV := $(abspath $(VENV))

.PHONY: all demo test lint docs test-docs test-rust test-python test-dolfinx test-wheel develop develop-dolfinx bench bench-rust bench-python stability accuracy clean

all: develop

$(DEPS): pyproject.toml Makefile
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet "maturin>=1.5,<2" "numpy>=1.21" "pytest>=7" "hypothesis>=6" "scikit-fem>=9" "threadpoolctl>=3" "pyamg>=5" "cholespy>=2" "symengine>=0.11" "meshio>=5" "gmsh>=4.11" "h5py>=3" "matplotlib>=3.6" "imageio-ffmpeg>=0.4" "ruff>=0.17,<0.18" "mypy>=1.10,<3" "sphinx>=7" "myst-parser>=2"
	touch $@

# Builds the extension (release, abi3) and installs afsi into .venv in editable form.
develop: $(DEPS)
	$(VENV)/bin/maturin develop --release --quiet

# The dolfinx back end: Debian's python3-dolfinx (0.5) with Debian's /usr/bin/python3, in a venv
# that sees the system site packages (.venv-dolfinx). apt-get installs dolfinx when it is missing
# and we are root. numpy, scipy and h5py are pinned to Debian's builds (constraints file; a pip h5py
# brings its own HDF5, which clashes with dolfinx's in one process), and petsc4py,
# mpi4py and UFL are never pip-installed: they would shadow the ones dolfinx was built against.
# afsi goes in editable, with the same abi3 extension as .venv (built once by `develop`).
DVENV := .venv-dolfinx
DPY   := $(DVENV)/bin/python
DDEPS := $(DVENV)/.deps-installed
SYSPY := /usr/bin/python3

$(DDEPS): pyproject.toml Makefile
	@if ! $(SYSPY) -c "import dolfinx, h5py" 2>/dev/null; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends python3-dolfinx-real python3-h5py-mpi python3-venv python3-pip mpi-default-bin; \
	  else echo "dolfinx is missing: install python3-dolfinx-real with apt-get (as root)"; exit 1; fi; fi
	test -x $(DPY) || $(SYSPY) -m venv --system-site-packages $(DVENV)
	$(SYSPY) -c "import numpy, scipy, h5py; print(f'numpy=={numpy.__version__}\nscipy=={scipy.__version__}\nh5py=={h5py.__version__}')" > $(DVENV)/constraints.txt
	printf 'petsc4py<0\nmpi4py<0\nfenics-ufl<0\n' >> $(DVENV)/constraints.txt
	$(DPY) -m pip install --quiet --constraint $(DVENV)/constraints.txt "pytest>=7" "hypothesis>=6" "scikit-fem>=9" "threadpoolctl>=3" "symengine>=0.11" "meshio>=5" "gmsh>=4.11" "matplotlib>=3.6" "maturin>=1.5,<2"
	touch $@

# Debian's h5py has no pip metadata, so afsi goes in without pip's dependency resolution (they are
# all installed above; h5py is Debian's).
develop-dolfinx: develop $(DDEPS)
	$(DPY) -m pip install --quiet --no-deps --no-build-isolation --editable .

# The main job on the default back end: the 2D valve on a coarse fluid mesh (64 x 16 cells, dt
# 1e-4, the full 3 s); leaves demo-output/probes.png (tip curves over the published ones),
# speed_t2.3.png (the flow through the open valve), ParaView files (fluid.xdmf, solid.xdmf),
# probes.csv and summary.json.
demo: develop
	$(VENV)/bin/afsi run valve2d --set fluid.cells=[64,16] --set time.dt=1e-4 --out demo-output --force

test: lint test-rust test-python test-docs test-dolfinx test-wheel

# The documentation site (Sphinx: myst-parser over docs/*.md, autodoc of the package), offline,
# into docs/_build/html; make test builds it with warnings as errors.
docs: develop
	$(VPY) -m sphinx -b html -q docs docs/_build/html
	@echo "docs: docs/_build/html/index.html"

test-docs: develop
	$(VPY) -m sphinx -b html -W --keep-going -q docs docs/_build/html

# Lint, format and type checks (ruff's and mypy's settings are in pyproject.toml, rustfmt's in
# rustfmt.toml) and clippy with warnings as errors.
LINT_PATHS := python tests benches examples

lint: $(DEPS)
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)
	$(VENV)/bin/mypy python/afsi
	cargo fmt --all -- --check
	cargo clippy -p afsi-core -p afsi-py --all-targets -- -D warnings

test-rust:
	cargo test -p afsi-core --release

test-python: develop
	$(VPY) -m pytest -q --ignore=tests/on_dolfinx

# The dolfinx tests (tests/on_dolfinx), in .venv-dolfinx, including 2-rank MPI runs, and the
# materials' UFL cross-check (UFL is Debian's, here).
test-dolfinx: develop-dolfinx
	$(DPY) -m pytest -q tests/on_dolfinx tests/test_materials.py::test_ufl_namespace_agrees

# The wheel as a new user installs it: `maturin build --release` (one abi3 wheel), a fresh venv of
# the machine's python3 outside the repository, pip install (dependencies from PyPI), short runs of
# the afsi command (tests/wheel/check_wheel.sh). Only maturin comes from .venv.
test-wheel: $(DEPS)
	PYTHON=$(PYTHON) MATURIN=$(abspath $(VENV))/bin/maturin tests/wheel/check_wheel.sh

# The stability suite, short and long forms (tests/stability; `make test` runs the short ones):
# energy histories (CSV) land in stability-output/.
stability: develop
	AFSI_STABILITY_OUT=stability-output $(VPY) -m pytest -q -m "" tests/stability

# Benchmarks: not part of `make test`.
bench: bench-rust bench-python

bench-rust:
	cargo bench -p afsi-core --bench coupling

bench-python: develop
	$(VPY) -m pip install --quiet "finufft>=2.4"
	$(VPY) benches/coupling_vs_finufft.py

# Accuracy against cost: the built-in studies (afsi.accuracy.STUDIES) into docs/accuracy/NAME/
# (accuracy.csv, accuracy.json, accuracy.png), then docs/accuracy.md from their JSON. About four
# hours on a 2-core machine (the recorded runs add up to 233 minutes); one study: `afsi accuracy --study NAME --out DIR`.
ACCURACY_STUDIES := taylor_green land_ventricle land_ventricle_active ellipse_relaxation valve_tip valve_integrators cylinder_2d1 cylinder_2d1_hold cylinder_2d2 turek_hron_fsi1 turek_hron_fsi2

accuracy: develop
	for s in $(ACCURACY_STUDIES); do $(VENV)/bin/afsi accuracy --study $$s --out docs/accuracy/$$s --force || exit 1; done
	$(VPY) -m afsi.accuracy docs/accuracy docs/accuracy.md

clean:
	cargo clean
	rm -rf $(VENV) $(DVENV) .pytest_cache .hypothesis .ruff_cache .mypy_cache docs/_build

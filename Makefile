# Quick start: `make demo` and `make test`; each sets itself up on a fresh machine.
# The Python environment lives in .venv (made with the machine's python3); the extension is
# built by maturin into it. Rust comes from the machine's cargo.

PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
DEPS   := $(VENV)/.deps-installed
export VIRTUAL_ENV := $(abspath $(VENV))

.PHONY: all demo test test-rust test-python develop bench bench-rust bench-python clean

all: develop

$(DEPS): pyproject.toml Makefile
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet "maturin>=1.5,<2" "numpy>=1.21" "pytest>=7" "hypothesis>=6" "scikit-fem>=9" "pyamg>=5" "cholespy>=2" "symengine>=0.11" "meshio>=5" "gmsh>=4.11" "h5py>=3" "matplotlib>=3.6"
	touch $@

# Builds the extension (release, abi3) and installs afsi into .venv in editable form.
develop: $(DEPS)
	$(VENV)/bin/maturin develop --release --quiet

# The main job on the default back end: the 2D valve on a coarse fluid mesh (64 x 16 cells, dt
# 1e-4, the full 3 s); leaves demo-output/probes.png (tip curves over the published ones),
# ParaView files (fluid.xdmf, solid.xdmf), probes.csv and summary.json.
demo: develop
	$(VENV)/bin/afsi run valve2d --set fluid.cells=[64,16] --set time.dt=1e-4 --out demo-output --force

test: test-rust test-python

test-rust:
	cargo test -p afsi-core --release

test-python: develop
	$(VPY) -m pytest -q

# Benchmarks: not part of `make test`.
bench: bench-rust bench-python

bench-rust:
	cargo bench -p afsi-core --bench coupling

bench-python: develop
	$(VPY) -m pip install --quiet "finufft>=2.4"
	$(VPY) benches/coupling_vs_finufft.py

clean:
	cargo clean
	rm -rf $(VENV) .pytest_cache .hypothesis

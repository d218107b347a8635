#!/usr/bin/env bash
# The wheel as a new user gets it: `maturin build --release` gives one abi3 wheel; a fresh virtual
# environment made with the machine's python3 pip-installs it (dependencies from PyPI, pip's cache
# reused) and, from a folder outside the repository (so that the repository's python/ cannot be
# imported), runs the `afsi` command: a short ellipse_relaxation run, valve2d --plan, and a short
# valve2d run whose probes.png is plotted over the reference curves shipped in the wheel, and its
# picture of the last frame.
#
#   tests/wheel/check_wheel.sh            # `make test-wheel` runs it with .venv's maturin
#
# Environment: PYTHON (the interpreter of the fresh environment, default python3), MATURIN (default
# maturin on PATH), CARGO_TARGET_DIR (cargo's, default the repository's target/), KEEP=1 keeps the
# temporary folder, WHEEL=path checks an already built wheel instead of building one.
set -euo pipefail

repo="$(cd "$(dirname "$0")/../.." && pwd)"
PYTHON="${PYTHON:-python3}"
MATURIN="${MATURIN:-maturin}"
tmp="$(mktemp -d "${TMPDIR:-/tmp}/afsi-wheel.XXXXXX")"
if [ "${KEEP:-0}" = 1 ]; then echo "check_wheel: keeping $tmp"; else trap 'rm -rf "$tmp"' EXIT; fi
fail() { echo "check_wheel: FAIL: $*" >&2; exit 1; }
start=$SECONDS
step() { echo "check_wheel: [$((SECONDS - start)) s] $*"; }

shopt -s nullglob
if [ -n "${WHEEL:-}" ]; then
  wheels=("$WHEEL")
else
  step "building the wheel"
  (cd "$repo" && "$MATURIN" build --release --quiet --out "$tmp/dist")
  wheels=("$tmp"/dist/*.whl)
fi
[ "${#wheels[@]}" = 1 ] || fail "expected one wheel, got ${#wheels[@]}: ${wheels[*]}"
wheel="${wheels[0]}"
case "$(basename "$wheel")" in
  afsi-*-cp311-abi3-*.whl) ;;
  *) fail "not an abi3 wheel for CPython 3.11+: $(basename "$wheel")" ;;
esac
step "built $(basename "$wheel") ($(du -k "$wheel" | cut -f1) KiB)"

# Nothing of the repository's environments leaks into the user's side.
unset VIRTUAL_ENV PYTHONPATH PYTHONHOME CONDA_PREFIX
cd "$tmp"
"$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11), sys.version' || fail "$PYTHON is older than 3.11"
"$PYTHON" -m venv "$tmp/venv"
py="$tmp/venv/bin/python"
step "installing the wheel into a fresh environment ($("$py" --version))"
"$py" -m pip install --quiet --disable-pip-version-check "$wheel"

where="$("$py" -c 'import afsi, afsi._core; print(afsi.__file__)')"
case "$where" in "$tmp/venv/"*) ;; *) fail "afsi imported from $where, not from the fresh environment" ;; esac
# The valve's reference curves are package data: they must be in the wheel.
"$py" - "$wheel" <<'EOF' || fail "the wheel has no valve2d reference CSVs"
import sys, zipfile
names = [n for n in zipfile.ZipFile(sys.argv[1]).namelist() if n.startswith("afsi/") and "valve2d" in n and n.endswith(".csv")]
print(f"check_wheel: {len(names)} valve2d reference CSVs in the wheel")
sys.exit(0 if names else 1)
EOF
afsi="$tmp/venv/bin/afsi"

# A run's output must carry no warning (a missing reference curve, a refused time step, ...).
no_warnings() { if grep -inE 'warn|missing|not found' "$1"; then fail "$2 printed a warning (above)"; fi; }

step "afsi run ellipse_relaxation --set time.end=0.01"
"$afsi" run ellipse_relaxation --set time.end=0.01 --out "$tmp/ellipse" >"$tmp/ellipse.log" 2>&1 || { cat "$tmp/ellipse.log"; fail "ellipse_relaxation run"; }
for f in summary.json scene.toml checkpoint.npz fluid.xdmf solid.xdmf; do [ -s "$tmp/ellipse/$f" ] || { cat "$tmp/ellipse.log"; fail "ellipse_relaxation wrote no $f"; }; done
"$py" -c 'import json, sys; s = json.load(open(sys.argv[1])); s = s.get("summary", s); assert s["steps"] == 10, s' "$tmp/ellipse/summary.json" || fail "ellipse_relaxation: summary.json does not say 10 steps"
no_warnings "$tmp/ellipse.log" "ellipse_relaxation"

step "afsi run valve2d --plan"
"$afsi" run valve2d --plan >"$tmp/plan.log" 2>&1 || { cat "$tmp/plan.log"; fail "valve2d --plan"; }
[ -s "$tmp/plan.log" ] || fail "valve2d --plan printed nothing"

step "afsi run valve2d (16 x 4 cells, 20 steps) and its probes plot"
"$afsi" run valve2d --set 'fluid.cells=[16,4]' --set time.end=0.002 --set time.dt=1e-4 --set 'output.pictures={times = [0.002]}' \
  --out "$tmp/valve" >"$tmp/valve.log" 2>&1 || { cat "$tmp/valve.log"; fail "valve2d run"; }
for f in summary.json probes.csv probes.png speed_t0.002.png; do [ -s "$tmp/valve/$f" ] || { cat "$tmp/valve.log"; fail "valve2d wrote no $f"; }; done
no_warnings "$tmp/valve.log" "valve2d"
# Every reference curve the run's scene names must load from the installed package (a missing one
# would be left out of probes.png without a word).
"$py" - "$tmp/valve/summary.json" <<'EOF' || fail "valve2d: the scene's reference curves do not load from the installed wheel"
import json, sys
from afsi import references
scene = json.load(open(sys.argv[1]))["scene"]
sources = [src for srcs in scene.get("reference", {}).values() for src in srcs]
assert sources, "the valve2d scene names no reference curves"
for src in sources:
    assert len(references.load(src)) > 10, src
print(f"check_wheel: the {len(sources)} reference curves of valve2d load from the wheel")
EOF

step "ok"

"""The dolfinx tests run in .venv-dolfinx (``make test-dolfinx``); elsewhere they are not collected,
and the report header says so."""

from __future__ import annotations

try:  # (importing dolfinx.fem, not a bare find_spec, keeps this from depending on what else is on sys.path)
    import dolfinx.fem  # noqa: F401

    HAVE_DOLFINX = True
except ImportError:
    HAVE_DOLFINX = False
    collect_ignore_glob = ["test_*.py"]


def pytest_report_header(config):
    if not HAVE_DOLFINX:
        return "tests/on_dolfinx: not collected, dolfinx is not importable here (run `make test-dolfinx`)"
    return None

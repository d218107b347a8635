"""Sphinx configuration of afsi's documentation (`make docs`: offline, into docs/_build/html)."""

from __future__ import annotations

import importlib.metadata

project = "afsi"
author = "the afsi developers"
release = importlib.metadata.version("afsi")

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon"]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build", "accuracy/**"]
myst_heading_anchors = 3

autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
# the dolfinx stack is not in the environment that builds the docs: its modules are documented
# from their docstrings with these imports mocked
autodoc_mock_imports = ["dolfinx", "ufl", "basix", "petsc4py", "mpi4py"]
napoleon_numpy_docstring = True
napoleon_google_docstring = False

html_theme = "alabaster"
html_static_path: list[str] = []
html_title = "afsi"

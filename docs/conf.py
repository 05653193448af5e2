"""Sphinx configuration of the sb3-policy-shaping documentation (``make docs``; warnings are errors)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import tomllib

project = "sb3-policy-shaping"
author = "the sb3-policy-shaping developers"
copyright = "2026, the sb3-policy-shaping developers"
# The version of the source tree (an editable install's metadata may lag behind pyproject.toml)
with open(os.path.join(os.path.dirname(__file__), "..", "pyproject.toml"), "rb") as pyproject:
    release = tomllib.load(pyproject)["project"]["version"]
version = ".".join(release.split(".")[:2])

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx.ext.intersphinx",
]
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build"]

# SB3's docstrings: ``:param name:`` lines, parameters documented once (in the class, not in __init__)
autoclass_content = "class"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
autodoc_default_options = {"show-inheritance": True}

# No network at build time on the project's machines: links to other projects' docs are plain URLs
intersphinx_mapping: dict[str, tuple[str, str | None]] = {}

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-policy-shaping {release}"
html_static_path: list[str] = []
nitpicky = False

"""Sphinx configuration for the sb3-cher documentation (Markdown pages via myst-parser)."""

project = "sb3-cher"
author = "sb3-cher developers"
extensions = ["myst_parser", "sphinx.ext.mathjax", "sphinx.ext.autodoc"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3
exclude_patterns = ["_build", "results/**/*.csv"]
html_theme = "alabaster"
suppress_warnings = ["myst.header"]

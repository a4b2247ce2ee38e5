"""Sphinx configuration of the hybrid-torchrl documentation.

Build it with ``make docs`` or ``python -m sphinx -W --keep-going -b html docs docs/_build/html``;
``tests/test_docs.py`` runs the same build with warnings as errors.
"""

from __future__ import annotations

import inspect
from typing import Any

from sphinx.util.inspect import stringify_signature

import hybrid_torchrl

project = "hybrid-torchrl"
author = "hybrid-torchrl developers"
copyright = "hybrid-torchrl developers"
release = version = hybrid_torchrl.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]

# Google docstrings, as torchrl writes them: "Args:", "Keyword Args:", "Examples:".
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = True

autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"show-inheritance": True}
# The class docstring holds the maths and arguments; __init__ only repeats the signature.
autoclass_content = "class"

# $...$ and $$...$$ in the Markdown pages; "```{math}" blocks and ".. math::" in docstrings.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

html_theme = "furo"
html_title = f"hybrid-torchrl {release}"
html_static_path: list[str] = []


def _init_signature(
    app: Any, what: str, name: str, obj: Any, options: Any, signature: str | None, annotation: Any
) -> tuple[str, Any] | None:
    """The ``__init__`` signature for classes whose base defines ``__new__(cls, *args,
    **kwargs)`` (torchrl's ``LossModule`` and ``EnvBase``, tensordict's modules, ...): autodoc
    shows ``__new__``'s otherwise, which says nothing."""
    if what != "class" or signature != "(*args, **kwargs)":
        return None
    parameters = list(inspect.signature(obj.__init__).parameters.values())[1:]
    return stringify_signature(inspect.Signature(parameters)), annotation


def setup(app: Any) -> None:
    app.connect("autodoc-process-signature", _init_signature)

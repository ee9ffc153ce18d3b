"""Sphinx configuration of the torchrl_bmbrl documentation site.

Build (README)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

Markdown pages are read by myst-parser, ``examples/`` is executed into a gallery by
sphinx-gallery (``auto_examples/``), and the API reference is autodoc with napoleon
(Google-style docstrings). Nothing here reaches the network.
"""

from __future__ import annotations

import os
import pathlib
import sys
import warnings

import matplotlib

matplotlib.use("Agg")

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torchrl_bmbrl  # noqa: E402


def _write_cli_pages() -> None:
    """``bmbrl --help`` and ``bmbrl recipes`` as the CLI prints them, for docs/api/cli.md: the
    page shows the real command line, so it cannot go stale."""
    import contextlib
    import io
    import logging

    from torchrl_bmbrl.cli import main

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level  # main() configures logging: put it back after

    out = ROOT / "docs" / "api" / "_generated"
    out.mkdir(exist_ok=True)
    for name, argv in (("bmbrl_help.txt", ["--help"]), ("bmbrl_recipes.txt", ["recipes"])):
        text = io.StringIO()
        with contextlib.redirect_stdout(text):
            try:
                main(argv)
            except SystemExit:  # --help exits 0 after printing
                pass
        (out / name).write_text(text.getvalue())
    root.handlers[:], root.level = handlers, level


_write_cli_pages()

project = "torchrl_bmbrl"
author = "torchrl_bmbrl contributors"
copyright = "2026, torchrl_bmbrl contributors"
release = version = torchrl_bmbrl.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinx.ext.mathjax",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = [
    "_build",
    "results/configs",
    "results/tables.md",
    "results/20k/configs",
    "results/20k/tables.md",
    "results/evidence3/configs",
    "results/evidence3/cells",
    "results/evidence3/tables.md",
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "auto_examples/*.zip",
    "auto_examples/*.codeobj.json",
    "**/*.md5",
]

# --- MyST: Markdown pages -------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
# Links to the repository's own files (README -> docs/..., CSVs of the results) stay plain links.
suppress_warnings = ["myst.header"]

# --- autodoc + napoleon ---------------------------------------------------------------------
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "description"
# Only the library's own docstrings (gymnasium's Env.step, torch's Module.forward ... are not ours).
autodoc_inherit_docstrings = False
autodoc_class_signature = "separated"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = True

# --- sphinx-gallery: examples/ is executed at every build -----------------------------------
sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_|/custom_trainer",
    # An example that raises fails the build (and -W makes every warning fail it too).
    "abort_on_example_error": False,
    "only_warn_on_example_error": False,
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "capture_repr": ("_repr_html_",),
    "matplotlib_animations": False,
    "reset_modules": ("matplotlib",),
    "show_memory": False,
    "min_reported_time": 0,
    "write_computation_times": True,
    "promote_jupyter_magic": False,
    "first_notebook_cell": None,
}

# --- HTML -----------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"torchrl_bmbrl {release}"
html_static_path: list[str] = []

# TorchRL/torch announce deprecations on import; they are not documentation warnings.
warnings.filterwarnings("ignore", category=DeprecationWarning)
warnings.filterwarnings("ignore", category=FutureWarning)
warnings.filterwarnings("ignore", category=UserWarning, message=".*Matplotlib.*non-interactive.*")
os.environ.setdefault("OMP_NUM_THREADS", "2")

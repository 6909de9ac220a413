"""Sphinx configuration of the lazy_torchrl documentation (build: see docs/README.md).

The stack is TorchRL's and Gymnasium's own: Sphinx with autodoc/autosummary (the API reference,
generated from the docstrings and the packages' ``__all__`` by ``docs/apigen.py``), napoleon
(Google-style ``Args:`` / ``Examples:``), MyST for the Markdown guides and sphinx-gallery, which runs
every tutorial in ``docs/tutorials/`` at every build: a tutorial that raises fails the build.
"""

import os
import re
import sys
from pathlib import Path

# one torch thread: the docs build runs the tutorials on a 2-core CI machine, beside nothing else
# (two threads on two shared cores make small matmuls collapse; the recipes' default is 1 too)
os.environ.setdefault("OMP_NUM_THREADS", "1")

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # apigen
sys.path.insert(0, str(HERE.parent))  # the checkout's lazy_torchrl (what `pip install -e .` installs)

import apigen  # noqa: E402

import lazy_torchrl  # noqa: E402

project = "lazy_torchrl"
author = "lazy_torchrl developers"
copyright = "2026 lazy_torchrl developers (MIT License)"
version = release = lazy_torchrl.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]
# No sphinx.ext.intersphinx: the CI machine reaches only the package registries, and an inventory
# that cannot be fetched is a warning, which -W turns into a failed build. Names of Python, torch,
# tensordict and TorchRL appear as code, unlinked.

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = [
    "_build",
    "README.md",  # how to build these docs: for the repository, not a page
    "tutorials",  # the tutorials' sources: sphinx-gallery renders them into auto_examples/
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "sg_execution_times.rst",
]

# -- API reference: docs/api/ is written here, at every build, from the packages' __all__ ------------
_pages = apigen.write_api(HERE / "api")
# where each listed class is documented, for the "Bases:" line of its subclasses (a base defined in
# a private module, e.g. transforms._retiming.Retiming, is shown under its public name)
_documented = {id(e.obj): e.qualname for p in _pages for e in p.all_entries() if e.target == e.qualname}
# other names of the documented objects, for cross-references written with them in docstrings:
# the top-level re-exports (`lazy_torchrl.RandomDelay`) and the defining modules
# (`lazy_torchrl.trainers.playback.load_policy`), members included (`lazy_torchrl.TraceDelay.fit`)
_aliases = {}
for _page in _pages:
    for _e in _page.all_entries():
        _defined = getattr(_e.obj, "__module__", None), getattr(_e.obj, "__qualname__", None)
        for _name in (_e.qualname, ".".join(_defined) if all(isinstance(x, str) for x in _defined) else None):
            if _name and _name != _e.target:
                _aliases.setdefault(_name, _e.target)
autosummary_generate = False  # apigen writes the stubs (docs/api/generated/): one per object
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "signature"
autodoc_class_signature = "mixed"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
add_module_names = False

# -- Markdown guides (MyST) -------------------------------------------------------------------------
myst_heading_anchors = 3  # `[text](#a-section)` links inside a guide
myst_enable_extensions = ["colon_fence"]
# The guides are also read on the repository's web view, where they link to the code and the results
# beside them (`../benchmarks/results/...`, `../README.md`). Those files are not pages of this site:
# such a link renders as its text. A broken link between pages still fails the build.
nitpick_ignore_regex = [("myst", r"\.\./.*"), ("myst", re.escape(str(HERE.parent)) + r"/.*")]

# -- tutorials (sphinx-gallery): every docs/tutorials/*.py runs at every build ------------------------
sphinx_gallery_conf = {
    "examples_dirs": "tutorials",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"\.py$",  # run every tutorial, not only plot_*.py
    "run_stale_examples": True,  # rerun unchanged tutorials too: the package under them may have changed
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "reset_modules": ("matplotlib",),
    "show_signature": False,
}

# -- HTML ------------------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"lazy_torchrl {release}"
html_static_path: list[str] = []


def _public_bases(app, name, obj, options, bases):
    for i, base in enumerate(bases):
        if id(base) in _documented:
            bases[i] = f":py:class:`~{_documented[id(base)]}`"


def _resolve_alias(app, env, node, contnode):
    """A Python cross-reference to another name of a documented object resolves to its entry."""
    target = node.get("reftarget", "")
    if node.get("refdomain") != "py":
        return None
    for name, documented in _aliases.items():
        if target == name or target.startswith(name + "."):
            py = env.get_domain("py")
            new = documented + target[len(name) :]
            return py.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], new, node, contnode)
    return None


def setup(app):
    app.connect("autodoc-process-bases", _public_bases)
    app.connect("missing-reference", _resolve_alias)

"""The API reference lists every public name: each name of each ``lazy_torchrl`` module's ``__all__``.

The pages are what ``docs/apigen.py`` writes at every docs build (``docs/conf.py`` calls it); the test
writes them into a temporary folder and reads the rst back, so it needs no Sphinx build. It checks:

* every public package and top-level module with an ``__all__`` (``pkgutil.walk_packages``) has a page;
* every name in the ``__all__`` of every public module (packages and their submodules) is listed on
  its package's page, as an autosummary entry, a ``py:data`` entry or a link, under a name that
  resolves to the same object;
* every listed class and function has its stub page, and every link points at an entry that is
  documented (a stub or a ``py:data``).
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx", reason="the docs extra (pip install -e '.[docs]') builds the reference")

import lazy_torchrl

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.fixture(scope="module")
def apigen():
    spec = importlib.util.spec_from_file_location("_docs_apigen", DOCS / "apigen.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def written(apigen, tmp_path_factory):
    """The pages written as the docs build writes them: ``{page module: set of listed names}``."""
    out = tmp_path_factory.mktemp("api")
    pages = apigen.write_api(out)
    listed = {p.module: _listed_names((out / f"{p.module}.rst").read_text()) for p in pages}
    stubs = {f.stem for f in (out / "generated").glob("*.rst")}
    return listed, stubs


def _listed_names(rst: str) -> dict[str, str]:
    """Every name a page lists, fully qualified -> how (``stub``, ``data`` or ``link``)."""
    names, current, in_table, toctree = {}, None, False, False
    data_name = None
    for line in rst.splitlines():
        if m := re.match(r"\.\. currentmodule:: (\S+)$", line):
            current = None if m.group(1) == "None" else m.group(1)
        elif line.startswith(".. autosummary::"):
            in_table, toctree = True, False
        elif in_table and line.strip() == ":toctree: generated":
            toctree = True
        elif in_table and (m := re.match(r"   (~?)([\w.]+)$", line)):
            if m.group(1):
                names[m.group(2)] = "link"
            else:
                assert current is not None, f"an autosummary entry {m.group(2)!r} without a current module"
                names[f"{current}.{m.group(2)}"] = "stub" if toctree else "link"
        elif in_table and line and not line.startswith(" "):
            in_table = False
        if m := re.match(r"\.\. py:data:: (\w+)$", line):
            data_name = m.group(1)
        elif data_name and (m := re.match(r"   :module: ([\w.]+)$", line)):
            names[f"{m.group(1)}.{data_name}"], data_name = "data", None
        elif m := re.match(r"\* :data:`~([\w.]+)`$", line):
            names[m.group(1)] = "link"
    return names


def _resolve(qualname: str):
    module, _, name = qualname.rpartition(".")
    return getattr(importlib.import_module(module), name)


def _public_modules_with_all() -> list[str]:
    found = ["lazy_torchrl"]
    for info in pkgutil.walk_packages(lazy_torchrl.__path__, "lazy_torchrl."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        if hasattr(importlib.import_module(info.name), "__all__"):
            found.append(info.name)
    return found


def _page_of(module: str, pages) -> str:
    """The page a module's names are listed on: the longest page name enclosing it."""
    return max((p for p in pages if module == p or module.startswith(p + ".")), key=len)


def test_every_package_and_top_level_module_has_a_page(apigen, written):
    listed, _ = written
    for module in _public_modules_with_all():
        mod = importlib.import_module(module)
        if hasattr(mod, "__path__") or module.count(".") <= 1:
            assert module in listed, f"{module} has an __all__ and no page in the API reference (docs/apigen.py)"
    assert list(listed)[: len(apigen.PAGES)] == list(apigen.PAGES)


def test_every_name_of_every_all_is_listed(written):
    listed, _ = written
    missing = []
    for module in _public_modules_with_all():
        mod = importlib.import_module(module)
        names = listed[_page_of(module, listed)]
        for name in mod.__all__:
            obj = getattr(mod, name)
            if not any(q.rpartition(".")[2] == name and _resolve(q) is obj for q in names):
                missing.append(f"{module}.{name}")
    assert not missing, f"names in an __all__ that the API reference does not list: {missing}"


def test_every_listed_name_is_documented_once(written):
    listed, stubs = written
    documented = {}
    for names in listed.values():
        for q, how in names.items():
            if how == "stub":
                assert q in stubs, f"{q} is listed with no stub page"
            if how in ("stub", "data"):
                assert q not in documented, f"{q} is documented twice"
                documented[q] = _resolve(q)
    for names in listed.values():
        for q, how in names.items():
            if how == "link":
                assert q in documented, f"{q} is linked to and documented nowhere"
                assert documented[q] is _resolve(q)


def test_a_page_the_layout_names_must_exist(apigen, monkeypatch):
    monkeypatch.setattr(apigen, "PAGES", (*apigen.PAGES, "lazy_torchrl.no_such_package"))
    with pytest.raises(RuntimeError, match="no_such_package"):
        apigen.api_pages()

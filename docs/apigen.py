"""The API reference, generated from the packages' ``__all__`` (``docs/conf.py`` runs it at every build).

One page per package: :data:`PAGES` names them in reading order; a public package or top-level
module of ``lazy_torchrl`` with an ``__all__`` that :data:`PAGES` does not name gets a page too,
after them, so a new package cannot be left out. A page lists every name of its ``__all__`` and,
under a heading per public submodule, the names of the submodule's ``__all__`` that the package
does not re-export. Every object gets one stub page (``autoclass`` / ``autofunction``, a
``py:data`` entry with the value and the ``#:`` comment for constants), under the page of the package
that defines it: a name re-exported elsewhere (every name of the top level) is listed there with a
link to it.

A page named in :data:`PAGES` whose module does not import is an error, never a skipped page.
``tests/docs/test_api_reference.py`` checks the listing against the packages without building.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import types
from dataclasses import dataclass, field
from pathlib import Path

from sphinx.pycode import ModuleAnalyzer

__all__ = ["PAGES", "ApiPage", "Entry", "api_pages", "public_modules", "write_api"]

ROOT = "lazy_torchrl"

#: the reference's pages, in reading order: the top level, then the packages as LAYOUT names them
PAGES = (
    "lazy_torchrl",
    "lazy_torchrl.delays",
    "lazy_torchrl.hmm",
    "lazy_torchrl.traces",
    "lazy_torchrl.transforms",
    "lazy_torchrl.envs",
    "lazy_torchrl.data",
    "lazy_torchrl.collectors",
    "lazy_torchrl.modules",
    "lazy_torchrl.objectives",
    "lazy_torchrl.agents",
    "lazy_torchrl.trainers",
)


@dataclass
class Entry:
    """One listed name: ``module.name``, documented at ``target`` (itself unless it is a re-export)."""

    module: str
    name: str
    obj: object
    target: str = ""

    @property
    def qualname(self) -> str:
        return f"{self.module}.{self.name}"


@dataclass
class ApiPage:
    """One page: the module's own ``__all__`` and, per public submodule, the names only it exports."""

    module: str
    entries: list[Entry] = field(default_factory=list)
    sections: dict[str, list[Entry]] = field(default_factory=dict)

    def all_entries(self) -> list[Entry]:
        return self.entries + [e for sec in self.sections.values() for e in sec]


def _public(name: str) -> bool:
    return not any(part.startswith("_") for part in name.split("."))


def public_modules() -> list[str]:
    """Every public module and package under ``lazy_torchrl`` (``pkgutil.walk_packages``), imported."""
    root = importlib.import_module(ROOT)
    names = [ROOT]
    for info in pkgutil.walk_packages(root.__path__, ROOT + "."):
        if _public(info.name) and info.name != f"{ROOT}.__main__":
            importlib.import_module(info.name)  # an import error fails the build with its traceback
            names.append(info.name)
    return names


def _page_modules(modules: list[str]) -> list[str]:
    """PAGES, then the packages and top-level modules with an ``__all__`` that PAGES does not name."""
    missing = [m for m in PAGES if m not in modules]
    if missing:
        raise RuntimeError(
            f"docs/apigen.py: the API reference names {missing}, which do not exist (not importable); "
            "remove them from PAGES or create them."
        )
    extra = []
    for m in modules:
        mod = importlib.import_module(m)
        top_level = m.count(".") == 1
        if m not in PAGES and hasattr(mod, "__all__") and (hasattr(mod, "__path__") or top_level):
            extra.append(m)
    return list(PAGES) + extra


def _owner(modules: list[str], name: str) -> str | None:
    """The page module that owns a submodule: the longest page name that is a prefix of it."""
    best = None
    for p in modules:
        if (name == p or name.startswith(p + ".")) and (best is None or len(p) > len(best)):
            best = p
    return best


def api_pages() -> list[ApiPage]:
    """The reference's pages, each with its entries and the target each entry links to."""
    modules = public_modules()
    page_names = _page_modules(modules)
    pages = {m: ApiPage(m) for m in page_names}
    for m in page_names:
        mod = importlib.import_module(m)
        pages[m].entries = [Entry(m, n, getattr(mod, n)) for n in mod.__all__]
    for m in modules:  # the names a public submodule exports and its page module does not
        if m in pages:
            continue
        owner = _owner(page_names, m)
        mod = importlib.import_module(m)
        if owner is None or not hasattr(mod, "__all__"):
            continue
        owner_mod = importlib.import_module(owner)
        own = [n for n in mod.__all__ if getattr(owner_mod, n, None) is not getattr(mod, n)]
        if own:
            pages[owner].sections[m] = [Entry(m, n, getattr(mod, n)) for n in own]
    # one stub per object: the listing closest to where the object is defined
    by_object: dict[tuple[str, int], list[Entry]] = {}
    for page in pages.values():
        for e in page.all_entries():
            by_object.setdefault((e.name, id(e.obj)), []).append(e)
    for entries in by_object.values():
        best = _home(entries, page_names)
        for e in entries:
            e.target = best.qualname
    return list(pages.values())


def _home(entries: list[Entry], page_names: list[str]) -> Entry:
    """Where an object listed under several names is documented.

    A class or function: under the listing whose module is the closest enclosing package of the module
    that defines it (``lazy_torchrl.transforms.LazyRetiming``, not ``lazy_torchrl.LazyRetiming``). A constant
    (no defining module of its own): the first listing in page order that is not the top level.
    """
    obj = entries[0].obj
    home = obj.__module__ if inspect.isclass(obj) or inspect.isfunction(obj) else None
    if home is not None:
        enclosing = [e for e in entries if home == e.module or home.startswith(e.module + ".")]
        if enclosing:
            return max(enclosing, key=lambda e: len(e.module))
    return min(entries, key=lambda e: (e.module == ROOT, page_names.index(_owner(page_names, e.module))))


def _title(text: str, char: str = "=") -> str:
    return f"{text}\n{char * len(text)}\n"


def _data_doc(entry: Entry) -> str:
    """The ``#:`` comment of a constant, from the module that assigns it."""
    mods = [entry.module] + [m for m in _all_modules() if m.startswith(entry.module + ".")]
    for m in mods:
        mod = importlib.import_module(m)
        if getattr(mod, entry.name, None) is not entry.obj:
            continue
        try:
            docs = ModuleAnalyzer.for_module(m).find_attr_docs()
        except Exception:  # a module without source: no comment to read
            continue
        if ("", entry.name) in docs:
            return "\n".join(docs[("", entry.name)]).strip()
    raise RuntimeError(
        f"docs/apigen.py: the constant {entry.qualname} has no '#:' comment where it is assigned; "
        "document it with a '#: ...' line above the assignment."
    )


def _all_modules() -> list[str]:
    """Every module under ``lazy_torchrl``, private ones included (a constant may be assigned in one)."""
    root = importlib.import_module(ROOT)
    return [i.name for i in pkgutil.walk_packages(root.__path__, ROOT + ".") if i.name != f"{ROOT}.__main__"]


def _is_documented_object(obj: object) -> bool:
    """Classes and functions get a stub page (autodoc); everything else is a constant (``py:data``)."""
    if isinstance(obj, types.ModuleType):
        raise RuntimeError(f"docs/apigen.py: a module in __all__ ({obj.__name__}); list its names instead.")
    return inspect.isclass(obj) or inspect.isfunction(obj) or inspect.isbuiltin(obj)


def _stub(entry: Entry) -> str:
    """The stub page of a class or function."""
    obj = entry.obj
    if inspect.isclass(obj):
        kind = "exception" if issubclass(obj, BaseException) else "class"
        body = f".. auto{kind}:: {entry.qualname}\n   :members:\n   :show-inheritance:\n"
    else:
        body = f".. autofunction:: {entry.qualname}\n"
    return _title(entry.qualname) + "\n" + body


def _data(entry: Entry) -> str:
    """A constant, documented in place: its value and the ``#:`` comment above its assignment."""
    value = repr(entry.obj).replace("\n", " ")
    if len(value) > 200:
        value = value[:197] + "..."
    doc = "\n".join("   " + line if line else "" for line in _data_doc(entry).splitlines())
    return f".. py:data:: {entry.name}\n   :module: {entry.module}\n   :value: {value}\n\n{doc}\n"


def _block(module: str, entries: list[Entry]) -> str:
    """The listing of one module's entries: a table of classes and functions, the constants, the links."""
    own = [e for e in entries if e.target == e.qualname]
    linked = [e for e in entries if e.target != e.qualname]
    out = []
    objects = [e for e in own if _is_documented_object(e.obj)]
    if objects:
        out.append(f".. currentmodule:: {module}\n")
        out.append(".. autosummary::\n   :toctree: generated\n   :nosignatures:\n\n")
        out.append("".join(f"   {e.name}\n" for e in objects) + "\n")
    out += [_data(e) + "\n" for e in own if not _is_documented_object(e.obj)]
    linked_objects = [e for e in linked if _is_documented_object(e.obj)]
    linked_data = [e for e in linked if not _is_documented_object(e.obj)]
    if linked:
        where = "the top level" if module == ROOT else f"``{module}``"
        out.append(f"Importable from {where}, documented where they are defined:\n\n")
    if linked_objects:
        out.append(".. currentmodule:: None\n\n.. autosummary::\n   :nosignatures:\n\n")
        out.append("".join(f"   ~{e.target}\n" for e in linked_objects) + "\n")
    if linked_data:
        out.append("".join(f"* :data:`~{e.target}`\n" for e in linked_data) + "\n")
    return "".join(out)


def _page(page: ApiPage) -> str:
    """The rst of one package's page."""
    out = [_title(f"``{page.module}``"), f"\n.. automodule:: {page.module}\n\n", _block(page.module, page.entries)]
    for sub, entries in page.sections.items():
        out += ["\n", _title(f"``{sub}``", "-"), f"\n.. automodule:: {sub}\n\n", _block(sub, entries)]
    return "".join(out)


def _write(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:  # unchanged files keep Sphinx's cache valid
        path.write_text(text)


def write_api(outdir: Path) -> list[ApiPage]:
    """Writes ``outdir/index.rst``, one page per package and ``outdir/generated/<name>.rst`` stubs.

    Files from an earlier build that no page lists any more are removed.
    """
    pages = api_pages()
    outdir = Path(outdir)
    gen = outdir / "generated"
    gen.mkdir(parents=True, exist_ok=True)
    written = set()
    index = [_title("API reference"), "Every public name, by package, generated from the packages' ``__all__``.\n"]
    index += [".. toctree::", "   :maxdepth: 1", ""] + [f"   {p.module}" for p in pages]
    _write(outdir / "index.rst", "\n".join(index) + "\n")
    written.add(outdir / "index.rst")
    for page in pages:
        path = outdir / f"{page.module}.rst"
        _write(path, _page(page))
        written.add(path)
        for e in page.all_entries():
            if e.target == e.qualname and _is_documented_object(e.obj):
                stub = gen / f"{e.qualname}.rst"
                _write(stub, _stub(e))
                written.add(stub)
    for stale in [*outdir.glob("*.rst"), *gen.glob("*.rst")]:
        if stale not in written:
            stale.unlink()
    return pages

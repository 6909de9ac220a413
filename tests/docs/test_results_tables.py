"""Every results table's numbers are those of the files it cites, to the rounding it shows.

The convention: a results table in ``README.md``, ``benchmarks/results/*/README.md``,
``benchmarks/results/*/FINDINGS.md`` or ``docs/*.md`` is preceded by an HTML comment (invisible
once rendered) holding a YAML mapping that says where each number comes from::

    <!-- results-table
    sources: {runs: report/runs.csv, paper: ../../paper_results.csv}   # alias -> file, relative to the page
    where: {runs: {o_max: 10}}                                        # filters every part of a source (optional)
    columns:                                                          # header -> cell spec, for every row
      "ours: return": mean_std runs.final_return
      "paper: score": value paper.score table=2|4
    rows:                                                             # one per table row, in order
      - {runs: {algorithm: lazy_bpql}, paper: {algorithm: Lazy-BPQL}}
      - {runs: {algorithm: sac_normal}, cells: {"paper: score": none}}  # a row's own cell specs win
    -->

A long mapping can live in a YAML file of its own, named relative to the page:
``<!-- results-table spec: benchmarks/results/readme_table.yaml -->`` (its sources stay relative to
the page).

A source is a file or a glob: CSV files give a row per line, JSON files a row per file, each row
with its file's ``path`` relative to the page. A cell spec is ``;``-separated parts, each
``stat alias.field [alias.field] [filter ...] [xSCALE]``. The matching rows of a source are those
passing the table's, the row's and the part's filters (``key=a|b`` compares as text, ``key>=x``,
``key>x``, ``key<=x``, ``key<x`` as numbers); the sample is the field of every matching row, or the
elements of a list-valued field of the one matching row; ``x100`` scales the result (a fraction shown
as a percentage). Stats and the numbers each one reads from the cell, in order:

* ``mean_std``: mean and population std (ddof 0), as ``m ± s``; ``mean_sd``: mean and sample std
  (ddof 1); ``mean``, ``std``, ``min``, ``max``, ``count`` (of the sample): one number each;
  ``values``: every sample element, in file order;
* ``value``: the field's value (every matching row must agree); ``value_pm F G``: ``F ± G`` of the
  one matching row;
* ``delta A.F B.G``: mean of A's sample minus mean of B's; ``delta_pct A.F B.G``: the same as a
  percentage of A's mean;
* ``skip``: one number that is a setting, not a result (a budget, a bound, a table's number).

A column is named by its header or, where headers repeat, by its 0-based index. A cell spec
``none`` says the cell holds no number (``–``, a remark); a column the marker does not name is not
read. Every number in a cell named by a spec must be read by one of its parts, and each must match
the file to the decimals the cell shows. A marker ``<!-- results-table none: <why> -->`` says a
table has no file of numbers behind it (a table of settings). In the results pages
(``RESULTS_PAGES``) every table has a marker.
"""

from __future__ import annotations

import csv
import glob
import json
import math
import re
import shlex
import statistics
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]

#: the pages whose every table must carry a marker: the README's results and the learning results
RESULTS_PAGES = [
    "README.md",
    *(
        f"benchmarks/results/{folder}/{page}"
        for folder in (
            "inverted_pendulum_o10",
            "inverted_pendulum_o10_streams",
            "inverted_pendulum_o5_o20",
            "halfcheetah_o5_100k",
            "halfcheetah_o5_1m",
            "action_delay_inverted_pendulum_o5_a3",
            "unknown_bound_inverted_pendulum",
        )
        for page in ("README.md", "FINDINGS.md")
        if (ROOT / "benchmarks" / "results" / folder / page).exists()
    ),
]

MARKER = re.compile(r"<!--\s*results-table\b(.*?)-->", re.S)
#: a number as the pages write it: thousands commas, a Unicode or ASCII minus
NUMBER = re.compile(r"[−-]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?")
STATS = {
    "mean_std": 2,
    "mean_sd": 2,
    "mean": 1,
    "std": 1,
    "min": 1,
    "max": 1,
    "count": 1,
    "value": 1,
    "value_pm": 2,
    "delta": 1,
    "delta_pct": 1,
    "skip": 1,
    "values": None,
}


def pages() -> list[Path]:
    """Every Markdown page that may hold a results table."""
    found = [ROOT / "README.md", *sorted((ROOT / "benchmarks" / "results").glob("*/*.md"))]
    return found + sorted((ROOT / "docs").glob("*.md"))


def _numbers(text: str) -> list[tuple[float, int]]:
    """The numbers in a cell, each with the decimals it shows."""
    out = []
    for token in NUMBER.findall(text):
        token = token.replace("−", "-").replace(",", "")
        out.append((float(token), len(token.split(".")[1]) if "." in token else 0))
    return out


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def tables(text: str) -> list[dict]:
    """Every Markdown table of ``text``: its first line's index, header, rows and the marker before it
    (the YAML text, or None), found when only blank lines lie between them."""
    lines = text.split("\n")
    markers = {text[: m.end()].count("\n"): m.group(1) for m in MARKER.finditer(text)}
    found, i = [], 0
    while i < len(lines):
        if lines[i].strip().startswith("|") and i + 1 < len(lines) and re.match(r"\s*\|\s*---", lines[i + 1]):
            start, j = i, i + 2
            while j < len(lines) and lines[j].strip().startswith("|"):
                j += 1
            k = start - 1
            while k >= 0 and not lines[k].strip():
                k -= 1
            found.append(
                {
                    "line": start + 1,
                    "header": _cells(lines[start]),
                    "rows": [_cells(r) for r in lines[start + 2 : j]],
                    "marker": markers.get(k),
                }
            )
            i = j
        else:
            i += 1
    return found


def _load(page: Path, spec: str) -> list[dict]:
    """The rows of a source: every line of every matching CSV file, or every matching JSON file as one
    row; each row with its file's ``path`` relative to the page."""
    paths = sorted(glob.glob(str(page.parent / spec)))
    if not paths:
        raise ValueError(f"no file matches {spec!r}")
    rows = []
    for p in paths:
        path = str(Path(p).relative_to(page.parent))
        if p.endswith(".json"):
            rows.append({**json.loads(Path(p).read_text()), "path": path})
        else:
            with open(p, newline="") as f:
                rows += [{**r, "path": path} for r in csv.DictReader(f)]
    return rows


def _as_filter(where) -> dict:
    return {
        str(k): [str(x) for x in (v if isinstance(v, list) else str(v).split("|"))] for k, v in (where or {}).items()
    }


def _matching(rows: list[dict], where: dict) -> list[dict]:
    return [r for r in rows if all(str(r.get(k, "")) in v for k, v in where.items())]


def _compare(x: float, op: str, v: float) -> bool:
    return {">=": x >= v, "<=": x <= v, ">": x > v, "<": x < v}[op]


def _sample(rows: list[dict], field: str, what: str) -> list[float]:
    if not rows:
        raise ValueError(f"{what}: no row matches")
    if len(rows) == 1 and isinstance(rows[0].get(field), list):
        return [float(x) for x in rows[0][field]]
    values = [r.get(field) for r in rows]
    if any(v in (None, "") for v in values):
        raise ValueError(f"{what}: a matching row has no {field!r}")
    return [float(v) for v in values]


def expected(part: str, sources: dict, where: dict) -> list[float]:
    """The numbers one part of a cell spec reads, from its sources."""
    tokens = shlex.split(part)
    stat, args = tokens[0], tokens[1:]
    if stat not in STATS:
        raise ValueError(f"unknown stat {stat!r} in {part!r}")
    if stat == "skip":
        return [math.nan]
    scale = 1.0
    fields, inline, bounds = [], {}, []
    for t in args:
        if t.startswith("x") and t[1:].replace(".", "").isdigit():
            scale = float(t[1:])
        elif m := re.match(r"^([\w.]+)(>=|<=|>|<|=)(.*)$", t):
            k, op, v = m.groups()
            if op == "=":
                inline[k] = v.split("|")
            else:
                bounds.append((k, op, float(v)))
        else:
            alias, _, field = t.partition(".")
            if alias not in sources:
                raise ValueError(f"unknown source {alias!r} in {part!r}")
            fields.append((alias, field))
    if not fields:
        raise ValueError(f"{part!r} names no field")

    def rows_of(alias):
        rows = _matching(sources[alias], {**where.get(alias, {}), **inline})
        return [r for r in rows if all(_compare(float(r[k]), op, v) for k, op, v in bounds)]

    alias, field = fields[0]
    rows = rows_of(alias)
    if stat == "count":
        return [float(len(rows))]
    if stat == "value_pm":
        if len(rows) != 1:
            raise ValueError(f"{part!r}: {len(rows)} rows match, one expected")
        return [float(rows[0][field]) * scale, float(rows[0][fields[1][1]]) * scale]
    sample = _sample(rows, field, part)
    if stat == "value":
        if len(set(sample)) != 1:
            raise ValueError(f"{part!r}: the matching rows disagree ({sample})")
        return [sample[0] * scale]
    if stat in ("delta", "delta_pct"):
        other = statistics.fmean(_sample(rows_of(fields[1][0]), fields[1][1], part))
        a = statistics.fmean(sample)
        return [(a - other) * scale if stat == "delta" else 100 * (a - other) / a]
    if stat == "values":
        return [v * scale for v in sample]
    if stat == "min":
        return [min(sample) * scale]
    if stat == "max":
        return [max(sample) * scale]
    m, s = statistics.fmean(sample), statistics.pstdev(sample)
    return {
        "mean_std": lambda: [m * scale, s * scale],
        "mean_sd": lambda: [m * scale, statistics.stdev(sample) * scale],  # needs two elements: an error if one
        "mean": lambda: [m * scale],
        "std": lambda: [s * scale],
    }[stat]()


def _close(shown: float, decimals: int, value: float) -> bool:
    if math.isnan(value):  # skip
        return True
    return abs(shown - value) <= 0.5 * 10.0**-decimals * (1 + 1e-9) + 1e-12


def _name(page: Path) -> str:
    return str(page.relative_to(ROOT)) if page.is_relative_to(ROOT) else str(page)


def check_table(page: Path, table: dict) -> list[str]:
    """The mismatches between one marked table and its files, each naming the page, line, row and column."""
    spec = yaml.safe_load(table["marker"]) or {}
    if set(spec) == {"spec"}:  # the mapping kept in a file of its own (relative to the page)
        spec = yaml.safe_load((page.parent / spec["spec"]).read_text()) or {}
    where_all = {a: _as_filter(w) for a, w in (spec.get("where") or {}).items()}
    sources = {alias: _load(page, path) for alias, path in spec["sources"].items()}
    rows_spec = spec.get("rows") or [{}] * len(table["rows"])
    at = f"{_name(page)}:{table['line']}"
    if len(rows_spec) != len(table["rows"]):
        return [f"{at}: the marker has {len(rows_spec)} rows, the table {len(table['rows'])}"]
    errors = []
    for r, (row_spec, cells) in enumerate(zip(rows_spec, table["rows"])):
        row_spec = dict(row_spec or {})
        cell_specs = {**(spec.get("columns") or {}), **(row_spec.pop("cells", None) or {})}
        where = {a: dict(where_all.get(a, {})) for a in sources}
        for alias, w in row_spec.items():
            where.setdefault(alias, {}).update(_as_filter(w))
        for column, cell_spec in cell_specs.items():
            if isinstance(column, int) and 0 <= column < len(table["header"]):
                index = column
            elif column in table["header"]:
                index = table["header"].index(column)
            else:
                errors.append(f"{at}: no column {column!r}")
                continue
            cell = cells[index]
            where_ = f"{at} row {r + 1} ({cells[0]}), column {table['header'][index]!r} ({index})"
            if cell_spec == "none":
                if _numbers(cell):
                    errors.append(f"{where_}: {cell!r} has a number where the marker says there is none")
                continue
            try:
                want = [v for part in str(cell_spec).split(";") for v in expected(part.strip(), sources, where)]
            except (ValueError, KeyError) as e:
                errors.append(f"{where_}: {e}")
                continue
            shown = _numbers(cell)
            if len(shown) != len(want):
                errors.append(f"{where_}: {cell!r} shows {len(shown)} numbers, its spec reads {len(want)}")
                continue
            for (value, decimals), w in zip(shown, want):
                if not _close(value, decimals, w):
                    errors.append(f"{where_}: {cell!r} shows {value}, the file gives {w!r}")
    return errors


def check_page(page: Path) -> list[str]:
    """Every mismatch in one page's marked tables."""
    errors = []
    for table in tables(page.read_text()):
        if table["marker"] is not None and not table["marker"].strip().startswith("none:"):
            errors += check_table(page, table)
    return errors


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_each_marked_table_matches_its_files(page):
    assert check_page(page) == []


@pytest.mark.parametrize("page", RESULTS_PAGES)
def test_every_results_table_names_its_files(page):
    unmarked = [t["line"] for t in tables((ROOT / page).read_text()) if t["marker"] is None]
    assert unmarked == [], f"{page}: tables at lines {unmarked} have no results-table marker"


def test_a_wrong_number_fails(tmp_path):
    """A copy of a results page with one number changed, beside its files, fails the check, naming it."""
    folder = tmp_path / "benchmarks" / "results" / "inverted_pendulum_o10"
    folder.mkdir(parents=True)
    src = ROOT / "benchmarks" / "results" / "inverted_pendulum_o10"
    (folder / "report").mkdir()
    for name in ("runs.csv",):
        (folder / "report" / name).write_text((src / "report" / name).read_text())
    (tmp_path / "benchmarks" / "paper_results.csv").write_text((ROOT / "benchmarks" / "paper_results.csv").read_text())
    text = (src / "README.md").read_text()
    page = folder / "README.md"
    page.write_text(text)
    assert check_page(page) == []
    assert "| 980.8 ± 27.2 | 936.9 ± 38 |" in text
    page.write_text(text.replace("| 980.8 ± 27.2 | 936.9 ± 38 |", "| 980.9 ± 27.2 | 936.9 ± 38 |", 1))
    errors = check_page(page)
    assert len(errors) == 1 and "980.9" in errors[0] and "ours: return" in errors[0]


def test_a_table_without_its_marker_is_found():
    text = "intro\n\n| a | b |\n| --- | --- |\n| x | 1.0 |\n\n<!-- results-table none: settings -->\n\n| c |\n| --- |\n| y |\n"
    found = tables(text)
    assert [t["marker"] is None for t in found] == [True, False]


@pytest.mark.parametrize(
    "cell, numbers",
    [("980.8 ± 27.2", [(980.8, 1), (27.2, 1)]), ("−223.4, 17,524", [(-223.4, 1), (17524.0, 0)]), ("–", [])],
)
def test_numbers_are_read_as_shown(cell, numbers):
    assert _numbers(cell) == numbers

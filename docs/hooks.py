"""mkdocs hook: result figures on the docs pages come from a study's result files, never typed by hand.

A page writes ``{{ result("summary", "residual_peak_tip1_m", run="method-tf005.0000-nominal-paper",
scale=1e3, digits=3) }}`` for one number (the row of ``summary.csv`` whose columns equal the keyword
filters, the column scaled and rounded), or ``{{ result_table("summary", ["run", "final_error_rad"],
scenario="nominal") }}`` for a Markdown table of the matching rows, or ``{{ study_reference() }}`` for the
study-file reference generated from the schema (what ``flexopt schema`` prints).

The results are those of ``studies/quick.toml`` in ``FLEXOPT_DOCS_RESULTS`` (a results directory) when it is
set (the docs test sets it to the results of its own run); else in ``.cache/docs-results/quick``, where the
build runs the study when its files are missing (once; the point cache makes a re-run a few seconds).
A macro that names a missing table, column or row, or matches more than one row for a number, stops the
build with the page's name: a quoted figure can disagree with its study's files only by not building.
"""

from __future__ import annotations

import ast
import math
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "quick.toml"
DEFAULT_RESULTS = ROOT / ".cache" / "docs-results" / "quick"
MACRO = re.compile(r"\{\{\s*(result|result_table|study_reference|results_columns)\((.*?)\)\s*\}\}", re.S)

_tables: dict = {}


class MacroError(Exception):
    """A macro that cannot be filled from the result files."""


def results_dir() -> Path:
    """The results directory the figures are read from (running the quick study when it has no results)."""
    env = os.environ.get("FLEXOPT_DOCS_RESULTS")
    if env:
        return Path(env)
    if not (DEFAULT_RESULTS / "summary.csv").is_file():
        from flexopt.studies import load_study, run_study

        run_study(load_study(STUDY), DEFAULT_RESULTS)
    return DEFAULT_RESULTS


def _table(name: str):
    import pandas as pd

    if name not in _tables:
        path = results_dir() / f"{name}.csv"
        if not path.is_file():
            raise MacroError(f"no result file {path}")
        _tables[name] = pd.read_csv(path)
    return _tables[name]


def _rows(table: str, filters: dict):
    df = _table(table)
    for key, want in filters.items():
        if key not in df.columns:
            raise MacroError(f"{table}.csv has no column {key!r}")
        df = df[df[key] == want]
    return df


def _format(value, digits: int | None, scale: float) -> str:
    if isinstance(value, str):
        return value
    x = float(value) * scale
    if not math.isfinite(x):
        return str(x)
    if digits is None:
        return f"{x:.4g}"
    return f"{x:.{digits}f}" if abs(x) >= 10 ** (-digits) or x == 0 else f"{x:.{digits}e}"


def result(table: str, column: str, *, scale: float = 1.0, digits: int | None = None, page: str = "",
           **filters) -> str:
    """One number: ``column`` of the single row of ``table``.csv matching ``filters``."""
    df = _rows(table, filters)
    if column not in df.columns:
        raise MacroError(f"{table}.csv has no column {column!r}")
    if len(df) != 1:
        raise MacroError(f"{table}.csv: {len(df)} rows match {filters} (a quoted number needs exactly one)")
    value = df[column].iloc[0]
    return _format(value, digits, scale)


def result_table(table: str, columns: list[str], *, scale: dict | None = None, digits: int = 4, page: str = "",
                 **filters) -> str:
    """A Markdown table: ``columns`` of the rows of ``table``.csv matching ``filters`` (in file order)."""
    df = _rows(table, filters)
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise MacroError(f"{table}.csv has no column(s) {missing}")
    if df.empty:
        raise MacroError(f"{table}.csv: no row matches {filters}")
    scale = scale or {}
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for _, row in df.iterrows():
        cells = []
        for c in columns:
            v = row[c]
            if isinstance(v, str) or (isinstance(v, float) and math.isnan(v)):
                cells.append("" if not isinstance(v, str) else v)
            else:
                cells.append(_format(v, digits, scale.get(c, 1.0)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def study_reference() -> str:
    """The study-file reference generated from the schema (``flexopt schema``)."""
    from flexopt.studies.reference import study_reference as reference

    return reference()


def results_columns() -> str:
    """Every column of the quick study's result files, with its unit and meaning
    (:mod:`flexopt.studies.columns`); an undocumented column stops the build."""
    import pandas as pd
    import pyarrow.parquet as pq

    from flexopt.studies.columns import column_doc, column_unit

    root = results_dir()
    files = sorted(root.glob("*.csv")) + sorted(root.glob("*.parquet"))
    lines: list[str] = []
    missing = []
    for path in files:
        cols = pq.read_schema(path).names if path.suffix == ".parquet" else list(pd.read_csv(path, nrows=0).columns)
        cols = [c for c in cols if not c.startswith("__")]
        lines += ["", f"### `{path.name}`", "", "| column | unit | meaning |", "|---|---|---|"]
        for c in cols:
            doc = column_doc(c)
            if doc is None:
                missing.append(f"{path.name}:{c}")
                continue
            lines.append(f"| `{c}` | {column_unit(c)} | {doc.description.replace('|', chr(92) + '|')} |")
    if missing:
        raise MacroError(f"columns without an entry in flexopt.studies.columns.COLUMN_DOCS: {', '.join(missing)}")
    return "\n".join(lines).strip()


def _call(name: str, args_text: str, page: str) -> str:
    call = ast.parse(f"f({args_text})", mode="eval").body
    assert isinstance(call, ast.Call)
    args = [ast.literal_eval(a) for a in call.args]
    kwargs = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
    if name == "study_reference":
        return study_reference()
    if name == "results_columns":
        return results_columns()
    fn = result if name == "result" else result_table
    return fn(*args, page=page, **kwargs)


def on_page_markdown(markdown: str, page, config, files) -> str:
    """Fill the page's macros (mkdocs event)."""
    where = page.file.src_uri

    def fill(m: re.Match) -> str:
        try:
            return _call(m.group(1), m.group(2), where)
        except (MacroError, ValueError, SyntaxError, TypeError) as exc:
            raise MacroError(f"{where}: {m.group(0)!r}: {exc}") from None

    return MACRO.sub(fill, markdown)

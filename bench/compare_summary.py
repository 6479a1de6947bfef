"""Compare two summary.csv files numerically, row by row on the runs common to both.

    python bench/compare_summary.py OLD/summary.csv NEW/summary.csv [--rtol 1e-9]

Rows are matched on ``run``.  Every column present in both files whose values
are numbers (or booleans) is compared with ``|a - b| <= rtol * max(|a|, |b|)``
(both missing counts as equal); timing columns (``*seconds*``) are left out.
``--rename OLD=NEW`` maps a renamed column.  Text columns are compared for
equality and their differences listed (informative, they do not fail the
check).  New rows and new columns are listed.  Exit code 1 when a numeric value
differs; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
import pandas as pd

TIMING = ("seconds",)


def _num(v):
    if isinstance(v, (bool, np.bool_)):
        return float(v)
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x


def compare(old: pd.DataFrame, new: pd.DataFrame, rtol: float) -> dict:
    old, new = old.set_index("run"), new.set_index("run")
    rows = [r for r in old.index if r in new.index]
    cols = [c for c in old.columns if c in new.columns and not any(t in c for t in TIMING)]
    numeric, text, bad, worst = [], [], [], 0.0
    for c in cols:
        a, b = old.loc[rows, c], new.loc[rows, c]
        is_num = all((_num(x) is not None) or pd.isna(x) for x in list(a) + list(b))
        (numeric if is_num else text).append(c)
    for c in numeric:
        for r in rows:
            x, y = _num(old.at[r, c]), _num(new.at[r, c])
            xn, yn = x is None or math.isnan(x), y is None or math.isnan(y)
            if xn and yn:
                continue
            if xn != yn:
                bad.append((r, c, old.at[r, c], new.at[r, c], math.inf))
                continue
            scale = max(abs(x), abs(y))
            rel = 0.0 if scale == 0 else abs(x - y) / scale
            worst = max(worst, rel)
            if rel > rtol:
                bad.append((r, c, x, y, rel))
    text_diff = [(r, c, old.at[r, c], new.at[r, c]) for c in text for r in rows
                 if not (pd.isna(old.at[r, c]) and pd.isna(new.at[r, c])) and str(old.at[r, c]) != str(new.at[r, c])]
    return {"rows_old": len(old), "rows_new": len(new), "rows_common": len(rows),
            "new_rows": [r for r in new.index if r not in old.index],
            "new_columns": [c for c in new.columns if c not in old.columns],
            "dropped_columns": [c for c in old.columns if c not in new.columns],
            "numeric_columns": numeric, "text_columns": text, "violations": bad, "text_differences": text_diff,
            "max_rel_diff": worst, "rtol": rtol}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--rtol", type=float, default=1e-9)
    ap.add_argument("--rename", action="append", default=[], help="OLD=NEW column name")
    args = ap.parse_args(argv)
    old, new = pd.read_csv(args.old), pd.read_csv(args.new)
    old = old.rename(columns=dict(r.split("=", 1) for r in args.rename))
    rep = compare(old, new, args.rtol)
    print(f"rows: {rep['rows_old']} old, {rep['rows_new']} new, {rep['rows_common']} common")
    print(f"new rows ({len(rep['new_rows'])}): {', '.join(rep['new_rows']) or '-'}")
    print(f"new columns: {', '.join(rep['new_columns']) or '-'}; "
          f"dropped columns: {', '.join(rep['dropped_columns']) or '-'}")
    print(f"numeric columns compared ({len(rep['numeric_columns'])}, timing excluded): "
          f"{', '.join(rep['numeric_columns'])}")
    print(f"max relative difference: {rep['max_rel_diff']:.3g} (tolerance {args.rtol:g})")
    for r, c, x, y, rel in rep["violations"]:
        print(f"  DIFFERS {r} {c}: {x!r} -> {y!r} (rel {rel:.3g})")
    print(f"text columns ({len(rep['text_columns'])}): {', '.join(rep['text_columns'])}; "
          f"{len(rep['text_differences'])} cells differ")
    for r, c, x, y in rep["text_differences"]:
        print(f"  text {r} {c}: {x!r} -> {y!r}")
    ok = not rep["violations"]
    print(json.dumps({"bench": "compare_summary", "rows_common": rep["rows_common"], "new_rows": len(rep["new_rows"]),
                      "numeric_columns": len(rep["numeric_columns"]), "max_rel_diff": rep["max_rel_diff"],
                      "violations": len(rep["violations"]), "text_differences": len(rep["text_differences"]),
                      "rtol": args.rtol, "equal": ok}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Compare the result tables of two runs of a study numerically (issue 21: behaviour and numbers unchanged).

    python bench/compare_results.py OLD_DIR NEW_DIR [--rtol 1e-9] [--tables summary sweep robustness remedies]

Each table present in ``OLD_DIR`` is matched with the same file in ``NEW_DIR``: rows by their key columns
(``summary``: run; ``sweep``: series, t_f; ``robustness``: planner, t_f, analysis, parameter;
``remedies``: t_f, remedy, controller; ...: :data:`KEYS`, then the order among equal keys), every numeric column present in both compared with
``|a - b| <= rtol * max(|a|, |b|)`` by :func:`compare_summary.compare` (timing columns left out, both
missing counts as equal).  Exit code 1 when a numeric value differs or a table lost rows; the last line
is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_summary import compare

KEYS = {"summary": ["run"], "sweep": ["series", "tf_s"], "robustness": ["planner", "tf_s", "analysis", "parameter"],
        "remedies": ["tf_s", "remedy", "controller"], "plans": ["planner", "m", "variant", "tf_s"],
        "crosschecks": ["planner", "tf_s"], "sensitivity": ["planner", "tf_s", "parameter"],
        "sensitivity_map": ["planner", "tf_s"], "mintime": ["planner", "tf_s"], "adapt": ["tf", "iteration"]}


def keyed(df: pd.DataFrame, cols: list[str]) -> pd.DataFrame:
    """``df`` with a ``run`` column naming each row by its key columns (and its rank among equal keys)."""
    if cols == ["run"]:
        return df
    key = df[[c for c in cols if c in df.columns]].apply(lambda r: "|".join(map(str, r)), axis=1)
    return df.assign(run=key + "#" + key.groupby(key).cumcount().astype(str))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-9)
    ap.add_argument("--tables", nargs="*", default=list(KEYS))  # those missing in OLD_DIR are skipped
    args = ap.parse_args(argv)
    out, ok = {}, True
    for name in args.tables:
        a, b = args.old / f"{name}.csv", args.new / f"{name}.csv"
        if not a.exists():
            continue
        if not b.exists():
            out[name], ok = {"missing": True}, False
            continue
        rep = compare(keyed(pd.read_csv(a), KEYS[name]), keyed(pd.read_csv(b), KEYS[name]), args.rtol)
        good = not rep["violations"] and rep["rows_common"] == rep["rows_old"] == rep["rows_new"]
        ok &= good
        out[name] = {"rows": rep["rows_common"], "numeric_columns": len(rep["numeric_columns"]),
                     "max_rel_diff": rep["max_rel_diff"], "violations": len(rep["violations"]),
                     "text_differences": len(rep["text_differences"]), "dropped_columns": rep["dropped_columns"],
                     "new_columns": rep["new_columns"], "equal": good}
        print(f"{name}: {rep['rows_common']} rows ({rep['rows_old']} old, {rep['rows_new']} new), "
              f"{len(rep['numeric_columns'])} numeric columns, max rel diff {rep['max_rel_diff']:.3g}, "
              f"{len(rep['violations'])} violations, text cells differing: {len(rep['text_differences'])}")
        for r, c, x, y, rel in rep["violations"][:20]:
            print(f"  DIFFERS {r} {c}: {x!r} -> {y!r} (rel {rel:.3g})")
        for r, c, x, y in rep["text_differences"][:10]:
            print(f"  text {r} {c}: {x!r} -> {y!r}")
        if rep["dropped_columns"] or rep["new_columns"]:
            print(f"  dropped columns: {rep['dropped_columns']}; new columns: {rep['new_columns']}")
    print(json.dumps({"bench": "compare_results", "rtol": args.rtol, "tables": out, "equal": ok}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Write the tables the docs quote from the benchmarks' result files (bench/results/*.json), between markers.

    python scripts/bench_tables.py            # rewrite the tables in place
    python scripts/bench_tables.py --check    # exit 1 when a document's table differs from its result file

A table is the text between ``<!-- table:NAME -->`` and ``<!-- /table:NAME -->`` in a document; NAME selects a
renderer below, which reads one result file.  No figure in those tables is typed by hand.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"


def _mm(v) -> str:
    """A figure, or a dash when there is none."""
    return "—" if v is None else f"{v:.3g}"


def testbed_remedy(res: dict) -> str:
    """The remedy's figures per t_f (testbed_bench.json) against the targets."""
    tg = res["targets"]
    lines = ["| figure | " + " | ".join(f"t_f = {k} s" for k in res["testbed_disturbed_mm"]) + " | target |",
             "|---|" + "---|" * (len(res["testbed_disturbed_mm"]) + 1)]
    for key, label, unit in (("testbed_disturbed_mm", "testbed loop, disturbed plant", "mm"),
                             ("testbed_nominal_mm", "testbed loop, nominal plant", "mm"),
                             ("testbed_mc_p90_mm", f"testbed loop, Monte Carlo p90 ({res['mc_adapt_plants']} plants)",
                              "mm"),
                             ("ideal_disturbed_mm", "ideal loop, disturbed plant", "mm"),
                             ("joint_error_rad", "joint error at t_f + 2 s, disturbed", "rad"),
                             ("peak_u_ratio", "peak torque / the method's, nominal", "")):
        vals = " | ".join(_mm(res[key][k]) for k in res[key])
        name = f"{label} ({unit})" if unit else label
        lines.append(f"| {name} | {vals} | ≤ {tg[key]:g} |")
    rp = res["runs_per_s_per_core"]
    lines.append(f"| closed-loop runs per second per core: ideal / testbed | {rp['ideal']:.1f} / {rp['testbed']:.1f} "
                 f"(x{res['speed_ratio']:.2f}) |" + " |" * (len(res["testbed_disturbed_mm"]) - 1)
                 + f" ≤ x{tg['speed_ratio']:g} |")
    return "\n".join(lines)


ROW_LABELS = {"paper_gains": "paper's gains", "designed_gains": "designed PD (ideal-loop design)",
              "strain_rate": "strain-rate, designed", "lqg": "tracking LQG", "robust_lqg": "robust plan + LQG",
              "robust_strain_rate": "robust plan + strain-rate"}


def testbed_rows(res: dict) -> str:
    """Every controller on the testbed loop (method's plan unless said), per t_f."""
    lines = ["| t_f | controller (testbed loop) | nominal (mm) | disturbed (mm) | MC p90 (mm) | joints (rad) "
             "| peak u / method's | loop radius |", "|---|---|---|---|---|---|---|---|"]
    for tf, rows in res["rows"].items():
        for name, label in ROW_LABELS.items():
            r = rows.get(name)
            if r is None:
                continue
            rho = r.get("spectral_radius")
            lines.append(f"| {tf} s | {label} | {_mm(r['nominal_mm'])} | {_mm(r['disturbed_mm'])} | "
                         f"{_mm(r['mc_p90_mm'])} | {r['joint_error_rad']:.2g} | {r['peak_u_ratio']:.2f} | "
                         f"{'—' if rho is None else f'{rho:.6f}'} |")
    return "\n".join(lines)


TABLES = {"testbed-remedy": ("testbed_bench.json", testbed_remedy),
          "testbed-rows": ("testbed_bench.json", testbed_rows)}
DOCS = ("docs/testbed.md",)


def render(text: str) -> str:
    """``text`` with every marked table rendered afresh from its result file."""
    def sub(m: re.Match) -> str:
        """One table."""
        name = m.group(1)
        fname, fn = TABLES[name]
        res = json.loads((RESULTS / fname).read_text())
        return f"<!-- table:{name} -->\n{fn(res)}\n<!-- /table:{name} -->"

    return re.sub(r"<!-- table:([\w-]+) -->.*?<!-- /table:\1 -->", sub, text, flags=re.S)


def main() -> int:
    """Rewrite (or ``--check``) every marked table of :data:`DOCS`."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    bad = []
    for rel in DOCS:
        path = ROOT / rel
        old = path.read_text()
        new = render(old)
        if new != old:
            if args.check:
                bad.append(rel)
            else:
                path.write_text(new)
    if bad:
        print("tables out of date (run python scripts/bench_tables.py): " + ", ".join(bad), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

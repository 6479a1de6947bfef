"""The README's figure, drawn from the result files of studies/quick.toml (never by hand).

    python scripts/readme_figure.py [RESULTS_DIR]

RESULTS_DIR defaults to reports/quick (``flexopt run studies/quick.toml`` writes it); the figure is written to
docs/assets/tip-deflection.png: the tip deflection of link 2 under the method and under the rigid computed
torque, on the nominal plant with the paper's gains.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "assets" / "tip-deflection.png"
RUNS = {"method-tf005.0000-nominal-paper": "quintic + backward recursion (the method)",
        "rigid-tf005.0000-nominal-paper": "rigid computed torque"}


def main(results: Path) -> Path:
    """Draw the figure from ``results`` and write it to :data:`OUT`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flexopt.studies import load_results

    ts = load_results(results).timeseries
    fig, ax = plt.subplots(figsize=(7.0, 2.6), dpi=110)
    for run, label in RUNS.items():
        d = ts[(ts["run"] == run) & (ts["variable"] == "tip") & (ts["index"] == 2)]
        if d.empty:
            raise SystemExit(f"{results}: no tip time series of run {run!r}")
        ax.plot(d["t"], d["value"] * 1e3, label=label, lw=1.2)
    tf = float(d["tf_s"].iloc[0])
    ax.axvline(tf, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("t [s]  (t_f dashed)")
    ax.set_ylabel("tip 2 deflection [mm]")
    ax.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT)
    return OUT


if __name__ == "__main__":
    print(main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "reports" / "quick"))

"""The report page of ``flexopt identify``: measured against simulated signals, residuals, the estimates with
their 95 % intervals and the fit's reduced chi^2 (one self-contained HTML file, the figure embedded as PNG).

It reads an :class:`~flexopt.studies.identify.IdentifiedRun` (the record, the identified plant's replay of
its torques, the estimates); it computes nothing.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

__all__ = ["identification_figure", "identification_page", "write_identification_page"]


def identification_figure(run) -> bytes:
    """PNG: per joint, the measured and simulated angle (deg) and tip deflection (mm), and their residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = run.theta_meas.shape[1]
    fig, axes = plt.subplots(4, n, figsize=(5.0 * n, 9.0), sharex=True, squeeze=False)
    t = run.t
    for j in range(n):
        ax = axes[0, j]
        ax.plot(t, run.theta_meas[:, j], lw=1.0, label="measured")
        ax.plot(t, run.theta_sim[:, j], lw=1.0, ls="--", label="identified plant")
        ax.set_ylabel(f"theta_{j + 1} [rad]")
        ax.legend(loc="best", fontsize=8)
        axes[1, j].plot(t, 1e6 * (run.theta_meas[:, j] - run.theta_sim[:, j]), lw=0.6)
        axes[1, j].set_ylabel(f"theta_{j + 1} residual [urad]")
        axes[2, j].plot(t, 1e3 * run.tip_meas[:, j], lw=0.6, label="strain gauge")
        axes[2, j].plot(t, 1e3 * run.tip_sim[:, j], lw=1.0, ls="--", label="identified plant")
        axes[2, j].set_ylabel(f"w_{j + 1}(L) [mm]")
        axes[2, j].legend(loc="best", fontsize=8)
        axes[3, j].plot(t, 1e3 * (run.tip_meas[:, j] - run.tip_sim[:, j]), lw=0.6)
        axes[3, j].set_ylabel(f"w_{j + 1} residual [mm]")
        axes[3, j].set_xlabel("t [s]")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def identification_page(run, fragment_name: str = "identified.toml") -> str:
    """The HTML text of the page."""
    r, rec = run.result, run.recorded
    rows = "".join(f"<tr><td>{html.escape(e.name)}</td><td>{_fmt(e.value)}</td><td>&plusmn; {_fmt(e.ci95)}</td>"
                   f"<td>{_fmt(e.value - e.ci95)} .. {_fmt(e.value + e.ci95)}</td><td>{_fmt(e.std)}</td>"
                   f"<td>{html.escape(e.unit)}</td></tr>" for e in run.estimates)
    rms = "".join(f"<tr><td>joint / link {j + 1}</td><td>{_fmt(r.rms_theta[j])}</td><td>{_fmt(r.rms_tip[j])}</td>"
                  "</tr>" for j in range(r.rms_theta.size))
    dropped = ", ".join(f"{k}: {len(v)}" for k, v in rec.dropped.items())
    png = base64.b64encode(identification_figure(run)).decode()
    esc = html.escape
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>flexopt identify: {esc(run.study.name)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:3px 8px;text-align:right}}td:first-child{{text-align:left}}</style></head>
<body>
<h1>Identified plant: {esc(run.study.name)}</h1>
<p>Record <code>{esc(rec.source)}</code>: {rec.record.n_samples} samples every {rec.record.sample_period:g} s
(reference sha256 <code>{esc(rec.reference.sha256)}</code>); largest stamp offset {rec.max_jitter:.3g} sample periods;
dropped samples (interpolated) {esc(dropped)}.</p>
<p>Fit: <b>{esc(r.status)}</b> ({esc(r.message)}); reduced &chi;&sup2; = {_fmt(r.reduced_chi2)} over {r.n_residuals}
residuals (1 when the declared sensor noise explains them); {r.n_simulations} open-loop replays, {r.seconds:.2f} s.
Written to <code>{esc(fragment_name)}</code>: include it with <code>[arm] from = "{esc(fragment_name)}"</code>.</p>
<h2 id="estimates">Estimates and 95 % intervals</h2>
<table><tr><th>parameter</th><th>value</th><th>95 % half-width</th><th>interval</th><th>std</th><th>unit</th></tr>
{rows}</table>
<h2 id="residuals">Residuals (RMS)</h2>
<table><tr><th></th><th>angle [rad]</th><th>tip [m]</th></tr>{rms}</table>
<h2 id="signals">Measured against simulated</h2>
<img alt="measured and simulated signals, residuals" src="data:image/png;base64,{png}">
</body></html>
"""


def write_identification_page(run, path, fragment_name: str = "identified.toml") -> Path:
    """Write :func:`identification_page` atomically."""
    from ..studies.results import atomic_write_text

    return atomic_write_text(Path(path), identification_page(run, fragment_name))

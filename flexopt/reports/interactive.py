"""Interactive figures for the HTML report: each matplotlib report figure translated into a Plotly figure.

The report draws every figure once, with matplotlib (:mod:`~flexopt.reports.figures` and the other figure
modules); :func:`plotly_figure` reads the drawn artists back -- lines (with their colours, line styles,
markers and legend labels), horizontal and vertical reference lines and bands, bars, step histograms,
colour maps (``pcolormesh``) with their contours, text marks, log scales, axis labels, limits and titles --
and writes the same figure as Plotly JSON (``{"data": [...], "layout": {...}}``).  So the static PDF figure
and the interactive HTML figure cannot disagree: one drawing, one style (:mod:`~flexopt.reports.style`),
two renderings.  Arrays travel as Plotly's typed arrays (``{"dtype": "f4", "bdata": base64}``), 4 bytes a
number.

:func:`plotly_js` is the plotly.js bundle of the installed ``plotly`` package, embedded once in the HTML so
that the file works offline; None when the package is not installed (the HTML then shows the static images).
"""

from __future__ import annotations

import base64
import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import to_hex, to_rgba
from matplotlib.figure import Figure

from .style import DASH_NAMES

__all__ = ["plotly_figure", "plotly_json", "plotly_js", "plot_height", "PLOTLY_MISSING"]

#: why the HTML falls back to static images (a status value, shown by the report and the CLI)
PLOTLY_MISSING = "plotly_missing"
_PX_PER_INCH = 96
_GAP = 0.07  # fraction of the figure between panels


@lru_cache(maxsize=1)
def plotly_js() -> str | None:
    """The minified plotly.js of the installed ``plotly`` Python package (None when not installed)."""
    import importlib.util

    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(list(spec.submodule_search_locations)[0]) / "package_data" / "plotly.min.js"
    return path.read_text("utf-8") if path.is_file() else None


def _arr(values) -> dict | list:
    """A numeric array as a Plotly typed array (float32, base64); NaN and inf become gaps."""
    a = np.asarray(values, dtype=float).ravel()
    a = np.where(np.isfinite(a), a, np.nan).astype("<f4")
    return {"dtype": "f4", "bdata": base64.b64encode(a.tobytes()).decode("ascii")}


def _color(c) -> str:
    r, g, b, a = to_rgba(c)
    return to_hex((r, g, b)) if a >= 0.999 else f"rgba({int(255 * r)},{int(255 * g)},{int(255 * b)},{a:.2f})"


def _alpha_color(artist, c) -> str:
    alpha = artist.get_alpha()
    r, g, b, a = to_rgba(c)
    return _color((r, g, b, a * (1.0 if alpha is None else alpha)))


def _is_main(ax: Axes) -> bool:
    return ax.get_label() != "<colorbar>" and ax.get_subplotspec() is not None


def _domains(ax: Axes) -> tuple[list[float], list[float]]:
    """The panel's (x, y) domain in the figure from its grid cell (row 0 on top)."""
    ss = ax.get_subplotspec()
    nrows, ncols = ss.get_gridspec().get_geometry()
    r, c = ss.rowspan, ss.colspan
    w, h = 1.0 / ncols, 1.0 / nrows
    gx, gy = (_GAP if ncols > 1 else 0.0), (_GAP * 1.3 if nrows > 1 else 0.0)
    x = [c.start * w + gx / 2 if c.start else 0.0, c.stop * w - gx / 2 if c.stop < ncols else 1.0]
    y = [1.0 - r.stop * h + gy / 2 if r.stop < nrows else 0.0, 1.0 - r.start * h - gy / 2 if r.start else 1.0]
    return x, y


def _range(lims, log: bool) -> list[float] | None:
    lo, hi = (float(v) for v in lims)
    if log:
        if lo <= 0 or hi <= 0:
            return None
        lo, hi = math.log10(lo), math.log10(hi)
    return [lo, hi] if math.isfinite(lo) and math.isfinite(hi) else None


class _Builder:
    def __init__(self, fig: Figure):
        self.fig = fig
        self.data: list[dict] = []
        self.shapes: list[dict] = []
        self.annotations: list[dict] = []
        self.layout: dict = {}
        self.legend_seen: set[str] = set()

    def _legend(self, label: str | None) -> dict:
        if not label or label.startswith("_"):
            return {"showlegend": False, "hoverinfo": "x+y"}
        first = label not in self.legend_seen
        self.legend_seen.add(label)
        return {"name": label, "legendgroup": label, "showlegend": first}

    def axes(self, ax: Axes, i: int) -> None:
        xa, ya = ("x", "y") if i == 1 else (f"x{i}", f"y{i}")
        xdom, ydom = _domains(ax)
        xlog, ylog = ax.get_xscale() == "log", ax.get_yscale() == "log"
        xkey, ykey = ("xaxis", "yaxis") if i == 1 else (f"xaxis{i}", f"yaxis{i}")
        self.layout[xkey] = {"domain": xdom, "anchor": ya, "type": "log" if xlog else "linear",
                             "title": {"text": ax.get_xlabel(), "font": {"size": 11}}, "showgrid": True,
                             "zeroline": False, "range": _range(ax.get_xlim(), xlog)}
        self.layout[ykey] = {"domain": ydom, "anchor": xa, "type": "log" if ylog else "linear",
                             "title": {"text": ax.get_ylabel(), "font": {"size": 11}}, "showgrid": True,
                             "zeroline": False, "range": _range(ax.get_ylim(), ylog), "exponentformat": "power"}
        if ax.get_title():
            self.annotations.append({"text": f"<b>{ax.get_title()}</b>", "xref": "paper", "yref": "paper",
                                     "x": sum(xdom) / 2, "y": ydom[1], "yanchor": "bottom", "showarrow": False,
                                     "font": {"size": 11}})
        xaxis_tr, yaxis_tr = ax.get_xaxis_transform(), ax.get_yaxis_transform()
        for line in ax.get_lines():
            self.line(line, xa, ya, xaxis_tr, yaxis_tr)
        in_containers = set()
        for cont in ax.containers:
            patches = [p for p in getattr(cont, "patches", []) if p is not None]
            in_containers.update(id(p) for p in patches)
            if patches:
                self.bars(cont, patches, xa, ya)
        for patch in ax.patches:
            if id(patch) not in in_containers:
                self.patch(patch, xa, ya, xaxis_tr, yaxis_tr)
        for coll in ax.collections:
            self.collection(coll, xa, ya)
        for text in ax.texts:
            tr = text.get_transform()
            x, y = text.get_position()
            self.annotations.append({"text": text.get_text(), "x": x, "y": y, "xref": xa,
                                     "yref": f"{ya} domain" if tr is xaxis_tr else ya, "showarrow": False,
                                     "font": {"size": 9, "color": _color(text.get_color())}, "textangle":
                                     -text.get_rotation() if text.get_rotation() else 0})

    def line(self, line, xa, ya, xaxis_tr, yaxis_tr) -> None:
        x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
        color = _alpha_color(line, line.get_color())
        dash = DASH_NAMES.get(line.get_linestyle(), "solid")
        width = max(0.5, 1.3 * float(line.get_linewidth()))
        tr = line.get_transform()
        if tr is xaxis_tr or tr is yaxis_tr:  # axvline / axhline: a reference line across the panel
            vertical = tr is xaxis_tr
            v = float(x[0] if vertical else y[0])
            shape = {"type": "line", "xref": xa if vertical else f"{xa} domain",
                     "yref": f"{ya} domain" if vertical else ya, "line": {"color": color, "dash": dash, "width": width},
                     "x0": v if vertical else 0, "x1": v if vertical else 1, "y0": 0 if vertical else v,
                     "y1": 1 if vertical else v}
            label = line.get_label()
            if label and not label.startswith("_") and label not in self.legend_seen:
                self.legend_seen.add(label)
                shape.update(showlegend=True, name=label)
            self.shapes.append(shape)
            return
        marker = line.get_marker()
        has_line = line.get_linestyle() not in ("None", "none", "", " ")
        has_marker = marker not in (None, "None", "none", "", " ")
        mode = "+".join(m for m, on in (("lines", has_line), ("markers", has_marker)) if on) or "lines"
        trace = {"type": "scatter", "mode": mode, "x": _arr(x), "y": _arr(y), "xaxis": xa, "yaxis": ya,
                 **self._legend(line.get_label())}
        if has_line:
            trace["line"] = {"color": color, "dash": dash, "width": width}
            if str(line.get_drawstyle()).startswith("steps"):
                trace["line"]["shape"] = {"steps-post": "hv", "steps-pre": "vh", "steps-mid": "hvh"}.get(
                    line.get_drawstyle(), "hv")
        if has_marker:
            trace["marker"] = {"color": color, "size": max(3.0, 1.5 * float(line.get_markersize())),
                               "symbol": {"x": "x", "+": "cross", "s": "square", "^": "triangle-up"}.get(marker,
                                                                                                        "circle")}
        self.data.append(trace)

    def bars(self, cont, patches, xa, ya) -> None:
        x = [p.get_x() + p.get_width() / 2 for p in patches]
        h = [p.get_height() for p in patches]
        color = _alpha_color(patches[0], patches[0].get_facecolor())
        self.data.append({"type": "bar", "x": _arr(x), "y": _arr(h), "width": _arr([p.get_width() for p in patches]),
                          "marker": {"color": color}, "xaxis": xa, "yaxis": ya, **self._legend(cont.get_label())})

    def patch(self, patch, xa, ya, xaxis_tr, yaxis_tr) -> None:
        tr = patch.get_transform()
        fill = patch.get_fill()
        if tr is yaxis_tr or tr is xaxis_tr:  # axhspan / axvspan: a band across the panel
            ext = patch.get_path().get_extents(patch.get_patch_transform())
            horizontal = tr is yaxis_tr
            self.shapes.append({"type": "rect", "xref": f"{xa} domain" if horizontal else xa,
                                "yref": ya if horizontal else f"{ya} domain", "layer": "below", "line": {"width": 0},
                                "fillcolor": _alpha_color(patch, patch.get_facecolor()),
                                "x0": 0 if horizontal else ext.x0, "x1": 1 if horizontal else ext.x1,
                                "y0": ext.y0 if horizontal else 0, "y1": ext.y1 if horizontal else 1})
            return
        verts = patch.get_path().to_polygons(patch.get_patch_transform(), closed_only=False)
        if not verts:
            return
        xy = np.concatenate([np.vstack([v, [np.nan, np.nan]]) for v in verts])
        trace = {"type": "scatter", "mode": "lines", "x": _arr(xy[:, 0]), "y": _arr(xy[:, 1]), "xaxis": xa,
                 "yaxis": ya, "line": {"color": _alpha_color(patch, patch.get_edgecolor()),
                                       "width": max(0.5, 1.3 * float(patch.get_linewidth())),
                                       "dash": DASH_NAMES.get(patch.get_linestyle(), "solid")},
                 **self._legend(patch.get_label())}
        if fill:
            trace.update(fill="toself", fillcolor=_alpha_color(patch, patch.get_facecolor()))
        self.data.append(trace)

    def collection(self, coll, xa, ya) -> None:
        from matplotlib.collections import QuadMesh

        if isinstance(coll, QuadMesh):
            coords = coll.get_coordinates()  # (ny + 1, nx + 1, 2) cell corners
            z = np.ma.filled(np.ma.asarray(coll.get_array(), dtype=float), np.nan).reshape(
                coords.shape[0] - 1, coords.shape[1] - 1)
            xc = 0.5 * (coords[0, :-1, 0] + coords[0, 1:, 0])
            yc = 0.5 * (coords[:-1, 0, 1] + coords[1:, 0, 1])
            norm = coll.norm
            log = type(norm).__name__ == "LogNorm"
            with np.errstate(divide="ignore", invalid="ignore"):
                zz = np.log10(z) if log else z
            ticks = None
            if log and norm.vmin and norm.vmax:
                lo, hi = math.floor(math.log10(norm.vmin)), math.ceil(math.log10(norm.vmax))
                ticks = {"tickvals": list(range(lo, hi + 1)), "ticktext": [f"{10.0 ** k:g}" for k in range(lo, hi + 1)]}
            bar = {"title": {"text": "[mm]" if log else ""}, "len": 0.8, **(ticks or {})}
            self.data.append({"type": "heatmap", "x": _arr(xc), "y": _arr(yc), "z": [_arr(row) for row in zz],
                              "customdata": [_arr(row) for row in z], "colorscale": "Viridis",
                              "zmin": math.log10(norm.vmin) if log and norm.vmin else None,
                              "zmax": math.log10(norm.vmax) if log and norm.vmax else None, "colorbar": bar,
                              "showscale": not any(d.get("type") == "heatmap" for d in self.data),
                              "hovertemplate": "%{x:.3g}, %{y:.3g}: %{customdata:.3g}<extra></extra>",
                              "xaxis": xa, "yaxis": ya})
            return
        paths = coll.get_paths()
        if not paths:
            return
        if type(coll).__name__ in ("PathCollection",):  # scatter: offsets are the points
            off = np.asarray(coll.get_offsets(), float)
            if off.size:
                fc = coll.get_facecolor()
                self.data.append({"type": "scatter", "mode": "markers", "x": _arr(off[:, 0]), "y": _arr(off[:, 1]),
                                  "xaxis": xa, "yaxis": ya, "marker": {"color": _color(fc[0]) if len(fc) else "#333"},
                                  **self._legend(coll.get_label())})
            return
        edge = coll.get_edgecolor()
        face = coll.get_facecolor()
        lw = coll.get_linewidth()
        for k, path in enumerate(paths):  # contour lines, filled bands: polylines
            polys = path.to_polygons(closed_only=False)
            if not polys:
                continue
            xy = np.concatenate([np.vstack([v, [np.nan, np.nan]]) for v in polys])
            ec = edge[k % len(edge)] if len(edge) else (face[k % len(face)] if len(face) else (0, 0, 0, 1))
            trace = {"type": "scatter", "mode": "lines", "x": _arr(xy[:, 0]), "y": _arr(xy[:, 1]), "xaxis": xa,
                     "yaxis": ya, "line": {"color": _color(ec), "width": 1.3 * float(lw[k % len(lw)]) if len(lw)
                                           else 1.0}, "showlegend": False, "hoverinfo": "x+y"}
            if len(face) and to_rgba(face[k % len(face)])[3] > 0:
                trace.update(fill="toself", fillcolor=_color(face[k % len(face)]))
            self.data.append(trace)


def plot_height(fig: Figure) -> int:
    """The interactive figure's height in CSS pixels (the matplotlib figure's height at 96 px per inch)."""
    return int(max(300, fig.get_size_inches()[1] * _PX_PER_INCH))


def plotly_figure(fig: Figure) -> dict:
    """The Plotly figure (``{"data", "layout"}``) of a drawn matplotlib report figure (see the module docstring)."""
    b = _Builder(fig)
    for i, ax in enumerate([a for a in fig.axes if _is_main(a)], start=1):
        b.axes(ax, i)
    sup = fig.get_suptitle() if hasattr(fig, "get_suptitle") else ""
    b.layout.update(height=plot_height(fig), autosize=True, shapes=b.shapes,
                    annotations=b.annotations, hovermode="closest", template=None, plot_bgcolor="white",
                    margin={"l": 60, "r": 20, "t": 50 if sup else 25, "b": 45},
                    legend={"x": 1.01, "xanchor": "left", "y": 1, "yanchor": "top", "font": {"size": 10}},
                    title={"text": sup, "x": 0.01, "font": {"size": 13}} if sup else None)
    for key, axis in list(b.layout.items()):
        if key.startswith(("xaxis", "yaxis")):
            axis.update(gridcolor="#e6e6e6", linecolor="#888", mirror=True, ticks="outside")
            if axis.get("range") is None:
                axis.pop("range")
    return {"data": b.data, "layout": b.layout}


def plotly_json(fig: Figure) -> str:
    """:func:`plotly_figure` as JSON text, safe inside an HTML ``<script>`` element."""
    return json.dumps(plotly_figure(fig), separators=(",", ":"), allow_nan=False).replace("</", "<\\/")

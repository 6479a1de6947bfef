"""The report's one style, declared once: a colour per planner, a line style per controller, a colour per plant.

Every figure of a study (HTML and PDF, static and interactive) takes its colours from :func:`study_style`:

* a **planner** keeps one colour of :data:`PALETTE` in every figure, assigned in the study's order
  (``metadata["planners"]``), so that a planner missing from one figure does not shift the others;
* a **controller** keeps one line style of :data:`CONTROLLER_DASHES` (the study's first controller solid, the
  second dashed, then again);
* a **plant** (:data:`PLANT_COLORS`: nominal, disturbed, Monte Carlo) keeps one colour where plants are compared.

Units: tip deflections and residuals are drawn and tabled in mm (:data:`MM`); every column header carries
its SI unit in brackets.  Codes stored in the results (remedies' ``missing`` reasons) are shown as the short
phrases of :data:`REASON_LABELS`, never raw.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["PALETTE", "CONTROLLER_DASHES", "PLANT_COLORS", "MM", "StudyStyle", "study_style", "REASON_LABELS",
           "reason_text", "DASH_NAMES", "PlannerRecord", "planner_records", "study_roles"]

#: planner colours (colour-blind safe first: Okabe-Ito, then tab10 extras), in the study's planner order
PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#8c564b", "#000000", "#7f7f7f",
           "#bcbd22", "#17becf", "#9467bd"]
#: matplotlib line styles per controller, in the study's controller order (dotted is the desired motion's and
#: dash-dotted the declared limits': neither is a controller's)
CONTROLLER_DASHES = ["-", "--"]
#: the same line styles by their Plotly names
DASH_NAMES = {"-": "solid", "--": "dash", "-.": "dashdot", ":": "dot"}
#: one colour per plant kind where plants are compared (the remedies' bars, the plant columns)
PLANT_COLORS = {"nominal": "#0072B2", "disturbed": "#D55E00", "monte_carlo": "#7f7f7f"}
#: metres to millimetres: every tip deflection and residual is shown in mm
MM = 1e3

#: short phrases for the reason codes of ``remedies.csv`` (``missing``), shown instead of the codes
REASON_LABELS = {
    "no_nominal_scenario": "no nominal scenario",
    "no_disturbed_scenario": "no disturbed scenario",
    "no_nominal_run": "not run on the nominal plant",
    "no_disturbed_run": "not run on the disturbed plant",
    "nominal_not_success": "nominal run failed",
    "disturbed_not_success": "disturbed run failed",
    "no_robustness": "no robustness part",
    "no_monte_carlo": "no Monte Carlo",
    "mc_not_selected": "not in the Monte Carlo",
    "mc_other_controller": "Monte Carlo with another controller",
    "mc_plan_failed": "plan failed in the robustness part",
    "mc_not_run": "not run on the Monte Carlo plants",
    "adapt_failed": "adaptation failed",
    "no_method_run": "no method run to compare the torque with",
}


def reason_text(codes) -> str:
    """The reason codes (a space-separated string or a list) as short phrases joined by "; ", "-" for none."""
    if codes is None or (isinstance(codes, float) and codes != codes):
        return "-"
    items = codes.split() if isinstance(codes, str) else list(codes)
    return "; ".join(REASON_LABELS.get(c, c.replace("_", " ")) for c in items) or "-"


@dataclass(frozen=True)
class PlannerRecord:
    """One planner of the results' metadata: what :func:`flexopt.studies.planners.study_planner` reads."""

    label: str
    kind: str
    role: str
    study_role: str | None = None


def planner_records(metadata: dict) -> list[PlannerRecord]:
    """The study's planners (``metadata["planners"]``), in its order."""
    return [PlannerRecord(str(p.get("name")), str(p.get("kind")), str(p.get("role")), p.get("study_role"))
            for p in metadata.get("planners") or [] if p.get("name") is not None]


def study_roles(metadata: dict) -> dict[str, str | None]:
    """The study's method and baseline planner (``{"method": ..., "baseline": ...}``), by the study layer's rule."""
    from ..studies.roles import STUDY_ROLES, study_planner

    records = planner_records(metadata)
    return {r: study_planner(records, r) for r in STUDY_ROLES}


@dataclass
class StudyStyle:
    """Colours and line styles of one study's figures (see the module docstring)."""

    planners: list[str] = field(default_factory=list)
    controllers: list[str] = field(default_factory=list)

    def color(self, planner) -> str:
        """The planner's colour (a planner not in the study gets the next free colour, then keeps it)."""
        name = str(planner)
        if name not in self.planners:
            self.planners.append(name)
        return PALETTE[self.planners.index(name) % len(PALETTE)]

    def dash(self, controller) -> str:
        """The controller's matplotlib line style ("-" for none)."""
        if controller is None or controller != controller:
            return "-"
        name = str(controller)
        if name not in self.controllers:
            self.controllers.append(name)
        return CONTROLLER_DASHES[self.controllers.index(name) % len(CONTROLLER_DASHES)]

    def line(self, planner, controller=None) -> dict:
        """matplotlib keywords ``color`` and ``ls`` of a planner's run with a controller."""
        return {"color": self.color(planner), "ls": self.dash(controller)}


def study_style(metadata: dict) -> StudyStyle:
    """The style of the study whose results' metadata is ``metadata``: planners and controllers in its order."""
    planners = [p.label for p in planner_records(metadata)]
    controllers = [str(c.get("name")) for c in metadata.get("controllers") or [] if c.get("name") is not None]
    return StudyStyle(planners=planners, controllers=controllers)

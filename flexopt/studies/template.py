"""A commented study for an arm preset (``flexopt init --arm PRESET``): the preset's links spelled out as
``[[arm.links]]`` entries to edit, each key with its unit, and a small set of planners, one controller, the
nominal plant and a heavier tip.

The text is validated before it is returned (:func:`study_template` never gives a study that does not load).
The joint gains are the paper's for a two-joint arm; for another arm they are taken from a shipped study of the
same preset (``studies/three_link.toml`` for ``three_link``).
"""

from __future__ import annotations

import math
import tomllib

from .examples import examples_dir
from .specs import LINK_DESCRIPTIONS, LINK_UNITS

__all__ = ["study_template"]


def _shipped_gains(preset_name: str, n: int) -> tuple[list[float], list[float]] | None:
    """Kp, Kd of a constant controller of a shipped study with this preset."""
    for path in sorted(examples_dir().glob("*.toml")):
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        if data.get("arm", {}).get("preset") != preset_name:
            continue
        entries = data.get("controllers") or [data.get("controller") or {}]
        for c in entries:
            if c.get("kind", "constant") == "constant" and len(c.get("Kp") or []) == n and len(c.get("Kd") or []) == n:
                return [float(x) for x in c["Kp"]], [float(x) for x in c["Kd"]]
    return None


def _numbers(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def study_template(preset_name: str, name: str = "my_study") -> str:
    """The TOML text of a commented study of the arm ``preset_name`` (KeyError for an unknown preset,
    ValueError when no gains are known for its number of joints)."""
    from ..control import ConstantGain
    from ..model.links import PRESETS, preset
    from .schema import parse_study

    if preset_name not in PRESETS:
        raise KeyError(f"unknown arm preset {preset_name!r}; known presets: {', '.join(sorted(PRESETS))}")
    arm = preset(preset_name)
    n = arm.n
    if n == 2:
        paper = ConstantGain.paper()
        kp, kd = [float(x) for x in paper.Kp], [float(x) for x in paper.Kd]
        gains_note = "the paper's experiment gains"
    else:
        found = _shipped_gains(preset_name, n)
        if found is None:
            raise ValueError(f"no joint gains known for the {n}-joint preset {preset_name!r}: the paper's are for 2")
        kp, kd = found
        gains_note = f"the gains of the shipped {preset_name} study"
    lines = [
        f"# A study of your own arm, written by `flexopt init --arm {preset_name}`: edit it, then",
        f"#   flexopt validate {name}.toml   (schema, resource estimate, sanity warnings)",
        f"#   flexopt arm {name}.toml        (links, clamped modes, natural frequencies)",
        f"#   flexopt run {name}.toml",
        "# Every key, with its type, unit, default and range: `flexopt schema`.",
        f'name = "{name}"',
        f'description = "The {preset_name} arm, edited"',
        "",
        "[arm]",
        f"# The links of the {preset_name} preset, spelled out (from the hub outwards); SI units.",
        "# Instead of [[arm.links]] you can keep the preset and change single keys:",
        f'#   preset = "{preset_name}"',
        "#   links.2.m_tip = 0.8",
        f"modes = 2                 # clamped assumed modes per link (1 to 6); one per link: [{', '.join(['2'] * n)}]",
        f"gravity = {arm.gravity!r}            # m/s^2, along -y of the plane (0: a horizontal arm)",
        "damping = 0.0             # modal damping ratio of every mode (Remark 2)",
    ]
    for i, link in enumerate(arm.links, 1):
        lines += ["", f"[[arm.links]]              # link {i}"]
        for key, unit in LINK_UNITS.items():
            value = getattr(link, key)
            lines.append(f"{key} = {float(value)!r}".ljust(26) + f"# {unit}: {LINK_DESCRIPTIONS[key]}")
    quarter = math.pi / 2
    lines += [
        "",
        "[motion]",
        "# joint angles in radians (not degrees): pi/2 = 1.5707963267948966",
        f"theta0 = {_numbers([0.0] * n)}",
        f"thetaf = {_numbers([quarter] * n)}",
        "tf = 5.0                  # s: the travelling time (a list runs each); below the arm's first-mode period",
        "                          # the motion excites the links strongly (validate warns)",
        "",
        "[[planners]]",
        'name = "method"           # the quintic with the backward recursion (Sec. 3.2)',
        'kind = "quintic"',
        "",
        "[[planners]]",
        'name = "optimal"          # the Eq. (15) polynomial minimising the initial elastic error J (Eq. 16)',
        'kind = "optimal"',
        "m = 5",
        'optimizer = "least-squares"   # Gauss-Newton on the sum of squares J: far cheaper than "nelder-mead"',
        "",
        "[[planners]]",
        'kind = "rigid"            # baseline: rigid computed torque',
        "",
        "[[controllers]]",
        f'name = "pd"               # Eq. (13) joint PD: {gains_note}',
        'kind = "constant"',
        f"Kp = {_numbers(kp)}   # N m/rad",
        f"Kd = {_numbers(kd)}   # N m s/rad",
        "",
        "[simulation]",
        "sample_period = 0.002     # s: zero-order-hold digital controller",
        "t_after = 2.0             # s: residual window after t_f",
        "",
        "[[scenarios]]",
        'name = "nominal"',
        "",
        "[[scenarios]]",
        'name = "heavier_tip"',
        "m_tip_scale = 1.1         # the plant's tip masses 10 % above the model's",
        "",
        "[report]",
        'formats = ["html"]',
    ]
    text = "\n".join(lines) + "\n"
    parse_study(text, f"{name}.toml")  # never hand out a study that does not load
    return text

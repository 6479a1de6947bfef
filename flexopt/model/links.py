"""Link and arm data (paper Sec. 2, Table 1).

A planar arm is a chain of ``n`` flexible links, each an Euler–Bernoulli beam
clamped to its hub, carrying a rigid tip load (the next motor, or the payload
for the last link).  All quantities are SI.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from ..diagnostics import OptionError

BoundaryLoads = Literal["own", "distal"]


def _require(cond: bool, msg: str, option: str = "link") -> None:
    if not cond:
        raise OptionError(option, msg)  # a ValueError naming the field


@dataclass(frozen=True)
class Link:
    """One flexible link: a uniform Euler–Bernoulli beam with a rigid tip load.

    Parameters
    ----------
    length : float
        Beam length L (m), > 0.
    rho : float
        Mass per unit length (kg/m), > 0.
    EI : float
        Flexural rigidity (N m^2), > 0.
    m_tip : float
        Tip-load mass (kg), >= 0.
    J_tip : float
        Tip-load rotary inertia about the tip (kg m^2), >= 0.
    J_hub : float
        Hub (rotor) inertia at the joint driving this link (kg m^2), >= 0.
    n_modes : int
        Number m_i of assumed (clamped) modes, >= 1.
    damping_ratio : float
        Linear modal damping ratio zeta for every mode of this link (Remark 2);
        0 means undamped.
    """

    length: float
    rho: float
    EI: float
    m_tip: float = 0.0
    J_tip: float = 0.0
    J_hub: float = 0.0
    n_modes: int = 2
    damping_ratio: float = 0.0

    def __post_init__(self) -> None:
        for name in ("length", "rho", "EI"):
            v = getattr(self, name)
            _require(np.isfinite(v) and v > 0, f"Link.{name} must be a positive number, got {v!r}", name)
        for name in ("m_tip", "J_tip", "J_hub", "damping_ratio"):
            v = getattr(self, name)
            _require(np.isfinite(v) and v >= 0, f"Link.{name} must be >= 0, got {v!r}", name)
        with np.errstate(over="ignore", under="ignore"):
            L, rho, EI = np.float64(self.length), np.float64(self.rho), np.float64(self.EI)
            scales = (rho * L, rho * L**3, EI / (rho * L**4))
        _require(all(np.isfinite(x) and x > 0 for x in scales),
                 f"Link values out of range (length={self.length!r} m, rho={self.rho!r} kg/m, EI={self.EI!r} N m^2): "
                 "the beam's mass rho L, inertia rho L^3 and frequency scale EI / (rho L^4) must be finite and > 0",
                 "length")
        _require(
            isinstance(self.n_modes, (int, np.integer)) and self.n_modes >= 1,
            f"Link.n_modes must be an integer >= 1, got {self.n_modes!r}",
        )

    @property
    def mass(self) -> float:
        """Beam mass rho*L (kg), tip load excluded."""
        return self.rho * self.length


LINK_KEYS = ("length", "rho", "EI", "m_tip", "J_tip", "J_hub")
"""The fields of a :class:`Link` a study gives per link (``[[arm.links]]``; modes and damping are the arm's)."""


@dataclass(frozen=True)
class Actuator:
    """The drive of one joint: a geared motor and the joint's friction.

    Parameters
    ----------
    rotor_inertia : float
        Motor rotor inertia J_m (kg m^2), >= 0, on the motor side of the gear.
    gear_ratio : float
        Reduction N (motor turns per joint turn), > 0.  The rotor appears on the
        joint coordinate as J_m N^2 (the usual reflected inertia; the rotor's
        gyroscopic coupling with the link before it, of order J_m N, is left out).
    viscous : float
        Viscous joint friction b (N m s/rad), >= 0: torque -b theta'.
    coulomb : float
        Coulomb joint friction tau_c (N m), >= 0: torque -tau_c tanh(theta'/v_c).
    coulomb_velocity : float
        Smoothing velocity v_c (rad/s), > 0, of the Coulomb term (a smooth sign, so
        that the adaptive integrator does not chatter at theta' = 0).

    Friction acts in the plant's forward dynamics only: the backward recursion and
    the feedforward (Eq. 10-11) never see it, like the paper's planning model.
    """

    rotor_inertia: float = 0.0
    gear_ratio: float = 1.0
    viscous: float = 0.0
    coulomb: float = 0.0
    coulomb_velocity: float = 0.01

    def __post_init__(self) -> None:
        for name in ("rotor_inertia", "viscous", "coulomb"):
            v = getattr(self, name)
            _require(np.isfinite(v) and v >= 0, f"Actuator.{name} must be >= 0, got {v!r}")
        for name in ("gear_ratio", "coulomb_velocity"):
            v = getattr(self, name)
            _require(np.isfinite(v) and v > 0, f"Actuator.{name} must be a positive number, got {v!r}")

    @property
    def reflected_inertia(self) -> float:
        """J_m N^2 (kg m^2): the rotor inertia seen on the joint coordinate."""
        return self.rotor_inertia * self.gear_ratio**2

    @property
    def has_friction(self) -> bool:
        """True when the joint has viscous or Coulomb friction."""
        return self.viscous > 0 or self.coulomb > 0


@dataclass(frozen=True)
class Arm:
    """A planar arm of flexible links.

    Parameters
    ----------
    links : tuple of Link
        Links from the base outwards.
    gravity : float
        Gravitational acceleration along -y of the base frame (m/s^2).  The
        paper's arm moves in a horizontal plane, so the default is 0.
    boundary_loads : {"own", "distal"}
        Which loads enter each link's clamped-mass boundary conditions when the
        mode shapes are computed.  ``"own"``: the link's own tip mass and tip
        inertia (Table 1 as given).  ``"distal"``: the tip mass plus every body
        beyond it (the remaining links, hubs and tip loads), lumped at the tip,
        with their rotary inertia about the tip for the fully stretched arm
        (De Luca & Siciliano 1991).  The dynamics always carry every body in
        full; this choice only changes the basis functions.
    name : str
        Label used in reports.
    actuators : tuple of Actuator
        One drive per joint (rotor inertia through the gear, joint friction), or
        empty for none (the paper's Table 1 has only hub inertias).
    """

    links: tuple[Link, ...]
    gravity: float = 0.0
    boundary_loads: BoundaryLoads = "own"
    name: str = "arm"
    actuators: tuple[Actuator, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "links", tuple(self.links))
        _require(len(self.links) >= 1, "Arm needs at least one link")
        _require(all(isinstance(l, Link) for l in self.links), "Arm.links must be Link objects")
        _require(np.isfinite(self.gravity) and self.gravity >= 0, f"Arm.gravity must be >= 0, got {self.gravity!r}")
        _require(self.boundary_loads in ("own", "distal"),
                 f"Arm.boundary_loads must be 'own' or 'distal', got {self.boundary_loads!r}")
        object.__setattr__(self, "actuators", tuple(self.actuators))
        _require(len(self.actuators) in (0, len(self.links)),
                 f"Arm.actuators needs one Actuator per joint ({len(self.links)}) or none, "
                 f"got {len(self.actuators)}")
        _require(all(isinstance(a, Actuator) for a in self.actuators), "Arm.actuators must be Actuator objects")

    @property
    def n(self) -> int:
        """Number of links (joints)."""
        return len(self.links)

    @property
    def modes(self) -> tuple[int, ...]:
        """Modes per link (m_1, ..., m_n)."""
        return tuple(int(l.n_modes) for l in self.links)

    @property
    def n_elastic(self) -> int:
        """n_e = m_1 + ... + m_n."""
        return sum(self.modes)

    def with_modes(self, modes: int | tuple[int, ...]) -> "Arm":
        """Same arm with another number of modes per link."""
        if isinstance(modes, (int, np.integer)):
            modes = (int(modes),) * self.n
        _require(len(modes) == self.n, f"need {self.n} mode counts, got {len(modes)}")
        return replace(self, links=tuple(replace(l, n_modes=int(m)) for l, m in zip(self.links, modes)))

    def with_damping(self, ratio: float | tuple[float, ...]) -> "Arm":
        """Same arm with linear modal damping ratios (Remark 2)."""
        ratios = (float(ratio),) * self.n if isinstance(ratio, (int, float, np.number)) else tuple(ratio)
        _require(len(ratios) == self.n, f"need {self.n} damping ratios, got {len(ratios)}")
        return replace(self, links=tuple(replace(l, damping_ratio=float(z)) for l, z in zip(self.links, ratios)))

    def with_actuators(self, actuators: "Actuator | tuple[Actuator, ...]") -> "Arm":
        """Same arm with these joint drives (one for all joints, or one per joint)."""
        if isinstance(actuators, Actuator):
            actuators = (actuators,) * self.n
        return replace(self, actuators=tuple(actuators))

    def without_friction(self) -> "Arm":
        """Same arm with the joint friction removed (rotor inertias kept)."""
        return replace(self, actuators=tuple(replace(a, viscous=0.0, coulomb=0.0) for a in self.actuators))

    @property
    def has_friction(self) -> bool:
        """True when some joint has friction."""
        return any(a.has_friction for a in self.actuators)

    def perturbed(self, m_tip_scale: float = 1.0, EI_scale: float = 1.0) -> "Arm":
        """The arm with every tip mass and every EI scaled (paper Sec. 4.2 disturbances)."""
        return replace(
            self,
            links=tuple(replace(l, m_tip=l.m_tip * m_tip_scale, EI=l.EI * EI_scale) for l in self.links),
        )


def table1(modes: int | tuple[int, ...] = 2) -> Arm:
    """The two-link testbed of the paper's Table 1."""
    arm = Arm(
        links=(
            Link(length=1.005, rho=2.032, EI=47.25, m_tip=7.66, J_tip=171e-3, J_hub=1.8e-3),
            Link(length=0.52, rho=0.706, EI=1.749, m_tip=0.51, J_tip=623e-7, J_hub=225e-6),
        ),
        name="table1",
    )
    return arm.with_modes(modes)


#: steel (E, density) used to read Table 1 as strips and to derive the presets below
_E_STEEL, _RHO_STEEL = 210e9, 7850.0
_E_ALU, _RHO_ALU = 70e9, 2700.0


def _strip(length: float, width: float, thickness: float, E: float, density: float, **kw) -> Link:
    """A link cut from a rectangular strip: rho = density b d, EI = E b d^3 / 12."""
    return Link(length=length, rho=density * width * thickness, EI=E * width * thickness**3 / 12.0, **kw)


def three_link(modes: int | tuple[int, ...] = 2) -> Arm:
    """A three-link planar arm in the horizontal plane, in the spirit of the Table-1 testbed.

    Aluminium strips (E = 70 GPa, 2700 kg/m^3), 0.6 / 0.5 / 0.4 m long, 50 x 4,
    40 x 3 and 30 x 2 mm in section (so rho = 0.54 / 0.32 / 0.16 kg/m and
    EI = 18.7 / 6.3 / 1.4 N m^2, the same decreasing stiffness towards the tip
    as Table 1).  The tip loads are the next joints' geared DC motors with
    their hubs (1.2 kg, 1e-3 kg m^2 and 0.6 kg, 3e-4 kg m^2: small servo motors
    with gearheads) and a 0.2 kg payload; hub inertias 2e-3, 6e-4 and 1.5e-4
    kg m^2 as in Table 1's range.  Clamped first modes 2-3 Hz, as the testbed's.
    """
    links = (
        _strip(0.6, 0.050, 0.004, _E_ALU, _RHO_ALU, m_tip=1.2, J_tip=1e-3, J_hub=2e-3),
        _strip(0.5, 0.040, 0.003, _E_ALU, _RHO_ALU, m_tip=0.6, J_tip=3e-4, J_hub=6e-4),
        _strip(0.4, 0.030, 0.002, _E_ALU, _RHO_ALU, m_tip=0.2, J_tip=5e-5, J_hub=1.5e-4),
    )
    return Arm(links=links, name="three_link").with_modes(modes)


def table1_vertical(modes: int | tuple[int, ...] = 2) -> Arm:
    """The Table-1 arm rebuilt to move in a VERTICAL plane (gravity 9.81 m/s^2 along -y).

    Table 1's links read as steel strips (E = 210 GPa, 7850 kg/m^3) are 86 and
    90 mm wide (from rho = 2.032 / 0.706 kg/m at d = 3 / 1 mm; their EI then
    come out at 41 and 1.6 N m^2 against Table 1's 47 and 1.7).  Under gravity
    those links would sag by some 0.6 m, far outside a small-deflection model,
    so this preset keeps the lengths, widths, tip loads and hubs of Table 1 and
    thickens the strips to 10 and 4 mm: rho = 6.75 / 2.83 kg/m, EI = 1505 /
    101 N m^2, and the static sag at the horizontal is 2.89 % and 0.93 % of
    the link lengths (the closed-form cantilever: link 1 under its own weight,
    the tip loads, link 2's weight and that weight's moment about link 1's tip;
    checked by ``tests/test_model.py``).
    """
    t1 = table1()
    l1, l2 = t1.links
    links = (
        _strip(l1.length, 0.086, 0.010, _E_STEEL, _RHO_STEEL, m_tip=l1.m_tip, J_tip=l1.J_tip, J_hub=l1.J_hub),
        _strip(l2.length, 0.090, 0.004, _E_STEEL, _RHO_STEEL, m_tip=l2.m_tip, J_tip=l2.J_tip, J_hub=l2.J_hub),
    )
    return Arm(links=links, gravity=9.81, name="table1_vertical").with_modes(modes)


PRESETS = {"table1": table1, "three_link": three_link, "table1_vertical": table1_vertical}


def preset(name: str, modes: int | tuple[int, ...] = 2) -> Arm:
    """Look up a built-in arm by name."""
    try:
        return PRESETS[name](modes)
    except KeyError:
        raise ValueError(f"unknown arm preset {name!r}; known presets: {sorted(PRESETS)}") from None

"""Ipopt discovery, real-solve probe, uniform solve wrapper and environment doctor.

Low layer: imports nothing from flexopt.  Pyomo is imported lazily so that
``import flexopt.solvers`` stays cheap.

Solver names (Pyomo ``SolverFactory`` names):

* ``ipopt``        the AMPL executable (``.venv/bin/ipopt``, built by scripts/bootstrap.sh)
* ``cyipopt``      Pyomo's PyNumero/cyipopt interface (needs cyipopt + PyNumero ASL)
* ``appsi_ipopt``  APPSI interface to the executable
* ``ipopt_v2``     pyomo.contrib.solver interface to the executable

``FLEXOPT_SOLVER=<name>`` makes :func:`default_solver` try that interface first.
``FLEXOPT_IPOPT=<path>`` selects the Ipopt executable (the executable interfaces
use no other); ``FLEXOPT_IPOPT=none`` disables every Ipopt interface, cyipopt
included, as if Ipopt were not installed (to check the failure path).

The Ipopt options a study may set are declared once, in :data:`IPOPT_OPTIONS`
(name, type, allowed values, description, after Ipopt's documentation);
:func:`check_ipopt_option` validates one value against its declaration.

Only a real solve of a small NLP with a known optimum counts as "available";
``SolverFactory('cyipopt').available()`` is True even without PyNumero.
"""

from __future__ import annotations

import importlib
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "DEFAULT_SOLVERS",
    "IPOPT_OPTIONS",
    "IpoptOption",
    "check_ipopt_option",
    "ipopt_disabled",
    "ipopt_status",
    "SolverProbe",
    "SolveOutcome",
    "DoctorReport",
    "ipopt_executable",
    "ipopt_version",
    "probe_solvers",
    "default_solver",
    "make_solver",
    "solve",
    "doctor",
    "format_doctor",
]

DEFAULT_SOLVERS: tuple[str, ...] = ("ipopt", "cyipopt", "appsi_ipopt", "ipopt_v2")
_EXECUTABLE_SOLVERS = ("ipopt", "appsi_ipopt", "ipopt_v2")

# HS071 (Hock & Schittkowski problem 71): nonlinear objective, one inequality,
# one equality, bounds.  Known optimum.
_HS071_OBJ = 17.014017289
_HS071_X = (1.0, 4.74299963, 3.82114998, 1.37940829)

_INSTALL_HINT = (
    "no working Ipopt solver found. Run `bash scripts/bootstrap.sh setup` "
    "(installs coinor-libipopt-dev + libamplsolver-dev and builds .venv/bin/ipopt), "
    "or put an `ipopt` AMPL executable on PATH, or `pip install cyipopt` and build "
    "PyNumero (`python -m pyomo.contrib.pynumero.build`)."
)


# --------------------------------------------------------------------------- discovery
def _ipopt_setting() -> str | None:
    v = os.environ.get("FLEXOPT_IPOPT", "").strip()
    return v or None


def ipopt_disabled() -> bool:
    """True when ``FLEXOPT_IPOPT=none``: no Ipopt interface may be used."""
    return (_ipopt_setting() or "").lower() == "none"


def _executable_problem() -> str | None:
    """Why the executable interfaces cannot be used (disabled, or FLEXOPT_IPOPT names no executable), or None."""
    s = _ipopt_setting()
    if s is None:
        return None
    if s.lower() == "none":
        return "Ipopt disabled (FLEXOPT_IPOPT=none)"
    if ipopt_executable() is None:
        return f"FLEXOPT_IPOPT={s}: not an executable file"
    return None


def ipopt_executable() -> str | None:
    """Path of the ``ipopt`` AMPL executable: ``$FLEXOPT_IPOPT``, else this interpreter's bin dir, then PATH."""
    s = _ipopt_setting()
    if s is not None:
        if s.lower() == "none":
            return None
        p = Path(s)
        return str(p) if p.is_file() and os.access(p, os.X_OK) else None
    candidates = [Path(sys.executable).parent / "ipopt", Path(sys.prefix) / "bin" / "ipopt"]
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    return shutil.which("ipopt")


_registered_exe: str | None = None


def _register_executable() -> str | None:
    """Point Pyomo's global ``Executable('ipopt')`` at our executable (works without an activated venv)."""
    global _registered_exe
    exe = ipopt_executable()
    if exe and exe != _registered_exe:
        try:
            from pyomo.common import Executable

            Executable("ipopt").set_path(exe)
            _registered_exe = exe
        except Exception:  # noqa: BLE001 - very old pyomo  # pragma: no cover
            pass
    return exe


def ipopt_version() -> str | None:
    """Ipopt version, from ``ipopt -v`` of the executable, else ``pkg-config --modversion ipopt``
    (None when Ipopt is disabled).  :func:`ipopt_status` tells whether any interface really solves."""
    if ipopt_disabled():
        return None
    exe = ipopt_executable()
    if exe:
        try:
            out = subprocess.run([exe, "-v"], capture_output=True, text=True, timeout=20)
            m = re.search(r"Ipopt\s+(\d+\.\d+(?:\.\d+)?)", out.stdout + out.stderr)
            if m:
                return m.group(1)
        except (OSError, subprocess.SubprocessError):
            pass
    if shutil.which("pkg-config"):
        try:
            out = subprocess.run(
                ["pkg-config", "--modversion", "ipopt"], capture_output=True, text=True, timeout=20
            )
            if out.returncode == 0 and out.stdout.strip():
                return out.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    return None


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class SolverProbe:
    """Outcome of a real solve of HS071 with one solver interface."""

    name: str
    available: bool  # Pyomo says the interface is usable
    solved: bool  # a real solve returned the known optimum
    objective: float | None
    message: str
    seconds: float


@dataclass(frozen=True)
class SolveOutcome:
    """Uniform result of :func:`solve` (never raised; inspect ``status``)."""

    status: str  # 'optimal' | 'max_iterations' | 'infeasible' | 'restoration_failure' | 'error'
    message: str
    iterations: int | None
    seconds: float
    objective: float | None
    solver: str
    termination_condition: str = ""

    @property
    def ok(self) -> bool:
        """True when the solver reported an optimal solution."""
        return self.status == "optimal"


# --------------------------------------------------------------------------- Ipopt options
@dataclass(frozen=True)
class IpoptOption:
    """One documented Ipopt option: its type, allowed values and a description (Ipopt's options reference).

    ``kind`` is ``int``, ``float`` or ``str``; ``low``/``high`` bound numbers
    (``low_open``: strictly above ``low``); ``choices`` lists a string option's values.
    """

    name: str
    kind: type
    description: str
    low: float | None = None
    low_open: bool = False
    high: float | None = None
    choices: tuple[str, ...] | None = None

    @property
    def expected(self) -> str:
        """What a valid value looks like, for error messages."""
        if self.choices is not None:
            return "one of: " + ", ".join(repr(c) for c in self.choices)
        what = "an integer" if self.kind is int else "a number"
        bits = []
        if self.low is not None:
            bits.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        if self.high is not None:
            bits.append(f"<= {self.high:g}")
        return what + (" " + " and ".join(bits) if bits else "")

    def check(self, value) -> str | None:
        """None when ``value`` is valid, else the reason (a sentence)."""
        if self.kind is str:
            if not isinstance(value, str) or value not in (self.choices or ()):
                return f"Ipopt option {self.name!r} must be {self.expected}"
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"Ipopt option {self.name!r} must be {self.expected}"
        if self.kind is int and not isinstance(value, int):
            return f"Ipopt option {self.name!r} must be an integer"
        if not math.isfinite(value):
            return f"Ipopt option {self.name!r} must be finite"
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return f"Ipopt option {self.name!r} must be {self.expected}"
        if self.high is not None and value > self.high:
            return f"Ipopt option {self.name!r} must be {self.expected}"
        return None


def _options(*opts: IpoptOption) -> dict[str, IpoptOption]:
    return {o.name: o for o in opts}


_YES_NO = ("yes", "no")
IPOPT_OPTIONS: dict[str, IpoptOption] = _options(
    IpoptOption("tol", float, "desired relative convergence tolerance", 0.0, True),
    IpoptOption("max_iter", int, "maximum number of iterations", 0),
    IpoptOption("max_cpu_time", float, "maximum CPU seconds", 0.0, True),
    IpoptOption("acceptable_tol", float, "'acceptable' convergence tolerance (relative)", 0.0, True),
    IpoptOption("acceptable_iter", int, "acceptable iterates in a row before stopping there", 0),
    IpoptOption("acceptable_constr_viol_tol", float, "acceptable constraint violation", 0.0, True),
    IpoptOption("acceptable_obj_change_tol", float, "acceptable relative objective change", 0.0),
    IpoptOption("constr_viol_tol", float, "absolute constraint violation tolerance", 0.0, True),
    IpoptOption("dual_inf_tol", float, "absolute dual infeasibility tolerance", 0.0, True),
    IpoptOption("compl_inf_tol", float, "absolute complementarity tolerance", 0.0, True),
    IpoptOption("mu_strategy", str, "barrier parameter update strategy", choices=("monotone", "adaptive")),
    IpoptOption("mu_init", float, "initial barrier parameter", 0.0, True),
    IpoptOption("print_level", int, "console output verbosity", 0, high=12),
    IpoptOption("linear_solver", str, "linear solver of the KKT systems",
                choices=("ma27", "ma57", "ma77", "ma86", "ma97", "pardiso", "wsmp", "mumps", "custom")),
    IpoptOption("hessian_approximation", str, "exact Hessian or limited-memory quasi-Newton",
                choices=("exact", "limited-memory")),
    IpoptOption("nlp_scaling_method", str, "problem scaling",
                choices=("none", "user-scaling", "gradient-based", "equilibration-based")),
    IpoptOption("obj_scaling_factor", float, "scaling factor of the objective"),
    IpoptOption("bound_push", float, "minimal absolute distance of the start from the bounds", 0.0, True),
    IpoptOption("bound_frac", float, "minimal relative distance of the start from the bounds", 0.0, True, 0.5),
    IpoptOption("bound_relax_factor", float, "relaxation of the bounds", 0.0),
    IpoptOption("max_soc", int, "maximum second-order correction steps", 0),
    IpoptOption("warm_start_init_point", str, "warm-start from the given point", choices=_YES_NO),
    IpoptOption("expect_infeasible_problem", str, "enable the infeasibility heuristics", choices=_YES_NO),
)
"""The Ipopt options a study may set (``solver_options``), declared once with type and range."""


def check_ipopt_option(name: str, value) -> str | None:
    """None when ``name = value`` is a declared Ipopt option with a valid value, else the reason."""
    opt = IPOPT_OPTIONS.get(name)
    if opt is None:
        return f"unknown Ipopt option {name!r}"
    return opt.check(value)


@dataclass(frozen=True)
class DoctorReport:
    """Environment report for ``flexopt doctor``."""

    python: str
    platform: str
    packages: dict[str, str | None]
    ipopt_executable: str | None
    ipopt_version: str | None
    ipopt_pkgconfig_version: str | None
    pynumero_asl: bool
    probes: list[SolverProbe] = field(default_factory=list)
    chromium: str | None = None
    pdftoppm: str | None = None

    @property
    def working_solvers(self) -> list[str]:
        """Names of the Pyomo solver interfaces that solved the probe problem correctly."""
        return [p.name for p in self.probes if p.solved]

    def to_dict(self) -> dict[str, Any]:
        """The report as plain data (JSON)."""
        d = asdict(self)
        d["working_solvers"] = self.working_solvers
        return d


# --------------------------------------------------------------------------- solver objects
def make_solver(name: str | None = None, options: dict | None = None):
    """A configured Pyomo solver object (``SolverFactory(name)``) with Ipopt ``options`` set."""
    from pyomo.environ import SolverFactory

    name = name or default_solver()
    if ipopt_disabled():
        raise RuntimeError("Ipopt disabled (FLEXOPT_IPOPT=none)")
    why = _executable_problem() if name in _EXECUTABLE_SOLVERS else None
    if why:
        raise RuntimeError(why)
    _register_executable()
    opt = SolverFactory(name)
    if opt is None or type(opt).__name__ == "UnknownSolver":
        raise RuntimeError(f"unknown Pyomo solver {name!r}")
    target = getattr(opt, "options", None)
    if target is None:  # PyNumero's PyomoCyIpoptSolver keeps Ipopt options in its config
        target = opt.config.options
    for k, v in (options or {}).items():
        target[k] = v
    return opt


_ITER_RE = re.compile(r"Number of Iterations\.*:\s*(\d+)")
_EXIT_RE = re.compile(r"EXIT:\s*(.+)")


def _classify(tc: str, message: str) -> str:
    t = tc.lower()
    m = message.lower()
    if "restoration" in m or "restoration" in t:
        return "restoration_failure"
    if t in ("optimal", "locallyoptimal", "globallyoptimal", "convergencecriteriasatisfied"):
        return "optimal"
    if "optimal solution found" in m or "solved to acceptable level" in m:
        return "optimal"
    if "maxiter" in t or "iterationlimit" in t or "maximum number of iterations" in m:
        return "max_iterations"
    if "maxtime" in t or "timelimit" in t or "maximum cpu time" in m or "wall time" in m:
        return "max_iterations"
    if "infeasible" in t or "infeasible" in m:
        return "infeasible"
    return "error"


def _objective_value(model) -> float | None:
    from pyomo.environ import Objective, value

    try:
        objs = list(model.component_data_objects(Objective, active=True))
        if len(objs) != 1:
            return None
        return float(value(objs[0], exception=False))
    except Exception:  # noqa: BLE001 - no readable objective value
        return None


def _load_quietly(model, results) -> None:
    """Load the returned point (also after non-optimal exits) without Pyomo's warning banner."""
    import logging

    if len(getattr(results, "solution", [])) == 0:
        return
    lg = logging.getLogger("pyomo.core")
    level = lg.level
    lg.setLevel(logging.ERROR)
    try:
        model.solutions.load_from(results)
    except Exception:  # noqa: BLE001 - a solution that does not load: the status says why
        pass
    finally:
        lg.setLevel(level)


def solve(model, solver: str | None = None, options: dict | None = None, tee: bool = False) -> SolveOutcome:
    """Solve a Pyomo ``model`` with Ipopt; never raises on solver failure.

    The solution is loaded into the model when the solver returns one (also for
    non-optimal exits, so the last iterate can be inspected).  Iterations are
    parsed from an Ipopt ``output_file`` written to a temporary directory.
    """
    t0 = time.perf_counter()
    name = solver
    try:
        name = solver or default_solver()
    except RuntimeError as e:
        return SolveOutcome("error", str(e), None, time.perf_counter() - t0, None, str(solver))
    opts = dict(options or {})
    with tempfile.TemporaryDirectory(prefix="flexopt-ipopt-") as tmp:
        log = opts.get("output_file") or os.path.join(tmp, "ipopt.out")
        opts["output_file"] = log
        opts.setdefault("file_print_level", 5)
        tc, message, iterations = "", "", None
        try:
            opt = make_solver(name, opts)
            kwargs: dict[str, Any] = {"tee": tee, "load_solutions": False}
            if name == "ipopt_v2":
                kwargs["raise_exception_on_nonoptimal_result"] = False
            results = opt.solve(model, **kwargs)
            tc = str(getattr(results.solver, "termination_condition", ""))
            message = str(getattr(results.solver, "message", "") or "")
            if len(message) > 3 and message[:2] in ("b'", 'b"') and message[-1] == message[1]:
                message = message[2:-1]  # cyipopt hands back a bytes repr
            if message in ("<undefined>", "None"):
                message = ""
            message = message.replace("\\x3a", ":")
            _load_quietly(model, results)
            it = getattr(results.solver, "iterations", None)
            if isinstance(it, int):
                iterations = it
        except Exception as e:  # noqa: BLE001 - solver crashed, missing, bad options, ...
            message = f"{type(e).__name__}: {e}"
        text = ""
        try:
            text = Path(log).read_text(errors="replace")
        except OSError:
            pass
    m = _ITER_RE.search(text)
    if m:
        iterations = int(m.group(1))
    exits = _EXIT_RE.findall(text)
    if exits:
        exit_msg = exits[-1].strip()
        message = f"{message} | EXIT: {exit_msg}" if message and exit_msg not in message else (message or exit_msg)
    if tc.lower() in ("", "unknown", "error", "other") and exits:
        status = _classify(tc, message)
    else:
        status = _classify(tc, message) if tc else "error"
    obj = _objective_value(model) if status != "error" else None
    return SolveOutcome(status, message, iterations, time.perf_counter() - t0, obj, name, tc)


# --------------------------------------------------------------------------- probing
def _hs071():
    import pyomo.environ as pyo

    m = pyo.ConcreteModel()
    m.I = pyo.RangeSet(1, 4)
    start = {1: 1.0, 2: 5.0, 3: 5.0, 4: 1.0}
    m.x = pyo.Var(m.I, bounds=(1.0, 5.0), initialize=start)
    m.prod = pyo.Constraint(expr=m.x[1] * m.x[2] * m.x[3] * m.x[4] >= 25.0)
    m.sumsq = pyo.Constraint(expr=sum(m.x[i] ** 2 for i in m.I) == 40.0)
    m.obj = pyo.Objective(expr=m.x[1] * m.x[4] * (m.x[1] + m.x[2] + m.x[3]) + m.x[3])
    return m


def _probe_one(name: str) -> SolverProbe:
    t0 = time.perf_counter()
    available = False
    why = "Ipopt disabled (FLEXOPT_IPOPT=none)" if ipopt_disabled() else (
        _executable_problem() if name in _EXECUTABLE_SOLVERS else None)
    if why:
        return SolverProbe(name, False, False, None, why, time.perf_counter() - t0)
    try:
        from pyomo.environ import SolverFactory, value

        _register_executable()
        opt = SolverFactory(name)
        try:
            available = bool(opt.available(exception_flag=False))
        except TypeError:
            available = bool(opt.available())
        if not available:
            return SolverProbe(name, False, False, None, "not available", time.perf_counter() - t0)
        m = _hs071()
        out = solve(m, solver=name, options={"tol": 1e-10, "print_level": 0})
        x = [value(m.x[i]) for i in m.I]
        obj = out.objective
        good = (
            out.status == "optimal"
            and obj is not None
            and abs(obj - _HS071_OBJ) < 1e-5
            and all(abs(a - b) < 1e-4 for a, b in zip(x, _HS071_X))
        )
        msg = "ok" if good else f"wrong answer: status={out.status} obj={obj} x={x} ({out.message})"
        return SolverProbe(name, True, good, obj, msg, time.perf_counter() - t0)
    except Exception as e:  # noqa: BLE001 - a probe reports any failure
        return SolverProbe(name, available, False, None, f"{type(e).__name__}: {e}", time.perf_counter() - t0)


def probe_solvers(names=DEFAULT_SOLVERS) -> list[SolverProbe]:
    """Really solve HS071 with each named Pyomo solver interface and check the known optimum."""
    return [_probe_one(n) for n in names]


_default_cache: dict[tuple, str] = {}


def default_solver() -> str:
    """First of :data:`DEFAULT_SOLVERS` that really solves (cached per process and environment);
    RuntimeError if none."""
    env = os.environ.get("FLEXOPT_SOLVER")
    ckey = (env, _ipopt_setting())
    if ckey in _default_cache:
        return _default_cache[ckey]
    names = (env,) + tuple(n for n in DEFAULT_SOLVERS if n != env) if env else DEFAULT_SOLVERS
    tried = []
    for n in names:
        p = _probe_one(n)
        if p.solved:
            _default_cache[ckey] = n
            return n
        tried.append(f"{n}: {p.message}")
    raise RuntimeError(_INSTALL_HINT + " Tried: " + "; ".join(tried))


def _cyipopt_version() -> str | None:
    try:
        import cyipopt

        v = getattr(cyipopt, "IPOPT_VERSION", None)
        return ".".join(str(x) for x in v) if v else None
    except Exception:  # noqa: BLE001
        return None


def ipopt_status() -> dict[str, Any]:
    """Whether an Ipopt interface really solves (:func:`default_solver`), which one, and its Ipopt version.

    ``{"working": bool, "solver": name | None, "version": str | None, "message": str}``; the
    version is only given for a working interface (metadata never claims a version nobody can use).
    """
    try:
        name = default_solver()
    except RuntimeError as exc:
        return {"working": False, "solver": None, "version": None, "message": str(exc)}
    version = _cyipopt_version() if name == "cyipopt" else ipopt_version()
    return {"working": True, "solver": name, "version": version, "message": "ok"}


# --------------------------------------------------------------------------- doctor
_PACKAGES = ("numpy", "scipy", "sympy", "numba", "pyomo", "pandas", "matplotlib", "typer", "pydantic", "cyipopt")


def _pkg_version(name: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        try:
            mod = importlib.import_module(name)
            return str(getattr(mod, "__version__", "installed"))
        except Exception:  # noqa: BLE001 - a package that fails to import has no version
            return None


def _pkgconfig_ipopt() -> str | None:
    if not shutil.which("pkg-config"):
        return None
    try:
        out = subprocess.run(["pkg-config", "--modversion", "ipopt"], capture_output=True, text=True, timeout=20)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def _pynumero_available() -> bool:
    try:
        from pyomo.contrib.pynumero.asl import AmplInterface

        return bool(AmplInterface.available())
    except Exception:  # noqa: BLE001 - unavailable, whatever the reason
        return False


def doctor(names=DEFAULT_SOLVERS) -> DoctorReport:
    """Collect versions, Ipopt/PyNumero availability, real-solve probes, chromium and pdftoppm."""
    exe = ipopt_executable()
    return DoctorReport(
        python=f"{platform.python_version()} ({sys.executable})",
        platform=platform.platform(),
        packages={p: _pkg_version(p) for p in _PACKAGES},
        ipopt_executable=exe,
        ipopt_version=ipopt_version() if exe else None,
        ipopt_pkgconfig_version=_pkgconfig_ipopt(),
        pynumero_asl=_pynumero_available(),
        probes=probe_solvers(names),
        chromium=next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None),
        pdftoppm=shutil.which("pdftoppm"),
    )


def format_doctor(report: DoctorReport) -> str:
    """Human-readable plain-text table of a :class:`DoctorReport`."""
    na = "-"
    lines = ["flexopt doctor", ""]
    rows = [
        ("python", report.python),
        ("platform", report.platform),
        *[(k, v or "not installed") for k, v in report.packages.items()],
        ("ipopt executable", report.ipopt_executable or "NOT FOUND"),
        ("ipopt version", report.ipopt_version or na),
        ("libipopt (pkg-config)", report.ipopt_pkgconfig_version or "not found"),
        ("PyNumero ASL", "yes" if report.pynumero_asl else "no"),
        ("chromium", report.chromium or "not found"),
        ("pdftoppm", report.pdftoppm or "not found"),
    ]
    w = max(len(k) for k, _ in rows)
    lines += [f"  {k:<{w}}  {v}" for k, v in rows]
    lines += ["", "  solver probes (HS071, known optimum 17.0140173):"]
    nw = max([len(p.name) for p in report.probes] + [6])
    lines.append(f"    {'solver':<{nw}}  {'avail':<5}  {'solved':<6}  {'objective':>12}  {'s':>6}  message")
    for p in report.probes:
        obj = f"{p.objective:.7f}" if p.objective is not None else na
        lines.append(
            f"    {p.name:<{nw}}  {'yes' if p.available else 'no':<5}  {'YES' if p.solved else 'no':<6}"
            f"  {obj:>12}  {p.seconds:6.2f}  {p.message[:100]}"
        )
    ws = report.working_solvers
    lines += ["", f"  default solver: {ws[0] if ws else 'NONE - ' + _INSTALL_HINT}"]
    return "\n".join(lines)

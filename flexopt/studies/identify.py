"""``flexopt identify``: the plant's scales from a recorded run, as a TOML fragment a study includes.

:func:`identify_recorded` reads the record (:mod:`~flexopt.studies.recorded`: a rosbag2 or CSV, resampled
onto the controller grid of the export that was sent), fits the plant by output error
(:func:`~flexopt.simulation.identification.identify`: the commanded torques replayed open-loop on trial
plants; tip-mass and EI scales, damping, joint friction as ``[record] identify`` says) on the study's
nominal ``[arm]``, and returns an :class:`IdentifiedRun`: the estimates with their 95 % intervals and the
reduced chi^2, and the measured against the simulated signals.

:meth:`IdentifiedRun.fragment` is the TOML a study includes with ``[arm] from = "identified.toml"``
(:func:`~flexopt.studies.schema.include_arm`): the study's own arm keys with ``m_tip_scale``, ``EI_scale``
(composed with any scale the study's arm already had), ``damping`` and the actuators' ``viscous`` /
``coulomb`` identified, and an ``[identified]`` table (provenance, status, chi^2, each parameter's value,
std and ci95) that the study does not read.  ``flexopt run`` on that study re-plans on the identified model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..simulation.identification import FRICTION_KINDS, IdentificationProblem, IdentificationResult, identify
from .recorded import RecordedRun, RecordError, read_record
from .schema import LoadedStudy, toml_value
from .specs import RecordSpec

__all__ = ["IdentifiedRun", "ParameterEstimate", "identify_recorded", "write_fragment", "FRAGMENT_VERSION"]

FRAGMENT_VERSION = 1


@dataclass(frozen=True)
class ParameterEstimate:
    """One identified parameter: ``name`` (``m_tip_scale``, ``EI_scale[2]``, ``viscous[1]``), ``value``,
    ``std``, ``ci95`` (half-width of the 95 % interval) and ``unit``."""

    name: str
    value: float
    std: float
    ci95: float
    unit: str


_UNITS = {"m_tip": "", "EI": "", "damping": "", "viscous": "N m s/rad", "coulomb": "N m"}


@dataclass(frozen=True, eq=False)
class IdentifiedRun:
    """The identification of one recorded run, and the signals to show it by.

    ``t`` (k,), ``theta_meas`` / ``theta_sim`` and ``tip_meas`` / ``tip_sim`` (k, n): the record and the
    identified plant's open-loop replay of its torques from the identified initial state.
    """

    result: IdentificationResult
    recorded: RecordedRun
    study: LoadedStudy
    t: np.ndarray
    theta_meas: np.ndarray
    theta_sim: np.ndarray
    tip_meas: np.ndarray
    tip_sim: np.ndarray

    @property
    def estimates(self) -> tuple[ParameterEstimate, ...]:
        """One :class:`ParameterEstimate` per identified parameter."""
        r = self.result
        return tuple(ParameterEstimate(nm, float(v), float(s), float(c), _UNITS[sp.kind])
                     for nm, v, s, c, sp in zip(r.names, r.values, r.std, r.ci95, r.specs))

    def arm_keys(self) -> dict:
        """The ``[arm]`` keys of the identified plant (the study's arm, its scales composed with the estimates)."""
        spec = self.study.study.arm
        keys = spec.model_dump(mode="json", exclude_none=True, exclude_defaults=True)
        keys["modes"] = spec.modes  # stated, even at its default
        n = spec.n_links
        scales = {"m_tip": _per_link(keys.pop("m_tip_scale", None), n), "EI": _per_link(keys.pop("EI_scale", None), n)}
        acts = keys.pop("actuators", None)
        acts = [dict(a) for a in acts] if acts else [{} for _ in range(n)]
        acts = acts * n if len(acts) == 1 else acts
        for sp, v in zip(self.result.specs, self.result.values):
            if sp.kind in scales:
                for i in sp.links:
                    scales[sp.kind][i] *= float(v)
            elif sp.kind == "damping":
                keys["damping"] = float(v)
            elif sp.kind in FRICTION_KINDS:
                for j in sp.links:
                    acts[j][sp.kind] = float(v)
        keys["m_tip_scale"], keys["EI_scale"] = scales["m_tip"], scales["EI"]
        if any(acts):
            keys["actuators"] = acts
        return keys

    def fragment(self) -> str:
        """The TOML fragment (module docstring)."""
        r, rec = self.result, self.recorded
        lines = [f"# flexopt identify {__version__}: the plant identified from {rec.source}",
                 f'# include it in a study as:  [arm] from = "<this file>"  (then flexopt run re-plans on it)',
                 "[arm]"]
        lines += [f"{k} = {toml_value(v)}" for k, v in self.arm_keys().items()]
        lines += ["", "[identified]", f"format = {toml_value(f'flexopt-identified/{FRAGMENT_VERSION}')}",
                  f"flexopt_version = {toml_value(__version__)}", f"study = {toml_value(self.study.name)}",
                  f"study_sha256 = {toml_value(self.study.sha256)}", f"record = {toml_value(rec.source)}",
                  f"reference_sha256 = {toml_value(rec.reference.sha256)}",
                  f"status = {toml_value(r.status)}", f"reduced_chi2 = {toml_value(float(r.reduced_chi2))}",
                  f"n_residuals = {int(r.n_residuals)}", f"samples = {rec.record.n_samples}",
                  f"sample_period_s = {toml_value(rec.record.sample_period)}",
                  f"max_jitter_periods = {toml_value(float(rec.max_jitter))}",
                  f"dropped = {toml_value({k: len(v) for k, v in rec.dropped.items()})}"]
        for e in self.estimates:
            lines.append(f'parameters."{e.name}" = {toml_value({"value": e.value, "std": e.std, "ci95": e.ci95})}')
        return "\n".join(lines) + "\n"


def _per_link(v, n: int) -> list[float]:
    if v is None:
        return [1.0] * n
    return [float(x) for x in v] if isinstance(v, list) else [float(v)] * n


def identify_recorded(loaded: LoadedStudy, record_path, reference, spec: RecordSpec | None = None
                      ) -> IdentifiedRun:
    """Read a recorded run against the export that was sent and identify the plant (module docstring).

    Parameters
    ----------
    loaded : LoadedStudy
        The study whose ``[arm]`` is the nominal plant (its ``[record]`` the default ``spec``).
    record_path : path
        A rosbag2 directory or a CSV file.
    reference : path or ExportedReference
        The export that was sent (matched by its ``reference_sha256``).
    spec : RecordSpec, optional
        Topics, columns, tolerances, what to identify (default: the study's ``[record]``, else defaults).

    Raises
    ------
    RecordError
        A record that cannot be used (names the file and what is wrong).
    """
    study = loaded.study
    spec = spec if spec is not None else (study.record if study.record is not None else RecordSpec())
    t_after = float(spec.t_after if spec.t_after is not None else study.simulation.t_after)
    recorded = read_record(record_path, spec, reference, t_after)
    model = study.arm.model()
    if recorded.record.n != model.n:
        raise RecordError(f"{record_path}: the record has {recorded.record.n} joints, the study's arm {model.n}")
    sim = study.simulation
    res = identify(model, recorded.record, kinds=tuple(spec.identify), per_link=spec.per_link,
                   max_nfev=spec.max_nfev, rtol=sim.rtol, atol=sim.atol)
    prob = IdentificationProblem(model, [recorded.record], tuple(spec.identify), spec.per_link,
                                 rtol=sim.rtol, atol=sim.atol)
    th, tip, _ = prob.predict(res.values, recorded.record, res.initial_states[0])
    k = th.shape[0]
    rec = recorded.record
    return IdentifiedRun(res, recorded, loaded, rec.t[:k], rec.theta[:k], th, rec.tip[:k], tip)


def write_fragment(run: IdentifiedRun, path) -> Path:
    """Write :meth:`IdentifiedRun.fragment` atomically."""
    from .results import atomic_write_text

    return atomic_write_text(Path(path), run.fragment())

"""Agreement of the recursive model with the symbolic oracle (sympy's own Lagrangian), for n <= 3.

For each structure, over random states (angles uniform in [-pi, pi], modal
coordinates ~ N(0, 0.05), velocities ~ N(0, 0.5)): the largest difference of
M(q), h(q, q'), the gravity potential and the tip positions between each
compiled backend (generic, straight-line) and sympy's expressions evaluated
by lambdify, relative to max(1, |reference|).  ``--with-3x2`` adds 3 links x
2 modes (its symbolic derivation takes about a minute).  The last line is one
JSON object; target: every difference <= 1e-12.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import sympy as sp

from flexopt.model import symbolic
from flexopt.model.dynamics import ArmModel
from flexopt.model.links import Arm, Link, table1, table1_vertical


def three(modes, gravity=9.81):
    links = (Link(0.8, 1.5, 30.0, m_tip=2.0, J_tip=0.02, J_hub=1e-3),
             Link(0.6, 1.0, 8.0, m_tip=0.8, J_tip=5e-3, J_hub=5e-4),
             Link(0.4, 0.5, 2.0, m_tip=0.2, J_tip=1e-4, J_hub=1e-4))
    return Arm(links, gravity=gravity, name="three").with_modes(modes)


def agreement(arm, n_states: int = 200) -> dict:
    t = time.perf_counter()
    base = ArmModel(arm, backend="generic")
    sa = symbolic.derive(base.n, base.modes, base.gravity_on)
    f_M = sp.lambdify([sa.q, sa.p], sa.M, "numpy")
    f_h = sp.lambdify([sa.q, sa.qd, sa.p], sa.h, "numpy")
    f_V = sp.lambdify([sa.q, sa.p], sa.V_gravity, "numpy")
    f_T = sp.lambdify([sa.q, sa.p], sa.tips, "numpy")
    po = symbolic.parameter_vector(arm, base.mode_shapes)
    t_oracle = time.perf_counter() - t
    rng = np.random.default_rng(7)
    out = {}
    for backend in ("generic", "unrolled"):
        model = ArmModel(arm, backend=backend)
        worst = dict.fromkeys(("M", "h", "V", "tips"), 0.0)
        for _ in range(n_states):
            q = np.concatenate([rng.uniform(-np.pi, np.pi, model.n), rng.normal(0, 0.05, model.ne)])
            qd = rng.normal(0, 0.5, model.N)
            ref = {"M": np.array(f_M(q, po), float), "h": np.array(f_h(q, qd, po), float).ravel(),
                   "V": float(f_V(q, po)) if model.gravity_on else 0.0, "tips": np.array(f_T(q, po), float)}
            got = {"M": model.mass_matrix(q), "h": model.bias(q, qd), "V": model.energy(q, qd).gravity,
                   "tips": model.tip_positions(q)}
            for k in worst:
                err = float(np.max(np.abs(np.asarray(got[k]) - ref[k]))) / max(1.0, float(np.max(np.abs(ref[k]))))
                worst[k] = max(worst[k], err)
        out[backend] = worst
    out["oracle_s"] = t_oracle
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--with-3x2", action="store_true")
    args = ap.parse_args()
    cases = {"2x2": table1(), "2x2-gravity": table1_vertical(), "3x1-gravity": three(1), "3x(1,2,3)-gravity": three((1, 2, 3))}
    if args.with_3x2:
        cases["3x2-gravity"] = three(2)
    res = {}
    for name, arm in cases.items():
        r = agreement(arm)
        res[name] = r
        print(f"{name:20s} (oracle {r['oracle_s']:5.1f} s)  " + "  ".join(
            f"{b}: " + ", ".join(f"{k} {v:.1e}" for k, v in r[b].items()) for b in ("generic", "unrolled")), flush=True)
    worst = max(v for r in res.values() for b in ("generic", "unrolled") for v in r[b].values())
    print(f"largest relative difference: {worst:.2e} (target 1e-12)")
    print(json.dumps({"bench": "oracle", "max_rel_diff": worst, "cases": res, "meets_target": bool(worst <= 1e-12)}))


if __name__ == "__main__":
    main()

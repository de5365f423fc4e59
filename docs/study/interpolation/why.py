"""Why the tail does (not) help: the LP rows of every step of LMT runs on LM-infeasible samples.

    python docs/study/interpolation/why.py results/interpolation docs/study/interpolation/why.json

For each base, the first samples of its LM map (the rows ``<controller>+scenario=<base>`` of
``results/interpolation/results.csv``, ``riapc sweep sweeps/interpolation.toml``) whose LM run had
infeasible steps are run again with LMT (library engine, the sweep's own sample of that base:
``SweepSpec.for_scenario``, ``sample_parameters`` + ``apply_sample``), and at every step the rows
the controller built are classified:

* ``lm_infeasible``: LM's LP (11) on these rows (``D[0], e``) has no feasible alpha;
* ``structural``: some row has no slope in either weight and is violated (``D[0]_r = D[1]_r = 0 >
  e_r``): no interpolation of plans that start from the measured state can meet it.  With the Euler
  model the predicted position one sample ahead is ``q + h v`` whatever the torque, so every
  position beyond x~max at j = 1 is such a row;
* ``all_vertices``: some row is violated by all three plans, LQ, ML and the tail (so by every
  convex combination of them: no weight helps);
* ``rescued``: LM infeasible, LMT feasible (the tail made the difference);
* ``cos``: the cosine between the ML and the tail columns ``D[0]``, ``D[1]`` over the rows LQ
  violates (``e < 0``): 1 means the weight triangle is flat, the tail a point on LM's segment.

The runs' metrics are checked against the sweep's LMT rows (``...+interpolation=lmt``) where the
sample is in both.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from riapc.control import interpolation, lp2, perturbation
from riapc.control.perturbation import Controller
from riapc.experiments.sweep import sampling, spec as sweep_spec
from riapc.model import plant as pl
from riapc.sim import metrics as met
from riapc.sim.simulate import DivergenceError, simulate

ROOT = Path(__file__).resolve().parents[3]
PER_BASE = 2  # samples per (base, controller)


def classify(D: np.ndarray, e: np.ndarray, s: np.ndarray, n: int, nc: int) -> dict:
    lm = interpolation.solve_alpha(D[0], e, s)
    flat = (D[0] == 0.0) & (D[1] == 0.0)
    viol_all = (e < 0.0) & (D[0] > e) & (D[1] > e)  # LQ (y = 0), ML (y = (1, 0)) and T (y = (0, 1)) all violate
    act = e < 0.0
    a, b = D[0][act], D[1][act]
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    mt = (nc + 1) * n
    kinds = np.array(["tau"] * 2 * mt + ["q"] * (e.size - 2 * mt))
    return {"lm_feasible": bool(lm.feasible), "structural": bool(np.any(flat & (e < 0.0))),
            "all_vertices": bool(np.any(viol_all)),
            "all_vertices_torque": bool(np.any(viol_all & (kinds == "tau"))),
            "cos": float(a @ b / (na * nb)) if na > 0 and nb > 0 else None}


def run(spec: sweep_spec.SweepSpec, base_label: str, sample: int, controller: str) -> dict:
    sub = spec.for_scenario(base_label)
    base = sweep_spec.base_scenario(sub)
    sc = sampling.apply_sample(base, sampling.sample_parameters(sub, sample, base))
    sc = dataclasses.replace(sc, controller_settings=sc.controller_settings.replace(interpolation="lmt"))
    ref = sc.reference
    q0, v0 = sc.start_state()
    p = pl.Plant(sc.plant_model, sc.plant_settings, q0, v0)
    p.t = sc.t_start
    c = Controller(controller, sc.controller_model, ref, sc.controller_settings)
    assert c.mode == "lmt", base_label
    steps = []
    solve = lp2.solve_weights

    def spy(D, e, s=None, M=None, q=None):
        r = solve(D, e, s, M, q)
        row = classify(D, e, s, c.n, c.settings.horizon)
        row.update(lmt_feasible=bool(r.feasible), lam_tail=r.lam_tail, lam_ml=r.lam_ml)
        steps.append(row)
        return r

    perturbation.lp2.solve_weights = spy
    try:
        try:
            tr = simulate(c, p, ref, sc.t_start, sc.t_stop)
        except DivergenceError as exc:
            tr = exc.trace
    finally:
        perturbation.lp2.solve_weights = solve
    m = met.run_metrics(tr, sc.controller_settings.dq_max, sc.disturbances)
    lm_inf = [r for r in steps if not r["lm_feasible"]]
    cos = [r["cos"] for r in steps if r["cos"] is not None]
    return {
        "sample": sample, "controller": controller, "steps": len(steps),
        "lmt_infeasible": int(m["infeasible_steps"]), "lmt_saturated": int(m["saturated_steps"]),
        "lm_infeasible": len(lm_inf),
        "lm_infeasible_structural": sum(r["structural"] for r in lm_inf),
        "lm_infeasible_all_vertices": sum(r["all_vertices"] for r in lm_inf),
        "lm_infeasible_all_vertices_torque": sum(r["all_vertices_torque"] for r in lm_inf),
        "lm_infeasible_other": sum(not (r["structural"] or r["all_vertices"]) for r in lm_inf),
        "rescued": sum(r["lmt_feasible"] for r in lm_inf),
        "steps_tail_used": sum(r["lam_tail"] > 1e-9 for r in steps),
        "cos_median": float(np.median(cos)) if cos else None, "cos_min": float(np.min(cos)) if cos else None,
        "active_steps": len(cos),
    }


def main(results: Path, out: Path) -> None:
    spec = sweep_spec.load_sweep(ROOT / "sweeps" / "interpolation.toml")
    every = list(csv.DictReader(open(results / "results.csv")))
    doc = {}
    for base in sorted(spec.scenario_labels):
        lmt_rows = {(int(r["sample"]), spec.variant(r["controller"]).controller): r for r in every
                    if r["controller"].endswith(f"+scenario={base}+interpolation=lmt")}
        runs = []
        for controller in ("iapc", "riapc"):
            rows = sorted((r for r in every if r["controller"] == f"{controller}+scenario={base}"), key=lambda r: int(r["sample"]))
            picks = [int(r["sample"]) for r in rows if r["status"] != "error" and int(r["infeasible_steps"]) > 0][:PER_BASE]
            for i in picks:
                r = run(spec, base, i, controller)
                ref = lmt_rows.get((i, controller))
                if ref is not None:  # same numbers as the sweep's LMT task
                    assert int(ref["infeasible_steps"]) == r["lmt_infeasible"], (base, i, controller)
                    r["checked_against_sweep"] = True
                runs.append(r)
                print(base, controller, i, {k: v for k, v in r.items() if k not in ("sample", "controller")}, flush=True)
        doc[base] = runs
    out.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))

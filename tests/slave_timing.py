"""Per-step Python of the two pythonfmu slaves and the cost of the compiled plant step (issue 22; numbers in
docs/fmu.md, "Per-step cost of the slaves").  A measurement, not a test: ``tests/test_slave_hot_path.py``
runs it for a few steps so that it keeps working.

    python tests/slave_timing.py [--controller riapc] [--steps N]

The slave classes of ``fmu_src`` are driven in this process as riapc's master drives them through
pythonfmu (``set_real`` of the inputs, ``do_step``, ``get_real`` and ``get_boolean`` of the outputs) over
the nominal scenario, BLAS on one thread, GC off.  Per step and slave, ``perf_counter`` around its calls;
the calls into ``riapc._native`` (the controller core's ``step``/``step_sample``/``get_state``, the plant's
``step``/``publish``) are timed apart by a thin proxy and subtracted: what is left is the slave's Python.  pythonfmu's
own C wrapper (list conversions) is not in it; under fmpy it adds a few microseconds per call.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_PC = time.perf_counter


class _Timed:
    """Forwards to a ``riapc._native`` object, adding the time of its compiled calls to ``acc[0]``."""

    def __init__(self, core: Any, acc: list[float]) -> None:
        object.__setattr__(self, "_c", core)
        object.__setattr__(self, "_acc", acc)

    def _run(self, name: str, *a: Any) -> Any:
        t0 = _PC()
        r = getattr(self._c, name)(*a)
        self._acc[0] += _PC() - t0
        return r

    def step(self, *a: Any) -> Any:
        return self._run("step", *a)

    def step_sample(self, *a: Any) -> Any:
        return self._run("step_sample", *a)

    def get_state(self, *a: Any) -> Any:
        return self._run("get_state", *a)

    def publish(self, *a: Any) -> Any:
        return self._run("publish", *a)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._c, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._c, name, value)


def _slave(cls: type, params: dict, t0: float, name: str) -> Any:
    s = cls(instance_name=name)
    for k, v in params.items():
        var = s.INTERFACE[k]
        if var.items is not None and isinstance(v, str):
            v = var.item_value(v)
        s._store[k][:] = v if np.ndim(v) else [v]
    s.setup_experiment(t0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    if s._phase != "step":
        raise RuntimeError(f"{name}: initialisation refused")
    return s


def _vrs(s: Any, names: tuple[str, ...], type_: str = "Real") -> list[int]:
    return [vr for vr, (_, var, _, _) in enumerate(s._spec) if var.name in names and var.type == type_]


def slave_step_times(controller: str = "riapc", steps: int | None = None) -> dict[str, dict[str, float]]:
    """Median and p99 [us] of each slave's per-step Python and of its compiled calls over the nominal run."""
    from threadpoolctl import threadpool_limits

    sys.path.insert(0, str(ROOT / "fmu_src"))
    from puma560_plant_slave import PUMA560Plant
    from riapc_controller_slave import RIAPCController

    from riapc.experiments import fmus, scenario

    sc = scenario.load("nominal")
    cp, pp, ref = fmus.fmu_parameters(sc, controller)
    assert ref is None  # the built-in reference
    c, p = _slave(RIAPCController, cp, sc.t_start, "c"), _slave(PUMA560Plant, pp, sc.t_start, "p")
    acc = [0.0]
    for s, attr in ((c, "_ctrl"), (p, "_plant")):
        obj = getattr(s, attr)
        if hasattr(obj, "_core"):
            obj._core = _Timed(obj._core, acc)
    c_in, c_out, c_b = _vrs(c, ("q", "qd")), _vrs(c, ("tau", "alpha", "rho")), _vrs(c, ("feasible",), "Boolean")
    p_in, p_b = _vrs(p, ("tau",)), _vrs(p, ("saturated",), "Boolean")
    p_out = _vrs(p, ("q", "qd", "q_true", "qd_true", "tau_applied", "ee_pos"))
    qpos = [i for i, vr in enumerate(p_out) if p._spec[vr][1].name in ("q", "qd")]
    h = sc.reference.h
    n = int(round((sc.t_stop - sc.t_start) / h)) if steps is None else int(steps)
    tot, nat = np.zeros((2, n)), np.zeros((2, n))
    pout = p.get_real(p_out)
    gc.disable()
    try:
        with threadpool_limits(1):
            for k in range(n):
                t = sc.t_start + k * h
                acc[0] = 0.0
                t0 = _PC()
                c.set_real(c_in, [pout[i] for i in qpos])
                ok = c.do_step(t, h)
                cout = c.get_real(c_out)
                c.get_boolean(c_b)
                tot[0, k], nat[0, k] = _PC() - t0, acc[0]
                acc[0] = 0.0
                t0 = _PC()
                p.set_real(p_in, cout[:6])
                ok = p.do_step(t, h) and ok
                pout = p.get_real(p_out)
                p.get_boolean(p_b)
                tot[1, k], nat[1, k] = _PC() - t0, acc[0]
                if not ok:
                    raise RuntimeError(f"a slave refused the step at t = {t}")
    finally:
        gc.enable()
    out = {}
    for i, name in enumerate(("controller", "plant")):
        py = (tot[i] - nat[i]) * 1e6
        out[name] = {"python_median_us": float(np.median(py)), "python_p99_us": float(np.percentile(py, 99)),
                     "compiled_median_us": float(np.median(nat[i]) * 1e6), "whole_median_us": float(np.median(tot[i]) * 1e6)}  # fmt: skip
    return out


def plant_step_cost(blocks: int = 200, per_block: int = 100) -> dict[str, float]:
    """The compiled plant (riapc._native.Plant, friction on) stepped along the reference's torques from
    Python: median over blocks of the mean time per call [us] of ``step`` (with the slave's ``t`` set)
    and of ``publish`` with and without ``ee_pos``."""
    from threadpoolctl import threadpool_limits

    from riapc.model import robots, trajectory
    from riapc.model.native_plant import NativePlant
    from riapc.model.plant import PlantSettings

    ref = trajectory.default_reference("puma560", h=0.001)
    plant = NativePlant(robots.shared("puma560"), PlantSettings(tau_max=robots.PUMA560_TAU_MAX, friction=True), ref.q[0], ref.qd[0])
    core = plant._core
    taus = [np.ascontiguousarray(x) for x in ref.tau]
    outs = [np.zeros(6) for _ in range(5)]

    def step(k: int) -> None:
        core.t = k * 1e-3
        core.step(taus[k % len(taus)], 1e-3)

    def median(f: Any) -> float:
        r = []
        for b in range(blocks):
            t0 = _PC()
            for i in range(per_block):
                f(b * per_block + i)
            r.append((_PC() - t0) / per_block * 1e6)
        return float(np.median(r))

    ee, none = np.zeros(3), np.zeros(0)
    gc.disable()
    try:
        with threadpool_limits(1):
            return {"step_us": median(step), "publish_us": median(lambda k: core.publish(*outs, ee)),
                    "publish_without_ee_us": median(lambda k: core.publish(*outs, none))}  # fmt: skip
    finally:
        gc.enable()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="riapc")
    ap.add_argument("--steps", type=int, default=None, help="steps of the nominal run (default: all of it)")
    a = ap.parse_args(argv)
    for name, r in slave_step_times(a.controller, a.steps).items():
        print(f"{name:10s} Python per step: median {r['python_median_us']:5.1f} us, p99 {r['python_p99_us']:5.1f} us"
              f" | compiled calls: median {r['compiled_median_us']:5.1f} us | whole: median {r['whole_median_us']:5.1f} us")
    r = plant_step_cost()
    print(f"compiled plant: step {r['step_us']:.2f} us, publish {r['publish_us']:.2f} us "
          f"({r['publish_without_ee_us']:.2f} us without ee_pos)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Wall time of the closed loop per simulated second: the library loop (numpy and native cores), the
pythonfmu and the native FMUs under the fmpy master, and the native FMUs under a plain C host."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from riapc.control.factory import make_controller, resolve_core
from riapc.control.settings import ControllerSettings
from riapc.errors import CosimParameterError
from riapc.fmi.master import CoSimulation
from riapc.model import robots, trajectory
from riapc.model.plant import Plant, PlantSettings
from riapc.sim.simulate import simulate

__all__ = ["overhead_benchmark", "c_host_benchmark", "C_HOST_SOURCE"]

#: The plain C FMI 2.0 master (dlopen + fmpy's FMI headers): no Python in its process.
C_HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmi2_host.c"
#: What the FMI 2.0 and FMI 3.0 C hosts share, compiled into each.
C_HOST_COMMON = C_HOST_SOURCE.with_name("host_common.c")


def overhead_benchmark(
    seconds: float = 20.0, controller_fmu: str | Path | None = None, plant_fmu: str | Path | None = None, controller: str = "riapc",
    native_fmus: tuple[str | Path, str | Path] | None = None,
) -> dict[str, float]:
    """Wall time per simulated second of the closed loop: library (:func:`riapc.sim.simulate.simulate`) vs FMUs.

    Both runs start at the built-in reference's first sample, with default settings, for
    ``seconds`` simulated seconds.

    Parameters
    ----------
    seconds : float
        Simulated span [s] (> 0).
    controller_fmu, plant_fmu : str or Path, optional
        The FMUs; built into a temporary folder when not given.
    controller : str
        Controller name.
    native_fmus : (controller_fmu, plant_fmu), optional
        The native FMUs: adds the ``native_fmu_*`` and ``c_host_*`` keys (:func:`c_host_benchmark`).

    Returns
    -------
    dict
        ``seconds``; wall seconds per simulated second ``library_s_per_s`` (numpy core),
        ``library_native_s_per_s`` (native core), ``fmu_s_per_s`` (pythonfmu FMUs, whose
        controller runs the native core), ``native_fmu_s_per_s`` (native FMUs, fmpy master),
        ``c_host_s_per_s`` (native FMUs, C host); the walls ``*_wall_s``; ``overhead``
        (pythonfmu FMU loop / numpy library loop - 1); ``max_abs_q_diff`` [rad] between the
        library run on the default core and the pythonfmu FMU run (the same core) (``native_max_abs_q_diff``: native FMUs vs
        pythonfmu FMUs).
    """
    if not (seconds > 0):
        raise CosimParameterError(f"seconds: must be > 0, got {seconds!r}")
    with tempfile.TemporaryDirectory(prefix="riapc_bench_") as tmp:
        if controller_fmu is None or plant_fmu is None:
            from riapc.fmi import fmubuild  # here: riapc.fmi.cosim re-exports this module, and a process that only steps FMUs never builds

            src = fmubuild.fmu_src_dir()
            plant_fmu = fmubuild.build(src / "puma560_plant.py", Path(tmp))
            controller_fmu = fmubuild.build(src / "riapc_controller.py", Path(tmp))
        ref = trajectory.default_reference("puma560")
        model = robots.puma560()
        t_stop = float(seconds)
        walls: dict[str, float] = {}
        for core in ("numpy", "native"):
            ctrl = make_controller(controller, model, ref, ControllerSettings(core=core))
            plant = Plant(robots.puma560(), PlantSettings(tau_max=np.array(robots.PUMA560_TAU_MAX, float)), ref.q[0].copy(), ref.qd[0].copy())
            w = time.perf_counter()
            tr = simulate(ctrl, plant, ref, 0.0, t_stop)
            walls[core] = time.perf_counter() - w
            if core == resolve_core(controller, ControllerSettings()):  # the core the controller FMU steps by default
                lib = tr
        with CoSimulation(controller_fmu, plant_fmu, h=ref.h) as cs:
            w = time.perf_counter()
            fmu = cs.run(0.0, t_stop, {"controller": controller}, {}, progress=False)
            fmu_wall = time.perf_counter() - w
        out = {
            "seconds": t_stop,
            "library_wall_s": walls["numpy"],
            "library_native_wall_s": walls["native"],
            "fmu_wall_s": fmu_wall,
            "library_s_per_s": walls["numpy"] / t_stop,
            "library_native_s_per_s": walls["native"] / t_stop,
            "fmu_s_per_s": fmu_wall / t_stop,
            "overhead": fmu_wall / walls["numpy"] - 1.0,
            "max_abs_q_diff": float(np.max(np.abs(lib.q - fmu.q))),
        }
        if native_fmus is not None:
            with CoSimulation(*native_fmus, h=ref.h) as cs:
                w = time.perf_counter()
                nat = cs.run(0.0, t_stop, {"controller": controller}, {}, progress=False)
                nat_wall = time.perf_counter() - w
            out.update(native_fmu_wall_s=nat_wall, native_fmu_s_per_s=nat_wall / t_stop,
                       native_max_abs_q_diff=float(np.max(np.abs(nat.q - fmu.q))))
            out.update(c_host_benchmark(*native_fmus, seconds=t_stop, controller=controller))
    return out


def c_host_benchmark(controller_fmu: str | Path, plant_fmu: str | Path, seconds: float = 20.0,
                     controller: str = "riapc") -> dict[str, float | str]:
    """The native FMUs' closed loop under the plain C host (:data:`C_HOST_SOURCE`), in a process
    with an empty environment (``env -i``: no Python).

    The host is compiled with the system C compiler (``cc``) against the FMI 2.0 headers fmpy
    ships.  Returns ``c_host_s_per_s`` (wall seconds per simulated second), ``c_host_controller_us``
    and ``c_host_plant_us`` (mean time inside each FMU's ``fmi2DoStep``), ``c_host_libpython``
    (``"no"``), or ``c_host_error`` when the host cannot be built or run.
    """
    import fmpy

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return {"c_host_error": "no C compiler (cc) on PATH"}
    with tempfile.TemporaryDirectory(prefix="riapc_chost_") as tmp:
        exe = Path(tmp) / "fmi2_host"
        inc = Path(fmpy.__file__).parent / "c-code"
        build = subprocess.run([cc, "-std=c11", "-O2", f"-I{inc}", str(C_HOST_SOURCE), str(C_HOST_COMMON), "-o", str(exe), "-ldl", "-lm"],
                               capture_output=True, text=True)
        if build.returncode != 0:
            return {"c_host_error": f"cc failed: {build.stderr.strip()[:300]}"}
        dirs = []
        for fmu, name in ((controller_fmu, "c"), (plant_fmu, "p")):
            d = Path(tmp) / name
            with zipfile.ZipFile(fmu) as z:
                z.extractall(d)
            dirs.append(str(d))
        env_i = shutil.which("env") or "/usr/bin/env"
        cmd = [env_i, "-i", str(exe), *dirs, "0", repr(float(seconds)), "0.001", os.devnull, f"c:controller={controller}"]
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if run.returncode != 0:
        return {"c_host_error": f"exit {run.returncode}: {(run.stdout + run.stderr).strip()[-300:]}"}
    words = run.stdout.split()
    vals = dict(zip(words[::2], words[1::2]))
    return {"c_host_s_per_s": float(vals["wall_per_sim"]), "c_host_controller_us": float(vals["controller_us"]),
            "c_host_plant_us": float(vals["plant_us"]), "c_host_libpython": vals.get("libpython", "?")}

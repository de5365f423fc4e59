"""Clean exits (issue 18 item 3): no nanobind leak report at interpreter exit, and the pythonfmu FMUs
in a plain C host (libpython preloaded) exit with status 0 and all of their output."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

# Controllers on the native core left alive at exit in every way a process can leave them: a module
# global, a reference cycle, and a reference a host holds and never releases (pythonfmu holds its slave,
# and so the controller, until fmi2FreeInstance; a host that exits without freeing never releases it).
_LEFT_ALIVE = """
import ctypes
import numpy as np
from riapc.control.native import NativeController
from riapc.control.settings import ControllerSettings
from riapc.model import robots, trajectory

puma, ref = robots.puma560(), trajectory.default_reference()
k = ref.index(1.0)
kept = [NativeController(name, puma, ref, ControllerSettings()) for name in ("lq", "lq_robust", "iapc", "riapc")]
for c in kept:
    c.step(1.0, ref.q[k] + 0.01, ref.qd[k])

class Holder:
    pass

cycle = Holder()
cycle.me, cycle.c = cycle, NativeController("riapc", puma, None, ControllerSettings())
del cycle
held = NativeController("iapc", puma, ref, ControllerSettings())
ctypes.pythonapi.Py_IncRef(ctypes.py_object(held))  # never released, as by a host that never frees
del held
print("controllers alive at exit")
"""


def test_no_leak_report_when_controllers_outlive_the_interpreter() -> None:
    """nanobind reports every Core alive after finalisation; riapc releases them at exit (atexit)."""
    proc = subprocess.run([sys.executable, "-c", _LEFT_ALIVE], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "controllers alive at exit"
    assert "leaked" not in proc.stderr, proc.stderr


def _libpython() -> Path | None:
    """The shared libpython of this interpreter, or None (a static build has none to preload)."""
    libdir, name = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    if not libdir or not name or not name.endswith(".so") and ".so." not in name:
        return None
    path = Path(libdir) / name
    return path if path.exists() else None


def _extract(fmu: Path, where: Path) -> Path:
    from fmpy import extract

    return Path(extract(str(fmu), unzipdir=str(where)))


def test_c_host_runs_the_pythonfmu_pair_and_exits_cleanly(controller_fmu: Path, plant_fmu: Path, tmp_path: Path) -> None:
    """riapc/fmi/c_host runs RIAPCController + PUMA560Plant (pythonfmu) for 20 ms with libpython preloaded
    (docs/fmu.md's C-host recipe): status 0, its summary line printed, every row written.  pythonfmu
    finalises Python from exit() in such a host; riapc._native's statics must outlive that."""
    import fmpy

    libpython = _libpython()
    if libpython is None:
        pytest.skip(f"no shared libpython for {sys.executable} (LIBDIR/LDLIBRARY = "
                    f"{sysconfig.get_config_var('LIBDIR')}/{sysconfig.get_config_var('LDLIBRARY')}): nothing to preload")
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None, "a C compiler is needed to build riapc/fmi/c_host"
    exe = tmp_path / "fmi2_host"
    subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Werror", f"-I{Path(fmpy.__file__).parent / 'c-code'}",
                    str(ROOT / "riapc" / "fmi" / "c_host" / "fmi2_host.c"), "-o", str(exe), "-ldl", "-lm"],
                   check=True, capture_output=True, text=True)  # fmt: skip
    dirs = [_extract(f, tmp_path / f.stem) for f in (controller_fmu, plant_fmu)]
    site = [p for p in sys.path if p.endswith("site-packages")]
    env = {"LD_PRELOAD": str(libpython), "PYTHONHOME": sys.base_prefix, "PYTHONPATH": os.pathsep.join(site),
           "PATH": os.pathsep.join([str(Path(sys.executable).parent), "/usr/bin", "/bin"])}
    csv = tmp_path / "loop.csv"
    proc = subprocess.run([str(exe), str(dirs[0]), str(dirs[1]), "0.0", "0.02", "0.001", str(csv)], env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, f"status {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert proc.stdout.startswith("steps 20 ") and "libpython yes" in proc.stdout, proc.stdout
    assert "leaked" not in proc.stderr, proc.stderr[-3000:]
    rows = np.loadtxt(csv, delimiter=",")
    assert rows.shape == (20, 13) and np.isfinite(rows).all()

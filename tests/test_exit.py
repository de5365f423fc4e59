"""Clean exits (issue 18 item 3): no nanobind leak report at interpreter exit, and the pythonfmu FMUs
in a plain C host (libpython preloaded; docs/fmu.md's recipe, run as written) exit with status 0 and all of
their output."""

from __future__ import annotations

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


# The same for native plants (riapc._native.Plant, issue 22): before their exit-time release, a pytest
# run printed "leaked instance riapc._native.Plant" after the session.
_PLANTS_LEFT_ALIVE = """
import ctypes
import numpy as np
from riapc.model import robots
from riapc.model.native_plant import NativePlant
from riapc.model.plant import PlantSettings

puma, q0 = robots.puma560(), np.array([0.0, 0.8, -0.8, 0.0, 0.5, 0.0])
settings = PlantSettings(tau_max=robots.PUMA560_TAU_MAX, friction=True)
kept = NativePlant(puma, settings, q0, np.zeros(6))
kept.step(np.full(6, 5.0), 0.001)

class Holder:
    pass

cycle = Holder()
cycle.me, cycle.p = cycle, NativePlant(puma, settings, q0, np.zeros(6))
del cycle
held = NativePlant(puma, settings, q0, np.zeros(6))
ctypes.pythonapi.Py_IncRef(ctypes.py_object(held))  # never released, as by a host that never frees
del held
print("plants alive at exit")
"""


def test_no_leak_report_when_native_plants_outlive_the_interpreter() -> None:
    """nanobind reports every riapc._native.Plant alive after finalisation; riapc releases them at exit."""
    proc = subprocess.run([sys.executable, "-c", _PLANTS_LEFT_ALIVE], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "plants alive at exit"
    assert "leaked" not in proc.stderr, proc.stderr


def test_a_released_native_plant_refuses_to_step() -> None:
    """release() destroys the C++ plant at once (what the exit handler does); the plant is unusable after."""
    from riapc.model import robots
    from riapc.model.native_plant import _LIVE, NativePlant
    from riapc.model.plant import PlantSettings

    plant = NativePlant(robots.puma560(), PlantSettings(tau_max=robots.PUMA560_TAU_MAX), np.zeros(6), np.zeros(6))
    assert plant in _LIVE
    plant.release()
    with pytest.raises(AttributeError):
        plant.step(np.zeros(6), 0.001)


def _libpython() -> Path | None:
    """The shared libpython of this interpreter, or None (a static build has none to preload)."""
    libdir, name = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    if not libdir or not name or not name.endswith(".so") and ".so." not in name:
        return None
    path = Path(libdir) / name
    return path if path.exists() else None


#: The marker line before the C-host recipe's fenced block in docs/fmu.md.
RECIPE_MARKER = "<!-- c-host recipe:"


def c_host_recipe() -> str:
    """The ```bash block that follows :data:`RECIPE_MARKER` in docs/fmu.md, as written there."""
    text = (ROOT / "docs" / "fmu.md").read_text(encoding="utf-8")
    after = text.split(RECIPE_MARKER, 1)[1]
    block = after.split("```bash\n", 1)[1].split("\n```", 1)[0]
    assert "cmeel.prefix" in block and "LD_PRELOAD" in block, block
    return block


def test_c_host_recipe_runs_the_pythonfmu_pair_and_exits_cleanly(controller_fmu: Path, plant_fmu: Path, tmp_path: Path) -> None:
    """docs/fmu.md's C-host recipe, run as written (under env -i: PATH=/usr/bin:/bin, and its three inputs),
    runs RIAPCController + PUMA560Plant (pythonfmu) in riapc/fmi/c_host for 20 ms with libpython preloaded:
    status 0, its summary line printed, every row written.  pythonfmu finalises Python from exit() in such a
    host; riapc._native's statics must outlive that."""
    libpython = _libpython()
    if libpython is None:
        pytest.skip(f"no shared libpython for {sys.executable} (LIBDIR/LDLIBRARY = "
                    f"{sysconfig.get_config_var('LIBDIR')}/{sysconfig.get_config_var('LDLIBRARY')}): nothing to preload")
    assert shutil.which("cc", path="/usr/bin:/bin"), "a C compiler (cc) is needed to build riapc/fmi/c_host"
    dist = tmp_path / "dist"
    dist.mkdir()
    for fmu in (controller_fmu, plant_fmu):
        shutil.copy(fmu, dist / fmu.name)
    work = tmp_path / "work"
    env = {"PATH": "/usr/bin:/bin", "PY": sys.executable, "DIST": str(dist), "WORK": str(work)}
    proc = subprocess.run(["/bin/bash", "-eo", "pipefail", "-c", c_host_recipe()], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, f"status {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert proc.stdout.startswith("steps 20 ") and "libpython yes" in proc.stdout, proc.stdout
    assert "leaked" not in proc.stderr, proc.stderr[-3000:]
    rows = np.loadtxt(work / "loop.csv", delimiter=",")
    assert rows.shape == (20, 13) and np.isfinite(rows).all()

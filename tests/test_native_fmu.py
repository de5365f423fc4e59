"""The native FMUs (issue 13): dist/native/RIAPCController.fmu and PUMA560Plant.fmu, FMI 2.0 CS binaries without Python.

Built by :func:`riapc.fmi.native_build.build_all` from the binaries that ``pip install .`` compiles
(``native/fmu`` -> ``riapc/_fmu_bin``).  Here: they validate (fmpy, fmutool), have exactly the
pythonfmu FMUs' variables, are self-contained (``ldd``), run in a closed loop from a C host under
``env -i`` and under the fmpy master, and equal the pythonfmu closed loop on both paper scenarios.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from native_loops import DLCLOSE_CHECK, c_host, dynamic_symbols, host_args
from native_loops import run_master as _run
from native_loops import span_params as _span_params
from riapc.errors import FmuBuildError
from riapc.fmi import description, interfaces, native_build

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[1]
#: Libraries a base Linux system has (issue 13): anything else must ship in binaries/linux64.
BASE_LIBS = ("linux-vdso", "ld-linux", "libc.so", "libm.so", "libstdc++.so", "libgcc_s.so", "libdl.so",
             "libpthread.so", "librt.so")  # fmt: skip


@pytest.fixture(scope="module")
def native_dirs(native: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    out = []
    for fmu in native:
        d = tmp_path_factory.mktemp(fmu.stem)
        with zipfile.ZipFile(fmu) as z:
            z.extractall(d)
        for so in (d / "binaries" / "linux64").iterdir():
            so.chmod(0o755)
        out.append(d)
    return out[0], out[1]


# ------------------------------------------------------------------ the files
def test_fmpy_validate(native: tuple[Path, Path]) -> None:
    from fmpy.validation import validate_fmu

    for fmu in native:
        assert validate_fmu(str(fmu)) == [], fmu.name


def test_fmutool_check(native: tuple[Path, Path]) -> None:
    exe = shutil.which("fmutool", path=str(Path(sys.executable).parent)) or shutil.which("fmutool")
    assert exe is not None, "fmutool (fmu-manipulation-toolbox, the test extra) is not installed"
    for fmu in native:
        proc = subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True, timeout=120)
        out = proc.stdout + proc.stderr
        assert proc.returncode == 0, out
        assert not re.search(r"\bERROR\b", out), out


def test_same_variables_as_pythonfmu(native: tuple[Path, Path], controller_fmu: Path, plant_fmu: Path) -> None:
    """Names, value references, causality, variability, types, units, descriptions and starts: equal.

    A Real start is the table's value to the bit in both kinds (the build rewrites pythonfmu's 16
    significant digits, 1.396263401595464 for 1.3962634015954636, from the table by ``repr``).
    """
    for nat, py, table in zip(native, (controller_fmu, plant_fmu), (interfaces.CONTROLLER, interfaces.PLANT)):
        a, b = description.read(nat), description.read(py)
        exact = {name: var.start_values(6)[i or 0] for name, var, i in table.scalars(6)}
        assert a.model_name == b.model_name == a.model_identifier
        assert [v.name for v in a.variables] == [v.name for v in b.variables]
        for x, y in zip(a.variables, b.variables):
            assert (x.value_reference, x.causality, x.variability, x.type, x.unit, x.description) == (
                y.value_reference, y.causality, y.variability, y.type, y.unit, y.description), x.name  # fmt: skip
            if x.type == "Real" and y.start is not None:
                assert float(x.start) == exact[x.name] == float(y.start), x.name
            elif x.type == "Boolean" and y.start is not None:
                assert x.start.lower() == y.start.lower(), x.name
            else:
                assert x.start == y.start, x.name


def test_resources_come_from_the_table_and_the_library(native_dirs: tuple[Path, Path]) -> None:
    from riapc.control.native import model_text, settings_text
    from riapc.control.settings import ControllerSettings
    from riapc.model import robots, trajectory

    c, p = native_dirs
    assert (c / "resources" / "model.txt").read_text() == model_text(robots.load("puma560"))
    assert (p / "resources" / "model.txt").read_text() == model_text(robots.load("puma560"))
    assert (c / "resources" / "settings.txt").read_text() == settings_text(ControllerSettings())
    ref = trajectory.default_reference("puma560", h=0.001)
    rows = (c / "resources" / "reference.txt").read_text().splitlines()
    body = [r for r in rows if r.startswith("row ")]
    assert len(body) == ref.n_samples
    k = ref.n_samples // 3
    got = np.array([float(x) for x in body[k].split()[1:]])
    assert np.array_equal(got, np.concatenate([ref.q[k], ref.qd[k], ref.qdd[k], ref.tau[k]]))
    for d, table in ((c, interfaces.CONTROLLER), (p, interfaces.PLANT)):
        lines = [r.split() for r in (d / "resources" / "variables.txt").read_text().splitlines() if r.startswith("var ")]
        assert [ln[2] for ln in lines] == [s for s, _, _ in table.scalars(6)]
        assert [ln[6] for ln in lines] == [v.feeds for _, v, _ in table.scalars(6)]


def _needed(so: Path) -> list[str]:
    out = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out)


def test_self_contained(native_dirs: tuple[Path, Path]) -> None:
    """ldd: no libpython, nothing unresolved; every non-base library ships next to the binary with RUNPATH $ORIGIN."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    for d in native_dirs:
        bins = d / "binaries" / "linux64"
        shipped = {f.name for f in bins.iterdir()}
        for so in sorted(bins.iterdir()):
            ldd = subprocess.run(["ldd", str(so)], capture_output=True, text=True, env=env, check=True).stdout
            assert "not found" not in ldd, f"{so.name}:\n{ldd}"
            assert "libpython" not in ldd, f"{so.name}:\n{ldd}"
            for lib in _needed(so):
                assert lib in shipped or lib.startswith(BASE_LIBS), f"{so.name} needs {lib}, which is neither base nor shipped"
            for line in ldd.splitlines():
                m = re.match(r"\s*(\S+) => (\S+)", line)
                if m and not m.group(1).startswith(BASE_LIBS):
                    assert Path(m.group(2)).resolve().parent == bins.resolve(), f"{so.name}: {line.strip()} not from the FMU"
            dyn = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
            if so.name.startswith(("RIAPCController", "PUMA560Plant")):
                assert "RUNPATH" in dyn and "[$ORIGIN]" in dyn, dyn
            if so.stem in ("RIAPCController", "PUMA560Plant"):
                # Every defined dynamic symbol, of any type (W, V, u: libstdc++'s templates and typeinfo), is an fmi2/fmi3 function.
                syms = dynamic_symbols(so)
                assert "fmi2DoStep" in syms and "fmi3DoStep" in syms, sorted(syms)
                leaks = {n: t for n, t in syms.items() if t != "T" or not n.startswith(("fmi2", "fmi3"))}
                assert leaks == {}, leaks  # nothing else leaks into the host


@pytest.mark.parametrize("binary", ["RIAPCController", "PUMA560Plant"])
def test_dlclose_unmaps_the_binary(native_dirs: tuple[Path, Path], binary: str) -> None:
    """dlopen + dlclose in a fresh process unmaps the library: no GNU unique symbol marks it NODELETE."""
    so = native_dirs[binary == "PUMA560Plant"] / "binaries" / "linux64" / f"{binary}.so"
    run = subprocess.run([sys.executable, "-c", DLCLOSE_CHECK, str(so)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "unmapped", run.stdout + run.stderr


# ------------------------------------------------------------------ closed loops
@pytest.mark.parametrize("scenario", ["nominal", "uncertain"])
@pytest.mark.parametrize("name", ["lq_robust", "iapc", "riapc"])
def test_closed_loop_equals_pythonfmu(native: tuple[Path, Path], controller_fmu: Path, plant_fmu: Path, scenario: str,
                                      name: str) -> None:  # fmt: skip
    """4.7-5.3 s around the first disturbance (4.8 s), fmpy master: native == pythonfmu to <= 1e-9 rad."""
    cp, pp = _span_params(scenario, name, 4.7)
    nat = _run(*native, cp, pp, 4.7, 5.3)
    py = _run(controller_fmu, plant_fmu, cp, pp, 4.7, 5.3)
    assert len(nat.t) == len(py.t) == 600
    assert np.abs(nat.q - py.q).max() <= 1e-9
    assert np.abs(nat.qd - py.qd).max() <= 1e-7
    assert np.abs(nat.tau - py.tau).max() <= 1e-6
    assert np.array_equal(nat.saturated, py.saturated)
    # The disturbance fired: the loop was not trivially at rest.
    assert np.abs(nat.tau[150:] - nat.tau[:1]).max() > 1.0


def test_mixed_closed_loop_side_by_side(native: tuple[Path, Path], controller_fmu: Path, plant_fmu: Path) -> None:
    """A native controller with the pythonfmu plant (and the reverse) in one process equals the all-native loop."""
    cp, pp = _span_params("uncertain", "riapc", 4.7)
    nat = _run(*native, cp, pp, 4.7, 5.0)
    mixed1 = _run(native[0], plant_fmu, cp, pp, 4.7, 5.0)
    mixed2 = _run(controller_fmu, native[1], cp, pp, 4.7, 5.0)
    for m in (mixed1, mixed2):
        assert np.abs(m.q - nat.q).max() <= 1e-9


def test_c_host_closed_loop_without_python(native: tuple[Path, Path], native_dirs: tuple[Path, Path], tmp_path: Path) -> None:
    """The C host (env -i: no Python, no PYTHONPATH, no LD_LIBRARY_PATH) runs both native FMUs; = the fmpy master."""
    cp, pp = _span_params("nominal", "riapc", 4.7)
    exe = c_host("fmi2_host", tmp_path)
    csv = tmp_path / "loop.csv"
    args = host_args(cp, pp)
    proc = subprocess.run(["env", "-i", str(exe), str(native_dirs[0]), str(native_dirs[1]), "4.7", "5.3", "0.001", str(csv),
                           *args], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "libpython no" in proc.stdout
    rows = np.loadtxt(csv, delimiter=",")
    assert rows.shape == (600, 13)
    ref = _run(*native, cp, pp, 4.7, 5.3)
    assert np.array_equal(rows[:, 0], ref.t)
    assert np.array_equal(rows[:, 1:7], ref.q)  # same binaries, same calls: the same bits
    assert np.array_equal(rows[:, 7:], ref.tau)


def test_exit_without_free_does_not_crash(native: tuple[Path, Path]) -> None:
    """A Python host that exits with both native instances alive (never freed) exits cleanly."""
    code = (
        "import sys\n"
        "from riapc.fmi.calls import FmuInstance\n"
        f"c = FmuInstance({str(native[0])!r}, 'c'); p = FmuInstance({str(native[1])!r}, 'p')\n"
        "c.initialize(0.0); p.initialize(0.0)\n"
        "c.do_step(0.0, 0.001); p.do_step(0.0, 0.001)\n"
        "print('alive')\n"
        "import os; os._exit(0) if len(sys.argv) > 1 else None\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "alive" in proc.stdout, proc.stderr


def test_libcosim_runs_the_native_fmus(native: tuple[Path, Path], tmp_path: Path) -> None:
    """OSP libcosim (a third master, C++) steps both native FMUs; its Jacobi loop = our Jacobi master to round-off."""
    import json

    from test_cosim import LIBCOSIM_RUNNER  # the runner of the pythonfmu FMUs' libcosim test

    from riapc.fmi.master import CoSimulation

    _, pp = _span_params("nominal", "riapc", 4.5)
    flat = {f"{b}[{i + 1}]": float(pp[b][i]) for b in ("q_start", "qd_start") for i in range(6)}
    script = tmp_path / "run_libcosim.py"
    script.write_text(LIBCOSIM_RUNNER)
    out = tmp_path / "q.npy"
    proc = subprocess.run([sys.executable, str(script), str(native[0]), str(native[1]), "4.5", "5.5", "0.001",
                           json.dumps(flat), str(out)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    q_lc = np.load(out)  # row j: plant q after the step at t_j
    assert q_lc.shape == (1000, 6)
    params = {"q_start": pp["q_start"], "qd_start": pp["qd_start"]}
    with CoSimulation(*native, h=0.001, order="jacobi") as jac:
        q_jac = jac.run(4.5, 5.5, {}, params, progress=False).q
    assert np.abs(q_lc[:-1] - q_jac[1:]).max() < 1e-12


def test_plant_fmu_of_another_arm_equals_the_python_plant(tmp_path: Path) -> None:
    """The plant binary reads the arm from resources/: a 9-joint Panda plant FMU (the PLANT table, renamed, with
    Panda defaults) steps bit-identically to riapc.model.plant.Plant on the same model and torques."""
    import dataclasses

    import pinocchio as pin

    from riapc.fmi.calls import FmuInstance
    from riapc.model import robots
    from riapc.model.plant import Plant, PlantSettings

    try:
        native_build.binaries_dir()
    except FmuBuildError as exc:
        pytest.skip(f"native FMU binaries not built ({exc})")
    model = robots.load("panda")
    n = model.nv
    q0 = np.clip(np.zeros(n), model.lowerPositionLimit, model.upperPositionLimit) * 0.5
    starts = {"tau": np.zeros(n), "q": q0, "qd": np.zeros(n), "q_true": q0, "qd_true": np.zeros(n), "q_start": q0, "qd_start": np.zeros(n),
              "tau_max": np.full(n, 200.0)}  # fmt: skip
    table = interfaces.PLANT.with_model_name("PandaPlant")
    table = dataclasses.replace(table, variables=tuple(
        dataclasses.replace(v, start=tuple(map(float, starts[v.name]))) if v.name in starts else v for v in table))  # fmt: skip
    fmu = native_build.build(table, tmp_path, robot="panda", kind="plant")
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu)) == []
    plant = Plant(model, PlantSettings(tau_max=np.full(n, 200.0)), q0, np.zeros(n))
    data = model.createData()
    with FmuInstance(fmu, "panda") as p:
        p.initialize(0.0)
        for k in range(200):
            tau = pin.computeGeneralizedGravity(model, data, plant.q) + 5.0 * np.sin(np.arange(n) + 0.01 * k)
            p.set("tau", tau)
            p.do_step(k * 0.001, 0.001)
            plant.step(tau, 0.001)
            assert np.array_equal(p.get("q_true"), plant.q) and np.array_equal(p.get("qd_true"), plant.v), k
        assert np.array_equal(p.get("ee_pos"), plant.ee_pos)


@pytest.mark.parametrize("kind", ["position_jump", "sensor_offset", "torque_pulse", "velocity_kick"])
def test_plant_equals_the_python_plant_bit_for_bit(native: tuple[Path, Path], kind: str) -> None:
    """Friction with its Coulomb band, saturation, RK4 sub-steps, a perturbed model with payload and both
    disturbance events of each kind: the native plant's outputs equal riapc.model.plant.Plant's to the bit."""
    import pinocchio as pin

    from riapc.fmi.calls import FmuInstance
    from riapc.model import robots
    from riapc.model.plant import Disturbance, Plant, PlantSettings

    n = 6
    tau_max = robots.PUMA560_TAU_MAX
    size = np.array([0.0, 0.05, -0.04, 0.02, 0.0, 0.01]) * (200.0 if kind == "torque_pulse" else 1.0)
    events = (Disturbance(0.02, kind, size, 0.03), Disturbance(0.1, kind, -size, 0.03))
    perturb = {"mass_scale": 1.1, "length_scale": 1.02, "payload_mass": 0.25, "payload_offset": (0.0, 0.01, 0.05)}
    model = robots.perturbed(robots.shared("puma560"), **{k: np.array(v) if isinstance(v, tuple) else v for k, v in perturb.items()})
    q0 = np.deg2rad([-20.0, 80.0, -45.0, 0.0, 50.0, 0.0])
    plant = Plant(model, PlantSettings(tau_max=tau_max, friction=True, substeps=3, disturbances=events), q0, np.zeros(n))
    params = {"q_start": q0.tolist(), "qd_start": [0.0] * n, "tau_max": tau_max.tolist(), "friction": True, "substeps": 3,
              "dist_kind": kind, "dist1_time": 0.02, "dist1_size": size.tolist(), "dist2_time": 0.1,
              "dist2_size": (-size).tolist(), "dist_duration": 0.03, **{k: list(v) if isinstance(v, tuple) else v
                                                                         for k, v in perturb.items()}}  # fmt: skip
    data = model.createData()
    saturated = 0
    with FmuInstance(native[1], "plant") as p:
        p.initialize(0.0, params)
        for k in range(200):
            t = k * 0.001
            g = pin.computeGeneralizedGravity(model, data, plant.q)
            amp = 1.5 if k % 50 < 10 else 0.1  # beyond the limits in a fifth of the steps
            tau = g + amp * tau_max * np.sin(np.arange(n) + 0.05 * k)
            p.set("tau", tau)
            p.do_step(t, 0.001)
            plant.t = t
            plant.step(tau, 0.001)
            qm, qdm = plant.measure()
            got = [p.get(x) for x in ("q_true", "qd_true", "q", "qd", "tau_applied")]
            for a, b in zip(got, (plant.q, plant.v, qm, qdm, plant.tau_applied)):
                assert np.array_equal(a, b), (k, a - b)
            assert p.get("saturated") == plant.saturated
            saturated += plant.saturated
    assert 0 < saturated < 200


def test_plant_ee_pos_computed_when_read_equals_the_eager_one(native: tuple[Path, Path]) -> None:
    """The native plant computes ee_pos (forward kinematics) when a host reads it, not at every step: read
    after any number of unread steps, after a refused step, after fmi2Reset, or restored from a state taken
    without reading it, ee_pos is the Python plant's at that state to the bit; and a state serialises to
    the same bytes whether ee_pos was read before or not."""
    from riapc.fmi.calls import FmuInstance, StepDiscarded
    from riapc.model import robots
    from riapc.model.plant import Plant, PlantSettings

    model, n = robots.shared("puma560"), 6
    q0 = np.deg2rad([-20.0, 80.0, -45.0, 0.0, 50.0, 0.0])
    params = {"q_start": q0.tolist(), "qd_start": [0.0] * n, "tau_max": robots.PUMA560_TAU_MAX.tolist()}
    settings = PlantSettings(tau_max=robots.PUMA560_TAU_MAX)
    plant = Plant(model, settings, q0, np.zeros(n))
    tau = lambda k: 20.0 * np.sin(np.arange(n) + 0.1 * k)  # noqa: E731
    with FmuInstance(native[1], "plant", logging_on=False) as p:
        p.initialize(0.0, params)
        assert np.array_equal(p.get("ee_pos"), plant.ee_pos)  # after fmi2ExitInitializationMode
        for k in range(60):
            p.set("tau", tau(k))
            p.do_step(k * 0.001, 0.001)
            plant.step(tau(k), 0.001)
            if k % 7 == 3:  # read only now and then: between reads, steps compute nothing for ee_pos
                assert np.array_equal(p.get("ee_pos"), plant.ee_pos), k
            if k == 20:
                blob, at = p.get_state(), (plant.ee_pos, plant.get_state())  # ee_pos not read since step 17
        last = plant.ee_pos
        p.set("tau", np.full(n, np.nan))
        with pytest.raises(StepDiscarded):
            p.do_step(0.06, 0.001)
        assert np.array_equal(p.get("ee_pos"), last)  # a refused step changes nothing
        p.set_state(blob)
        assert np.array_equal(p.get("ee_pos"), at[0])
        p.set("tau", tau(21))
        p.do_step(0.021, 0.001)
        plant.state = at[1]
        plant.step(tau(21), 0.001)
        unread = p.get_state()  # ee_pos not read after this step
        assert np.array_equal(p.get("ee_pos"), plant.ee_pos)
        assert p.get_state() == unread
        p.reset()
        p.initialize(0.0, params)
        assert np.array_equal(p.get("ee_pos"), Plant(model, settings, q0, np.zeros(n)).ee_pos)

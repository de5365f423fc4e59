"""Issue 20 items 2 and 3 for both FMU kinds (pythonfmu and native): every input starts where the
reference starts, and every parameter with a fixed set of values is an FMI 2.0 enumeration.

A host that does not exchange the outputs after initialisation (an SSP runner, cofmupy) steps the
FMUs first with the inputs' start values.  With the start values of :mod:`riapc.fmi.interfaces`
(the controller's ``q``/``qd`` = the reference's first sample = the plant's ``q_start``/``qd_start``,
the plant's ``tau`` = the controller's output after initialisation) such a Jacobi master computes
exactly what our Jacobi master computes, which starts from the outputs after initialisation.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from riapc.control import catalogue, schema
from riapc.errors import FmuError
from riapc.fmi import description, interfaces
from riapc.fmi.cosim import CoSimulation, CosimParameterError, FmiCallError, FmuInstance
from riapc.model import trajectory
from riapc.model.plant import DISTURBANCE_KINDS

pytestmark = pytest.mark.fmu
H = 1e-3
#: The connectors of the closed loop: (FMU, output, FMU, input), riapc.fmi.interfaces.CONNECTIONS.
CONNECTIONS = interfaces.CONNECTIONS


def _starts(inst: FmuInstance, base: str) -> np.ndarray:
    return np.array([float(inst.variables[n].start) for n in inst.names(base)])


def jacobi_from_starts(controller_fmu: Path, plant_fmu: Path, t1: float, zero: bool = False) -> np.ndarray:
    """A Jacobi master (both FMUs stepped from the values exchanged at t_k) whose connectors start from the
    inputs' start values in the model descriptions (``zero``: at 0.0, as fmpy 0.3.32's SSP runner starts them).

    Returns the plant's ``q_true`` after each step, row k: at t_{k+1}.
    """
    with FmuInstance(controller_fmu, "c") as c, FmuInstance(plant_fmu, "p") as p:
        fmus = {"controller": c, "plant": p}
        c.initialize(0.0)
        p.initialize(0.0)
        value = {(to, b): (0.0 * _starts(fmus[to], b) if zero else _starts(fmus[to], b)) for _, _, to, b in CONNECTIONS}
        rows = []
        for k in range(int(round(t1 / H))):
            for (to, b), x in value.items():
                fmus[to].set(b, x)
            c.do_step(k * H, H)
            p.do_step(k * H, H)
            value = {(to, b): fmus[fr].get(a) for fr, a, to, b in CONNECTIONS}
            rows.append(p.get("q_true"))
        return np.array(rows)


def _pair(request: pytest.FixtureRequest, kind: str) -> tuple[Path, Path]:
    if kind == "native":
        return request.getfixturevalue("native")
    return request.getfixturevalue("controller_fmu"), request.getfixturevalue("plant_fmu")


@pytest.mark.parametrize("kind, t1", [("native", 2.0), ("pythonfmu", 0.3)])  # pythonfmu: ~10x slower per step
def test_jacobi_master_from_the_start_values_is_our_run(request: pytest.FixtureRequest, kind: str, t1: float) -> None:
    """The inputs' start values are the outputs after initialisation, bit for bit, so a Jacobi master that
    starts from them gives our Jacobi master's run exactly (both are the same arithmetic); one that starts
    every connector at 0.0 (fmpy's SSP runner) does not."""
    cf, pf = _pair(request, kind)
    with FmuInstance(cf, "c") as c, FmuInstance(pf, "p") as p:
        fmus = {"controller": c, "plant": p}
        starts = {b: _starts(fmus[to], b) for _, _, to, b in CONNECTIONS}
        c.initialize(0.0)
        p.initialize(0.0)
        for fr, a, to, b in CONNECTIONS:
            assert np.array_equal(fmus[fr].get(a), _starts(fmus[to], b)), (fr, a, to, b)
    ref = trajectory.default_reference()
    assert np.array_equal(starts["q"], ref.q[0]) and np.array_equal(starts["qd"], ref.qd[0])
    assert np.array_equal(starts["tau"], ref.tau[0]) and np.abs(starts["tau"]).max() > 1.0  # 4.84 N m at joint 3
    with CoSimulation(cf, pf, h=H, order="jacobi") as jac:
        q_ours = jac.run(0.0, t1, progress=False).q
    q_starts = jacobi_from_starts(cf, pf, t1)
    assert np.array_equal(q_starts[:-1], q_ours[1:])  # same doubles in, same operations: the same run
    kick = np.abs(jacobi_from_starts(cf, pf, t1, zero=True)[:-1] - q_ours[1:]).max()
    print(f"{kind}: connectors from the start values: 0.0 rad; from 0.0 (fmpy SSP runner): {kick:.2e} rad over {t1} s")
    assert kick > 1e-6  # the bound: starting at 0.0 kicks the loop beyond it (measured 1e-4..1e-3 rad)


@pytest.mark.parametrize("kind", ["native", "pythonfmu"])
def test_reference_inputs_start_at_the_references_first_sample(request: pytest.FixtureRequest, kind: str) -> None:
    """``q_ref``, ``qd_ref``, ``qdd_ref`` (read with ``reference_source = inputs``) start at the built-in
    reference's first sample, as ``q``/``qd`` do: declared so and held so by the FMU after initialisation."""
    cf, _ = _pair(request, kind)
    ref = trajectory.default_reference()
    with FmuInstance(cf, "c") as c:
        for base, first in (("q_ref", ref.q[0]), ("qd_ref", ref.qd[0]), ("qdd_ref", ref.qdd[0])):
            assert np.array_equal(_starts(c, base), first), base
        c.initialize(0.0)
        for base, first in (("q_ref", ref.q[0]), ("qd_ref", ref.qd[0]), ("qdd_ref", ref.qdd[0])):
            assert np.array_equal(c.get(base), first), base
    assert np.abs(ref.q[0]).max() > 1.0  # not the old start 0 (1.40 rad at joint 2)


@pytest.mark.parametrize("kind", ["native", "pythonfmu"])
def test_no_output_depends_on_an_input_directly(request: pytest.FixtureRequest, kind: str) -> None:
    """Both FMUs' outputs at a communication point are their state's (the plant's tau_applied, saturated: of the
    step taken): ``<Outputs>`` declare ``dependencies=""``, and a new plant ``tau`` changes none before a step."""
    from xml.etree import ElementTree as ET

    for fmu in _pair(request, kind):
        with zipfile.ZipFile(fmu) as z:
            outs = ET.fromstring(z.read("modelDescription.xml")).find("ModelStructure/Outputs")
        assert outs is not None and [u.get("dependencies") for u in outs] == [""] * len(outs), fmu.name
    with FmuInstance(_pair(request, kind)[1], "p") as p:
        p.initialize(0.0)
        p.do_step(0.0, H)
        before = {b: p.get(b) for b in ("q", "qd", "tau_applied", "saturated")}
        p.set("tau", [50.0] * 6)
        assert all(np.array_equal(p.get(b), before[b]) for b in before)


# ---------------------------------------------------------------------------------------- enumerations
def test_enumerations_come_from_the_catalogue_and_the_schema() -> None:
    """Every parameter with a fixed set of values is an enumeration whose items are the catalogue's FMU
    entries, the settings schema's choices or the plant's disturbance kinds, in their order, from 1."""
    c, p = interfaces.CONTROLLER, interfaces.PLANT
    assert [i.name for i in c["controller"].items] == list(catalogue.fmu_names())
    assert [i.value for i in c["controller"].items] == list(range(1, len(catalogue.fmu_names()) + 1))
    assert [i.description for i in c["controller"].items] == [catalogue.get(n).description for n in catalogue.fmu_names()]
    assert [i.name for i in p["dist_kind"].items] == list(DISTURBANCE_KINDS)
    for v in c.select("parameter", "settings."):
        s = schema.of(v.feeds.split(".", 1)[1])
        if s.kind == "str":
            assert v.type == "Integer" and [i.name for i in v.items] == list(s.choices), v.name
    for table in (c, p):
        assert not [v.name for v in table if v.type == "String"]  # no String variable is left
        for v in table.select("parameter"):
            assert v.start_values(6)[0] in v.choices if v.items else True
    assert c["controller"].start_values(6) == [c["controller"].item_value("riapc")]
    assert c["controller"].check(0, "controller") == (
        "parameter controller = 0: expected one of lq (1), lq_robust (2), iapc (3), riapc (4)")
    with pytest.raises(FmuError, match="'pid' is not one of lq"):
        c["controller"].item_value("pid")


@pytest.mark.parametrize("kind", ["native", "pythonfmu"])
def test_enumerations_in_the_model_description_and_by_setinteger(request: pytest.FixtureRequest, kind: str) -> None:
    """``<Enumeration declaredType>`` variables of ``TypeDefinitions`` types; fmpy validates them; fmpy's
    ``setInteger`` sets them by value, the master by item name; a value past the items is refused naming them."""
    cf, pf = _pair(request, kind)
    for fmu in (cf, pf):
        assert validate_fmu(str(fmu)) == []
    md = description.read(cf)
    # the native core serves lm only (schema native=("lm",)): its FMU declares that item, with the same value
    served = ("lm",) if kind == "native" else ("lm", "lt", "lmt", "lmt_qp")
    assert md.by_name["interpolation"].items == tuple(
        (i.name, i.value) for i in interfaces.CONTROLLER["interpolation"].items if i.name in served)
    assert md.by_name["interpolation"].items[0] == ("lm", 1)
    assert {v.name for v in md.variables if v.type == "Enumeration"} == {
        v.name for v in interfaces.CONTROLLER if v.items is not None}
    assert description.read(pf).by_name["dist_kind"].items[2] == ("torque_pulse", 3)
    with FmuInstance(cf, "c") as c:
        c.fmu.setupExperiment(startTime=0.0)
        c.fmu.enterInitializationMode()
        c.fmu.setInteger([c.variables["controller"].value_reference], [interfaces.CONTROLLER["controller"].item_value("lq")])
        c.set("discretization", "zoh")
        c.fmu.exitInitializationMode()
        assert c.get("controller") == "lq" and c.get("discretization") == "zoh"
        assert c.fmu.getInteger([c.variables["discretization"].value_reference]) == [2]
    with FmuInstance(pf, "p") as p:
        with pytest.raises(CosimParameterError, match="earthquake.*position_jump \\(1\\)"):
            p.set("dist_kind", "earthquake")  # by name: refused before the FMU sees it
        # by value: the FMU refuses it at fmi2ExitInitializationMode (native: fmi2Error; pythonfmu: a logged error)
        with pytest.raises((CosimParameterError, FmiCallError), match="dist_kind = 9: expected one of position_jump \\(1\\), sensor"):
            p.initialize(0.0, {"dist_kind": 9})


def test_integers_for_a_host_without_enumerations(native: tuple[Path, Path], tmp_path: Path) -> None:
    """``enumerations=False``: the same parameters as Integers with their items in the description, which OSP
    libcosim 0.0.6 (it skips FMI 2.0 enumerations) sets: its Jacobi loop with ``controller = lq`` is our
    Jacobi master's with ``controller = lq`` to round-off (the other libcosim tests' 1e-12 rad)."""
    import json
    import subprocess
    import sys

    from test_cosim import LIBCOSIM_RUNNER

    from riapc.fmi import native_build

    pair = tuple(native_build.build(t, tmp_path, enumerations=False) for t in (interfaces.CONTROLLER, interfaces.PLANT))
    md = description.read(pair[0])
    assert validate_fmu(str(pair[0])) == [] and not [v for v in md.variables if v.type == "Enumeration"]
    lq = interfaces.CONTROLLER["controller"].item_value("lq")
    assert md.by_name["controller"].type == "Integer" and "[lq = 1, lq_robust = 2, iapc = 3, riapc = 4]" in (
        md.by_name["controller"].description)
    assert md.guid != description.read(native[0]).guid  # another description: another GUID
    with zipfile.ZipFile(pair[0]) as z:
        page = z.read("documentation/index.html").decode()
    assert "<td>interpolation</td><td>parameter</td><td>fixed</td><td>Integer</td>" in page and "Enumeration" not in page
    line = "    ex.real_initial_value(pi, vr[pi][name], float(value))\n"
    assert line in LIBCOSIM_RUNNER
    runner = LIBCOSIM_RUNNER.replace(line, "    if name.startswith('c:'):\n        ex.integer_initial_value(ci, vr[ci][name[2:]], int(value))\n"
                                           "    else:\n    " + line)
    script = tmp_path / "run_libcosim.py"
    script.write_text(runner)
    out = tmp_path / "q.npy"
    proc = subprocess.run([sys.executable, str(script), str(pair[0]), str(pair[1]), "0.0", "0.5", str(H),
                           json.dumps({"c:controller": lq, "payload_mass": 2.0}), str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "not supported" not in proc.stdout + proc.stderr, proc.stdout[-2000:] + proc.stderr[-2000:]
    q_lc = np.load(out)  # row j: plant q after the step at t_j
    runs = {}
    for name in ("lq", "riapc"):
        with CoSimulation(*pair, h=H, order="jacobi") as jac:
            runs[name] = jac.run(0.0, 0.5, {"controller": interfaces.CONTROLLER["controller"].item_value(name)},
                                 {"payload_mass": 2.0}, progress=False).q  # an Integer: by value; a payload to reject
    d_lq, d_riapc = np.abs(q_lc[:-1] - runs["lq"][1:]).max(), np.abs(q_lc[:-1] - runs["riapc"][1:]).max()
    print(f"libcosim, controller = lq as an Integer: {d_lq:.1e} rad from our lq run, {d_riapc:.1e} rad from riapc")
    assert d_lq < 1e-12 < d_riapc  # the setting reached the FMU (riapc rejects the payload otherwise)

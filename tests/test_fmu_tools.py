"""All four FMUs (pythonfmu and native, controller and plant) in the tools users trust (issue 20 items 4, 5):
fmpy.validate and fmu-manipulation-toolbox's checker with no warning, the documentation inside each FMU
(riapc.fmi.docpage), what the pythonfmu FMUs ship, and the container of fmu-manipulation-toolbox 2.0
running the native pair."""

from __future__ import annotations

import html
import re
import shutil
import struct
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from riapc.errors import FmuBuildError
from riapc.fmi import description, docpage, fmubuild, interfaces

FOUR = ("pythonfmu controller", "pythonfmu plant", "native controller", "native plant")
#: The FMI cross-check rules accept FMUs up to 10 MB.
MAX_BYTES = 10 * 1024 * 1024


@pytest.fixture(params=FOUR)
def fmu(request: pytest.FixtureRequest) -> tuple[str, Path]:
    """``(label, path)`` of each of the four FMUs."""
    kind, role = request.param.split()
    if kind == "native":
        return request.param, request.getfixturevalue("native")[0 if role == "controller" else 1]
    return request.param, request.getfixturevalue(f"{role}_fmu")


def _tool(name: str) -> str:
    exe = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    assert exe is not None, f"{name} (fmu-manipulation-toolbox, the test extra) is not installed"
    return exe


def _levels(out: str) -> list[tuple[str, str]]:
    """``(level, message)`` of each line fmu-manipulation-toolbox logged (ANSI colours stripped)."""
    plain = re.sub(r"\x1b\[[0-9;]*m", "", out)
    return [(m.group(1), m.group(2)) for m in re.finditer(r"^(\w+)\s*\|\s?(.*)$", plain, re.M)]


# ------------------------------------------------------------------ checkers
def test_fmpy_validate_finds_nothing(fmu: tuple[str, Path]) -> None:
    from fmpy.validation import validate_fmu

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        problems = validate_fmu(str(fmu[1]))
    assert problems == [], fmu[0]
    assert [str(w.message) for w in caught] == [], fmu[0]


def test_fmutool_check_has_no_warning(fmu: tuple[str, Path]) -> None:
    proc = subprocess.run([_tool("fmutool"), "-input", str(fmu[1]), "-check"], capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    levels = _levels(out)
    assert levels and {level for level, _ in levels} == {"INFO"}, out  # no WARNING, ERROR or CRITICAL line
    assert "No semantic error" in out and "compliant with FMI-2.0" in out, out


# ------------------------------------------------------------------ the documentation inside
def _page_rows(page: str) -> dict[str, list[str]]:
    rows = {}
    for tr in re.findall(r"<tr>(.*?)</tr>", page.split("<tbody>", 1)[1].split("</tbody>", 1)[0]):
        cells = [html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", tr)]
        rows[cells[0].split("[", 1)[0]] = cells
    return rows


def _value(text: str | None, typ: str) -> float | str:
    assert text is not None
    if typ == "String":
        return text
    return float(text in ("true", "1")) if typ == "Boolean" else float(text)


def test_documentation_describes_every_variable_as_the_model_description_does(fmu: tuple[str, Path]) -> None:
    """documentation/index.html: one row per table variable with the causality, variability, type, unit and
    start values of the FMU's own modelDescription.xml, and the paper's equation; model.png is a 128 px PNG."""
    with zipfile.ZipFile(fmu[1]) as z:
        names = set(z.namelist())
        assert {"model.png", "documentation/index.html", "documentation/model.png"} <= names, fmu[0]
        page = z.read("documentation/index.html").decode("utf-8")
        png = z.read("model.png")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", png[16:24]) == (128, 128)
    md = description.read(fmu[1])
    table = interfaces.by_model_name(md.model_name)
    rows = _page_rows(page)
    assert list(rows) == [v.name for v in table], fmu[0]
    by = md.by_name
    for var in table:
        name_cell, causality, variability, typ, start, unit, _range, desc, paper = rows[var.name]
        scalars = md.names(var.name)
        assert name_cell == (var.name if not var.is_vector else f"{var.name}[1..{len(scalars)}]")
        first = by[scalars[0]]
        assert (causality, variability, typ) == (first.causality, first.variability, first.type), var.name
        assert unit.split(" ")[0] == (first.unit or ("-" if first.type == "Real" else "")), var.name
        assert desc == var.description and paper, var.name
        if causality != "output" and first.type == "Enumeration":  # the page names the start's item
            assert var.item_value(start) == int(first.start) and _range == " | ".join(
                f"{a} = {b}" for a, b in first.items), var.name
        elif causality != "output":  # the model description's start values, as the page writes them
            values = [_value(by[s].start, first.type) for s in scalars]
            shown = [start] if first.type == "String" else [_value(x, first.type) for x in start.split(" ")]
            shown = shown * len(values) if len(shown) == 1 else shown
            if first.type == "String":
                assert shown == values, var.name
            else:  # the page prints 6 significant digits (%.6g): a relative rounding error <= 5e-6
                np.testing.assert_allclose(shown, values, rtol=5e-6, atol=0, err_msg=var.name)
    for a, out, b, inp in interfaces.CONNECTIONS:
        assert f"{a}.{out}[1..6]" in page and f"{b}.{inp}[1..6]" in page
    platforms = sorted({n.split("/")[1] for n in names if n.startswith("binaries/")})
    assert ", ".join(platforms) in page


@pytest.mark.parametrize("which", [0, 1], ids=["controller", "plant"])
def test_the_pages_fmpy_example_runs(native: tuple[Path, Path], tmp_path: Path, which: int) -> None:
    """The minimal fmpy example of each native FMU's page runs as printed, beside the FMU."""
    with zipfile.ZipFile(native[which]) as z:
        page = z.read("documentation/index.html").decode("utf-8")
    code = html.unescape(re.search(r"<pre><code>(.*?)</code></pre>", page, re.S).group(1))
    shutil.copy(native[which], tmp_path / native[which].name)
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert np.isfinite(float(proc.stdout.split()[-1])), proc.stdout


def test_the_pages_paper_column_agrees_with_the_glossary() -> None:
    """Every FMU variable docs/glossary.md names gets, on its FMU's page, the glossary's symbol and equation numbers."""
    from riapc.fmi.variables import base_name

    text = (Path(__file__).resolve().parents[1] / "docs" / "glossary.md").read_text(encoding="utf-8")
    checked = 0
    for row in (line.split("|")[1:-1] for line in text.splitlines() if line.startswith("|") and "FMU" in line):
        symbol, meaning, code = (c.strip() for c in row[:3])
        numbers = re.findall(r"\d+(?:\.\d+)?", " ".join(re.findall(r"\((?:eqs?\. )?([\d., ]+)\)", meaning)))
        names = [base_name(n) for n in re.findall(r"`([^`]+)`", code.split("FMU", 1)[1])]
        for table in (interfaces.CONTROLLER, interfaces.PLANT):
            kind = docpage.kind_of(table)
            for var in table:
                if not any(var.name == n or (n.endswith("*") and var.name.startswith(n[:-1])) for n in names):
                    continue
                ref = docpage.paper_ref(var, kind)
                assert symbol == "—" or symbol in ref, (var.name, symbol, ref)
                assert all(x in ref for x in numbers), (var.name, numbers, ref)
                checked += 1
    assert checked == 21  # 14 names, tau_max in both FMUs, dist* six variables


def test_the_icon_and_the_page_are_deterministic() -> None:
    """Two builds give the same bytes (no time stamp or version in the PNG)."""
    docpage.model_png.cache_clear()
    a = docpage.documentation_files(interfaces.PLANT, 6, native=True)
    docpage.model_png.cache_clear()
    assert docpage.documentation_files(interfaces.PLANT, 6, native=True) == a
    assert docpage.model_png("controller") != docpage.model_png("plant")
    assert docpage.kind_of(interfaces.CONTROLLER.with_model_name("Other")) == "controller"  # by its torque output
    with pytest.raises(FmuBuildError, match="not a riapc FMU table"):
        docpage.documentation_files(interfaces.Interface("Other", (interfaces.PLANT["q"],)), 6, native=True)


# ------------------------------------------------------------------ what the pythonfmu FMUs ship
def test_pythonfmu_fmus_ship_only_what_runs(controller_fmu: Path, plant_fmu: Path) -> None:
    """Binaries of the build's platform only (the win64 DLL pythonfmu packs imports python3.dll, and
    resources/riapc holds a core compiled for this platform), no native FMU binaries, <= 10 MB."""
    for fmu in (controller_fmu, plant_fmu):
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
        assert {n.split("/")[1] for n in names if n.startswith("binaries/")} == {fmubuild.run_platform()}, fmu.name
        assert not [n for n in names if "_fmu_bin" in n], fmu.name
        assert fmu.stat().st_size <= MAX_BYTES, (fmu.name, fmu.stat().st_size)


def test_repack_drops_other_platforms_and_the_native_binaries(tmp_path: Path) -> None:
    """What an installed riapc would pack (riapc/_fmu_bin, 10.2 MB) and pythonfmu's win64 DLL are dropped."""
    fmu = tmp_path / "X.fmu"
    here = fmubuild.run_platform()
    with zipfile.ZipFile(fmu, "w") as z:
        for name in ("binaries/win64/X.dll", f"binaries/{here}/X.so", "resources/riapc/_fmu_bin/libpinocchio_default.so",
                     "resources/riapc/fmi/slave.py", "modelDescription.xml"):  # fmt: skip
            z.writestr(name, b"x")
    fmubuild._repack(fmu, {"modelDescription.xml": b"new", "model.png": b"png"}, here)
    with zipfile.ZipFile(fmu) as z:
        assert sorted(z.namelist()) == sorted([f"binaries/{here}/X.so", "resources/riapc/fmi/slave.py",
                                               "modelDescription.xml", "model.png"])  # fmt: skip
        assert z.read("modelDescription.xml") == b"new"
    with pytest.raises(FmuBuildError, match="no binaries/darwin64/"):
        fmubuild._repack(fmu, {}, "darwin64")


# ------------------------------------------------------------------ fmu-manipulation-toolbox's container
def container_csv(plant: str, controller: str, n: int, plant_starts: dict[str, float]) -> str:
    """A container description (fmucontainer's CSV) of the closed loop: the links of
    :data:`riapc.fmi.interfaces.CONNECTIONS`, the plant's ``q`` as outputs, start values for the plant."""
    fmus = {"plant": plant, "controller": controller}
    rows = ["rule;from_fmu;from_port;to_fmu;to_port", f"FMU;{controller};;;", f"FMU;{plant};;;"]
    for a, out, b, inp in interfaces.CONNECTIONS:
        rows += [f"LINK;{fmus[a]};{out}[{i}];{fmus[b]};{inp}[{i}]" for i in range(1, n + 1)]
    rows += [f"OUTPUT;{plant};q[{i}];;q[{i}]" for i in range(1, n + 1)]
    rows += [f"START;{plant};{name};{float(value)!r};" for name, value in plant_starts.items()]
    return "\n".join(rows) + "\n"


def test_container_runs_the_native_pair_as_our_jacobi_master(native: tuple[Path, Path], tmp_path: Path) -> None:
    """fmucontainer (fmu-manipulation-toolbox 2.0) packs both native FMUs into one FMU; fmpy runs it over
    4.5-5.5 s with a 0.05 rad position jump at 4.8 s.  Its schedule is Jacobi (both FMUs stepped from the
    values exchanged at t_k): equal to riapc's Jacobi master to the bit (the same binaries fed the same
    doubles in the same order)."""
    from fmpy import simulate_fmu

    from riapc.fmi.master import CoSimulation
    from riapc.model import trajectory

    ref = trajectory.default_reference()
    k = ref.index(4.5)
    jump = [0.0, 0.05, -0.05, 0.0, 0.0, 0.0]
    plant = {"q_start": ref.q[k], "qd_start": ref.qd[k], "dist1_time": 4.8, "dist1_size": jump}
    flat = {f"{b}[{i + 1}]": float(plant[b][i]) for b in ("q_start", "qd_start", "dist1_size") for i in range(6)}
    flat["dist1_time"] = 4.8
    for f in native:
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "loop.csv").write_text(container_csv(native[1].name, native[0].name, 6, flat))
    proc = subprocess.run([_tool("fmucontainer"), "-container", "loop.csv:0.001", "-fmu-directory", str(tmp_path),
                           "-no-auto-input", "-no-auto-output", "-no-auto-link"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0 and (tmp_path / "loop.fmu").is_file(), out
    names = [f"q[{i}]" for i in range(1, 7)]
    res = simulate_fmu(str(tmp_path / "loop.fmu"), start_time=4.5, stop_time=5.5, step_size=1e-3, output_interval=1e-3,
                       output=names)  # fmt: skip
    q_container = np.column_stack([res[n] for n in names])
    with CoSimulation(*native, h=1e-3, order="jacobi") as jac:
        q_jacobi = jac.run(4.5, 5.5, {}, plant, progress=False).q
    assert q_container.shape == (1001, 6) and q_jacobi.shape == (1000, 6)
    assert np.ptp(q_jacobi[:, 1]) > 0.05  # the jump and the arm's motion are in the window
    np.testing.assert_array_equal(q_container[:1000], q_jacobi)

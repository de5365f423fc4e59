"""The second README command reuses the first one's build (issue 18 item 6): scikit-build-core's kept
build folder, and native/cmake/stage_headers.py, which gives the build requirements' headers stable,
content-keyed paths (docs/native.md, "Rebuilds")."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "native" / "cmake" / "stage_headers.py"

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def _stage():
    spec = importlib.util.spec_from_file_location("stage_headers", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_build_dir_is_kept_ignored_and_never_packaged() -> None:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["scikit-build"]
    assert cfg["build-dir"] == "build/{wheel_tag}"
    assert "build/" in cfg["sdist"]["exclude"]  # the sdist; the wheel holds only wheel.packages
    assert set(cfg["wheel"]["packages"]) == {"riapc", "riapc/fmu_src", "riapc/scenarios"}
    assert "build/" in (ROOT / ".gitignore").read_text().splitlines()


def test_same_content_same_copy_other_content_another(tmp_path: Path) -> None:
    """Two build environments with the same headers (new paths, new file times) give one copy, used
    as it is; a changed header gives another copy (and the old one goes)."""
    st = _stage()
    files = {"inc/a.h": "int a;\n", "inc/sub/b.h": "int b;\n", "inc/__pycache__/x.pyc": "junk"}
    env1 = _tree(tmp_path / "env1" / "site", files) / "inc"
    env2 = _tree(tmp_path / "env2" / "site", files) / "inc"
    os.utime(env2 / "a.h", (1e9, 1e9))
    dest = tmp_path / "build" / "_deps"
    first = st.stage(env1, dest, "hdr")
    stamp = (first / "a.h").stat().st_mtime_ns
    second = st.stage(env2, dest, "hdr")
    assert second == first and (second / "a.h").stat().st_mtime_ns == stamp  # not copied again
    assert (first / "sub" / "b.h").read_text() == "int b;\n" and not (first / "__pycache__").exists()
    (env2 / "sub" / "b.h").write_text("int b2;\n")
    third = st.stage(env2, dest, "hdr")
    assert third != first and (third / "sub" / "b.h").read_text() == "int b2;\n"
    assert sorted(p.name for p in dest.iterdir()) == [third.name]
    (env2 / "sub" / "b.h").write_text("int b;\n")
    assert st.content_key(env2) == st.content_key(env1)


def test_record_hashes_are_the_key(tmp_path: Path) -> None:
    """A wheel's RECORD hash stands for its file's content (so that 200 MB of headers are not read
    again at each build)."""
    st = _stage()
    site = tmp_path / "site"
    _tree(site, {"pkg/h.h": "x\n"})
    info = site / "pkg-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: pkg\nVersion: 1.0\n")
    (info / "RECORD").write_text("pkg/h.h,sha256=AAAA,2\n")
    assert st._recorded(site / "pkg") == {"h.h": "AAAA"}
    key = st.content_key(site / "pkg")
    (info / "RECORD").write_text("pkg/h.h,sha256=BBBB,2\n")
    assert st.content_key(site / "pkg") != key


def test_auto_copies_only_a_temporary_environment(tmp_path: Path) -> None:
    """``--auto``: pip's isolated environment (outside this Python's prefix, or under the temporary
    folder) is copied; a kept virtual environment's own site-packages is used in place."""
    import tempfile

    st = _stage()
    prefix = Path(sys.prefix).resolve()
    if not prefix.is_relative_to(Path(tempfile.gettempdir()).resolve()):  # a kept venv (not CI's /tmp one)
        assert not st.temporary(prefix / "lib")
    assert st.temporary(Path(tempfile.gettempdir()) / "pip-build-env-x" / "overlay")
    src = _tree(tmp_path / "env" / "site", {"inc/a.h": "1\n"}) / "inc"
    out = subprocess.run([sys.executable, str(SCRIPT), "--auto", str(src), str(tmp_path / "dest"), "hdr"],
                         capture_output=True, text=True, check=True).stdout.strip()
    assert Path(out).parent == tmp_path / "dest" and (Path(out) / "a.h").is_file()  # /tmp: a copy
    bad = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "missing"), str(tmp_path), "x"],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "is not a folder" in bad.stderr

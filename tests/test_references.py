"""Comments and docs point to files that exist (issue 19, item 5): every repository path written in the
sources or the docs names a file or folder of the checkout (or a compiled part of an install)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Paths that exist only in an installed riapc (compiled by pip install ., or the wheel's package layout:
#: fmu_src/ and scenarios/ are installed as riapc/fmu_src, riapc/scenarios).
COMPILED = {"riapc/_native", "riapc/_fmu_bin", "riapc/fmu_src", "riapc/scenarios"}
#: Build products (in a build folder, never in the checkout).
_BUILT = (".o", ".so", ".a")
#: A repository path (one after ":" is a git object, ``git show REV:path``, and may be gone from the tree).
_PATH = re.compile(r"(?<![\w/.:])((?:riapc|docs|native|tests|fmu_src|scenarios|sweeps)/[\w./-]*\w)")


def _texts() -> list[Path]:
    out = [ROOT / "README.md"]
    for pattern in ("riapc/**/*.py", "fmu_src/*.py", "tests/*.py", "docs/**/*.md", "native/**/*.[ch]pp"):
        out += [p for p in ROOT.glob(pattern) if "__pycache__" not in p.parts]
    return out


def test_every_written_path_exists() -> None:
    missing = []
    for f in _texts():
        for m in _PATH.finditer(f.read_text()):
            path = m.group(1)
            if ("<" in path or "*" in path or path in COMPILED or path.startswith(("tests/golden/", "riapc/_"))
                    or path.endswith(_BUILT) or "/CMakeFiles/" in path):
                continue
            if not (ROOT / path).exists() and not (ROOT / "native" / "include" / path).exists():  # C++ includes
                missing.append(f"{f.relative_to(ROOT)}: {path}")
    assert missing == []

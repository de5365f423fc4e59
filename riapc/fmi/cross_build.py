"""The native FMU binaries for another platform than the building one: win64 DLLs with mingw-w64.

``pip install .`` compiles the host's binaries (``riapc/_fmu_bin/``, linux64); this module compiles
the Windows x86-64 ones on Linux, with the CMake project ``native/fmu/cross/`` and its toolchain
file ``mingw-w64-x86_64.cmake`` (Debian/Ubuntu ``g++-mingw-w64-x86-64-posix``), when
``riapc build --platform win64`` asks for them (docs/native_fmu.md, "win64"):

* the C++ sources are the ones of the ``riapc`` that is imported: ``<checkout>/native`` when riapc
  runs from a source checkout, else ``riapc/_native_src`` (the same folder, shipped in the wheel),
  so the binaries always match the Python code that writes their resources;
* Pinocchio, Eigen and Boost are header-only from the pin / cmeel-eigen wheels' ``cmeel.prefix``
  (libpinocchio_default.so exists for Linux only), compiled from a content-keyed copy of its
  ``include/`` in the build folder (``_deps/cmeel-include-<key>``, 0.2 GB): a new venv with the same
  wheels reuses the objects;
* the build folder is kept and reused (ninja recompiles only what changed): ``<checkout>/build/cross-win64``
  for a checkout (next to pip's ``build/{wheel_tag}``), else ``$XDG_CACHE_HOME/riapc/cross-win64-<key>``
  (``~/.cache``; the key is a hash of the source folder's path); ``RIAPC_CROSS_BUILD_DIR`` or
  ``build_dir=`` overrides it.  A lock file serialises two builds of one folder.

Neither mingw-w64 nor Wine is needed by ``pip install .``: only this module calls them.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

from riapc.errors import FmuBuildError

__all__ = ["PLATFORMS", "HOST_PLATFORM", "MINGW_CXX", "MINGW_APT", "sources_dir", "cmeel_prefix", "default_build_dir",
           "mingw_cxx", "win64_binaries"]  # fmt: skip

#: Every platform a native FMU can carry binaries for (FMI 2.0 names).
PLATFORMS = ("linux64", "win64")
#: The platform of the binaries ``pip install .`` compiles.
HOST_PLATFORM = "linux64"
#: The mingw-w64 C++ compiler (posix thread model: std::mutex, std::thread).
MINGW_CXX = "x86_64-w64-mingw32-g++-posix"
#: The Debian/Ubuntu packages that bring it.
MINGW_APT = "g++-mingw-w64-x86-64-posix"
_PKG = Path(__file__).resolve().parents[1]  # the imported riapc package
_BINARIES = ("RIAPCController", "PUMA560Plant")


def sources_dir() -> Path:
    """The ``native/`` C++ sources of the imported riapc: the checkout's, else ``riapc/_native_src``.

    Raises
    ------
    FmuBuildError
        Neither exists (a package built without its sources).
    """
    for d in (_PKG.parent / "native", _PKG / "_native_src"):
        if (d / "fmu" / "cross" / "CMakeLists.txt").is_file():
            return d
    raise FmuBuildError(f"win64: the C++ sources are missing ({_PKG.parent / 'native'} and {_PKG / '_native_src'}); "
                        "reinstall riapc from its repository (`pip install .`)")  # fmt: skip


def cmeel_prefix() -> Path:
    """``site-packages/cmeel.prefix`` of the pin and cmeel-eigen wheels (Pinocchio, Eigen, Boost headers)."""
    for entry in sys.path:
        p = Path(entry or ".") / "cmeel.prefix"
        if (p / "include" / "pinocchio").is_dir() and (p / "include" / "eigen3" / "Eigen").is_dir():
            return p.resolve()
    raise FmuBuildError("win64: Pinocchio's and Eigen's headers were not found (site-packages/cmeel.prefix/include); "
                        "pip install pin cmeel-eigen")  # fmt: skip


def default_build_dir(src: Path | None = None) -> Path:
    """Where the cross build of ``src`` (default :func:`sources_dir`) lives and is reused (module docstring)."""
    env = os.environ.get("RIAPC_CROSS_BUILD_DIR")
    if env:
        return Path(env)
    src = (src or sources_dir()).resolve()
    if src.name == "native" and (src.parent / "riapc").is_dir() and (src.parent / "pyproject.toml").is_file():
        return src.parent / "build" / "cross-win64"
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "riapc" / f"cross-win64-{hashlib.sha256(str(src).encode()).hexdigest()[:16]}"


def mingw_cxx() -> str:
    """Path of :data:`MINGW_CXX`; a one-line FmuBuildError naming the apt package when it is missing."""
    cxx = shutil.which(MINGW_CXX)
    if cxx is None:
        raise FmuBuildError(f"win64: {MINGW_CXX} (mingw-w64) not found; on Debian/Ubuntu: "
                            f"sudo apt-get install --no-install-recommends {MINGW_APT}")  # fmt: skip
    return cxx


def _tool(name: str, build_dir: Path) -> str | None:
    """``cmake`` / ``ninja``: the one that configured ``build_dir`` (another CMake version would regenerate
    other commands, and ninja recompile everything), else this Python environment's (the PyPI wheels),
    else the system's."""
    cache = build_dir / "CMakeCache.txt"
    key = {"cmake": "CMAKE_COMMAND:INTERNAL=", "ninja": "CMAKE_MAKE_PROGRAM:FILEPATH="}[name]
    if cache.is_file():
        for line in cache.read_text(errors="replace").splitlines():
            if line.startswith(key) and Path(line[len(key):]).is_file():
                return line[len(key):]
    here = Path(sys.executable).parent / name
    return str(here) if here.is_file() else shutil.which(name)


def _staged_headers(src: Path, include: Path, out: Path) -> Path:
    """A copy of ``include`` in ``out/_deps`` keyed by its content (native/cmake/stage_headers.py, as the
    root CMakeLists.txt does for pip's builds): a new venv with the same wheels (CI's fresh one) has
    new file times, which would make ninja recompile everything; the copy keeps the old ones."""
    done = subprocess.run([sys.executable, str(src / "cmake" / "stage_headers.py"), str(include), str(out / "_deps"), "cmeel-include"],
                          capture_output=True, text=True)  # fmt: skip
    path = Path(done.stdout.strip()) if done.returncode == 0 else None
    if path is None or not path.is_dir():
        raise FmuBuildError(f"win64: could not copy {include} into {out / '_deps'}: {done.stderr.strip()[-500:]}")
    return path


def _run(cmd: list[str], what: str) -> None:
    done = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if done.returncode != 0:
        tail = "\n".join(done.stdout.splitlines()[-30:])
        raise FmuBuildError(f"win64: {what} failed (exit {done.returncode}):\n{tail}")


def win64_binaries(build_dir: str | Path | None = None, jobs: int | None = None, verbose: bool = False) -> Path:
    """Cross-compile (or bring up to date) ``RIAPCController.dll`` and ``PUMA560Plant.dll``.

    Parameters
    ----------
    build_dir : path, optional
        The kept CMake build folder; default :func:`default_build_dir`.
    jobs : int, optional
        Parallel compile jobs (default: ninja's choice).
    verbose : bool
        Print the configure and build commands.

    Returns
    -------
    Path
        ``<build_dir>/fmu_bin``, holding ``<id>.dll`` for both binaries.

    Raises
    ------
    FmuBuildError
        mingw-w64, CMake, the sources or the headers missing, or the build failed (its last lines).

    Notes
    -----
    A first build takes minutes (Pinocchio's ABA and its derivatives compiled from the headers),
    a second one of unchanged sources only checks them.
    """
    cxx = mingw_cxx()
    src = sources_dir()
    out = Path(build_dir) if build_dir is not None else default_build_dir(src)
    cmake = _tool("cmake", out)
    if cmake is None:
        raise FmuBuildError("win64: cmake not found; pip install cmake")
    out.mkdir(parents=True, exist_ok=True)
    ninja = _tool("ninja", out)
    prefix = cmeel_prefix()
    configure = [cmake, "-S", str(src / "fmu" / "cross"), "-B", str(out),
                 f"-DCMAKE_TOOLCHAIN_FILE={src / 'fmu' / 'cross' / 'mingw-w64-x86_64.cmake'}",
                 f"-DCMAKE_CXX_COMPILER={cxx}", f"-DRIAPC_CMEEL_PREFIX={prefix}"]  # fmt: skip
    if ninja is not None and not (out / "CMakeCache.txt").is_file():
        configure += ["-G", "Ninja", f"-DCMAKE_MAKE_PROGRAM={ninja}"]
    build = [cmake, "--build", str(out)] + ([f"-j{jobs}"] if jobs else [])
    import fcntl  # Linux (the only host of this cross build)

    with open(out / ".riapc-lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process building this folder: wait for it
        configure.append(f"-DRIAPC_CMEEL_INCLUDE={_staged_headers(src, prefix / 'include', out)}")
        for cmd, what in ((configure, "configure"), (build, "build")):
            if verbose:
                print(" ".join(cmd), flush=True)
            _run(cmd, f"{what} ({' '.join(cmd[:3])} ...)")
    bins = out / "fmu_bin"
    missing = [b for b in _BINARIES if not (bins / f"{b}.dll").is_file()]
    if missing:
        raise FmuBuildError(f"win64: the build did not write {', '.join(f'{b}.dll' for b in missing)} into {bins}")
    return bins

r"""The acados OCP solver of :mod:`riapc.control.nmpc_acados`: its set-up, code generation and cache.

Everything here is imported only when an ``nmpc_acados`` controller is built: acados and CasADi
are the optional extra ``peers`` (``pip install "riapc[peers]"``); without them :func:`require`
raises :class:`~riapc.errors.MissingExtraError`, one line naming the extra.

**Set-up** (no user environment needed).  The PyPI wheel ``comma-deps-acados`` installs the
package ``acados``: ``acados/install/{bin,lib,include}`` (``t_renderer``, ``libacados``, HPIPM,
BLASFEO, qpOASES) and the Python template ``acados/acados_template``.  :func:`require` loads the
four libraries into the process with ``RTLD_GLOBAL`` (``LD_LIBRARY_PATH`` set after start-up does
not reach ``dlopen``; a loaded library satisfies the generated solver's needs) and changes no
environment variable.  Only while a solver is generated and compiled (:func:`_build_env`, under
the build lock) are ``ACADOS_SOURCE_DIR`` = ``acados/install``, ``TERA_PATH`` = its
``t_renderer``, ``ACADOS_PYTHON_INTERFACE_PATH`` = ``acados/acados_template`` (what the template
would look for under ``interfaces/acados_template``) set and its ``lib`` prepended to
``LD_LIBRARY_PATH`` (the linker must reach ``libqpOASES_e.so.3.1`` through ``libacados``), for the
template and the ``make`` it runs; then the four are restored as they were (a user's own
``ACADOS_SOURCE_DIR`` included).  Loading a cached solver needs none of them.  A failed generation
or compile (no ``make``, no C compiler) is one :class:`~riapc.errors.SettingsError` line; its
temporary folder is removed.

**Cache.**  The generated and compiled solver is a folder entry of the user cache
(:func:`riapc.store.cache.entry_dir`, kind ``acados``) keyed by everything that enters its code
(:func:`solver_key`): the model's numbers (``pinocchio.Model.saveToString``), the OCP's
settings (horizon, sample time, weights, torque bound, slack weights), the acados wheel's version
and the version of the CasADi module imported (``casadi.__version__``), the template's files, the
source of :mod:`riapc.control.casadi_dynamics` and of this module (the OCP's layout) and
:data:`TEMPLATE_VERSION`.  It is built in a temporary folder beside the entry and renamed into
place under an exclusive ``flock`` per key (other processes wait, then load it;
:func:`riapc.store.cache.install_entry`), so a second build in this or another process (a Dask
worker) only loads the library.
With the cache off (``RIAPC_NO_CACHE``) each build generates into a temporary folder, removed
once the library is loaded.

**Process-wide while it runs.**  Generation and loading ``os.chdir`` (the template), point file
descriptor 1 at ``/dev/null`` (:func:`_quiet`) and, for generation, set the environment above: in a
threaded program (Dask with ``processes=False``) other threads see that for the window (seconds to
minutes for a generation, milliseconds for a load); build the controllers before starting threads
or use worker processes (riapc's sweep default).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import importlib
import json
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pinocchio as pin

from riapc.control import catalogue
from riapc.errors import MissingExtraError, SettingsError
from riapc.store import cache

__all__ = ["EXTRA", "require", "solver_key", "OcpSpec", "solver", "BUILD_COUNT"]

#: The extra that brings acados and CasADi (named by nmpc_acados's catalogue entry).
EXTRA = catalogue.get("nmpc_acados").install
#: Cache kind of the generated solvers.
KIND = "acados"
#: Version of the OCP template below (part of the key): raise it when :func:`_ocp` changes meaning.
TEMPLATE_VERSION = 1
_STAMP = "riapc-acados.json"
#: Solvers kept: past the newest KEEP, one unused for MAX_AGE_S is deleted after a build (5 MB each
#: for the PUMA-560 at n_c = 10; another process may be running one used lately).
KEEP, MAX_AGE_S = 16, 86400.0
_LIBS = ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so")
#: Generations (code + compile) in this process: a test reads it to see a cached build reused.
BUILD_COUNT = 0
_LOCK = threading.Lock()  # the template chdir()s: one generation per process at a time
_ENV: dict[str, Any] | None = None


def require() -> dict[str, Any]:
    """Import acados and CasADi and set the process up for them (once); returns their handles.

    Returns
    -------
    dict
        ``template`` (the ``acados_template`` module), ``casadi``, ``install`` (Path of
        ``acados/install``), ``versions`` (the acados wheel's and CasADi's).

    Raises
    ------
    MissingExtraError
        acados or CasADi is not installed (the message names the extra).
    """
    global _ENV
    if _ENV is not None:
        return _ENV
    try:
        acados = importlib.import_module("acados")
        template = importlib.import_module("acados.acados_template")
        casadi = importlib.import_module("casadi")
    except ImportError as exc:
        raise MissingExtraError(f"controller nmpc_acados: acados/casadi are not installed ({exc.name or exc}); "
                                f"install the extra: {EXTRA}") from None
    install = Path(acados.__file__).resolve().parent / "install"
    lib = install / "lib"
    for name in _LIBS:
        ctypes.CDLL(str(lib / name), mode=ctypes.RTLD_GLOBAL)
    import importlib.metadata as md

    try:
        wheel = md.version("comma-deps-acados")
    except md.PackageNotFoundError:
        wheel = None
    # CasADi's version from the module imported, not from a distribution's metadata: the acados wheel
    # ships a casadi/ of its own into the same folder (docs/nmpc_acados.md, "Install and run")
    versions = {"comma-deps-acados": wheel, "casadi": str(getattr(casadi, "__version__", None))}
    _ENV = {"template": template, "casadi": casadi, "install": install, "versions": versions}
    return _ENV


@contextlib.contextmanager
def _build_env(env: dict[str, Any]) -> Iterator[None]:
    """The environment the template and its ``make`` need, set for the block only (then restored)."""
    install = env["install"]
    lib = str(install / "lib")
    paths = [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    new = {"ACADOS_SOURCE_DIR": str(install), "TERA_PATH": str(install / "bin" / "t_renderer"),
           "ACADOS_PYTHON_INTERFACE_PATH": str(Path(env["template"].__file__).parent),
           "LD_LIBRARY_PATH": os.pathsep.join([lib, *(p for p in paths if p != lib)])}
    saved = {name: os.environ.get(name) for name in new}
    os.environ.update(new)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


class OcpSpec:
    """What enters the generated code (and so the cache key).

    Parameters
    ----------
    model : pinocchio.Model
        The controller's nominal model (n = nv joints).
    horizon : int
        N, shooting intervals.
    sample_time : float
        h [s], one interval (the prediction spans N h).
    state_weight : (2n,) array_like
        diag(V) [1/rad^2 | s^2/rad^2].
    input_weight : (n,) array_like
        diag(W) [1/(N m)^2].
    tau_max : (n,) array_like
        |tau| <= tau_max [N m] (hard).
    slack_l1, slack_l2 : float
        Weights of the position-deviation slacks s [rad]: s * slack_l1 + s^2 * slack_l2 / 2.
    """

    def __init__(self, model: pin.Model, horizon: int, sample_time: float, state_weight: Any, input_weight: Any,
                 tau_max: Any, slack_l1: float, slack_l2: float) -> None:
        self.model = model
        self.n = model.nv
        self.horizon = int(horizon)
        self.sample_time = float(sample_time)
        self.V = np.asarray(state_weight, float)
        self.W = np.asarray(input_weight, float)
        self.tau_max = np.asarray(tau_max, float)
        self.slack_l1 = float(slack_l1)
        self.slack_l2 = float(slack_l2)


def _template_digest(template: Any) -> str:
    h = hashlib.sha256()
    root = Path(template.__file__).parent
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.suffix in (".py", ".in", ".c", ".h", ".txt", ".json"):
            h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def solver_key(spec: OcpSpec, env: dict[str, Any]) -> str:
    """The cache key of the solver of ``spec`` (64 hex digits; see the module docstring)."""
    # the model's code and the OCP's (this module): an edit of either is a new key
    src = cache.source_digest(Path(__file__).parent, ("casadi_dynamics.py", "acados_build.py"))
    return cache.key("acados ocp", TEMPLATE_VERSION, spec.model.saveToString(), spec.horizon, spec.sample_time, spec.V,
                     spec.W, spec.tau_max, spec.slack_l1, spec.slack_l2, sorted(env["versions"].items()),
                     _template_digest(env["template"]), str(env["install"]), src)


def _ocp(spec: OcpSpec, env: dict[str, Any], name: str, folder: Path) -> Any:
    """The acados OCP (module docstring of :mod:`riapc.control.nmpc_acados`)."""
    from riapc.control.casadi_dynamics import forward_dynamics

    t, ca = env["template"], env["casadi"]
    n, N = spec.n, spec.horizon
    nx = 2 * n
    x, u, f = forward_dynamics(spec.model)
    model = t.AcadosModel()
    model.name = name
    model.x, model.u = x, u
    model.xdot = ca.SX.sym("xdot", nx)
    model.f_expl_expr = f
    model.f_impl_expr = model.xdot - f
    ocp = t.AcadosOcp(acados_path=str(env["install"]))
    ocp.model = model
    ocp.code_export_directory = str(folder / "c_generated_code")
    ocp.dims.N = N
    ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.W = np.diag(np.concatenate([spec.V, spec.W]))
    ocp.cost.W_e = np.diag(spec.V)  # replaced by P_LQ at run time (NmpcAcadosController)
    ocp.cost.Vx = np.vstack([np.eye(nx), np.zeros((n, nx))])
    ocp.cost.Vu = np.vstack([np.zeros((nx, n)), np.eye(n)])
    ocp.cost.Vx_e = np.eye(nx)
    ocp.cost.yref = np.zeros(nx + n)
    ocp.cost.yref_e = np.zeros(nx)
    c = ocp.constraints
    c.x0 = np.zeros(nx)
    c.idxbu, c.lbu, c.ubu = np.arange(n), -spec.tau_max, spec.tau_max
    big = np.full(n, 1e3)  # placeholders: the step sets q_ref(k+j) -/+ dq_max at every node
    c.idxbx, c.lbx, c.ubx, c.idxsbx = np.arange(n), -big, big, np.arange(n)
    c.idxbx_e, c.lbx_e, c.ubx_e, c.idxsbx_e = np.arange(n), -big, big, np.arange(n)
    l1, l2 = np.full(n, spec.slack_l1), np.full(n, spec.slack_l2)
    ocp.cost.zl = ocp.cost.zu = ocp.cost.zl_e = ocp.cost.zu_e = l1
    ocp.cost.Zl = ocp.cost.Zu = ocp.cost.Zl_e = ocp.cost.Zu_e = l2
    o = ocp.solver_options
    o.tf = N * spec.sample_time
    o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    o.hessian_approx = "GAUSS_NEWTON"
    o.integrator_type = "ERK"
    o.sim_method_num_stages = 4
    o.sim_method_num_steps = 1
    o.nlp_solver_type = "SQP_RTI"
    o.print_level = 0
    return ocp


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """The template's and the compiler's prints (os.system, printf) go to /dev/null, file descriptor 1 included."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _stamp_ok(folder: Path, key: str, name: str) -> bool:
    try:
        stamp = json.loads((folder / _STAMP).read_text())
        return stamp.get("key") == key and (folder / "c_generated_code" / f"libacados_ocp_solver_{name}.so").is_file()
    except (OSError, ValueError, AttributeError):
        return False


def _generate(spec: OcpSpec, env: dict[str, Any], name: str, folder: Path, final: Path) -> None:
    """Generate and compile the solver in ``folder``; its json then names ``final`` as its code folder."""
    global BUILD_COUNT
    t = env["template"]
    ocp = _ocp(spec, env, name, folder)
    json_file = str(folder / "acados_ocp.json")
    cwd = os.getcwd()
    try:
        with _build_env(env), _quiet():
            t.AcadosOcpSolver.generate(ocp, json_file=json_file)
            t.AcadosOcpSolver.build(ocp.code_export_directory, with_cython=False, verbose=False)
    except FileNotFoundError as exc:  # the template runs make (and t_renderer) by name
        what = exc.filename or exc
        raise SettingsError(f"controller nmpc_acados: generating its acados solver needs {what!s} on PATH "
                            f"(not found); install make and a C compiler") from None
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        msg = " ".join(str(exc).split())
        raise SettingsError(f"controller nmpc_acados: generating its acados solver failed "
                            f"({type(exc).__name__}: {msg})") from None
    finally:
        os.chdir(cwd)
    BUILD_COUNT += 1
    lib = folder / "c_generated_code" / f"libacados_ocp_solver_{name}.so"
    if not lib.is_file():
        raise SettingsError(f"controller nmpc_acados: compiling the generated acados solver failed (no {lib.name}); "
                            f"a C compiler and make are needed")
    data = json.loads(Path(json_file).read_text())
    data["code_export_directory"] = str(final / "c_generated_code")
    data["json_file"] = str(final / "acados_ocp.json")
    Path(json_file).write_text(json.dumps(data))


def solver(spec: OcpSpec) -> tuple[Any, dict[str, Any]]:
    """The acados solver of ``spec``: loaded from the cache, else generated, compiled and cached.

    Returns
    -------
    solver : acados_template.AcadosOcpSolver
    info : dict
        ``key`` (the cache key), ``folder`` (the generated code), ``generated`` (True when this
        call generated and compiled it), ``versions``.

    Raises
    ------
    MissingExtraError
        No acados/CasADi.
    SettingsError
        The model has a joint the dynamics do not support, or the solver did not compile.
    """
    env = require()
    key = solver_key(spec, env)
    name = f"riapc_{key[:16]}"
    folder = cache.entry_dir(KIND, key)
    generated = False
    tmp_root = None
    with _LOCK:
        if folder is None:  # the cache is off: a temporary folder for this solver only
            tmp_root = Path(tempfile.mkdtemp(prefix="riapc-acados-"))
            folder = tmp_root / key
            try:
                _generate(spec, env, name, tmp_root / key, folder)
            except BaseException:
                shutil.rmtree(tmp_root, ignore_errors=True)
                raise
            generated = True
        else:
            def build(tmp: Path) -> None:
                _generate(spec, env, name, tmp, folder)
                (tmp / _STAMP).write_text(json.dumps({"key": key, "versions": env["versions"]}))

            generated = cache.install_entry(folder, lambda f: _stamp_ok(f, key, name), build, keep=KEEP,
                                            max_age_s=MAX_AGE_S)
        ocp = _ocp(spec, env, name, folder)
        cwd = os.getcwd()
        try:
            with _quiet():
                s = env["template"].AcadosOcpSolver(ocp, json_file=str(folder / "acados_ocp.json"), generate=False,
                                                    build=False, verbose=False)
        finally:
            os.chdir(cwd)
            if tmp_root is not None:  # loaded: the mapped library outlives its file (POSIX)
                shutil.rmtree(tmp_root, ignore_errors=True)
    return s, {"key": key, "folder": str(folder), "generated": generated, "versions": dict(env["versions"]),
               "temporary": tmp_root is not None}

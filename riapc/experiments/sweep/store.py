"""The results database of a sweep (SQLite, ``DIR/results.sqlite``): one row per (sample, controller),
committed as it arrives, so that an interrupted sweep resumes where it stopped.

Each row says how it was made (:data:`PROVENANCE_COLUMNS`): the engine, the FMU kind, the core, the
interpolation, the controller settings (JSON) and ``provenance``, the id of a row of the
``provenance`` table (``id, json``: :func:`riapc.experiments.provenance.provenance` of the worker
that ran it: riapc's version and git commit, the platform).  A database written before these
columns existed is migrated when it is opened (the columns are added; its old rows keep NULL there).
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from riapc.experiments.sweep.spec import SweepError, SweepSpec

__all__ = ["DB_NAME", "STATUSES", "PROVENANCE_COLUMNS", "columns", "make_row", "identity", "read_status", "open_db",
           "insert", "read_results", "read_provenance", "provenance_id"]

#: Name of the results database inside the output folder.
DB_NAME = "results.sqlite"
#: Statuses of a row.
STATUSES = ("ok", "diverged", "error")
#: The last columns of a row: how it was made (NULL in the rows of a database from before them).
PROVENANCE_COLUMNS = (("engine", "TEXT"), ("fmu", "TEXT"), ("core", "TEXT"), ("interpolation", "TEXT"),
                      ("settings", "TEXT"), ("provenance", "TEXT"))


def columns(n: int, m: int) -> list[tuple[str, str]]:
    """(name, SQL type) of the ``results`` table for n joints and m disturbances."""
    j = range(1, n + 1)
    cols = [("sample", "INTEGER"), ("controller", "TEXT"), ("status", "TEXT"), ("error", "TEXT"),
            ("wall_s", "REAL"), ("worker", "TEXT"), ("payload_mass_kg", "REAL")]
    cols += [(f"mass_scale_j{i}", "REAL") for i in j]
    cols += [(f"inertia_scale_j{i}", "REAL") for i in j]
    cols += [(f"length_scale_j{i}", "REAL") for i in j]
    cols += [(f"disturbance{i}_scale", "REAL") for i in range(1, m + 1)]
    cols += [(f"disturbance{i}_time_s", "REAL") for i in range(1, m + 1)]
    cols += [(f"initial_offset_j{i}_rad", "REAL") for i in j]
    cols += [("max_error_rad", "REAL")] + [(f"max_error_j{i}_rad", "REAL") for i in j]
    cols += [("rms_error_rad", "REAL"), ("max_error_growth_rad", "REAL"), ("saturated_steps", "INTEGER"),
             ("position_bound_violations", "INTEGER"), ("infeasible_steps", "INTEGER"), ("rho_max", "REAL"),
             ("sim_s", "REAL")]
    return cols + list(PROVENANCE_COLUMNS)


def provenance_id(doc: Mapping[str, Any]) -> str:
    """The id of a provenance document in the ``provenance`` table (16 hex digits of its SHA-256)."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def make_row(sample: int, controller: str, params: Mapping[str, Any], res: Mapping[str, Any],
             run: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``results`` row of one task: its parameters (:func:`riapc.experiments.sweep.sample_parameters`),
    its result (:func:`riapc.experiments.sweep.worker.run_task`; its ``provenance`` document, when
    there, is referred to by :func:`provenance_id`) and how it ran (``run``:
    :func:`riapc.experiments.provenance.run_provenance`); non-finite floats as None."""
    row: dict[str, Any] = {"sample": sample, "controller": controller, "status": res["status"], "error": res["error"],
                           "wall_s": res.get("wall_s"), "worker": res.get("worker"),
                           "payload_mass_kg": params["payload_mass"]}
    for key in ("mass_scale", "inertia_scale", "length_scale"):
        row.update({f"{key}_j{i + 1}": v for i, v in enumerate(params[key])})
    row.update({f"disturbance{i + 1}_scale": v for i, v in enumerate(params["disturbance_scale"])})
    row.update({f"disturbance{i + 1}_time_s": v for i, v in enumerate(params["disturbance_time"])})
    row.update({f"initial_offset_j{i + 1}_rad": v for i, v in enumerate(params["initial_offset"])})
    met = res.get("metrics")
    if met:
        e = met["max_abs_error_rad"]
        row["max_error_rad"] = float(np.max(e))
        row.update({f"max_error_j{i + 1}_rad": v for i, v in enumerate(e)})
        row["rms_error_rad"] = float(np.max(met["rms_error_rad"]))
        row["max_error_growth_rad"] = float(np.max(met["max_error_growth_rad"]))
        for k in ("saturated_steps", "position_bound_violations", "infeasible_steps", "rho_max", "sim_s"):
            row[k] = met[k]
    if run is not None:
        row.update({k: run[k] for k in ("engine", "fmu", "core", "interpolation")})
        row["settings"] = json.dumps(run["settings"], sort_keys=True)
    if res.get("provenance") is not None:
        row["provenance"] = provenance_id(res["provenance"])
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def identity(spec: SweepSpec, engine: str) -> str:
    """What a database's rows depend on (not the number of samples, the controllers, the axes or the grid
    blocks; for a scenario axis, every scenario's text and distributions): a resume key."""
    doc: dict[str, Any] = {"t_start": spec.t_start, "t_stop": spec.t_stop, "seed": spec.seed, "engine": engine}
    if spec.scenarios:  # a scenario axis: every base scenario's text and distributions, by label
        doc["scenarios"] = {s.label: {"scenario_text": s.text,
                                      "distributions": {k: d.as_dict() for k, d in sorted(s.distributions.items())}}
                            for s in spec.scenarios}
    else:
        doc.update(scenario_text=spec.scenario_text,
                   distributions={k: d.as_dict() for k, d in sorted(spec.distributions.items())})
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _another_sweep(path: Path) -> SweepError:
    return SweepError(f"out: {path} holds another sweep (its base scenario, span, seed, distributions or engine "
                      "differ); use another --out or delete that file")


def _missing(have: Sequence[str], cols: Sequence[tuple[str, str]]) -> list[tuple[str, str]] | None:
    """The columns to add to a table with columns ``have`` (a database from before
    :data:`PROVENANCE_COLUMNS`: ``[]`` when it has them all), or None for another layout."""
    names = [c for c, _ in cols]
    if have == names:
        return []
    if len(have) < len(names) and have == names[:len(have)] and set(names[len(have):]) <= {c for c, _ in PROVENANCE_COLUMNS}:
        return list(cols[len(have):])
    return None


def _another_layout(path: Path) -> SweepError:
    return SweepError(f"out: {path} has a results table of another layout; use another --out or delete that file")


def read_status(path: Path, cols: Sequence[tuple[str, str]], ident: str) -> dict[tuple[int, str], str]:
    """``{(sample, controller): status}`` of the rows already in the database at ``path``.

    Opens an existing database read-only and creates nothing (an absent one has no rows), so that a
    sweep that cannot start (an unreachable scheduler, ...) leaves nothing on disk.

    Raises
    ------
    SweepError
        The file holds another sweep, another layout, or is not an SQLite database.
    """
    if not path.exists():
        return {}
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        try:
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if "meta" in tables and dict(db.execute("SELECT key, value FROM meta")).get("identity") not in (None, ident):
                raise _another_sweep(path)
            if "results" not in tables:
                return {}
            if _missing([r[1] for r in db.execute("PRAGMA table_info(results)")], cols) is None:
                raise _another_layout(path)
            return {(int(i), str(c)): st for i, c, st in db.execute("SELECT sample, controller, status FROM results")}
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        raise SweepError(f"out: {path} is not a sweep database ({exc}); use another --out or delete that file") from None


def open_db(path: Path, cols: Sequence[tuple[str, str]], ident: str) -> sqlite3.Connection:
    """Open (create) the database of a sweep; refuse one of another sweep or layout."""
    db = sqlite3.connect(str(path))
    db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
    got = dict(db.execute("SELECT key, value FROM meta").fetchall())
    if got.get("identity") not in (None, ident):
        db.close()
        raise _another_sweep(path)
    db.execute("INSERT OR REPLACE INTO meta VALUES ('identity', ?)", (ident,))
    body = ", ".join(f'"{c}" {t}' for c, t in cols)
    db.execute(f"CREATE TABLE IF NOT EXISTS results ({body}, PRIMARY KEY (sample, controller))")
    db.execute("CREATE TABLE IF NOT EXISTS provenance (id TEXT PRIMARY KEY, json TEXT)")
    add = _missing([r[1] for r in db.execute("PRAGMA table_info(results)")], cols)
    if add is None:
        db.close()
        raise _another_layout(path)
    for c, t in add:  # a database of an older riapc: its rows keep NULL there
        db.execute(f'ALTER TABLE results ADD COLUMN "{c}" {t}')
    db.commit()
    return db


def insert(db: sqlite3.Connection, row: Mapping[str, Any], provenance: Mapping[str, Any] | None = None) -> None:
    """Insert (replace) one row and commit it, with its ``provenance`` document (kept once per id)."""
    if provenance is not None:
        db.execute("INSERT OR IGNORE INTO provenance VALUES (?, ?)",
                   (provenance_id(provenance), json.dumps(provenance, sort_keys=True)))
    keys = list(row)
    db.execute(f"INSERT OR REPLACE INTO results ({', '.join(chr(34) + k + chr(34) for k in keys)}) "
               f"VALUES ({', '.join('?' for _ in keys)})", [row[k] for k in keys])
    db.commit()


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """Every row of a sweep's ``results`` table, ordered by (sample, controller)."""
    db = sqlite3.connect(str(path))
    try:
        db.row_factory = sqlite3.Row
        return [dict(r) for r in db.execute("SELECT * FROM results ORDER BY sample, controller")]
    finally:
        db.close()


def read_provenance(path: str | Path) -> dict[str, Any]:
    """``{id: provenance document}`` of a sweep database (empty for one from before the table)."""
    db = sqlite3.connect(str(path))
    try:
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if "provenance" not in tables:
            return {}
        return {i: json.loads(doc) for i, doc in db.execute("SELECT id, json FROM provenance ORDER BY id")}
    finally:
        db.close()

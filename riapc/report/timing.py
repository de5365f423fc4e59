"""Where a command's wall time went: a lap timer and its table (``riapc run``'s last lines, ``summary.md``,
``summary.json["time_s"]``).

:class:`Laps` starts when it is made; each :meth:`Laps.mark` books the time since the previous mark
to a phase (a phase marked twice adds up).  :meth:`Laps.seconds` gives every phase, ``other`` (the time
since the last mark) and ``total``.  A mark is one line in the code it times, so the timed code keeps
its shape.
"""

from __future__ import annotations

import os
import time
from typing import Mapping

__all__ = ["PHASES", "Laps", "format_timing", "process_age"]

#: The phases of ``riapc run`` in the order they happen, with the label of their table row.
PHASES = {
    "startup": "startup: Python and the imports",
    "references": "setup: scenarios and their references",
    "fmus": "setup: FMUs (found or built)",
    "runs": "runs",
    "figures": "figures (those left after the last run)",
}


def process_age() -> float | None:
    """Seconds since this process started (Linux: ``/proc``, 10 ms steps), or None where unknown."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # after the command name: fields 3, 4, ...
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK"))  # field 22: start time [ticks]
    except (OSError, ValueError, IndexError, AttributeError):
        return None


class Laps:
    """A lap timer on :func:`time.perf_counter` (wall time, seconds).

    ``startup=True``: the process's age so far (:func:`process_age`) is the first phase,
    ``"startup"`` (the interpreter and the imports before the caller), where it is known.
    """

    def __init__(self, startup: bool = False) -> None:
        self._start = self._last = time.perf_counter()
        self._phases: dict[str, float] = {}
        age = process_age() if startup else None
        self._before = 0.0 if age is None else age
        if age is not None:
            self._phases["startup"] = age

    def mark(self, phase: str) -> None:
        """Book the time since the previous mark (or the start) to ``phase``."""
        now = time.perf_counter()
        self._phases[phase] = self._phases.get(phase, 0.0) + (now - self._last)
        self._last = now

    def seconds(self) -> dict[str, float]:
        """``{phase: s, ..., "other": s since the last mark, "total": s since the start, with ``"startup"``}`` [s]."""
        now = time.perf_counter()
        return {**self._phases, "other": now - self._last, "total": (now - self._start) + self._before}


def format_timing(time_s: Mapping[str, float], runs: int | None = None, jobs: int | None = None) -> str:
    """``time_s`` (:meth:`Laps.seconds`) as a markdown table: phase, wall [s], share of the total [%].

    ``runs``, ``jobs``: named in the ``runs`` row when given.
    """
    total = float(time_s.get("total", 0.0))
    lines = ["| where the time went | wall [s] | share |", "|---|---|---|"]
    labels = dict(PHASES)
    if runs is not None and jobs is not None:
        labels["runs"] = f"runs ({runs} on {jobs} process{'es' if jobs != 1 else ''})"
    labels.update(other="other", total="total")
    names = [p for p in PHASES if p in time_s] + [p for p in time_s if p not in PHASES and p not in ("other", "total")]
    for name in [*names, "other", "total"]:
        if name in time_s:
            s = float(time_s[name])
            share = f"{100.0 * s / total:.0f} %" if total > 0 else "-"
            lines.append(f"| {labels.get(name, name)} | {s:.2f} | {share} |")
    return "\n".join(lines)

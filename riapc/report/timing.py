"""Where a command's wall time went: a lap timer and its table (``riapc run``'s last lines, ``summary.md``,
``summary.json["time_s"]``).

:class:`Laps` starts when it is made; each :meth:`Laps.mark` books the time since the previous mark
to a phase (a phase marked twice adds up).  :meth:`Laps.seconds` gives every phase, ``other`` (the time
since the last mark) and ``total``.  A mark is one line in the code it times, so the timed code keeps
its shape.
"""

from __future__ import annotations

import time
from typing import Mapping

__all__ = ["PHASES", "Laps", "format_timing"]

#: The phases of ``riapc run`` in the order they happen, with the label of their table row.
PHASES = {
    "references": "setup: scenarios and their references",
    "fmus": "setup: FMUs (found or built)",
    "runs": "runs",
    "figures": "figures",
}


class Laps:
    """A lap timer on :func:`time.perf_counter` (wall time, seconds)."""

    def __init__(self) -> None:
        self._start = self._last = time.perf_counter()
        self._phases: dict[str, float] = {}

    def mark(self, phase: str) -> None:
        """Book the time since the previous mark (or the start) to ``phase``."""
        now = time.perf_counter()
        self._phases[phase] = self._phases.get(phase, 0.0) + (now - self._last)
        self._last = now

    def seconds(self) -> dict[str, float]:
        """``{phase: s, ..., "other": s since the last mark, "total": s since the start}`` [s]."""
        now = time.perf_counter()
        return {**self._phases, "other": now - self._last, "total": now - self._start}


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

"""Progress displays: a tqdm bar on a terminal, a few plain lines anywhere else (CI, a pipe, a log
file: start, about every 10 %, done, with the elapsed time and the ETA; never a cursor escape or a
carriage return).

:func:`progress_bar` is the one helper every progress display of riapc goes through (``riapc run``:
:class:`RunsProgress`; ``riapc sweep``; the fmpy master's ``advance``); :class:`PlainProgress` is its
line form.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Sequence, TextIO

__all__ = ["PlainProgress", "progress_bar", "is_terminal", "RunsProgress"]


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is a terminal (False for a pipe, a file, a closed or odd stream)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def _duration(s: float) -> str:
    """``12.3 s``, ``4 min 05 s``, ``2 h 03 min``."""
    if s < 60.0:
        return f"{s:.1f} s"
    m, sec = divmod(int(round(s)), 60)
    if m < 60:
        return f"{m} min {sec:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


class PlainProgress:
    """A count towards a total as plain lines on ``file``: ``"<desc>: start (N units)"``, one line
    each time another tenth is reached (``"<desc>: 30 % (300/1000 steps), 4.2 s elapsed, ETA 9.8 s"``)
    and ``"<desc>: done (1000/1000 steps) in 14.0 s"`` at :meth:`close` (``stopped`` when it closes
    short of the total: an interrupt, an error).

    The subset of tqdm's interface riapc uses: :meth:`update`, :meth:`reset`, :meth:`set_postfix_str`,
    :meth:`close` (so a caller holds either).

    Parameters
    ----------
    total : int
        Units of the whole task (0: start and done lines only).
    desc : str
        What runs (starts each line).
    unit : str
    file : text stream
    disable : bool
        Print nothing.
    """

    def __init__(self, total: int, desc: str, unit: str = "it", file: TextIO | None = None, disable: bool = False,
                 **_: Any) -> None:
        self.total, self.desc, self.unit, self.n = int(total), desc, unit, 0
        self.file = sys.stderr if file is None else file
        self.disable = bool(disable)
        self._postfix = ""
        self._closed = False
        self._t0 = time.monotonic()
        self._tenth = 0
        self._say(f"start ({self.total} {self.unit})")

    def _say(self, text: str) -> None:
        if not self.disable:
            print(f"{self.desc}: {text}", file=self.file, flush=True)

    def reset(self, total: int | None = None) -> None:
        """Start counting again from 0 (and the clock from now), silently."""
        if total is not None:
            self.total = int(total)
        self.n, self._tenth, self._t0 = 0, 0, time.monotonic()

    def update(self, n: int = 1) -> None:
        """``n`` more units done; a line when another tenth of the total is reached."""
        self.n += int(n)
        if self.total <= 0 or self.n >= self.total:
            return  # the done line comes at close()
        tenth = (10 * self.n) // self.total
        if tenth > self._tenth:
            self._tenth = tenth
            el = time.monotonic() - self._t0
            eta = el * (self.total - self.n) / self.n
            self._say(f"{100 * self.n // self.total} % ({self.n}/{self.total} {self.unit}), {_duration(el)} elapsed, "
                      f"ETA {_duration(eta)}")

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        """Text for the done line (e.g. a status)."""
        self._postfix = str(s)

    def close(self) -> None:
        """The done line (once)."""
        if self._closed:
            return
        self._closed = True
        tail = f", {self._postfix}" if self._postfix else ""
        word = "done" if self.n >= self.total else "stopped"
        self._say(f"{word} ({self.n}/{self.total} {self.unit}) in {_duration(time.monotonic() - self._t0)}{tail}")


def progress_bar(total: int, desc: str, unit: str = "it", file: TextIO | None = None, enabled: bool = True,
                 **tqdm_kw: Any) -> Any:
    """A tqdm bar when ``file`` (default stderr) is a terminal, else a :class:`PlainProgress`.

    Parameters
    ----------
    total : int
    desc : str
    unit : str
    file : text stream, optional
    enabled : bool
        False: a display that shows nothing.
    **tqdm_kw
        More tqdm options (``position``, ``leave``, ``mininterval``...; the plain lines ignore them).
    """
    file = sys.stderr if file is None else file
    if is_terminal(file):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=file, disable=not enabled, **tqdm_kw)
    return PlainProgress(total, desc, unit, file, disable=not enabled)


class RunsProgress:
    """Progress of runs ``0 .. len(labels) - 1`` on stderr (a disabled display shows nothing).

    On a terminal: a total bar (steps of every run, with the ETA of the batch) and one tqdm bar per
    run.  Elsewhere: the total as plain lines (:class:`PlainProgress`) and one line per finished run.

    Parameters
    ----------
    labels : sequence of str
        One per run, e.g. ``"nominal/riapc"``.
    steps : sequence of int
        Control periods of each run [-].
    enabled : bool
        Draw (else every method does nothing).
    file : text stream, optional
        Default stderr.
    """

    def __init__(self, labels: Sequence[str], steps: Sequence[int], enabled: bool = True,
                 file: TextIO | None = None) -> None:
        self.steps = [int(s) for s in steps]
        self.labels = list(labels)
        self.enabled = bool(enabled)
        self.file = sys.stderr if file is None else file
        self._done = [0] * len(self.steps)
        self.terminal = is_terminal(self.file)
        kw: dict[str, Any] = {"file": self.file, "enabled": enabled, "dynamic_ncols": True, "mininterval": 0.5,
                              "leave": False}
        n = len(labels)
        self.total = progress_bar(sum(self.steps), f"riapc run: {n} runs", "step", position=0, **kw)
        self.bars = ([progress_bar(s, f"  [{i + 1}/{n}] {name}", "step", position=i + 1, **kw)
                      for i, (name, s) in enumerate(zip(labels, self.steps))] if self.terminal else [])

    def update(self, run: int, done: int) -> None:
        """Run ``run`` has done ``done`` steps."""
        done = min(int(done), self.steps[run])
        delta = done - self._done[run]
        if delta > 0:
            if self._done[run] == 0:  # it starts now: its rate and ETA from now (not from when it was queued)
                if self.bars:
                    self.bars[run].reset(total=self.steps[run])
                if not any(self._done):  # the first steps of the batch (the workers have started)
                    self.total.reset(total=sum(self.steps))
            self._done[run] = done
            if self.bars:
                self.bars[run].update(delta)
            self.total.update(delta)

    def finish(self, run: int, status: str = "ok") -> None:
        """Run ``run`` ended (``status`` shown next to its bar, or on its line): the rest of its steps count as done."""
        self.update(run, self.steps[run])
        if self.bars:
            self.bars[run].set_postfix_str(status, refresh=True)
        elif self.enabled:
            print(f"riapc run: [{run + 1}/{len(self.steps)}] {self.labels[run]} {status}", file=self.file, flush=True)

    def close(self) -> None:
        """Remove the bars (the done line)."""
        for b in self.bars:
            b.close()
        self.total.close()

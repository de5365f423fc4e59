"""Plain progress where there is no terminal (issue 18 item 5): a pipe, a file or CI gets a few plain
lines (start, about every 10 %, done), never a cursor escape or a carriage return; a terminal still
gets tqdm."""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys
from pathlib import Path

import pytest

from riapc.report import progress

ROOT = Path(__file__).resolve().parent.parent


def test_riapc_run_into_pipes_prints_plain_lines(tmp_path: Path) -> None:
    """``riapc run`` with stdout and stderr to pipes (as in CI): start, tenths, done; no escape, no CR."""
    cmd = [sys.executable, "-c", "import sys; from riapc.cli import main; sys.exit(main())", "run", "nominal",
           "--controller", "lq", "--engine", "library", "--t-start", "4.0", "--t-stop", "5.0", "--jobs", "1",
           "--out", str(tmp_path / "r")]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=600, stdin=subprocess.DEVNULL)
    assert res.returncode == 0, res.stderr.decode()
    for stream in (res.stdout, res.stderr):
        assert b"\x1b" not in stream and b"\r" not in stream
    err = res.stderr.decode().splitlines()
    lines = [s for s in err if s.startswith("riapc run: 1 runs: ")]
    assert lines[0] == "riapc run: 1 runs: start (1000 step)", err
    assert lines[-1].startswith("riapc run: 1 runs: done (1000/1000 step) in "), err
    tenths = [s for s in lines if " % (" in s]
    assert 1 <= len(tenths) <= 9 and all("elapsed, ETA" in s for s in tenths), err  # a few, not one per update
    assert "riapc run: [1/1] nominal/lq ok" in err


def test_plain_lines_every_tenth_and_stopped() -> None:
    buf = io.StringIO()  # not a terminal
    bar = progress.progress_bar(1000, "job", "step", buf)
    assert isinstance(bar, progress.PlainProgress)
    for _ in range(100):
        bar.update(10)
    bar.close()
    bar.close()  # once
    lines = buf.getvalue().splitlines()
    assert lines[0] == "job: start (1000 step)" and lines[-1].startswith("job: done (1000/1000 step) in ")
    assert [s.split(":")[1].split("%")[0].strip() for s in lines[1:-1]] == [str(10 * k) for k in range(1, 10)]
    buf = io.StringIO()
    bar = progress.progress_bar(10, "cut", "task", buf)
    bar.update(3)
    bar.close()
    assert buf.getvalue().splitlines()[-1].startswith("cut: stopped (3/10 task) in ")
    buf = io.StringIO()
    progress.progress_bar(10, "quiet", "task", buf, enabled=False).close()
    runs = progress.RunsProgress(["a/b"], [5], enabled=False, file=buf)
    runs.finish(0)
    runs.close()
    assert buf.getvalue() == ""


@pytest.mark.skipif(not hasattr(pty, "openpty"), reason="no pseudo-terminals here")
def test_a_terminal_still_gets_tqdm() -> None:
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a new pty has 0 columns
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            assert progress.is_terminal(tty)
            runs = progress.RunsProgress(["nominal/riapc"], [100], file=tty)
            runs.update(0, 50)
            runs.finish(0)
            runs.close()
            tty.flush()
        shown = b""
        os.set_blocking(master, False)
        try:
            while chunk := os.read(master, 65536):
                shown += chunk
        except BlockingIOError:
            pass
    finally:
        os.close(master)
        os.close(slave)
    assert b"\r" in shown and b"riapc run: 1 runs" in shown  # tqdm redraws in place
    assert b"start (" not in shown

"""Process-tree helpers for the tests that stop runs with SIGTERM (Linux /proc)."""

from __future__ import annotations

import os
import signal
import time
from contextlib import contextmanager
from pathlib import Path


def as_in_a_terminal() -> None:
    """A ``preexec_fn``: the child handles SIGINT as a terminal's foreground command does, also
    when the tests run in the background of a script (which starts them with SIGINT ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@contextmanager
def sigint_handled_by(handler):
    """This process's SIGINT handler is ``handler`` within the block (``signal.SIG_IGN``: as in
    the background of a script; ``signal.default_int_handler``: as in a terminal)."""
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _live_stat(pid: int) -> list[str] | None:
    """The ``/proc/<pid>/stat`` fields after the command name (state, parent, ...); ``None`` when
    the process is gone or a zombie."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text[text.rindex(")") + 2:].split()
    return None if fields[0] == "Z" else fields


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid``."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (fields := _live_stat(int(entry))) is not None:
            parents[int(entry)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def cmdline(pid: int) -> bytes:
    """The process's command line (NUL-separated arguments); empty once it is gone."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def alive(pid: int) -> bool:
    """``pid`` exists and is not a zombie."""
    return _live_stat(pid) is not None


def wait_until_gone(pids: set[int], timeout: float) -> set[int]:
    """The processes of ``pids`` still alive after up to ``timeout`` seconds."""
    deadline = time.time() + timeout
    while (left := {pid for pid in pids if alive(pid)}) and time.time() < deadline:
        time.sleep(0.1)
    return left


def wait_for_checkpoint(process, run_dir: Path, timeout: float = 240) -> None:
    """Waits until the run in ``run_dir`` has its first checkpoint and history (the checkpoint is
    renamed into place before the history is written), failing if ``process`` ends or stalls."""
    deadline = time.time() + timeout
    while not ((run_dir / "checkpoint.pt").is_file() and (run_dir / "history.csv").is_file()):
        assert process.poll() is None and time.time() < deadline, "the run ended or stalled"
        time.sleep(0.05)

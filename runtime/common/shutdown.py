"""How a batch command stops: SIGTERM as an exception, worker processes that die with their parent.

A batch command (``graphsim annotate``) turns SIGTERM into :class:`TerminatedError` while it runs,
so the same ``finally`` / ``except BaseException`` paths that remove a ``.partial`` output on
Ctrl-C (``KeyboardInterrupt``) also run on ``kill``. Its worker processes ignore SIGINT (the
parent decides when they stop: a terminal's Ctrl-C reaches the whole process group) and stop
on SIGTERM, which the parent sends them on an interrupt and which Linux sends them when the
parent dies (``PR_SET_PDEATHSIG``), even from SIGKILL: an orphan never finishes and renames an
output after its run was stopped.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from multiprocessing.process import BaseProcess
from types import FrameType

EXIT_SIGINT = 128 + signal.SIGINT  # 130, what shells report for a Ctrl-C
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_PARENT_POLL_S = 0.5  # where prctl is unavailable, how often a worker checks its parent is alive


class TerminatedError(BaseException):
    """SIGTERM arrived. A ``BaseException`` like ``KeyboardInterrupt``, so that the handlers which
    turn one bad input into a failure (``except Exception``) never swallow a stop request."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise TerminatedError(f"terminated by signal {signal.Signals(signum).name}")


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`TerminatedError` in the main thread (elsewhere: no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


_busy = False  # a worker is inside a task: SIGTERM must unwind it so its partial output is removed


def _worker_sigterm(signum: int, frame: FrameType | None) -> None:
    if _busy:
        _raise_terminated(signum, frame)
    os._exit(EXIT_SIGTERM)  # idle in the pool's queue: nothing to clean, no traceback to print


@contextlib.contextmanager
def worker_task() -> Iterator[None]:
    """Wrap a task in a worker started with :func:`die_with_parent`: a SIGTERM during the task
    unwinds it (its ``finally`` blocks run), then the process exits with 143."""
    global _busy
    _busy = True
    try:
        yield
    except TerminatedError:
        os._exit(EXIT_SIGTERM)
    finally:
        _busy = False


def _set_parent_death_signal(signum: int) -> bool:
    """Ask Linux to send ``signum`` to this process when its parent thread exits; False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(_PARENT_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)


def die_with_parent(parent_pid: int) -> None:
    """Initializer of a pool worker: ignore SIGINT, stop on SIGTERM, and get SIGTERM when the
    parent ``parent_pid`` dies (``PR_SET_PDEATHSIG``; a polling thread where that is unavailable).

    A parent that died before this ran is caught by the pid check after the prctl call.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_sigterm)
    if not _set_parent_death_signal(signal.SIGTERM):
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="parent-watch").start()
    if os.getppid() != parent_pid:
        os._exit(EXIT_SIGTERM)


def stop_processes(processes: Iterable[BaseProcess], grace_s: float = 2.0) -> None:
    """SIGTERM every live process, wait up to ``grace_s`` in total, SIGKILL the ones left."""
    live = [p for p in processes if p.is_alive()]
    for p in live:
        with contextlib.suppress(OSError):
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in live:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in live:
        if p.is_alive():
            with contextlib.suppress(OSError):
                p.kill()
            p.join(1.0)

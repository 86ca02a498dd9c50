"""Signals while a run is written: SIGTERM and SIGHUP like Ctrl-C, and writes that finish.

``signals_as_interrupts()`` (the CLI's ``run``) makes SIGINT, SIGTERM and SIGHUP raise
:class:`Interrupted` (a KeyboardInterrupt that knows its signal; exit code 128 + signal), so
each stops the loop the same way and the partial run is written. ``critical(what)`` holds
those signals while a few files are written and renamed (milliseconds): a signal then only
prints that the write finishes first, and is delivered when the block is done. Handlers are
changed in the main thread only (elsewhere both are no-ops).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal (SIGINT, SIGTERM or SIGHUP)."""

    def __init__(self, signum: int = signal.SIGINT):
        self.signum = int(signum)
        super().__init__(self.signal_name)

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def signal_name(exc: BaseException) -> str:
    """``SIGTERM`` for an Interrupted, ``SIGINT`` for a plain KeyboardInterrupt."""
    return getattr(exc, "signal_name", "SIGINT")


def exit_code(exc: BaseException) -> int:
    return getattr(exc, "exit_code", 128 + signal.SIGINT)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _raise(signum, frame) -> None:
    raise Interrupted(signum)


@contextlib.contextmanager
def signals_as_interrupts() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` inside the block."""
    if not _main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def critical(what: str) -> Iterator[list[int]]:
    """Hold SIGINT / SIGTERM / SIGHUP while ``what`` is written; deliver the first afterwards
    (each one meanwhile prints a line that the write finishes first)."""
    if not _main_thread():
        yield []
        return
    pending: list[int] = []

    def hold(signum, frame) -> None:
        pending.append(signum)
        again = " (again)" if len(pending) > 1 else ""
        print(f"mjformation: {signal.Signals(signum).name}{again}: finishing {what} first",
              file=sys.stderr, flush=True)

    old = {s: signal.signal(s, hold) for s in SIGNALS}
    try:
        yield pending
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    if pending:
        _deliver(pending[0], old[pending[0]])


def _deliver(signum: int, handler) -> None:
    if callable(handler):
        handler(signum, None)  # ours raise Interrupted; Python's default_int_handler too
    elif handler == signal.SIG_DFL:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        os.kill(os.getpid(), signum)  # the default action (terminate), now that the write is done

"""A local worker's tie to its parent (the pool's initializer).

Kept apart from the executors, with nothing but the standard library, so that a worker ties
itself to its parent as soon as its interpreter is up: the runs' heavy imports (MuJoCo, SciPy,
numba) come after, with the first task. Each worker asks the kernel for SIGKILL when its
parent dies (``prctl(PR_SET_PDEATHSIG)``, Linux), exits at once if the parent is already gone,
and watches ``os.getppid()`` from a thread (every platform, and a second line on Linux). It
ignores SIGINT: Ctrl-C is the parent's, which then stops the pool.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _watch_parent(parent: int, period: float) -> None:
    while True:
        time.sleep(period)
        if os.getppid() != parent:
            os._exit(1)


def die_with_parent(parent: int, period: float = 0.5) -> None:
    """Pool initializer: this process ends when process ``parent`` does."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL),
                                                    0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the watchdog alone
            pass
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent, period), daemon=True,
                     name="mjformation-parent-watch").start()

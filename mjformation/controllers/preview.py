"""The reference over a prediction horizon, for the predictive controllers (mpc, mpc_nlp).

A preview function ``preview(k) -> RefSample`` gives the formation reference at control step k
(positions, velocities (N, d) [units, units/s], accelerations (N, d) [units/s^2]; past the end
the platform extrapolates). :class:`ReferencePreview` caches its samples;
:class:`ReferenceWindow` keeps the arrays of steps k..k+h and rolls them one step per call.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mjformation.core.types import RefSample


class ReferencePreview:
    """Reference samples at future steps, cached (``preview(k)`` is called once per k; the
    last 64 steps are kept); velocities are multiplied by ``velocity_scale`` in windows."""

    def __init__(self, preview: Callable[[int], RefSample], velocity_scale: float = 1.0):
        self.preview = preview
        self.scale = velocity_scale
        self.cache: dict[int, RefSample] = {}

    def get(self, k: int) -> RefSample:
        s = self.cache.get(k)
        if s is None:
            s = self.preview(k)
            self.cache[k] = s
            self.cache.pop(k - 64, None)
        return s

    def window(self, k: int, h: int, now: RefSample | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r_p, r_v (h+1, N, d), a (h, N, d)) for steps k..k+h (step k from ``now``)."""
        samples = [now if now is not None else self.get(k)] + [self.get(k + j)
                                                               for j in range(1, h + 1)]
        r_p = np.stack([s.positions for s in samples])
        r_v = np.stack([s.velocities for s in samples]) * self.scale
        a = np.stack([s.accelerations for s in samples[:h]])
        return r_p, r_v, a


class ReferenceWindow:
    """The reference over steps k..k+h as arrays r_p, r_v (h+1, N, d), a (h, N, d), rolled
    forward by one step per control step (one new preview sample per step; rebuilt after a
    jump). Step k itself is the observation's reference."""

    def __init__(self, refs: ReferencePreview, h: int):
        self.refs, self.h = refs, h
        self.k = -10
        self.r_p = self.r_v = self.a = np.zeros(0)

    def at(self, k: int, now: RefSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h, scale = self.h, self.refs.scale
        if k == self.k + 1:
            if h > 1:  # (row 0 is the observation's below: only rows 1..h-1 move)
                self.r_p[1:-1] = self.r_p[2:]
                self.r_v[1:-1] = self.r_v[2:]
                self.a[1:-1] = self.a[2:]
            last = self.refs.get(k + h)
            self.r_p[-1] = last.positions
            self.r_v[-1] = last.velocities
            if scale != 1.0:
                self.r_v[-1] *= scale
            if h > 1:
                self.a[-1] = self.refs.get(k + h - 1).accelerations
        else:
            self.r_p, self.r_v, self.a = self.refs.window(k, h, now)
        self.k = k
        self.r_p[0] = now.positions
        self.r_v[0] = now.velocities * scale if scale != 1.0 else now.velocities
        self.a[0] = now.accelerations
        return self.r_p, self.r_v, self.a

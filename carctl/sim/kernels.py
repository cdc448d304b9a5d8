"""Compiled kernels for the simulator's hot loops, used when numba is installed (the
optional ``fast`` extra: ``pip install -e '.[fast]'``); the numpy code beside each call
site stays the reference and the fallback.

Each kernel does the same IEEE operations in the same order as the numpy code it
replaces, so a run is the same to the bit with or without it (tests compare both). What
numpy computes with its own SIMD routines (``arctan2``, ``hypot`` on AVX-512 differ from
the C library's in the last bit) and the BLAS product are left to numpy: the kernels take
their results as inputs. Numba compiles without fast-math, so no multiply-add is fused.

Loading numba and the kernel from its cache costs a process about 0.7 s, which a single
short run does not earn back (the kernel saves ~2.5 ms per simulated second), so plain
runs use numpy unless ``CARCTL_KERNELS=numba``; batches of runs in one process
(:mod:`carctl.stack.batch`) use the kernel whenever numba is installed, unless
``CARCTL_KERNELS=numpy``.
"""

from __future__ import annotations

import importlib.util
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from carctl.messages import FloatArray

BoolArray = Any  # numpy boolean array; numba's dispatcher hides the exact type anyway

FanKernel = Callable[..., FloatArray]


def _setting() -> str:
    return os.environ.get("CARCTL_KERNELS", "").strip().lower()


def requested() -> bool:
    """Whether this process asked for the kernels (``CARCTL_KERNELS=numba``)."""
    return _setting() == "numba"


def available() -> bool:
    """Whether numba is installed and the kernels are not turned off."""
    return _setting() != "numpy" and importlib.util.find_spec("numba") is not None


def _compile() -> FanKernel | None:
    if _setting() == "numpy":
        return None
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(cache=True, error_model="numpy", nogil=True)
    def fan(
        ab: FloatArray,
        ang: FloatArray,
        near: BoolArray,
        angle_min: float,
        angle_increment: float,
        steps_per_rev: int,
        n_beams: int,
        cos_k: FloatArray,
        sin_k: FloatArray,
        range_min: float,
        range_max: float,
    ) -> FloatArray:
        """Nearest hit per beam of the segments marked ``near``; ``ab`` holds their first
        then their second endpoints in the sensor frame, ``ang`` the endpoints' angles."""
        n = near.shape[0]
        ranges = np.full(n_beams, np.inf)
        two_pi = 2.0 * math.pi
        last = n_beams - 1
        for i in range(n):
            if not near[i]:
                continue
            ax, ay = ab[i, 0], ab[i, 1]
            ang_a = ang[i]
            span = ang[n + i] - ang_a
            span = (span + math.pi) % two_pi - math.pi
            lo = ang_a + (span if span < 0.0 else 0.0)
            hi = ang_a + (span if span > 0.0 else 0.0)
            k_lo = math.ceil((lo - angle_min) / angle_increment)
            k_hi = math.floor((hi - angle_min) / angle_increment)
            ex = ab[n + i, 0] - ax
            ey = ab[n + i, 1] - ay
            num = ax * ey - ay * ex
            for shift in (-steps_per_rev, 0, steps_per_rev):
                start = max(k_lo + shift, 0)
                stop = min(k_hi + shift, last)
                for k in range(start, stop + 1):
                    t = num / (cos_k[k] * ey - sin_k[k] * ex)
                    if t > 0.0 and t < ranges[k]:
                        ranges[k] = t
        for k in range(n_beams):
            r = ranges[k]
            if r > range_max or r < range_min:
                ranges[k] = np.inf
        return ranges

    # Load (or compile) the machine code now, not in the middle of the first cast: a run's
    # clock then starts with the kernel ready, and the cost is the process's start-up.
    empty = np.zeros((0, 2))
    fan(
        empty,
        np.zeros(0),
        np.zeros(0, dtype=np.bool_),
        0.0,
        1.0,
        1,
        1,
        empty[:, 0],
        empty[:, 0],
        0.0,
        1.0,
    )
    fan_kernel: FanKernel = fan
    return fan_kernel


_FAN: list[FanKernel | None] = []


def fan_kernel() -> FanKernel | None:
    """The ray caster's per-segment loop compiled (numba imports and loads it from its
    cache on the first call in a process), or None when numba is missing or turned off."""
    if not _FAN:
        _FAN.append(_compile())
    return _FAN[0]

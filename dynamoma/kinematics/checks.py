"""Cheap input checks of the per-step paths (finiteness, rotation blocks): numpy's own
checks cost more than the arithmetic they guard on arrays of a few numbers."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["all_finite", "is_rotation"]


def all_finite(a: np.ndarray) -> bool:
    """No NaN or inf in the float array ``a`` (any shape). A sum of squares is NaN or inf
    whenever an entry is (no cancellation); only when it overflows are the entries looked
    at one by one."""
    return math.isfinite(np.vdot(a, a)) or bool(np.isfinite(a).all())


def is_rotation(r0: list[float], r1: list[float], r2: list[float]) -> bool:
    """Whether the 3x3 block of the rows ``r0, r1, r2`` (lists of at least 3 floats) is a
    rotation: ``|R^T R - I| <= 1e-6`` entrywise and ``det R >= 0`` (Python floats: nine
    numbers cost less than numpy's calls)."""
    a, b, c = r0[0], r0[1], r0[2]
    d, e, f = r1[0], r1[1], r1[2]
    g, h, i = r2[0], r2[1], r2[2]
    tol = 1e-6
    if not (
        abs(a * a + d * d + g * g - 1.0) <= tol
        and abs(b * b + e * e + h * h - 1.0) <= tol
        and abs(c * c + f * f + i * i - 1.0) <= tol
        and abs(a * b + d * e + g * h) <= tol
        and abs(a * c + d * f + g * i) <= tol
        and abs(b * c + e * f + h * i) <= tol
    ):
        return False
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) >= 0

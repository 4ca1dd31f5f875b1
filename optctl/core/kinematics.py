"""Differential-drive kinematics, once: a body (speed, spin) split into wheel speeds and
back, and the arc step that advances a pose at constant (speed, spin).

The simulator, the real base, the collision guard's rollout and the simulated world's
contact test all use these, so the plant and its models move alike to the bit. The
functions are plain Python on floats that numba can compile too (the guard's and the
world's kernels do). Note: numba's on-disk cache of a kernel that calls one of these does
not notice a change made here; after editing this file remove the ``*.nbi``/``*.nbc``
files under ``__pycache__``.
"""

from __future__ import annotations

import math


def wheel_split(speed: float, spin: float, track_m: float,
                wheel_limit_mps: float = math.inf) -> tuple[float, float]:
    """(left, right) wheel ground speeds for a body (speed, spin), both scaled down together
    when one would exceed ``wheel_limit_mps``, so the turn radius is kept."""
    half = track_m / 2
    left, right = speed - spin * half, speed + spin * half
    peak = max(abs(left), abs(right))
    if peak > wheel_limit_mps:
        scale = wheel_limit_mps / peak
        left, right = left * scale, right * scale
    return left, right


def body_velocity(left: float, right: float, track_m: float) -> tuple[float, float]:
    """(speed, spin) of the body from its (left, right) wheel ground speeds (or, the same
    formula, travel and turn from the wheels' travel)."""
    return 0.5 * (left + right), (right - left) / track_m


def arc_step(x: float, y: float, psi: float, speed: float, spin: float,
             dt: float) -> tuple[float, float, float]:
    """Pose after ``dt`` at constant (speed, spin): the exact circular arc (or line); the
    heading is not wrapped."""
    dpsi = spin * dt
    if abs(dpsi) < 1e-9:  # a straight line; the arc formula's error here is O(dpsi^2)
        mid = psi + 0.5 * dpsi
        return x + speed * dt * math.cos(mid), y + speed * dt * math.sin(mid), psi + dpsi
    r = speed / spin
    return (x + r * (math.sin(psi + dpsi) - math.sin(psi)),
            y - r * (math.cos(psi + dpsi) - math.cos(psi)), psi + dpsi)

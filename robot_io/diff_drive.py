"""Differential-drive kinematics shared by the simulated robot and the real base."""

from __future__ import annotations


def wheel_split(speed: float, spin: float, track_m: float,
                wheel_limit_mps: float) -> tuple[float, float]:
    """(left, right) wheel ground speeds for a body (speed, spin), both scaled down together
    when one would exceed ``wheel_limit_mps``, so the turn radius is kept."""
    half = track_m / 2
    left, right = speed - spin * half, speed + spin * half
    peak = max(abs(left), abs(right))
    if peak > wheel_limit_mps:
        scale = wheel_limit_mps / peak
        left, right = left * scale, right * scale
    return left, right

"""What timed stations ask of each robot: speeds, turn rates and accelerations, segment by
segment, as the time parameterization plans them and the validator checks them against
Θ.limits."""

from __future__ import annotations

import numpy as np


def turn_angles(x: np.ndarray) -> np.ndarray:
    """(S-1, N): how much each robot turns at the start of each segment (0 for the first)."""
    step = np.diff(x, axis=0)
    moving = np.linalg.norm(step, axis=-1) > 1e-6
    heading = np.arctan2(step[..., 1], step[..., 0])
    turn = np.zeros(step.shape[:2])
    if len(step) > 1:
        change = np.abs(np.angle(np.exp(1j * np.diff(heading, axis=0))))
        turn[1:] = np.where(moving[1:] & moving[:-1], change, 0.0)
    return turn


def segment_speeds(x: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(S-1, N): each robot's mean speed over each segment."""
    return np.linalg.norm(np.diff(x, axis=0), axis=-1) / np.diff(times)[:, None]


def turn_rates(x: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(S-1, N): each robot's turn at the start of a segment (at a station) over the time
    from the middle of the segment before to the middle of this one."""
    return turn_angles(x) / _spans(np.diff(times))[:-1, None]


def _spans(dt: np.ndarray) -> np.ndarray:
    """(S,): time from the middle of the segment before each station to the middle of the
    one after it (half a segment at the ends)."""
    half = np.concatenate([[0.0], dt, [0.0]]) / 2
    return half[:-1] + half[1:]


def station_accelerations(x: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(S, N): each robot's change of speed at each station, from rest at the first and to
    rest at the last, over the time between the segments' middles (exact for a constant
    acceleration)."""
    speeds = segment_speeds(x, times)
    rest = np.zeros((1, speeds.shape[1]))
    change = np.abs(np.diff(np.concatenate([rest, speeds, rest]), axis=0))
    return change / _spans(np.diff(times))[:, None]

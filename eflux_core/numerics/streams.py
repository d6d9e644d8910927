"""Formation streams: each robot on a path of its own, the team kept apart by waiting.

Stage III can give every robot its own path (its slot of the nominal formation, blended
into a lane where the passage is narrow: a file along γ, a column, a subgroup's
channel route) and leave the longitudinal spacing to a schedule. `schedule` moves the
robots along their paths station by station in priority order: each robot advances at
the reference pace (catching up at most `catch_up` times faster after a wait) as far as
it can while it keeps `separation` from every robot of higher priority, now, along the
straight move to the next station, and over the next `lookahead` stations of theirs (so
it never steps into the way of one about to come). The robot with the highest priority
never waits, so the team always makes progress. A robot that has waited PATIENCE
stations goes on at the lesser gap (`least`, 2(r+δ)) where only waiting would keep the
preferred one: its way passes one that has arrived, which no wait moves. A robot that
would have to wait for ever (its path runs into the final slot of one that arrived before
it) stops where it is and the validator reports it.

This is prioritized path-velocity decomposition: it turns a team that must pass a
passage in files into a queue that forms where the passage begins, not a rigid shape
that would have to reach behind the start or ahead into a wall.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from attrs import frozen

from eflux_core.model.path import CentroidPath

HEADING_WINDOW = 1.0   # m of a curve averaged for its smoothed heading
CANDIDATES = 7         # advances tried per robot and station, the longest first
MIN_MOVE = 1e-3        # m: a station where no robot moves farther than this is dropped
PATIENCE = 8           # stations a robot waits where it keeps the separation before it
                       # passes one that stands in its way at the lesser gap
#: m an impatient robot may move on short of the lesser gap, rather than wait for good
#: where its way passes that close to one that has arrived
SHORTFALL = 0.03
ARRIVED = 1e-6         # m short of its path's end a robot has arrived (an approach that
                       # may come no closer than it is creeps towards the end for ever)


MAX_WINDOW = 10_000     # samples of a smoothing window, whatever the path's length


class SmoothCurve:
    """A path with a heading smoothed over `window` metres (so normals turn gradually
    at its corners), continued straight beyond its ends. With `start_heading` the heading
    turns from it onto the path's over the first `turn_in` metres, with `end_heading`
    from the path's onto it over the last."""

    def __init__(self, path: CentroidPath, window: float = HEADING_WINDOW,
                 start_heading: float | None = None, turn_in: float = 1.0,
                 end_heading: float | None = None) -> None:
        self.path = path
        self.length = path.length
        self.start_heading = start_heading
        self.end_heading = end_heading
        self.turn_in = turn_in
        fine = np.linspace(0.0, self.length, max(int(self.length / 0.05), 2) + 1)
        tangent = path.tangent(fine)
        # bounded: a very short path (a goal millimetres away) would ask for billions
        width = min(max(int(window / max(fine[1] - fine[0], 1e-9)), 1), MAX_WINDOW)
        kernel = np.ones(width) / width
        smooth = np.column_stack([np.convolve(np.pad(tangent[:, i], width, mode="edge"), kernel,
                                              mode="same")[width:-width] for i in range(2)])
        self._fine = fine
        self._heading = np.unwrap(np.arctan2(smooth[:, 1], smooth[:, 0]))

    def heading(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        h = np.interp(np.clip(s, 0.0, self.length), self._fine, self._heading)
        turn = self.turn_in
        if self.start_heading is not None and self.end_heading is not None:
            # a path shorter than both turns (a replan a step from the goal) still starts
            # at the start heading and ends at the end heading
            turn = max(min(turn, 0.5 * self.length), 1e-9)
        if self.end_heading is not None:
            ease = smoothstep((self.length - s) / turn)
            h = self.end_heading + ease * np.angle(np.exp(1j * (h - self.end_heading)))
        if self.start_heading is None:
            return h
        ease = smoothstep(s / turn)
        delta = np.angle(np.exp(1j * (h - self.start_heading)))
        return self.start_heading + ease * delta

    def normal(self, s: np.ndarray) -> np.ndarray:
        h = self.heading(s)
        return np.stack([-np.sin(h), np.cos(h)], -1)

    def point(self, s: np.ndarray) -> np.ndarray:
        """The curve at s, continued along its end tangents for s < 0 or s > length."""
        s = np.asarray(s, dtype=float)
        inside = self.path.at(s)
        before = self.path.at(0.0) + np.minimum(s, 0.0)[..., None] * self.path.tangent(0.0)
        after = self.path.at(self.length) + np.maximum(s - self.length, 0.0)[..., None] * \
            self.path.tangent(self.length)
        return np.where((s < 0)[..., None], before,
                        np.where((s > self.length)[..., None], after, inside))

    def beside(self, s: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Points `offset` to the left of the curve at s (both broadcast): (..., 2)."""
        return self.point(s) + np.asarray(offset, dtype=float)[..., None] * self.normal(s)


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


@frozen
class RobotPath:
    """One robot's path sampled at increasing parameter values `u` (its own arc length
    along γ, roughly): points (G, 2)."""

    u: np.ndarray
    points: np.ndarray

    def at(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return np.stack([np.interp(u, self.u, self.points[:, 0]),
                         np.interp(u, self.u, self.points[:, 1])], axis=-1)

    @property
    def start(self) -> float:
        return float(self.u[0])

    @property
    def end(self) -> float:
        return float(self.u[-1])


@frozen
class Schedule:
    """Positions (K, N, 2) at the stations, in the paths' order, each robot's path
    parameter there (K, N), and whether each robot reached the end of its path."""

    positions: np.ndarray
    progress: np.ndarray
    arrived: np.ndarray


def schedule(paths: Sequence[RobotPath], priority: Sequence[int], *, step: float,
             separation: float, least: float | None = None, catch_up: float = 1.5,
             lookahead: int = 2, max_stations: int | None = None) -> Schedule:
    """Stations for robots on fixed paths, higher priority first (see the module). A move
    keeps `separation` where it can, else at least `least` (default: the separation)."""
    n = len(paths)
    starts = np.array([p.start for p in paths])
    ends = np.array([p.end for p in paths])
    need = int(np.ceil(np.max(ends - starts, initial=0.0) / step)) + 2
    cap = max_stations or max(4 * need, need + 200)
    x = np.zeros((cap + 1 + lookahead, n, 2))
    at = np.zeros((cap + 1 + lookahead, n))
    last = np.zeros(n, dtype=int)  # the station each robot arrived at (cap if it did not)
    done: list[int] = []
    gaps = (separation ** 2, (separation if least is None else least) ** 2)
    fastest = 0.0  # the longest station-to-station move of the robots scheduled so far
    for j in priority:
        path = paths[j]
        u, k, waited = path.start, 0, 0
        x[0, j], at[0, j] = path.at(path.start), u
        others = np.array(done, dtype=int)
        while u < path.end - 1e-9 and k < cap:
            k += 1
            hi = min(path.start + k * step, u + catch_up * step, path.end)
            was = u
            u = _advance(path, u, hi, x[k - 1, j], x, k, others, gaps, lookahead, fastest,
                         patient=waited < PATIENCE)
            u = path.end if u >= path.end - ARRIVED else u
            waited = waited + 1 if u - was < MIN_MOVE else 0  # a creep is a wait too
            x[k, j], at[k, j] = path.at(u), u
        x[k + 1:, j], at[k + 1:, j] = x[k, j], u
        moves = np.linalg.norm(np.diff(x[:k + 1, j], axis=0), axis=1)
        fastest = max(fastest, float(moves.max(initial=0.0)))
        last[j] = k if u >= path.end - 1e-9 else cap
        done.append(j)
    count = int(last.max(initial=0)) + 1
    keep = _distinct(x[:count])
    return Schedule(positions=x[keep], progress=at[keep], arrived=last < cap)


def _distinct(x: np.ndarray) -> np.ndarray:
    """Indices of the stations to keep: the first, the last, and every one where some
    robot has moved more than MIN_MOVE since the last one kept (a wait of the whole team,
    or a creep of a millimetre, is no station of its own)."""
    keep, ref = [0], x[0]
    for k in range(1, len(x)):
        if np.abs(x[k] - ref).max() > MIN_MOVE:
            keep.append(k)
            ref = x[k]
    if keep[-1] != len(x) - 1:  # end where the robots end, without a creep of a station
        keep[-1 if len(keep) > 1 else len(keep):] = [len(x) - 1]
    return np.array(keep)


def _advance(path: RobotPath, u: float, hi: float, here: np.ndarray, x: np.ndarray, k: int,
             others: np.ndarray, gaps: tuple[float, float], lookahead: int,
             fastest: float, patient: bool = True) -> float:
    """The farthest of the candidate advances in [u, hi] that keeps the separation from
    every robot already scheduled (else the lesser gap); where none does, the one that
    comes least close. A robot no longer `patient` moves on with the lesser gap, or up to
    SHORTFALL short of it, rather than wait where it keeps the separation."""
    if not others.size:
        return hi
    candidates = np.linspace(hi, u, CANDIDATES) if hi > u + 1e-9 else np.array([u])
    points = path.at(candidates)                                  # (C, 2)
    reach = float(np.sqrt(gaps[0])) + float(np.abs(points[0] - here).max()) + \
        (1 + lookahead) * fastest
    near = others[np.abs(x[k - 1, others] - here).max(axis=1) < reach]
    if not near.size:
        return hi
    # where the robot would be over the next stations going on at the candidate's pace,
    # against where the others will be: so it neither steps into the way of one about to
    # pass nor stops where one will
    h = np.arange(lookahead + 1)
    later = path.at(candidates[:, None] + h[None, :] * (candidates - u)[:, None])  # (C, H, 2)
    d = later[:, :, None, :] - x[k:k + 1 + lookahead, near][None]                # (C, H, D, 2)
    gap = np.einsum("chdk,chdk->chd", d, d).min(axis=(1, 2))
    gap = np.minimum(gap, _swept(here, points, x[k - 1, near], x[k, near]))
    now = x[k - 1, near] - here
    closest = float(np.einsum("dk,dk->d", now, now).min())
    # a pair already closer than the lesser gap (robots exactly 2(r+δ) apart at the
    # start) may move on as long as it comes no closer than it is
    lesser = min(gaps[1], closest - 1e-12)
    needs = [gaps[0], lesser]
    if not patient:  # a few centimetres short is the refiner's to mend; waiting for good is not
        needs.append(min(lesser, (np.sqrt(gaps[1]) - SHORTFALL) ** 2))
    moving = len(candidates) - (0 if patient else 1)  # the last candidate is to stay
    for need in needs:
        ok = np.flatnonzero(gap[:moving] >= need)
        if ok.size:
            return float(candidates[ok[0]])
    return float(candidates[int(np.argmax(gap))])


def _swept(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Squared closest approach (C,) of a robot moving from a0 (2,) to each of a1 (C, 2)
    and the robots moving from b0 to b1 (D, 2), all linearly over the same segment."""
    d0 = a0[None, :] - b0                                         # (D, 2)
    dd = (a1[:, None, :] - b1[None]) - d0[None]                   # (C, D, 2)
    denom = np.maximum(np.einsum("cdk,cdk->cd", dd, dd), 1e-18)
    tau = np.clip(-np.einsum("dk,cdk->cd", d0, dd) / denom, 0.0, 1.0)
    closest = d0[None] + tau[..., None] * dd
    return np.einsum("cdk,cdk->cd", closest, closest).min(axis=1)

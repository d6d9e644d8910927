"""Failure-safe spacing: the team speeds at which no robot's failure can make another's
hold close in on it.

If robot i fails at some point of the plan it moves on as a failed robot does
(`hold.failed_track`: straight on along its heading, braking at a_max, or stopped
dead), while a survivor j comes to rest along its own plan as the hold brings it there
as hard as it can (`reference.braking_time`): the robot itself at a_max, over v / a_max,
its reference never over less than MIN_BRAKING. Where j cannot stop
short of where i rests, the hold would have to steer it round i's braking lane (and
possibly into a third robot): a follower running in file behind a leader on a turn is
the case. At each checkpoint of the plan (a progress σ and the segment whose motion
counts there), for every ordered pair of robots within reach of each other, the team's
σ̇ is lowered (by bisection, vectorized over the pairs) until j's stop keeps `need` from
i at every instant of both stops, or, for a pair that the plan itself brings closer
than `need` later on, that distance (less SLACK). Where only standing would keep it,
the speed is left as it is (a plan the timing cannot make failure-safe still runs).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from eflux_core.numerics.metrics import DENSE_PAIRS, swept_pair_distances
from eflux_core.numerics.reference import MIN_BRAKING

#: what a failed robot does, per setting (the simulator's failure models, `hold.FAILURE_MODELS`)
GUARDS = {"off": (), "brake": ("brake",), "brake-or-dead": ("brake", "dead")}
SAMPLES = 24      # instants of the stops at which the distance is checked
BISECTIONS = 12   # halvings of the σ̇ interval: 1/4096 of the timing's own σ̇
STILL = 1e-9      # m: steps shorter than this are no motion
CHUNK = 100_000   # pairs checked at once
SLACK = 0.005     # m a stop may come closer than the plan itself brings the pair later


def spacing_rates(x: np.ndarray, sigma: np.ndarray, segment: np.ndarray, rate: np.ndarray,
                  a_max: float, need: float, models: Sequence[str] = ("brake",)) -> np.ndarray:
    """The largest σ̇ (C,), at most `rate`, at each checkpoint (progress `sigma`, whose
    motion is that of `segment`) of stations x (S, N, 2) at which no robot failing there
    (`models`) comes within `need` of another's stop (see the module)."""
    x = np.asarray(x, dtype=float)
    rate = np.asarray(rate, dtype=float).copy()
    if not models or x.shape[0] < 2 or x.shape[1] < 2 or len(rate) == 0:
        return rate
    step = np.diff(x, axis=0)                                       # (S-1, N, 2)
    length = np.linalg.norm(step, axis=-1)                          # (S-1, N)
    heading = step / np.maximum(length, STILL)[..., None]
    k = np.clip(np.floor(sigma).astype(int), 0, len(step) - 1)
    f = np.clip(np.asarray(sigma, dtype=float) - k, 0.0, 1.0)[:, None]
    pos = x[k] + f[..., None] * step[k]                             # (C, N, 2)
    arc = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(length, axis=0)])
    base = arc[k] + f * length[k]                                   # (C, N)
    paths = _Paths(x, arc)
    speed = length[segment] * rate[:, None]                         # (C, N)
    spread = _spread(paths, pos, base, heading[segment], speed, a_max, models)
    c, i, j, later = _candidates(x, pos, segment, heading[segment], speed, spread, a_max,
                                 need)
    for part in range(0, len(c), CHUNK):  # bounded memory for teams of hundreds
        cc, ii, jj = c[part:part + CHUNK], i[part:part + CHUNK], j[part:part + CHUNK]
        seg = segment[cc]
        pair = _Pairs(paths, pos[cc, ii], heading[seg, ii], length[seg, ii], base[cc, jj],
                      length[seg, jj], jj, a_max,
                      np.minimum(need, later[part:part + CHUNK] - SLACK), models)
        found = _bisect(pair, rate[cc])
        np.minimum.at(rate, cc, np.where(found > 0, found, rate[cc]))
    return rate


def _bisect(pair: _Pairs, hi: np.ndarray) -> np.ndarray:
    """The largest σ̇ (K,) up to `hi` found safe for each pair, 0 where none is."""
    lo = np.zeros_like(hi)
    safe = pair.clear(hi)
    lo[safe] = hi[safe]
    todo = ~safe
    for _ in range(BISECTIONS):
        if not todo.any():
            break
        mid = 0.5 * (lo[todo] + hi[todo])
        ok = pair.clear(mid, todo)
        index = np.flatnonzero(todo)
        lo[index[ok]] = mid[ok]
        hi[index[~ok]] = mid[~ok]
    return lo


def _candidates(x, pos, segment, heading, speed, spread, a_max, need) -> tuple[np.ndarray, ...]:
    """(checkpoint, leader, survivor) triples where the survivor's stop may meet the
    leader's track: it stands within need plus its stopping distance of the leader's
    braking lane, and the two stray from the team's motion by more than their distance
    less need (`_spread`; a team moving as one keeps its distances). With them, the
    least distance the plan itself keeps between the two from that segment on."""
    top = speed.max(axis=1)                                         # (C,) fastest robot
    stop = top * np.maximum(top / a_max, MIN_BRAKING) / 2 + top ** 2 / (2 * a_max)
    strays, tracks = spread
    n = pos.shape[1]
    cc, first, second = _near_at(pos, need + np.minimum(stop, strays.max(axis=1)
                                                        + tracks.max(axis=1)))
    key, p = np.unique(first * n + second, return_inverse=True)  # p: the pair of each
    a, b = key // n, key % n
    later = np.minimum.accumulate(swept_pair_distances(x, a, b)[::-1], axis=0)[::-1]
    cc, p = np.concatenate([cc, cc]), np.concatenate([p, p])
    half = len(cc) // 2
    lead = np.concatenate([a[p[:half]], b[p[half:]]])
    own = np.concatenate([b[p[:half]], a[p[half:]]])
    v_own, v_lead = speed[cc, own], speed[cc, lead]
    reach = need + v_own * np.maximum(v_own / a_max, MIN_BRAKING) / 2
    start = pos[cc, lead]
    lane = (v_lead ** 2 / (2 * a_max))[:, None] * heading[cc, lead]
    along = np.clip(np.einsum("kd,kd->k", pos[cc, own] - start, lane)
                    / np.maximum(np.einsum("kd,kd->k", lane, lane), 1e-18), 0.0, 1.0)
    near = np.linalg.norm(pos[cc, own] - start - along[:, None] * lane, axis=-1) <= reach
    near &= (v_own > 0) | (v_lead > 0)
    apart = np.linalg.norm(pos[cc, own] - start, axis=-1)
    near &= apart - strays[cc, own] - tracks[cc, lead] < need
    return cc[near], lead[near], own[near], later[segment[cc[near]], p[near]]


def _near_at(pos: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, ...]:
    """(checkpoint, a, b), a < b: the pairs within reach[c] of each other at each
    checkpoint of pos (C, N, 2); every pair of a small team, a k-d tree per checkpoint
    for a large one."""
    c, n = pos.shape[:2]
    if n <= DENSE_PAIRS:
        a, b = np.triu_indices(n, 1)
        cc, p = np.nonzero(np.linalg.norm(pos[:, a] - pos[:, b], axis=-1) <= reach[:, None])
        return cc, a[p], b[p]
    from scipy.spatial import cKDTree

    found = [cKDTree(pos[k]).query_pairs(float(reach[k]), output_type="ndarray")
             for k in range(c)]
    cc = np.repeat(np.arange(c), [len(f) for f in found])
    pairs = np.concatenate(found).reshape(-1, 2) if found else np.zeros((0, 2), dtype=int)
    return cc, pairs.min(axis=1), pairs.max(axis=1)


class _Paths:
    """Every robot's polyline x (S, N, 2) by arc length: positions of many robots at
    many arcs in one interpolation (the robots' arcs laid end to end)."""

    def __init__(self, x: np.ndarray, arc: np.ndarray) -> None:
        self.end = arc[-1]
        self.offset = float(arc[-1].max()) + 1.0
        self.xp = (arc + np.arange(x.shape[1]) * self.offset).T.ravel()
        self.path = x.transpose(1, 0, 2).reshape(-1, 2)

    def at(self, robot: np.ndarray, arc: np.ndarray) -> np.ndarray:
        """Positions (..., 2) of robots `robot` at arcs `arc` (broadcast), held at the end."""
        q = np.minimum(arc, self.end[robot]) + robot * self.offset
        return np.stack([np.interp(q, self.xp, self.path[:, 0]),
                         np.interp(q, self.xp, self.path[:, 1])], axis=-1)


def _stop_run(v: np.ndarray, tau: np.ndarray, a_max: float) -> np.ndarray:
    """Arc a held robot has run `tau` after the hold began at speed v: its stop at a_max,
    never over less than MIN_BRAKING."""
    slow = np.maximum(v / a_max, MIN_BRAKING)
    t = np.minimum(tau, slow)
    return v * (t - t ** 2 / (2 * slow))


def _brake_run(v: np.ndarray, tau: np.ndarray, a_max: float) -> np.ndarray:
    """Arc a failed robot has run straight on `tau` after failing at speed v."""
    t = np.minimum(tau, v / a_max)
    return v * t - 0.5 * a_max * t ** 2


def _spread(paths: _Paths, pos, base, heading, speed, a_max, models) -> tuple:
    """How far each robot's stop (C, N) and each one's failure track strays from the team's
    mean motion at each checkpoint, on one time grid per checkpoint: two robots further
    apart than need plus the two cannot meet."""
    c, n = speed.shape
    span = np.maximum(np.maximum(speed / a_max, MIN_BRAKING).max(axis=1), STILL)
    tau = span[:, None, None] * np.linspace(0.0, 1.0, SAMPLES)          # (C, 1, M)
    robot = np.broadcast_to(np.arange(n)[None, :, None], (c, n, SAMPLES))
    own = paths.at(robot, base[..., None] + _stop_run(speed[..., None], tau, a_max))
    own = own - pos[:, :, None]
    mean = own.mean(axis=1, keepdims=True)
    strays = np.linalg.norm(own - mean, axis=-1).max(axis=-1)
    tracks = 0.0
    for model in models:
        run = _brake_run(speed[..., None], tau, a_max) if model == "brake" else 0 * tau
        track = run[..., None] * heading[:, :, None]
        tracks = np.maximum(tracks, np.linalg.norm(track - mean, axis=-1).max(axis=-1))
    return strays, tracks


class _Pairs:
    """Ordered pairs (leader fails, survivor holds) at their checkpoints: whether the
    survivor's stop keeps clear of the leader at a given σ̇."""

    def __init__(self, paths: _Paths, lead, heading, lead_step, base, own_step, survivor,
                 a_max, need, models) -> None:
        self.paths, self.survivor = paths, survivor
        self.lead, self.heading, self.lead_step = lead, heading, lead_step
        self.base, self.own_step, self.a = base, own_step, a_max
        self.models = models
        here = paths.at(survivor, base)
        self.need = np.minimum(need, np.linalg.norm(here - lead, axis=-1) - 1e-9)

    def clear(self, rate: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """(K,) for σ̇ `rate` of the pairs `which` (every pair if None)."""
        w = slice(None) if which is None else which
        v_lead = self.lead_step[w] * rate
        v_own = self.own_step[w] * rate
        ok = np.ones(len(rate), dtype=bool)
        span = np.maximum(np.maximum(v_own / self.a, MIN_BRAKING), v_lead / self.a)
        tau = span[:, None] * np.linspace(0.0, 1.0, SAMPLES)            # (K, M)
        run_own = _stop_run(v_own[:, None], tau, self.a)
        own = self.paths.at(self.survivor[w][:, None], self.base[w][:, None] + run_own)
        for model in self.models:
            run = _brake_run(v_lead[:, None], tau, self.a) if model == "brake" else 0 * tau
            lead = self.lead[w][:, None] + run[..., None] * self.heading[w][:, None]
            ok &= np.linalg.norm(own - lead, axis=-1).min(axis=1) >= self.need[w]
        return ok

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

from eflux_core.numerics.metrics import near_pairs, swept_pair_distances
from eflux_core.numerics.reference import MIN_BRAKING

#: what a failed robot does, per setting (the simulator's failure models, `hold.FAILURE_MODELS`)
GUARDS = {"off": (), "brake": ("brake",), "brake-or-dead": ("brake", "dead")}
SAMPLES = 24      # instants of the stops at which the distance is checked
BISECTIONS = 12   # halvings of the σ̇ interval: 1/4096 of the timing's own σ̇
STILL = 1e-9      # m: steps shorter than this are no motion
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
    c, i, j, later = _candidates(x, pos, segment, length[segment] * rate[:, None], a_max,
                                 need)
    if len(c) == 0:
        return rate
    seg = segment[c]
    pair = _Pairs(pos[c, i], heading[seg, i], length[seg, i], base[c, j], length[seg, j],
                  j, arc, x, a_max, np.minimum(need, later - SLACK), models)
    hi = rate[c]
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
    np.minimum.at(rate, c, np.where(lo > 0, lo, rate[c]))
    return rate


def _candidates(x, pos, segment, speed, a_max, need) -> tuple[np.ndarray, ...]:
    """(checkpoint, leader, survivor) triples close enough that one's stop may meet the
    other's (both orders of every pair within need plus both stopping distances), and
    the least distance the plan itself keeps between the two from that segment on."""
    top = speed.max(axis=1)                                         # (C,) fastest robot
    stop = top * np.maximum(top / a_max, MIN_BRAKING) / 2 + top ** 2 / (2 * a_max)
    a, b = near_pairs(x, need + float(stop.max(initial=0.0)))
    apart = np.linalg.norm(pos[:, a] - pos[:, b], axis=-1)          # (C, P)
    cc, p = np.nonzero(apart <= (need + stop)[:, None])
    moving = (speed[cc, a[p]] > 0) | (speed[cc, b[p]] > 0)
    cc, p = cc[moving], p[moving]
    later = np.minimum.accumulate(swept_pair_distances(x, a, b)[::-1], axis=0)[::-1]
    least = later[segment[cc], p]
    return (np.concatenate([cc, cc]), np.concatenate([a[p], b[p]]),
            np.concatenate([b[p], a[p]]), np.concatenate([least, least]))


class _Pairs:
    """Ordered pairs (leader fails, survivor holds) at their checkpoints: whether the
    survivor's stop keeps clear of the leader at a given σ̇."""

    def __init__(self, lead, heading, lead_step, base, own_step, survivor, arc, x, a_max,
                 need, models) -> None:
        self.lead, self.heading, self.lead_step = lead, heading, lead_step
        self.base, self.own_step, self.a = base, own_step, a_max
        self.models = models
        n = x.shape[1]
        self.end = arc[-1, survivor]
        offset = float(arc[-1].max()) + 1.0                          # robots' arcs apart
        self.shift = survivor * offset
        self.xp = (arc + np.arange(n) * offset).T.ravel()
        self.path = x.transpose(1, 0, 2).reshape(-1, 2)
        here = self._own_at(base[:, None], slice(None))[:, 0]
        self.need = np.minimum(need, np.linalg.norm(here - lead, axis=-1) - 1e-9)

    def clear(self, rate: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """(K,) for σ̇ `rate` of the pairs `which` (every pair if None)."""
        w = slice(None) if which is None else which
        v_lead = self.lead_step[w] * rate
        v_own = self.own_step[w] * rate
        u = np.linspace(0.0, 1.0, SAMPLES)
        ok = np.ones(len(rate), dtype=bool)
        slow = np.maximum(v_own / self.a, MIN_BRAKING)              # the survivor's stop
        tau = np.maximum(slow, v_lead / self.a)[:, None] * u            # (K, M)
        t_own = np.minimum(tau, slow[:, None])
        run_own = v_own[:, None] * (t_own - t_own ** 2 / (2 * slow[:, None]))
        own = self._own_at(np.minimum(self.base[w][:, None] + run_own, self.end[w][:, None]), w)
        for model in self.models:
            t_lead = (np.minimum(tau, (v_lead / self.a)[:, None]) if model == "brake"
                      else np.zeros_like(tau))
            run = v_lead[:, None] * t_lead - 0.5 * self.a * t_lead ** 2
            lead = self.lead[w][:, None] + run[..., None] * self.heading[w][:, None]
            ok &= np.linalg.norm(own - lead, axis=-1).min(axis=1) >= self.need[w]
        return ok

    def _own_at(self, at, w) -> np.ndarray:
        q = at + self.shift[w][:, None]
        return np.stack([np.interp(q, self.xp, self.path[:, 0]),
                         np.interp(q, self.xp, self.path[:, 1])], axis=-1)

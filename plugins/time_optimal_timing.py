"""Time parameterization plugin `time-optimal`: the fastest synchronized trajectories
within every robot's limits.

The team moves along the stations with one progress parameter σ (σ = k at station k;
between two stations every robot moves in a straight line, linearly in σ), so every
station is still reached by all robots together and the validator's swept separation
and connectivity checks hold between stations as they are. The timing law σ(t) is the
time-optimal one under, for every robot i with step L_ik on segment k:

- speed: L_ik σ̇ <= f v_max;
- acceleration along its path: L_ik |σ̈| <= f a_max;
- turning at a station: φ_ik σ̇ <= f ω_max, the robot's turn φ_ik spread over the 1 / σ̇
  seconds the team takes from half a step before the station to half a step after it
  (the curvature-dependent speed limit v <= ω ρ of a path of radius ρ = L / φ; the
  tracker rounds the corner over about that distance);
- its speed change at a station, from L_i,k-1 σ̇ to L_ik σ̇, spread over the same time:
  |L_ik - L_i,k-1| σ̇² <= f a_max;

- a reversal: where a robot's next motion turns from its last one by more than CUSP (a
  cusp of its path, which a unicycle can only take standing), the team comes to rest at
  that station and waits there φ_ik / (f ω_max) while the robot turns in place; so at the
  first station where a robot stands facing more than CUSP away from its first motion (a
  replan from where the team stopped, which gives the headings);

- failure-safe spacing (the setting `failure_spacing`): where a robot failing there would
  rest where another's hold cannot stop clear of it, the team slows
  (`eflux_core/numerics/failure_spacing.py`: checked at the start, middle and end of
  every segment, the least σ̇ found caps the whole segment);

from rest at the first station to rest at the last; f = the setting `reference_fraction`
(the tracking margin). One forward pass (accelerate as hard as allowed) and one backward pass
(brake as late as allowed) over the whole plan, on sub-steps of at most SUB_STEP metres
of the longest move, give the optimal σ̇ at every node, σ̈ constant on each sub-step.
The trajectory records σ(t) every PROGRESS_STEP seconds and at every station time
(`TimedPlan.progress`); the robots' references follow it.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from attrs import frozen

from eflux_core.kernel.contracts import Registration, StageContext, TimingRequest
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.params import param
from eflux_core.model.plan import TimedPlan, WaypointPlan
from eflux_core.numerics.failure_spacing import GUARDS, spacing_rates
from eflux_plugins.synchronized_timing import turn_angles

PLUGIN_ID = "time-optimal"
SUB_STEP = 0.05       # m: longest sub-step of a segment's longest move in the passes
PROGRESS_STEP = 0.05  # s: spacing of the recorded progress samples σ(t)
WAIT = 0.05           # s: a segment in which no robot moves is a wait, at rest
STILL = 1e-9          # m: steps shorter than this are no motion
CUSP = 2.0 * np.pi / 3  # rad: a turn beyond this between two motions is taken standing


@frozen
class TimeOptimalSettings:
    """The time-optimal timing."""

    reference_fraction: float = param(
        1.0, "fraction of v_max, a_max and ω_max the reference trajectories use (the tracking "
        "margin: what trackers keep to correct errors); the largest at which the MPC ran every "
        "built-in scenario under the benchmark's noise without contact or fallback, body "
        "clearance above δ/2 (benchmarks/bench_timing.py)", minimum=0.01, maximum=1)
    failure_spacing: Literal["off", "brake", "brake-or-dead"] = param(
        "brake", "failure-safe spacing: slow the team wherever a robot failing there (braking "
        "straight on at a_max; or, with brake-or-dead, also stopping dead) would rest where "
        "another robot's hold, along its plan, cannot stop clear of it "
        "(eflux_core/numerics/failure_spacing.py; off: the speed limits only)")
    failure_spacing_share: float = param(
        0.5, "under failure_spacing, the share of the safety margin 2δ between two robots' "
        "bodies that a robot's stop keeps from a failed robot's track: 1 keeps the validator's "
        "separation 2(r + δ) (1.46 x the reference's duration on the built-in scenarios), 0.5 "
        "keeps 2r + δ (1.09 x; docs/benchmark.md)", minimum=0, maximum=2)


@hookimpl
def eflux_register_time_parameterizers() -> list[Registration]:
    return [Registration(PLUGIN_ID, parameterize,
                         "time-optimal synchronized stations within every robot's v_max, a_max "
                         "and turn rate (forward-backward pass over the whole plan)")]


@hookimpl
def eflux_plugin_settings() -> dict[str, type]:
    return {PLUGIN_ID: TimeOptimalSettings}


def parameterize(request: TimingRequest, ctx: StageContext) -> TimedPlan:
    plan = request.plan
    limits = ctx.params.limits
    f = ctx.settings.reference_fraction
    team = request.problem.team
    spacing = Spacing(2 * team.robot_radius
                      + 2 * team.safety_margin * ctx.settings.failure_spacing_share,
                      limits.a_max, GUARDS[ctx.settings.failure_spacing])
    given = request.problem.task.headings or {}
    headings = np.array([given.get(r, np.nan) for r in plan.robots], dtype=float)
    law = TimingLaw(plan.array, v=f * limits.v_max, omega=f * limits.omega_max,
                    a=f * limits.a_max, spacing=spacing,
                    headings=headings if np.isfinite(headings).any() else None)
    times = law.station_times()
    timed = WaypointPlan.from_array(plan.robots, plan.array, [s.groups for s in plan.stations],
                                    times=times, attempt=plan.attempt, note=plan.note)
    return TimedPlan(plan=timed, duration=float(times[-1]), peak_speed=law.peak_speed(),
                     peak_turn_rate=law.peak_turn_rate(),
                     progress=tuple(map(tuple, law.progress_samples())))


@frozen
class Spacing:
    """The failure-safe spacing a timing keeps: `need` metres between a robot's stop and a
    robot failing (as `models` say) at a_max, the robots' own limit (not the reference's
    fraction: a failed robot and a held one brake at the robot's a_max)."""

    need: float
    a_max: float
    models: tuple[str, ...] = ("brake",)


class TimingLaw:
    """σ̇ at the sub-step nodes of a plan's segments, from the forward-backward pass, and
    within the failure-safe spacing if one is given."""

    def __init__(self, x: np.ndarray, v: float, omega: float, a: float,
                 spacing: Spacing | None = None, headings: np.ndarray | None = None) -> None:
        self.x = np.asarray(x, dtype=float)
        self.v, self.omega, self.a = v, omega, a
        self.step = np.linalg.norm(np.diff(self.x, axis=0), axis=-1)        # (S-1, N): L_ik
        self.lead = self.step.max(axis=1, initial=0.0)                        # (S-1,)
        self.moving = self.lead > STILL
        # a moving segment may have to go from rest to rest: at least one inner node
        self.parts = np.where(self.moving, np.maximum(np.ceil(self.lead / SUB_STEP), 2),
                              1).astype(int)
        self.segment = np.repeat(np.arange(len(self.lead)), self.parts)
        self.sigma = np.concatenate([[0.0], self.segment + _within(self.parts)])
        self.reversal = self.reversals()                                      # (S,) rad
        if headings is not None and len(self.reversal):
            self.reversal[0] = self.initial_turn(headings)
        self.rate = self._passes()
        if spacing is not None and spacing.models:
            self.rate = self._passes(self._spacing_caps(spacing))
        self.node_times = self._node_times()
        self.dwell = self.reversal / max(self.omega, 1e-12)                   # (S,) s
        self._timeline = self._with_dwells()

    # ---- caps and passes -----------------------------------------------------------------

    def station_caps(self) -> np.ndarray:
        """Largest σ̇ (S,) at each station: the speed limit on both sides, every robot's
        turn and speed change there; zero at the ends and around waits."""
        s = len(self.x)
        if s < 2:
            return np.zeros(s)
        cap = np.full(s, np.inf)
        speed = np.where(self.moving, self.v / np.maximum(self.lead, STILL), 0.0)
        cap[:-1] = np.minimum(cap[:-1], speed)
        cap[1:] = np.minimum(cap[1:], speed)
        if s > 2:
            cap[1:-1] = np.minimum(cap[1:-1], self._corner_caps())
        cap[self.reversal > 0] = 0.0
        cap[0] = cap[-1] = 0.0
        return cap

    def reversals(self) -> np.ndarray:
        """(S,): the largest turn beyond CUSP some robot makes at each station, from its
        last motion before the station to its next one (waits between them skipped); 0
        where none does."""
        out = np.zeros(len(self.x))
        if len(self.x) < 3:
            return out
        step = np.diff(self.x, axis=0)
        moving = np.linalg.norm(step, axis=-1) > STILL
        heading = np.arctan2(step[..., 1], step[..., 0])
        for robot in range(self.x.shape[1]):
            segments = np.flatnonzero(moving[:, robot])
            turn = np.abs(np.angle(np.exp(1j * np.diff(heading[segments, robot]))))
            sharp = turn > CUSP
            np.maximum.at(out, segments[1:][sharp], turn[sharp])
        return out

    def initial_turn(self, headings: np.ndarray) -> float:
        """The largest turn beyond CUSP some robot makes from its heading at the start
        (`headings` (N,), NaN where not given) to its first motion; 0 where none does."""
        step = np.diff(self.x, axis=0)
        moving = np.linalg.norm(step, axis=-1) > STILL
        turns = [0.0]
        for robot in np.flatnonzero(np.isfinite(headings) & moving.any(axis=0)):
            first = step[int(np.argmax(moving[:, robot])), robot]
            turn = abs(float(np.angle(np.exp(1j * (np.arctan2(first[1], first[0])
                                                   - headings[robot])))))
            turns.append(turn if turn > CUSP else 0.0)
        return max(turns)

    def _corner_caps(self) -> np.ndarray:
        """(S-2,): σ̇ at which every robot's turn rate and speed change at each inner
        station stay within ω and a, both spread over the 1 / σ̇ seconds the team takes
        from half a step before the station to half a step after it."""
        turn = turn_angles(self.x)[1:].max(axis=1, initial=0.0)              # stations 1..S-2
        change = np.abs(np.diff(self.step, axis=0)).max(axis=1, initial=0.0)
        with np.errstate(divide="ignore"):
            turning = np.where(turn > 0, self.omega / turn, np.inf)
            changing = np.where(change > STILL, np.sqrt(self.a / change), np.inf)
        return np.minimum(turning, changing)

    def _spacing_caps(self, spacing: Spacing) -> np.ndarray:
        """(nodes,): the largest σ̇ the failure-safe spacing allows at each node, from its
        checks at the start, middle and end of every moving segment (each capping the whole
        segment at the timing's own fastest σ̇ over it or less)."""
        cap = np.full(len(self.sigma), np.inf)
        moving = np.flatnonzero(self.moving)
        if len(moving) == 0 or len(self.rate) < 2:
            return cap
        fastest = np.zeros(len(self.lead))
        np.maximum.at(fastest, self.segment, np.maximum(self.rate[:-1], self.rate[1:]))
        segment = np.repeat(moving, 3)
        sigma = segment + np.tile([0.0, 0.5, 1.0], len(moving))
        rates = spacing_rates(self.x, sigma, segment, fastest[segment], spacing.a_max,
                              spacing.need, spacing.models)
        allowed = np.full(len(self.lead), np.inf)
        np.minimum.at(allowed, segment, rates)
        per_step = allowed[self.segment]
        np.minimum.at(cap, np.arange(len(per_step)), per_step)
        np.minimum.at(cap, np.arange(1, len(per_step) + 1), per_step)
        return cap

    def _passes(self, limit: np.ndarray | None = None) -> np.ndarray:
        nodes = len(self.sigma)
        if nodes < 2:
            return np.zeros(nodes)
        speed = np.where(self.moving, self.v / np.maximum(self.lead, STILL), 0.0)
        cap = np.concatenate([[0.0], speed[self.segment]])
        if limit is not None:
            cap = np.minimum(cap, limit)
        stations = self.station_nodes()
        cap[stations] = np.minimum(cap[stations], self.station_caps())
        # σ̇² may change by 2 σ̈ Δσ per sub-step, σ̈ <= a / L_lead
        dsigma = np.diff(self.sigma)
        gain = np.where(self.moving[self.segment],
                        2 * self.a * dsigma / np.maximum(self.lead[self.segment], STILL), 0.0)
        rate2 = cap ** 2
        for j in range(nodes - 1):
            rate2[j + 1] = min(rate2[j + 1], rate2[j] + gain[j])
        for j in range(nodes - 2, -1, -1):
            rate2[j] = min(rate2[j], rate2[j + 1] + gain[j])
        return np.sqrt(rate2)

    def station_nodes(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(self.parts)])

    def _node_times(self) -> np.ndarray:
        if len(self.sigma) < 2:
            return np.zeros(len(self.sigma))
        dsigma = np.diff(self.sigma)
        mean = 0.5 * (self.rate[:-1] + self.rate[1:])
        dt = np.where(self.moving[self.segment], dsigma / np.maximum(mean, 1e-300),
                      WAIT / self.parts[self.segment])
        return np.concatenate([[0.0], np.cumsum(dt)])

    def _with_dwells(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nodes in time with every station's dwell as a wait: (times, σ, σ̇, whether
        each interval moves, the index of each station's arrival node)."""
        stations = self.station_nodes()
        moving = self.moving[self.segment] if len(self.segment) else np.zeros(0, dtype=bool)
        dwelling = np.flatnonzero(self.dwell > 0)
        at = stations[dwelling]
        delay = np.zeros(len(self.sigma))
        np.add.at(delay, at + 1, self.dwell[dwelling])
        times = self.node_times + np.cumsum(delay)
        arrivals = stations + np.searchsorted(at, stations)  # once the departure copies are in
        return (np.insert(times, at + 1, times[at] + self.dwell[dwelling]),
                np.insert(self.sigma, at + 1, self.sigma[at]),
                np.insert(self.rate, at + 1, 0.0),
                np.insert(moving, at, False),
                arrivals)

    # ---- results -------------------------------------------------------------------------

    def station_times(self) -> np.ndarray:
        """(S,), unrounded, each station's arrival: a sample rounded next to a station would
        break a limit there."""
        times, _, _, _, arrivals = self._timeline
        return times[arrivals]

    def departure_times(self) -> np.ndarray:
        """(S,): when the team leaves each station (its arrival plus its dwell)."""
        return self.station_times() + self.dwell

    def progress_at(self, t) -> np.ndarray:
        """σ(t): constant σ̈ on every sub-step, uniform in a wait, constant in a dwell."""
        times, sigma, rate, moving, _ = self._timeline
        t = np.clip(np.asarray(t, dtype=float), 0.0, times[-1])
        j = np.clip(np.searchsorted(times, t, side="right") - 1, 0, max(len(sigma) - 2, 0))
        tau = t - times[j]
        length = np.maximum(times[j + 1] - times[j], 1e-300)
        u0, u1 = rate[j], rate[j + 1]
        ds = np.where(moving[j], u0 * tau + 0.5 * (u1 - u0) / length * tau ** 2,
                      (sigma[j + 1] - sigma[j]) * tau / length)
        return np.minimum(sigma[j] + ds, sigma[j + 1])

    def progress_samples(self) -> np.ndarray:
        """Rows (T, 2) of (t, σ): every PROGRESS_STEP and at every station time."""
        stations = self.station_times()
        if len(stations) < 2:
            return np.zeros((len(stations), 2))
        dwelling = self.dwell > 0
        marks = np.concatenate([stations, self.departure_times()[dwelling]])
        index = np.concatenate([np.arange(len(stations)), np.flatnonzero(dwelling)])
        uniform = np.arange(0.0, stations[-1], PROGRESS_STEP)
        far = np.min(np.abs(uniform[:, None] - marks[None]), axis=1) > 1e-3
        t = np.union1d(uniform[far], marks)
        sigma = self.progress_at(t)
        sigma[np.searchsorted(t, marks)] = index   # stations (and departures) stay exact
        return np.column_stack([t, sigma])

    def peak_speed(self) -> float:
        if len(self.rate) < 2:
            return 0.0
        return float((np.maximum(self.rate[:-1], self.rate[1:]) * self.lead[self.segment]).max())

    def peak_turn_rate(self) -> float:
        """Largest turn φ σ̇ of any robot at any station, spread as in the caps."""
        if len(self.x) < 3:
            return 0.0
        rate = self.rate[self.station_nodes()][1:-1]
        return float((turn_angles(self.x)[1:].max(axis=1) * rate).max(initial=0.0))


def _within(parts: np.ndarray) -> np.ndarray:
    """(j + 1) / parts_k for every sub-step j of every segment k."""
    starts = np.repeat(np.cumsum(parts) - parts, parts)
    index = np.arange(parts.sum()) - starts
    return (index + 1) / np.repeat(parts, parts)

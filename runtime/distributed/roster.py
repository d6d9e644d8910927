"""The coordinator's roster of trackers: which robots have a tracker, on what evidence.

A tracker of robot R is its token eflux/T/alive/R/<session> *and* signed word from that
session (its NodeInfo on eflux/T/node/tracker/<session>, or its commands); a token alone
(which anyone on the network could declare) counts for nothing. Two such trackers for one
robot stop that robot's part of the mission until one of them is gone; then it may join
again. A token that goes while the coordinator itself stood still is provisional until
the trackers had time to come back. The roster says when a robot gains or loses its one
tracker (`on_membership`); what that means for the mission is the coordinator's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

#: After the coordinator itself stood still, wall time it waits for the trackers' tokens
#: to come back before it takes a missing one for a failure.
STALL_GRACE = 5.0


class Roster:
    """Tokens, evidence and confirmed tracker sessions per robot, and the mission times
    the robots' latest commands answer."""

    def __init__(self, lease: float, line: Callable[[str], None],
                 on_membership: Callable[[str, bool], None]) -> None:
        self.lease = lease
        self.line = line
        self.on_membership = on_membership
        self.tokens: set[tuple[str, str]] = set()  # live tracker tokens (robot, session)
        self.evidence: dict[tuple[str, str], float] = {}  # (robot, session) -> its last command
        self.confirmed: dict[str, set[str]] = {}  # robot -> tracker sessions: token and commands
        self.doubled: set[str] = set()
        self.noticed: dict[str, float] = {}  # robot -> wall time its tracker went
        self.provisional: set[tuple[str, str]] = set()  # tokens gone while this process stood
        self.stall_until = 0.0
        self.stall_seen = 0.0
        self.answered: dict[str, float] = {}  # robot -> mission time its latest command answers
        self.heard: dict[str, float] = {}  # ... whatever plan that command was for

    def trackers(self) -> set[str]:
        """Robots with exactly one confirmed tracker."""
        return {r for r, sessions in self.confirmed.items() if len(sessions) == 1}

    def driven(self) -> set[str]:
        """Robots with a confirmed tracker, one or more (something may move them)."""
        return {r for r, sessions in self.confirmed.items() if sessions}

    # ---- evidence -------------------------------------------------------------------------

    def heard_from(self, robot: str, session: str, mt: float, current: bool) -> None:
        """A command of `robot`'s tracker in `session` answering mission time `mt` (nan:
        none), for the plan in force when `current`."""
        self.evidence[(robot, session)] = time.monotonic()
        if math.isfinite(mt):
            self.heard[robot] = max(self.heard.get(robot, -math.inf), mt)
            if current:
                self.answered[robot] = max(self.answered.get(robot, -math.inf), mt)

    def commanded(self, robot: str, session: str) -> None:
        """After a command: its session's token, if there is one, is a tracker."""
        if (robot, session) in self.tokens:
            self.confirm(robot, session)

    def hello(self, robot: str, session: str) -> None:
        """A tracker's signed NodeInfo names `robot` for `session`."""
        self.evidence.setdefault((robot, session), time.monotonic())
        if (robot, session) in self.tokens:
            self.confirm(robot, session)

    def confirm(self, robot: str, session: str) -> None:
        sessions = self.confirmed.setdefault(robot, set())
        if session in sessions:
            return
        had = set(sessions)
        sessions.add(session)
        if not had:
            self.on_membership(robot, True)
        elif len(sessions) == 2:
            self.doubled.add(robot)
            self.line(f"coordinator: two trackers serve {robot} (sessions "
                      f"{', '.join(sorted(sessions))}): {robot}'s part of the mission stops; it "
                      f"stays where it stops, as an obstacle, until one of them is gone")
            self.on_membership(robot, False)

    # ---- tokens -----------------------------------------------------------------------------

    def on_alive(self, robot: str, session: str, alive: bool, wall: float) -> None:
        if alive:
            self.tokens.add((robot, session))
            self.provisional.discard((robot, session))
            if (robot, session) in self.evidence:
                self.confirm(robot, session)
            return
        self.tokens.discard((robot, session))
        if session not in self.confirmed.get(robot, set()):
            return  # a token that never commanded anything
        if wall <= self.stall_until or time.monotonic() <= self.stall_until:
            self.provisional.add((robot, session))
            return
        self.drop_tracker(robot, session, wall)

    def drop_tracker(self, robot: str, session: str, wall: float) -> None:
        sessions = self.confirmed.get(robot, set())
        sessions.discard(session)
        self.evidence.pop((robot, session), None)
        if robot in self.doubled and len(sessions) == 1:
            self.doubled.discard(robot)
            self.line(f"coordinator: {robot} has one tracker again")
            self.on_membership(robot, True)
        elif not sessions:
            self.noticed[robot] = wall
            if robot not in self.doubled:
                self.on_membership(robot, False)
            self.doubled.discard(robot)

    # ---- the coordinator standing still ---------------------------------------------------

    def stalled(self) -> None:
        """The coordinator itself stood still: tokens that go now are provisional."""
        self.stall_seen = time.monotonic()
        self.stall_until = self.stall_seen + self.lease + STALL_GRACE

    def recovering(self) -> bool:
        """Whether the trackers may still come back after this process stood still: a
        lease for their tokens' disappearance to arrive, then until they are back (at
        most STALL_GRACE more)."""
        now = time.monotonic()
        if now < self.stall_seen + self.lease:
            return True
        return bool(self.provisional) and now < self.stall_until

    def settle_provisional(self) -> None:
        """Tokens that went while this process stood still and did not come back."""
        for robot, session in sorted(self.provisional):
            if (robot, session) not in self.tokens:
                self.drop_tracker(robot, session, time.monotonic())
        self.provisional.clear()

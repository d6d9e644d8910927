"""Scheduling priority of the time-critical processes (trackers, the world, the
coordinator's intake): on a loaded machine, a control loop that waits behind other work
for the CPU misses its period, and robots that miss commands leave their plan.

`take` gives the calling thread, and every thread it starts afterwards (Zenoh's network
threads are started when the session opens), one of:

- `realtime`: the round-robin real-time policy (SCHED_RR) at level `level`; needs
  CAP_SYS_NICE or an `rtprio` limit (/etc/security/limits.conf, systemd's
  LimitRTPRIO=); falls back to `high`;
- `high`: niceness -10; needs CAP_SYS_NICE or a `nice` limit; falls back to `normal`;
- `normal`: whatever the process was started with.

A real-time thread still yields to the kernel's real-time throttling (by default 5 % of
every second is left to normal work), and the coordinator plans at normal priority
(`normal_while`): planning is heavy and never on the control path (the team holds).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

CHOICES = ("realtime", "high", "normal")
HIGH_NICE = -10


def take(choice: str, level: int, say: Callable[[str], None]) -> str:
    """Take `choice` (falling back as the system allows); the priority taken."""
    fell_back = False
    if choice == "realtime":
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(level))
            return "realtime"
        except (AttributeError, PermissionError, OSError):
            choice, fell_back = "high", True
    if choice == "high":
        try:
            os.setpriority(os.PRIO_PROCESS, 0, min(HIGH_NICE, os.getpriority(os.PRIO_PROCESS, 0)))
            if fell_back:
                say(f"priority: real-time scheduling is not allowed here; running at niceness "
                    f"{HIGH_NICE} instead (allow it with CAP_SYS_NICE or an rtprio limit)")
            return "high"
        except (AttributeError, PermissionError, OSError):
            say("priority: neither real-time scheduling nor a higher priority is allowed "
                "here; other work on this machine may delay this process (allow it with "
                "CAP_SYS_NICE, or rtprio/nice limits in /etc/security/limits.conf)")
    return "normal"


@contextmanager
def normal_while() -> Iterator[None]:
    """The calling thread at the normal policy for the duration (planning)."""
    try:
        policy = os.sched_getscheduler(0)
        param = os.sched_getparam(0)
    except (AttributeError, OSError):
        yield
        return
    if policy == os.SCHED_OTHER:
        yield
        return
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        yield
        return
    try:
        yield
    finally:
        try:
            os.sched_setscheduler(0, policy, param)
        except OSError:
            pass


def settle_heap() -> None:
    """Collect once, then take every object alive now out of the collector's view
    (`gc.freeze`). What a process holds when it starts controlling (imports, a map, a
    plan, the CasADi solvers) stays alive, and a full collection that walks it stalls the
    control loop: gen-2 pauses of 40-49 ms were measured in the coordinator of
    challenge-square-8 while the team executed, more on a loaded machine. Later
    collections see only what was allocated since. Called where the team stands (a plan
    about to be published, a tracker that starts or takes a new plan); `release_heap`
    undoes it."""
    import gc

    gc.collect()
    gc.freeze()


def release_heap() -> None:
    """Give the frozen objects back to the collector (before the process ends, so native
    objects such as OMPL's are freed as usual and nanobind reports no leak)."""
    import gc

    gc.unfreeze()


def cap_memory(ceiling: int = 8 << 30, fraction: float = 0.5) -> int | None:
    """Limit this process's data segment (RLIMIT_DATA) to `fraction` of the machine's
    memory, at most `ceiling`: a computation that runs away (a planning stage given a
    degenerate problem, say) then fails with MemoryError, which the coordinator reports
    as a failed planning, instead of the machine's OOM killer ending the process or
    another one. The limit taken (None: not possible here)."""
    try:
        import resource

        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
        limit = int(min(ceiling, total * fraction))
        if hard != resource.RLIM_INFINITY:
            limit = min(limit, hard)
        if soft != resource.RLIM_INFINITY and soft <= limit:
            return soft
        resource.setrlimit(resource.RLIMIT_DATA, (limit, hard))
        return limit
    except (ImportError, AttributeError, ValueError, OSError):
        return None

"""The errors EFLUX reports to users, each with the exit code the command line uses.

Exit code 2 means the input is wrong (a scenario, a plan file, a flag, a missing
credential): the user must change something before trying again. Exit code 1 means the
input was valid but the task could not be done (no admissible plan, a failed episode).
Exit code 3 (`PARTIAL_EXIT`) means a partial arrival: after a failure, the survivors that
had a way reached the goal and the others, cut off, held where they stopped.
"""

from __future__ import annotations

PARTIAL_EXIT = 3


class EfluxError(Exception):
    """Base class: a one-paragraph message meant for the user, and an exit code."""

    exit_code = 1

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class InputError(EfluxError):
    """The user's input is malformed or inconsistent; say what and how to fix it."""

    exit_code = 2


class ScenarioError(InputError):
    """A scenario file that cannot be loaded; the message names the file, key and line."""


class PluginError(InputError):
    """An unknown plugin id, a duplicate registration, or a plugin that fails to load."""


class RecordingError(InputError):
    """A recording that cannot be read at all (not MCAP, or not written by EFLUX)."""


class PlanningFailed(EfluxError):
    """A valid problem for which no admissible plan was found."""

    exit_code = 1
    stage: str | None = None  # the stage that gave up, set by the pipeline when one did


class NoPathFound(PlanningFailed):
    """Not even a single robot of the team's radius and margin can reach the goal."""


class StageMissing(PlanningFailed):
    """A pipeline stage has no implementation selected or registered."""


class ExecutionFailed(EfluxError):
    """An episode that ended in contact, deadlock or time-out."""

    exit_code = 1

"""`eflux`: the command line.

Every command reports problems as one paragraph on stderr and exits 2 for bad input
(a scenario, a plan file, a flag), 1 when valid input could not be planned or executed,
130 on SIGINT (Ctrl-C) and 143 on SIGTERM (eflux_core.kernel.interrupts: the recording is
closed first). An unexpected error writes its traceback to a file and says where.
"""

from __future__ import annotations

import os
import sys

import eflux_cli
from eflux_core.kernel import interrupts

AS_PROGRAM = __name__ == "__main__" or os.path.basename(sys.argv[0]) == "eflux"
if AS_PROGRAM:
    # a signal during the imports below waits for main() instead of ending in a traceback;
    # one that came before (eflux_cli caught it) is handed over
    interrupts.handle_signals()
    interrupts.hold()
    for _signum in eflux_cli.EARLY_SIGNALS:
        interrupts.request(_signum)

import argparse  # noqa: E402
import errno  # noqa: E402
import logging  # noqa: E402
import tempfile  # noqa: E402
import traceback  # noqa: E402

from eflux_cli import (  # noqa: E402
    audit_command,
    bench_command,
    check_plan_command,
    control_command,
    coordinator_command,
    diff_command,
    export_command,
    inspect_command,
    launch_command,
    plan_command,
    plugins_command,
    render_command,
    replay_command,
    run_command,
    scenario_command,
    sim_command,
    team_command,
    tracker_command,
)
from eflux_core import __version__  # noqa: E402

DESCRIPTION = """\
EFLUX plans and executes elastic multi-robot formation navigation: a team of disk
robots crosses a cluttered 2-D workspace, keeping its nominal formation where it can,
deforming it where passages narrow, and splitting into subgroups where one connected
formation cannot pass. Every stage is a plugin; every intermediate is recorded to MCAP.
"""

EPILOG = """\
examples:
  eflux scenario list                       built-in scenarios
  eflux plan corridor-0.7-square            plan offline with the deterministic reasoner
  eflux plan my.toml --use scene=anthropic  Stage I by Claude, the rest deterministic
  eflux inspect eflux-runs/LAST.mcap        what a run did, event by event

exit codes: 0 done, 1 no admissible plan or failed episode, 2 bad input, 3 a partial
arrival (after a failure, the survivors cut off from the goal held), 130 interrupted
(SIGINT, Ctrl-C), 143 terminated (SIGTERM); an interrupted run's recording is closed and
`eflux audit` reads it whole.
"""

BUILTIN_COMMANDS = (scenario_command, plugins_command, plan_command, check_plan_command,
                    inspect_command, run_command, render_command)
BUILTIN_COMMANDS += (coordinator_command, tracker_command, sim_command, launch_command,
                     control_command, team_command)
BUILTIN_COMMANDS += (replay_command, audit_command, diff_command, export_command)
BUILTIN_COMMANDS += (bench_command,)


def build_parser(registry=None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="eflux", description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"eflux {__version__}")
    _add_output_options(parser, argparse.SUPPRESS)
    parser.set_defaults(verbose=0, quiet=False)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in BUILTIN_COMMANDS:
        module.add_to(subparsers)
    if registry is not None:
        _add_plugin_commands(registry, subparsers)
    _add_to_subcommands(subparsers)
    return parser


def _add_output_options(parser: argparse.ArgumentParser, default) -> None:
    parser.add_argument("-v", "--verbose", action="count", default=default,
                        help="more detail: stage progress (-v), dependency logs such as OMPL's (-vv)")
    parser.add_argument("-q", "--quiet", action="store_true", default=default,
                        help="only errors and the final result")


def _add_to_subcommands(subparsers) -> None:
    """-v and -q work after the command too (`eflux plan X -q`)."""
    for sub in subparsers.choices.values():
        _add_output_options(sub, argparse.SUPPRESS)
        for action in sub._subparsers._group_actions if sub._subparsers else ():
            _add_to_subcommands(action)


def _add_plugin_commands(registry, subparsers) -> None:
    """The plugins' commands, through pluggy's hook caller; a name that is taken already
    (argparse would silently replace the built-in) is an error naming the plugins that add
    commands."""
    from eflux_core.kernel.errors import PluginError

    hook = registry.pm.hook.eflux_add_commands
    adding = ", ".join(sorted({i.plugin_name for i in hook.get_hookimpls()})) or "none"
    taken = set(subparsers.choices)
    original = subparsers.add_parser

    def add_parser(name, **kwargs):
        if name in taken:
            raise PluginError(f"a plugin adds the command {name!r}, which already exists "
                              f"(plugins that add commands: {adding})")
        taken.add(name)
        return original(name, **kwargs)

    subparsers.add_parser = add_parser
    try:
        hook(subparsers=subparsers)
    except argparse.ArgumentError as exc:
        raise PluginError(f"a plugin adds a command that clashes with an existing one: {exc} "
                          f"(plugins that add commands: {adding})") from exc
    finally:
        del subparsers.add_parser


def configure_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING
    if verbose >= 2:
        level = logging.DEBUG
    elif verbose == 1:
        level = logging.INFO
    if quiet:
        level = logging.ERROR
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("eflux").setLevel(level)


def main(argv: list[str] | None = None) -> int:
    """The command line. SIGINT and SIGTERM are held while a command starts: one that
    records (`set_defaults(opens_recording=True)`) raises them once its recording is open
    (eflux_core.kernel.session.Run), any other when its work begins."""
    argv = sys.argv[1:] if argv is None else list(argv)
    held = interrupts.requested()  # a signal that came during the imports
    interrupts.reset()
    with interrupts.signals_handled():
        interrupts.hold()
        if held is not None:
            interrupts.request(held)
        code = _main(argv)
    if AS_PROGRAM:  # the work is done and recorded: a late signal only ends the process
        interrupts.exit_at_once()
    return code


def _main(argv: list[str]) -> int:
    from eflux_core.kernel.errors import EfluxError

    try:
        registry = OnDemandRegistry()
        parser = build_parser(None)
        if _plugin_commands_needed(argv, parser):
            parser = build_parser(registry)
        args = parser.parse_args(argv)
        configure_logging(args.verbose, args.quiet)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        args.registry = registry
        opens = getattr(args, "opens_recording", False)
        if not (opens(args) if callable(opens) else opens):
            interrupts.release()
        return int(args.func(args) or 0)
    except EfluxError as exc:
        print(f"eflux: error: {exc.message}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        return _report_interrupt(exc)
    except BrokenPipeError:
        return 0
    except Exception as exc:
        if interrupts.requested() is not None:  # a signal raised inside a C extension
            return _report_interrupt(KeyboardInterrupt())
        if not isinstance(exc, OSError) or exc.errno not in OUTPUT_ERRNOS:
            return _report_internal_error()
        where = f" {exc.filename}" if exc.filename else ""
        print(f"eflux: error: cannot write{where}: {exc.strerror}. Free some space, or "
              f"choose a path you may write to.", file=sys.stderr)
        return 1


class OnDemandRegistry:
    """The plugin registry, loaded the first time a command uses it, so that commands
    which need no plugins (`scenario check`, `inspect`) start without importing them."""

    def __init__(self) -> None:
        self._registry = None

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        if self._registry is None:
            from eflux_runtime.plugins import load_registry

            self._registry = load_registry()
        return getattr(self._registry, name)


def _plugin_commands_needed(argv: list[str], builtin: argparse.ArgumentParser) -> bool:
    """Plugins may add commands: load them for the top-level help and for any command
    that is not built in; a built-in command parses without them."""
    if argv[:1] == ["--version"]:
        return False
    words = [a for a in argv if not a.startswith("-")]
    if not words:
        return True
    commands = builtin._subparsers._group_actions[0].choices
    return words[0] not in commands


#: errors of the machine's files rather than of eflux: a full disk, a read-only or
#: forbidden path
OUTPUT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                 errno.EFBIG, errno.EIO}


def _report_interrupt(exc: KeyboardInterrupt) -> int:
    """130 after SIGINT, 143 after SIGTERM; what the command said about resuming was
    printed where it knew (the recording, the bench cache)."""
    code = exc.exit_code if isinstance(exc, interrupts.Interrupted) else interrupts.exit_code()
    name = exc.name if isinstance(exc, interrupts.Interrupted) else "SIGINT"
    from eflux_cli.common import recording_state

    where = recording_state()
    try:
        print(f"eflux: interrupted by {name}" + (f"; {where}" if where else ""),
              file=sys.stderr)
    except (OSError, ValueError):
        pass
    return code


def _report_internal_error() -> int:
    fd, path = tempfile.mkstemp(prefix="eflux-crash-", suffix=".txt")
    with os.fdopen(fd, "w") as handle:
        handle.write(f"eflux {__version__}\nargv: {sys.argv}\n\n")
        traceback.print_exc(file=handle)
    kind = sys.exc_info()[0].__name__ if sys.exc_info()[0] else "error"
    print(f"eflux: internal error ({kind}: {sys.exc_info()[1]}). This is a bug in eflux or in "
          f"one of its plugins, not in your input. The details are in {path}; please include "
          f"that file when you report it. Any recording of this run was closed with what it "
          f"had.", file=sys.stderr)
    return 1


if __name__ == "__main__":
    raise SystemExit(main())

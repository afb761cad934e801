"""``ludo``: one command line for the offline jobs of the stack.

Each package adds its own subcommands through the ``ludo.commands`` entry-point group: an entry
``name = module:register`` names a function ``register(subparsers)`` that adds the ``name``
parser. Modules are imported only when their command runs (or when ``--help`` lists them), so the
dispatcher stays fast and a broken package breaks only its own command.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from importlib.metadata import entry_points

from ludo_msgs_py.rosenv import AMENT_PREFIX_PATH, ensure_ros_env
from ludo_msgs_py.rosenv import DEFAULTS as ROS_ENV_DEFAULTS

# Commands of ludo_bringup itself (the same mechanism, registered here so they exist without
# relying on this package's own entry-point metadata).
BUILTIN_COMMANDS = {
    'demo': 'ludo_bringup.demo:register',
    'doctor': 'ludo_bringup.doctor:register',
}
# Old spellings of commands, still run but hidden from --help (the README's vocabulary section
# lists them; tests/test_cli_vocabulary.py holds the two to each other): old words -> new words.
OLD_COMMANDS: dict[tuple[str, ...], tuple[str, ...]] = {
    ('eval-bag',): ('bag', 'eval'),
    ('perception', 'benchmark'): ('perception', 'backbones'),
}


def new_spelling(argv: list[str]) -> list[str]:
    """``argv`` with an old command spelling at its start (``OLD_COMMANDS``) replaced."""
    for old, new in OLD_COMMANDS.items():
        if tuple(argv[: len(old)]) == old:
            return [*new, *argv[len(old) :]]
    return argv


def _command_table() -> dict[str, str]:
    table = dict(BUILTIN_COMMANDS)
    for ep in entry_points(group='ludo.commands'):
        table.setdefault(ep.name, ep.value)
    return dict(sorted(table.items()))


def _load(target: str):
    module_name, _, func = target.partition(':')
    module = __import__(module_name, fromlist=[func])
    return getattr(module, func)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ludo',
        description='LUDO active-perception stack: datasets, training, benchmarks, runs.',
    )
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, target in _command_table().items():
        if only is not None and name != only:
            sub.add_parser(name, help=f'(see `ludo {name} --help`)')
            continue
        try:
            _load(target)(sub)
        except Exception as exc:  # a broken package must not take the other commands down
            broken = sub.add_parser(name, help=f'(unavailable: {exc})')
            broken.set_defaults(func=_unavailable(name, target, exc))
    return parser


def _unavailable(name: str, target: str, exc: Exception):
    def run(_args: argparse.Namespace) -> int:
        print(f'ludo {name}: cannot load {target}: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1

    return run


def main(argv: list[str] | None = None) -> int:
    # Remember which ROS variables the user left unset: `ludo doctor` reports the user's shell.
    defaulted = tuple(k for k in (*ROS_ENV_DEFAULTS, AMENT_PREFIX_PATH) if k not in os.environ)
    ensure_ros_env()
    argv = new_spelling(sys.argv[1:] if argv is None else list(argv))
    # Import only the package whose command runs; `ludo --help` imports them all to show help.
    first = next((a for a in argv if not a.startswith('-')), None)
    only = first if first in _command_table() else None
    parser = build_parser(only)
    args = parser.parse_args(argv)
    args.ros_env_defaulted = defaulted
    if not getattr(args, 'func', None):
        parser.print_help()
        return 2 if args.command is None and argv else 0
    # A warning is one line for the user ('warning: ...'), not 'file.py:123: UserWarning: ...'.
    warnings.formatwarning = lambda message, *_a, **_k: f'warning: {message}\n'
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        from ludo_msgs_py.cli_types import say

        say('ludo: interrupted')
        return 130
    except BrokenPipeError:
        # `ludo ... | head` closed the pipe: not an error of ours. Point stdout at devnull so the
        # interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def console_main() -> None:
    """The ``ludo`` executable: ``main()``, then an exit without the interpreter's teardown.

    Tearing down an interpreter that imported torch took ~0.7 s of CPU after the command's work
    was done (the garbage collector and the modules' dictionaries, then the libraries'
    destructors), on every `ludo perception | cache | policy | benchmark`. The exit below comes
    after everything a normal exit does for the program: the non-daemon threads joined and every
    other atexit handler run (weakref finalizers such as temporary directories, logging,
    multiprocessing: registered later, so run earlier), then both streams flushed. Not when
    rclpy was loaded: Fast DDS's destructors remove its shared-memory segments.
    """
    import atexit

    atexit.register(_exit_without_teardown)  # the first registered: the last to run
    try:
        status = main()
    except SystemExit as exc:  # argparse's exit 2, a command's sys.exit: the code Python gives
        code = exc.code
        _EXIT_STATUS[0] = 0 if code is None else code if isinstance(code, int) else 1
        raise
    _EXIT_STATUS[0] = status
    sys.exit(status)


_EXIT_STATUS = [1]  # console_main's exit code (1 until main() returns: an uncaught exception)


def _exit_without_teardown() -> None:
    if 'rclpy' in sys.modules:
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing left to write
            pass
    os._exit(_EXIT_STATUS[0])


if __name__ == '__main__':
    console_main()

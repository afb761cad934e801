"""The one ``main`` of every LUDO node: rclpy init, spin until done or interrupted, clean up.

A node built by ``factory`` may have (all optional):

- ``done: bool`` -- spin stops when it turns true (a finite replay, an echo of N messages);
- ``exit_status: int`` -- the process exit code after ``done`` (default 0);
- ``close(reason: str)`` -- called once on the way out, before the summary (finish a file,
  join a worker, close a socket); ``reason`` is ``done``, ``SIGINT``, ``signal`` or ``error``;
- ``summary() -> str`` -- one line printed to stderr as ``[name] ...`` at exit. Plain stderr,
  because after a signal the context (and its rosout publisher) is already gone.

A SIGINT/SIGTERM that arrives while ``factory()`` is still building the node is held until the
node exists, then ends it like one that arrives while spinning (close, summary, exit 0): rclpy's
own handlers, which invalidate the context at once, are installed only after construction.

rclpy's handler shuts the context down from its own thread, so a signal can land between the
spin loop's check and the next wait set, or under a callback that then publishes: the error
that raises on the dead context is the signal's shutdown, handled like any other signal.

Exit codes: 0 on completion or SIGINT/SIGTERM, 2 for a parameter or setup error or a broken ROS
environment (``ludo_msgs_py.rosenv.ros_env_problem``; one line, no traceback), 1 for an error
listed in ``fatal_errors``. Once shutting down, further SIGINT/SIGTERM are ignored: a supervisor
(``ludo run``) or an impatient Ctrl-C must not cut a recorder's file or a node's summary short;
whoever wants it dead sooner sends SIGKILL.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

from ludo_msgs_py.rosenv import ensure_ros_env, ros_env_problem, wants_help


def node_main(
    argv: Sequence[str] | None,
    usage: str,
    factory: Callable[[], Any],
    name: str,
    *,
    setup_errors: tuple[type[BaseException], ...] = (),
    fatal_errors: tuple[type[BaseException], ...] = (),
) -> int:
    """Run the node ``factory()`` builds; ``argv`` excludes the program name (None: sys.argv)."""
    args = list(sys.argv if argv is None else [name, *argv])
    if wants_help(args[1:]):
        print(usage, end='')
        return 0
    ensure_ros_env()
    problem = ros_env_problem()
    if problem:
        print(f'{name}: {problem}', file=sys.stderr)
        return 2
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions, install_signal_handlers

    # rclpy's handlers shut the context down on the signal, so a node half built when it comes
    # could not be finished or summarised: hold the signal (ours, main thread) until it is built
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopRequests()
    node = None
    status, reason = 0, 'done'
    try:
        node = factory()
        # from here rclpy's handlers run first (context shut down, executor woken), then ours
        install_signal_handlers(SignalHandlerOptions.ALL)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if _spin(executor, node, stop):
            status = int(getattr(node, 'exit_status', 0))
        else:
            reason = 'signal'
    except (ValueError, ParameterException, FileNotFoundError, *setup_errors) as exc:
        print(f'{name}: {exc}', file=sys.stderr)
        status, reason = 2, 'error'
    except fatal_errors as exc:
        print(f'{name}: {exc}', file=sys.stderr)
        status, reason = 1, 'error'
    except KeyboardInterrupt:  # only where our handler could not be installed (not main thread)
        reason = 'SIGINT'
    except ExternalShutdownException:
        reason = 'signal'
    finally:
        if stop.reason and reason != 'error':  # a signal ended it (name it as such), exit 0
            status = status if node is not None and getattr(node, 'done', False) else 0
            reason = stop.reason
        _ignore_stop_signals()  # for the rest of the process: it is on its way out
        if node is not None:
            try:
                if hasattr(node, 'close'):
                    node.close(reason)
                if hasattr(node, 'summary'):
                    print(f'[{name}] {node.summary()}', file=sys.stderr, flush=True)
            except Exception as exc:  # noqa: BLE001 - shutting down: report, never mask the exit
                print(f'{name}: error while closing: {exc}', file=sys.stderr)
                status = status or 1
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _spin(executor: Any, node: Any, stop: _StopRequests) -> bool:
    """Spin until the node is done, a stop is recorded or the context is shut down; False when
    a shutdown cut a wait or a callback short (a publish or wait set on the dead context)."""
    import rclpy

    while rclpy.ok() and not stop.reason and not getattr(node, 'done', False):
        try:
            executor.spin_once(timeout_sec=0.1)
        except Exception:
            # rclpy's signal handler shuts the context down from its own thread, so the signal
            # can land between the loop's check and the next wait set, or inside a callback
            # that then publishes: that is the signal's shutdown, not a failure of the node
            if node.context.ok():
                raise
            return False
    return True


class _StopRequests:
    """Records SIGINT/SIGTERM (as ``'SIGINT'`` / ``'signal'``, the ``close`` reasons) instead of
    raising, so construction is never cut; a no-op outside the main thread."""

    def __init__(self) -> None:
        self.reason = ''
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                signal.signal(sig, self._record)
            except ValueError:  # not the main thread: signals are not ours to handle
                return

    def _record(self, signum: int, _frame: Any) -> None:
        self.reason = self.reason or ('SIGINT' if signum == signal.SIGINT else 'signal')


def _ignore_stop_signals() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except ValueError:  # not the main thread: signals are not ours to handle
            return

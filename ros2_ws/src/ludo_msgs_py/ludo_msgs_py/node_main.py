"""The one ``main`` of every LUDO node: rclpy init, spin until done or interrupted, clean up.

A node built by ``factory`` may have (all optional):

- ``done: bool`` -- spin stops when it turns true (a finite replay, an echo of N messages);
- ``exit_status: int`` -- the process exit code after ``done`` (default 0);
- ``close(reason: str)`` -- called once on the way out, before the summary (finish a file,
  join a worker, close a socket); ``reason`` is ``done``, ``SIGINT``, ``signal`` or ``error``;
- ``summary() -> str`` -- one line printed to stderr as ``[name] ...`` at exit (plain stderr);
- ``received: int`` -- with ``drain``: messages taken so far (the drain stops when it is still).

SIGINT/SIGTERM are recorded by our own handler and end the spin loop within 0.1 s, whether they
arrive while ``factory()`` builds the node or while it spins (close, summary, exit 0). rclpy's
own handlers are never installed: they shut the context down at once, which would cut a
callback short and drop what is still in flight. With the context valid to the end, a stopping
node first waits (``wait_for_acks``, at most 2 s) until the readers still matched acknowledged
every reliable sample it published (they acknowledge when a writer heartbeat asks: every 100 ms
under LUDO's Fast DDS profile, ``ludo_msgs_py.rosenv.FASTDDS_PROFILE``, every 3 s without it),
and a ``drain`` node (recorder, live view) first takes what DDS already delivered to it. If
the context is shut down from elsewhere anyway, the error that raises on the dead context is
handled like a signal.

Every node also takes the parameter ``executor``: ``single`` (rclpy's SingleThreadedExecutor,
the default) or ``events`` (rclpy.experimental.EventsExecutor, which dispatches from C++ without
rebuilding a wait set per spin; ``bench/bench_graph.py`` measures both).

Exit codes: 0 on completion or SIGINT/SIGTERM, 2 for a parameter or setup error or a broken ROS
environment (``ludo_msgs_py.rosenv.ros_env_problem``; one line, no traceback), 1 for an error
listed in ``fatal_errors``. Once shutting down, further SIGINT/SIGTERM are ignored: a supervisor
(``ludo run``) or an impatient Ctrl-C must not cut a recorder's file or a node's summary short;
whoever wants it dead sooner sends SIGKILL.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from ludo_msgs_py.params import EXECUTOR, NodeParams
from ludo_msgs_py.rosenv import ensure_ros_env, ros_env_problem, wants_help


def node_main(
    argv: Sequence[str] | None,
    usage: str,
    factory: Callable[[], Any],
    name: str,
    *,
    setup_errors: tuple[type[BaseException], ...] = (),
    fatal_errors: tuple[type[BaseException], ...] = (),
    drain: bool = False,
) -> int:
    """Run the node ``factory()`` builds; ``argv`` excludes the program name (None: sys.argv).

    ``drain``: a node that must not lose what DDS already delivered (a recorder, a live view):
    on SIGINT/SIGTERM the messages already queued in its subscriptions are taken
    (``drain_queues``, while the node counts them in ``received``) before ``close``.
    """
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
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    # rclpy's handlers shut the context down on the signal, so a node half built when it comes
    # could not be finished or summarised: hold the signal (ours, main thread) until it is built
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopRequests()
    node = executor = None
    status, reason = 0, 'done'
    try:
        node = factory()
        # rclpy's own handlers are never installed: they would shut the context down at the
        # signal, dropping what the subscriptions hold and what live readers have not
        # acknowledged yet; ours only record it, the spin loop ends within 0.1 s
        executor = make_executor(node)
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
                if drain and executor is not None and reason != 'error' and rclpy.ok():
                    drain_queues(executor, lambda: getattr(node, 'received', 0))
                if rclpy.ok():
                    wait_for_acks(node)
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


EXECUTORS = EXECUTOR.choices


def declare(node: Any, params: NodeParams) -> dict[str, Any]:
    """Declare ``params`` on ``node`` (read-only unless ``runtime``; a type-only parameter
    unset) and return name -> value; ValueError naming every invalid value."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter

    kinds = {
        'string': Parameter.Type.STRING,
        'int': Parameter.Type.INTEGER,
        'double': Parameter.Type.DOUBLE,
        'bool': Parameter.Type.BOOL,
        'string[]': Parameter.Type.STRING_ARRAY,
        'double[]': Parameter.Type.DOUBLE_ARRAY,
    }
    values = {
        p.name: node.declare_parameter(
            p.name,
            kinds[p.type] if p.default is None else p.default,
            ParameterDescriptor(description=p.help, read_only=not p.runtime),
        ).value
        for p in params
    }
    problems = params.problems(values)
    if problems:
        raise ValueError('; '.join(problems))
    return values


def refuse_invalid(params: list[Any], declaration: NodeParams) -> Any | None:
    """For an on-set-parameters callback: the failed ``SetParametersResult`` naming every
    declared parameter of the update whose value ``declaration`` refuses, or None (all valid)."""
    from rcl_interfaces.msg import SetParametersResult

    problems = declaration.problems({q.name: q.value for q in params if q.name in declaration})
    return SetParametersResult(successful=False, reason='; '.join(problems)) if problems else None


def make_executor(node: Any) -> Any:
    """The executor the node's ``executor`` parameter names (declared here if the node did
    not); ValueError for another name."""
    from rcl_interfaces.msg import ParameterDescriptor

    if not node.has_parameter('executor'):
        node.declare_parameter(
            'executor',
            EXECUTOR.default,
            ParameterDescriptor(read_only=True, description=EXECUTOR.help),
        )
    kind = node.get_parameter('executor').value
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=node.context)
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=node.context)
    raise ValueError(f'parameter executor: {kind!r} is not one of {", ".join(EXECUTORS)}')


DRAIN_QUIET_S = 0.25  # drain_queues: this long without a new message = the queues are empty
DRAIN_LIMIT_S = 5.0  # and never longer than this (ludo run SIGKILLs after 10 s)


def drain_queues(executor: Any, received: Callable[[], int]) -> int:
    """Spin until ``received()`` (the node's count of messages taken) has not grown for
    DRAIN_QUIET_S: what DDS delivered before the stop is taken, not dropped. Returns how many
    messages were taken here."""
    start = time.monotonic()
    first = last = received()
    quiet_since = start
    while time.monotonic() - start < DRAIN_LIMIT_S:
        executor.spin_once(timeout_sec=0.05)
        now, count = time.monotonic(), received()
        if count != last:
            last, quiet_since = count, now
        elif now - quiet_since >= DRAIN_QUIET_S:
            break
    return last - first


ACK_LIMIT_S = 2.0  # wait_for_acks: the most a stopping node waits for its live readers
# rclpy's wait_for_all_acked keeps the GIL while it waits: one long wait froze the node's other
# threads (the MAVLink bridge's link worker stopped streaming PX4 OFFBOARD setpoints for up to
# 2 s while a last goal was in flight, and the vehicle's failsafe ended the goal), so it waits in
# slices that let them run in between
ACK_SLICE_S = 0.02


def wait_for_acks(node: Any, limit_s: float = ACK_LIMIT_S) -> bool:
    """Wait until every reliable sample the node published is acknowledged by the readers still
    matched (at most ``limit_s`` in all): a node stopped right after its last message (the
    replay's last episode result) would otherwise take it with it before a busy reader (the
    recorder) has it. True when everything was acknowledged."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + limit_s
    acked = True
    for pub in list(node.publishers):
        while True:
            left = deadline - time.monotonic()
            wait_s = min(ACK_SLICE_S, max(left, 0.0))
            try:
                done = pub.wait_for_all_acked(Duration(nanoseconds=int(wait_s * 1e9)))
            except Exception:  # noqa: BLE001 - a publisher already destroyed: nothing to wait for
                done = True
            if done or left <= 0:
                break
            time.sleep(0)  # the other threads' turn
        acked = acked and done
    return acked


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

"""Scheduling priority of the graph's processes (``ludo run --priority``), where the OS allows it.

ROS 2's real-time guidance runs the latency-critical threads under a real-time policy so that
other work on the machine cannot delay them. ``ludo run`` does this for its children from the
outside, right after starting each one (every thread the node creates later inherits it):

- ``rt``: ``SCHED_RR`` at priority ``RT_PRIORITY``, above every normal process, below the
  kernel's own interrupt threads (50); the kernel's real-time throttling (95 % of each second by
  default) still leaves the rest of the machine a share should a node spin;
- ``nice``: ``SCHED_OTHER`` at nice ``NICE`` (a ~90x larger CPU share than nice 0, no preemption
  guarantee);
- ``normal``: leave the processes as started;
- ``auto`` (the default): ``rt`` if permitted, else ``nice``, else ``normal``.

``startup_only`` (``ludo run``'s lock-step batch runs): the priority holds while the graph builds
(seconds of CPU-bound imports and model loads) and ``restore`` returns the processes to normal
once it is up, so a run that keeps ~1.7 cores busy for minutes does not do so at real-time
priority on a shared machine.

Without the privilege (CAP_SYS_NICE, or RLIMIT_RTPRIO / RLIMIT_NICE) the request degrades: one
line says what was refused and what the graph runs at instead; nothing fails.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

PRIORITIES = ('auto', 'rt', 'nice', 'normal')
RT_PRIORITY = 10
NICE = -10


@dataclass
class Priority:
    """Applies one priority request to processes; ``note`` says how it degraded (once)."""

    request: str = 'auto'
    startup_only: bool = False  # restore() once the graph is up (a lock-step batch run)
    got: str | None = None  # what the processes run at, after the first apply()
    note: str = ''  # one line when the request could not be met

    def __post_init__(self) -> None:
        if self.request not in PRIORITIES:
            raise ValueError(f'priority {self.request!r}: one of {", ".join(PRIORITIES)}')

    def describe(self) -> str:
        """What the processes run at, e.g. 'real-time (SCHED_RR 10)'."""
        return {
            'rt': f'real-time (SCHED_RR {RT_PRIORITY})',
            'nice': f'nice {NICE}',
            'normal': 'normal',
        }.get(self.got or self.request, self.request)

    def apply(self, pid: int) -> str:
        """Give process ``pid`` (all its threads) the priority; returns what it got. After a
        refusal the later processes get the same downgraded priority without trying again."""
        order = {'auto': ['rt', 'nice'], 'rt': ['rt', 'nice'], 'nice': ['nice'], 'normal': []}
        tries = [self.got] if self.got is not None else order[self.request]
        refused = []
        for kind in tries:
            if kind == 'normal':
                break
            try:
                _set(pid, kind)
            except PermissionError as exc:
                refused.append(f'{kind}: {exc.strerror or exc}')
                continue
            except ProcessLookupError:  # already gone: its death is reported elsewhere
                return self.got or kind
            self.got = kind
            break
        else:
            self.got = 'normal'
        if refused and not self.note and self.request != 'auto':
            self.note = (
                f'--priority {self.request} not permitted ({"; ".join(refused)}: needs root or '
                f'CAP_SYS_NICE); the graph runs at {self.describe()} priority'
            )
        elif refused and not self.note and self.got == 'normal':
            self.note = (
                f'no scheduling priority permitted ({"; ".join(refused)}); the graph runs at '
                'normal priority'
            )
        return self.got

    def restore(self, pid: int) -> None:
        """Back to normal priority (SCHED_OTHER, nice 0) on every thread of ``pid``."""
        if self.got in (None, 'normal'):
            return
        try:
            _set(pid, 'normal')
        except (PermissionError, ProcessLookupError):
            pass


def _set(pid: int, kind: str) -> None:
    try:
        tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
    except OSError:
        tids = [pid]
    for tid in tids:
        try:
            if kind == 'rt':
                os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(RT_PRIORITY))
            elif kind == 'nice':
                os.setpriority(os.PRIO_PROCESS, tid, NICE)
            else:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                os.setpriority(os.PRIO_PROCESS, tid, 0)
        except ProcessLookupError:  # a thread that ended meanwhile is no error; the process is
            if tid == pid:
                raise


def apply_to_self(request: str) -> Priority:
    """The same request for this process (a benchmark's probe)."""
    prio = Priority(request)
    prio.apply(os.getpid())
    return prio

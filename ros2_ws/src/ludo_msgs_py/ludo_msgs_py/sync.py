"""Exact-time synchroniser: regroup the messages of one observation by their shared stamp.

message_filters is not installable here, and LUDO needs only its exact-time policy: every
message of one observation (image, box, pose, ...) carries the same header stamp, so a set is
complete when each of the N topics has delivered a message with that stamp. Messages may arrive
in any order across topics and stamps. Memory is bounded: at most ``max_pending`` incomplete
stamps are kept; when a new stamp would exceed that, the oldest incomplete set is evicted as an
orphan. Messages for a stamp that was already completed or evicted are "late"; a second message
for the same (topic, stamp) while pending is a "duplicate"; both are dropped and counted.

Pure Python and thread-safe (the callback runs outside the lock). ``attach`` wires it to rclpy
subscriptions using the topic table's QoS; nothing here imports rclpy.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

SetCallback = Callable[[int, dict[str, Any]], None]


@dataclass
class SyncStats:
    """Counters of a synchroniser (messages unless stated otherwise)."""

    received: int = 0
    completed: int = 0  # complete sets delivered to the callback
    orphan_sets: int = 0  # incomplete sets evicted (capacity, age or flush)
    orphan_messages: int = 0  # messages inside those sets
    late: int = 0  # for a stamp already completed or evicted
    duplicates: int = 0  # second message of one (topic, stamp) while pending
    unknown_topic: int = 0  # a topic the synchroniser was not built for
    invalid: int = 0  # refused before matching (e.g. an unreadable stamp)

    @property
    def dropped(self) -> int:
        return (
            self.orphan_messages + self.late + self.duplicates + self.unknown_topic + self.invalid
        )


class ExactTimeSynchronizer:
    """Calls ``callback(stamp_ns, {topic: msg})`` once per stamp seen on every topic."""

    def __init__(
        self,
        topics: Iterable[str],
        callback: SetCallback,
        max_pending: int = 16,
        max_age_ns: int | None = None,
        closed_memory: int = 1024,
    ) -> None:
        """
        topics: the N topic names (or any keys) that make up one set.
        max_pending: most incomplete stamps kept before the oldest is evicted.
        max_age_ns: also evict pending stamps older than the newest seen stamp minus this.
        closed_memory: how many completed/evicted stamps are remembered to recognise late messages.
        """
        self.topics: tuple[str, ...] = tuple(topics)
        if not self.topics:
            raise ValueError('ExactTimeSynchronizer: needs at least one topic')
        if len(set(self.topics)) != len(self.topics):
            raise ValueError(f'ExactTimeSynchronizer: duplicate topics in {list(self.topics)}')
        if max_pending < 1:
            raise ValueError(f'ExactTimeSynchronizer: max_pending must be >= 1, got {max_pending}')
        if max_age_ns is not None and max_age_ns < 0:
            raise ValueError(f'ExactTimeSynchronizer: max_age_ns must be >= 0, got {max_age_ns}')
        self._callback = callback
        self.max_pending = int(max_pending)
        self.max_age_ns = max_age_ns
        self._pending: dict[int, dict[str, Any]] = {}  # stamp -> {topic: msg}
        self._closed: set[int] = set()
        self._closed_order: deque[int] = deque()
        self._closed_memory = max(1, int(closed_memory))
        self._newest: int | None = None
        self._lock = threading.Lock()
        self.stats = SyncStats()

    @property
    def pending(self) -> int:
        """Number of incomplete stamps held."""
        return len(self._pending)

    def add(self, topic: str, stamp_ns: int, msg: Any) -> bool:
        """Offer one message; True if it completed a set (the callback has then run)."""
        complete: dict[str, Any] | None = None
        with self._lock:
            self.stats.received += 1
            if topic not in self.topics:
                self.stats.unknown_topic += 1
                return False
            stamp = int(stamp_ns)
            if stamp in self._closed:
                self.stats.late += 1
                return False
            group = self._pending.get(stamp)
            if group is None:
                group = self._pending[stamp] = {}
                self._newest = stamp if self._newest is None else max(self._newest, stamp)
            elif topic in group:
                self.stats.duplicates += 1
                return False
            group[topic] = msg
            if len(group) == len(self.topics):
                del self._pending[stamp]
                self._close(stamp)
                self.stats.completed += 1
                complete = group
            self._evict()
        if complete is not None:
            self._callback(stamp, {t: complete[t] for t in self.topics})
            return True
        return False

    def reject(self) -> None:
        """Count a message that could not be offered (its stamp was unreadable)."""
        with self._lock:
            self.stats.received += 1
            self.stats.invalid += 1

    def flush(self) -> int:
        """Drop every pending set as an orphan (e.g. at episode end); returns how many."""
        with self._lock:
            count = len(self._pending)
            while self._pending:
                self._evict_oldest()
            return count

    def _evict(self) -> None:
        while len(self._pending) > self.max_pending:
            self._evict_oldest()
        if self.max_age_ns is not None and self._newest is not None:
            horizon = self._newest - self.max_age_ns
            for stamp in [s for s in self._pending if s < horizon]:
                self._drop(stamp)

    def _evict_oldest(self) -> None:
        self._drop(min(self._pending))

    def _drop(self, stamp: int) -> None:
        group = self._pending.pop(stamp)
        self.stats.orphan_sets += 1
        self.stats.orphan_messages += len(group)
        self._close(stamp)

    def _close(self, stamp: int) -> None:
        self._closed.add(stamp)
        self._closed_order.append(stamp)
        while len(self._closed_order) > self._closed_memory:
            self._closed.discard(self._closed_order.popleft())


def attach(
    node: Any,
    synchronizer: ExactTimeSynchronizer,
    topics: Mapping[str, Any] | Iterable[Any],
    stamp: Callable[[Any], int] | None = None,
) -> list[Any]:
    """Subscribe ``node`` to each topic and feed the synchroniser; returns the subscriptions.

    ``topics`` holds ``ludo_msgs_py.topics.Topic`` rows (their message class and QoS are used).
    ``stamp`` reads a message's stamp in ns (default: ``codecs.stamp_of``, the header stamp).
    """
    from ludo_msgs_py.codecs import stamp_of

    read_stamp = stamp or stamp_of
    rows = list(topics.values()) if isinstance(topics, Mapping) else list(topics)
    subscriptions = []
    for row in rows:
        if row.name not in synchronizer.topics:
            raise ValueError(
                f'attach: topic {row.name} is not one of the synchroniser\'s '
                f'{list(synchronizer.topics)}'
            )

        def on_message(msg: Any, name: str = row.name) -> None:
            try:
                stamp_ns = read_stamp(msg)
            except ValueError:
                synchronizer.reject()
                return
            synchronizer.add(name, stamp_ns, msg)

        subscriptions.append(
            node.create_subscription(row.message_class(), row.name, on_message, row.qos_profile())
        )
    return subscriptions

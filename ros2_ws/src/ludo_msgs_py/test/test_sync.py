"""Exact-time synchroniser without DDS: ordering, orphans, late and duplicate messages,
capacity."""

from __future__ import annotations

import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ludo_msgs_py.sync import ExactTimeSynchronizer

TOPICS = ('image', 'box', 'pose')


class Sink:
    def __init__(self) -> None:
        self.sets: list[tuple[int, dict]] = []

    def __call__(self, stamp: int, msgs: dict) -> None:
        self.sets.append((stamp, msgs))


def make(**kwargs) -> tuple[ExactTimeSynchronizer, Sink]:
    sink = Sink()
    return ExactTimeSynchronizer(TOPICS, sink, **kwargs), sink


def test_complete_set_is_delivered_once_in_topic_order() -> None:
    sync, sink = make()
    assert not sync.add('pose', 10, 'p10')
    assert not sync.add('image', 10, 'i10')
    assert sync.add('box', 10, 'b10')
    assert sink.sets == [(10, {'image': 'i10', 'box': 'b10', 'pose': 'p10'})]
    assert list(sink.sets[0][1]) == list(TOPICS)
    assert sync.pending == 0 and sync.stats.completed == 1 and sync.stats.dropped == 0


def test_interleaved_stamps_pair_by_exact_stamp() -> None:
    sync, sink = make()
    for topic, stamp in [
        ('image', 1),
        ('image', 2),
        ('box', 2),
        ('pose', 1),
        ('box', 1),
        ('pose', 2),
    ]:
        sync.add(topic, stamp, f'{topic}{stamp}')
    assert [s for s, _ in sink.sets] == [1, 2]
    assert all(m == {t: f'{t}{s}' for t in TOPICS} for s, m in sink.sets)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.integers(0, 10**12), min_size=1, max_size=12, unique=True).flatmap(
        lambda stamps: st.permutations([(t, s) for s in stamps for t in TOPICS])
    )
)
def test_any_arrival_order_completes_every_set_when_capacity_suffices(arrivals) -> None:
    stamps = {s for _, s in arrivals}
    sync, sink = make(max_pending=len(stamps))
    for topic, stamp in arrivals:
        sync.add(topic, stamp, (topic, stamp))
    assert sorted(s for s, _ in sink.sets) == sorted(stamps)
    assert all(m == {t: (t, s) for t in TOPICS} for s, m in sink.sets)
    assert sync.pending == 0 and sync.stats.dropped == 0


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.sampled_from(TOPICS + ('other',)), st.integers(0, 30)), max_size=120),
    st.integers(1, 6),
)
def test_memory_stays_bounded_and_every_message_is_accounted_for(arrivals, capacity: int) -> None:
    sync, sink = make(max_pending=capacity, closed_memory=8)
    for topic, stamp in arrivals:
        sync.add(topic, stamp, None)
        assert sync.pending <= capacity
    s = sync.stats
    held = sum(len(group) for group in sync._pending.values())
    assert s.received == len(arrivals)
    assert s.received == s.completed * len(TOPICS) + s.dropped + held
    assert len(sink.sets) == s.completed and len({stamp for stamp, _ in sink.sets}) <= s.completed
    assert len(sync._closed) <= 8


def test_capacity_evicts_the_oldest_incomplete_set_as_orphan() -> None:
    sync, sink = make(max_pending=2)
    sync.add('image', 1, 'i1')
    sync.add('image', 2, 'i2')
    sync.add('box', 2, 'b2')
    sync.add('image', 3, 'i3')  # third pending stamp: stamp 1 goes
    assert sync.pending == 2
    assert sync.stats.orphan_sets == 1 and sync.stats.orphan_messages == 1
    sync.add('box', 1, 'b1')  # its partner is gone: late, not a new pending set
    assert sync.stats.late == 1 and sync.pending == 2
    sync.add('pose', 2, 'p2')
    assert [s for s, _ in sink.sets] == [2]


def test_late_and_duplicate_messages_are_dropped_and_counted() -> None:
    sync, sink = make()
    sync.add('image', 5, 'first')
    sync.add('image', 5, 'second')
    assert sync.stats.duplicates == 1
    sync.add('box', 5, 'b')
    sync.add('pose', 5, 'p')
    assert sink.sets[0][1]['image'] == 'first'
    sync.add('pose', 5, 'again')  # stamp already completed
    assert sync.stats.late == 1 and sync.pending == 0 and len(sink.sets) == 1


def test_unknown_topic_and_rejected_messages_are_counted() -> None:
    sync, _ = make()
    assert not sync.add('lidar', 1, None)
    sync.reject()
    assert sync.stats.unknown_topic == 1 and sync.stats.invalid == 1 and sync.stats.received == 2
    assert sync.stats.dropped == 2 and sync.pending == 0


def test_max_age_evicts_stale_sets() -> None:
    sync, sink = make(max_pending=100, max_age_ns=1_000)
    sync.add('image', 0, None)
    sync.add('image', 500, None)
    sync.add('image', 1_600, None)  # 0 and 500 are older than 1600 - 1000
    assert sync.pending == 1 and sync.stats.orphan_sets == 2
    sync.add('image', 1_000, None)  # within the horizon: kept
    assert sync.pending == 2


def test_flush_drops_everything_pending() -> None:
    sync, _ = make()
    for stamp in (1, 2, 3):
        sync.add('box', stamp, None)
    assert sync.flush() == 3 and sync.pending == 0 and sync.stats.orphan_sets == 3
    sync.add('image', 2, None)
    assert sync.stats.late == 1


def test_closed_memory_is_bounded() -> None:
    sync, sink = make(closed_memory=4)
    for stamp in range(10):
        for topic in TOPICS:
            sync.add(topic, stamp, None)
    assert len(sink.sets) == 10 and len(sync._closed) == 4
    sync.add('image', 9, None)
    assert sync.stats.late == 1  # recent stamps are still recognised


def test_concurrent_producers() -> None:
    sync, sink = make(max_pending=1000)

    def feed(topic: str) -> None:
        for stamp in range(300):
            sync.add(topic, stamp, stamp)

    threads = [threading.Thread(target=feed, args=(t,)) for t in TOPICS]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(s for s, _ in sink.sets) == list(range(300)) and sync.stats.dropped == 0


@pytest.mark.parametrize(
    'kwargs,match',
    [
        ({'topics': ()}, 'at least one topic'),
        ({'topics': ('a', 'a')}, 'duplicate topics'),
        ({'topics': ('a',), 'max_pending': 0}, 'max_pending must be >= 1'),
        ({'topics': ('a',), 'max_age_ns': -1}, 'max_age_ns must be >= 0'),
    ],
)
def test_bad_configuration(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ExactTimeSynchronizer(callback=lambda s, m: None, **kwargs)

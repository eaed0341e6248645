"""The receive queue: bounded by items and bytes, fair between senders, every drop counted."""

from __future__ import annotations

import threading
from collections import Counter

from hypothesis import given, settings
from hypothesis import strategies as st

from cp_schemas.queues import FULL_BYTES, FULL_ITEMS, TOO_LARGE, FairQueue


def test_a_flooding_sender_loses_its_own_messages_not_the_others():
    """A consumer slower than the flood: the flood is cut to fit, a sender within its fair
    share (here one message in the queue at a time) loses nothing; beyond its share it would."""
    q: FairQueue[tuple[str, int]] = FairQueue(max_items=100, max_bytes=10**9)
    got = []
    for i in range(10_000):
        q.put("flood", ("flood", i), 10)
        if i % 100 == 0:
            q.put("honest", ("honest", i), 10)
            got += [x for x in (q.get() for _ in range(5)) if x is not None]
    while (item := q.get()) is not None:
        got.append(item)
    honest = [i for s, i in got if s == "honest"]
    assert honest == list(range(0, 10_000, 100))  # every honest message, in order
    assert q.total_dropped == 10_000 + 100 - len(got) and set(q.dropped) == {FULL_ITEMS}
    assert q.dropped_from == {"flood": q.total_dropped}


def test_a_sender_of_larger_messages_keeps_them_while_a_flood_of_small_ones_fills_the_queue():
    """The item bound exceeded: the victim is the sender with the most messages, not the most
    bytes. A stalled consumer and a station's 1 kB CPMs among 50 keys of 61-byte garbage: its
    25 queued CPMs outweighed each garbage key's 400 messages in bytes, and the station lost
    its CPMs to the flood (the fusion server's flood test counted 4 drops more than sent)."""
    q: FairQueue[int] = FairQueue(max_items=20_000, max_bytes=64 * 2**20)
    q.prefer({"cpm/1"})
    for i in range(100_000):  # nothing is taken out meanwhile
        q.put(f"junk/{i % 50}", i, 61)
        if i % 4000 == 0:
            q.put("cpm/1", i, 1025)
    station = []
    while (got := q.get_sender()) is not None:
        station += got[1] if got[0] == "cpm/1" else []
    assert station == list(range(0, 100_000, 4000))
    assert q.dropped_from_preferred == {} and q.dropped_preferred == {}
    assert q.drops() == {FULL_ITEMS: 100_025 - 20_000} and sum(q.dropped_from.values()) == 80_025


def test_the_bytes_bound_drops_from_the_sender_holding_most_bytes_even_after_it_was_served():
    """The largest sender is tracked exactly: once a consumer has taken most of the biggest
    sender's queue, the next overflow drops from whoever holds most bytes now."""
    q: FairQueue[str] = FairQueue(max_items=10**6, max_bytes=20_000)
    for _ in range(9):
        q.put("big", "b", 1000)  # 9,000 bytes, the largest
    for _ in range(5):
        q.put("mid", "m", 1000)  # 5,000 bytes
    assert q.get_sender(max_items=8) == ("big", ["b"] * 8)  # 1,000 bytes of it left
    for i in range(16):
        q.put(f"small/{i}", "s", 900)  # the 16th overflows the bound: 20,400 bytes
    assert q.dropped_from == {"mid": 1}  # not "big", the largest before it was served
    assert q.drops() == {FULL_BYTES: 1} and q.nbytes == 19_400


def test_drops_of_preferred_senders_are_counted_apart_by_cause_and_sender():
    q: FairQueue[str] = FairQueue(max_items=10, max_bytes=10**9, max_item_bytes=100)
    q.prefer({"cpm/1"})
    for _ in range(12):
        q.put("cpm/1", "h", 1)  # nobody else sends: the preferred sender is the largest
    q.put("cpm/1", "h", 101)
    q.put("junk", "j", 101)
    assert q.preferred_drops() == ({FULL_ITEMS: 2, TOO_LARGE: 1}, {"cpm/1": 3})
    assert q.drops() == {FULL_ITEMS: 2, TOO_LARGE: 2}
    q.prefer({"cpm/2"})  # no longer preferred: its count by sender goes, the count by cause stays
    assert q.preferred_drops() == ({FULL_ITEMS: 2, TOO_LARGE: 1}, {})


def test_round_robin_service_puts_an_honest_message_ahead_of_a_backlog():
    q: FairQueue[str] = FairQueue(max_items=10_000, max_bytes=10**9)
    for _ in range(5000):
        q.put("flood", "f", 1)
    q.put("honest", "h", 1)
    assert [q.get(), q.get()] == ["f", "h"]


def test_bytes_bound_and_oversize_items():
    q: FairQueue[int] = FairQueue(max_items=10**6, max_bytes=1000, max_item_bytes=600)
    assert not q.put("a", 1, 601)
    for i in range(20):
        q.put("b", i, 100)
    assert q.nbytes <= 1000 and len(q) == 10
    assert q.drops() == {TOO_LARGE: 1, FULL_BYTES: 10}
    assert [q.get() for _ in range(10)] == list(range(10, 20))  # the oldest went first


def test_get_waits_for_a_put_from_another_thread():
    q: FairQueue[str] = FairQueue()
    threading.Timer(0.05, lambda: q.put("k", "x", 1)).start()
    assert q.get(timeout=2.0) == "x"
    assert q.get(timeout=0.01) is None


OPS = st.lists(
    st.one_of(
        st.tuples(st.just("put"), st.sampled_from("abcdefgh"), st.integers(0, 300)),
        st.tuples(st.just("get"), st.just(""), st.just(0)),
        st.tuples(st.just("take"), st.just(""), st.integers(1, 5)),
    ),
    max_size=400,
)


def _shares(q: FairQueue) -> tuple[dict[str, int], dict[str, int]]:
    """Each sender's queued messages and bytes, counted from the queue itself."""
    held = {k: list(d) for k, d in q._senders.items()}
    return {k: len(v) for k, v in held.items()}, {k: sum(n for _, n in v) for k, v in held.items()}


@settings(max_examples=200, deadline=None)
@given(ops=OPS, max_items=st.integers(1, 50), max_bytes=st.integers(1, 3000))
def test_bounds_hold_and_every_message_is_accounted_for(ops, max_items, max_bytes):
    """Besides the bounds and the accounting: each drop of a full queue takes the oldest message
    of a sender holding the most messages (item bound) or the most bytes (byte bound)."""
    q: FairQueue[int] = FairQueue(max_items=max_items, max_bytes=max_bytes, max_item_bytes=max_bytes)
    q.prefer({"a", "b"})
    put = got = 0
    for op, sender, n in ops:
        if op == "put":
            items, nbytes = _shares(q)
            before = Counter(q.dropped_from), Counter(q.dropped)
            q.put(sender, n, n)
            put += 1
            victims = Counter(q.dropped_from) - before[0]
            if sum(victims.values()) == 1 and sum(before[1].values()) == q.total_dropped - 1:
                cause = next(iter(Counter(q.dropped) - before[1]))
                share = {**items, sender: items.get(sender, 0) + 1} if cause == FULL_ITEMS else nbytes
                if cause == FULL_BYTES:
                    share = {**nbytes, sender: nbytes.get(sender, 0) + n}
                if cause != TOO_LARGE:
                    assert share[next(iter(victims))] == max(share.values()), (cause, share, victims)
        elif op == "get":
            got += q.get() is not None
        elif (taken := q.get_sender(max_items=n)) is not None:
            got += len(taken[1])
        assert len(q) <= max_items and q.nbytes <= max_bytes
        assert put == got + len(q) + q.total_dropped
        assert sum(q.dropped_preferred.values()) == sum(q.dropped_from.get(k, 0) for k in "ab")
    while q.get() is not None:
        got += 1
    assert put == got + q.total_dropped and q.nbytes == 0


def test_get_sender_takes_one_senders_whole_queue_in_turn():
    q: FairQueue[int] = FairQueue(max_items=100, max_bytes=10**9)
    for i in range(3):
        q.put("a", i, 10)
    q.put("b", 9, 5)
    assert q.get_sender() == ("a", [0, 1, 2])
    assert len(q) == 1 and q.nbytes == 5
    q.put("a", 3, 10)
    assert q.get_sender() == ("b", [9])
    assert q.get_sender() == ("a", [3])
    assert q.get_sender() is None and len(q) == 0 and q.nbytes == 0


def test_get_sender_hands_a_flooding_senders_backlog_out_in_slices_between_the_others():
    q: FairQueue[int] = FairQueue(max_items=10_000, max_bytes=10**9)
    for i in range(70):
        q.put("flood", i, 10)
    q.put("honest", 99, 5)
    assert q.get_sender(max_items=32) == ("flood", list(range(32)))
    assert q.get_sender(max_items=32) == ("honest", [99])  # served before the rest of the flood
    assert q.get_sender(max_items=32) == ("flood", list(range(32, 64)))
    assert q.get_sender(max_items=32) == ("flood", list(range(64, 70)))
    assert q.get_sender(max_items=32) is None and len(q) == 0 and q.nbytes == 0


def test_a_preferred_sender_is_not_kept_behind_thousands_of_other_keys():
    """A flood spread over thousands of keys (one message each) fills the line; a known
    sender's next message still comes out within PLAIN_EVERY turns, and the other keys keep
    moving (one turn in PLAIN_EVERY) while preferred senders have messages waiting."""
    from cp_schemas.queues import PLAIN_EVERY

    q: FairQueue[str] = FairQueue(max_items=100_000, max_bytes=10**9)
    q.prefer({"cpm/1", "cpm/2"})
    for i in range(3000):
        q.put(f"junk/{i}", "j", 1)
    order = []
    for step in range(40):
        q.put("cpm/1", f"h{step}", 1)  # the known sender sends again after every turn
        got = q.get_sender(max_items=32)
        assert got is not None
        order.append(got[0])
    firsts = [i for i, k in enumerate(order) if k == "cpm/1"]
    assert firsts[0] < PLAIN_EVERY and all(b - a <= PLAIN_EVERY for a, b in zip(firsts, firsts[1:]))
    junk = [k for k in order if k.startswith("junk/")]
    assert len(junk) >= 40 // PLAIN_EVERY - 1 and junk == [f"junk/{i}" for i in range(len(junk))]
    # unpreferred again: the line is plain round robin (the junk keys queued first go first)
    q.prefer(set())
    assert q.get_sender()[0] == f"junk/{len(junk)}"
    while (got := q.get_sender()) is not None:
        assert got[0] != "cpm/2"
    assert len(q) == 0 and q.nbytes == 0

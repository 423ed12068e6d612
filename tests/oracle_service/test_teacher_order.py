"""``oracle_service.teacher.order``: the asynchronous teacher's order, alone (no queue, no loop).

The backlog is checked against a plain model of the rule: a list of (uncertainty, offer number,
key), searched whole for the item to ask and the item to give up."""

from __future__ import annotations

import random

import pytest

from oracle_service.teacher.order import Backlog, ask_rank, displaces, evict_rank


def test_the_most_uncertain_is_asked_first_then_the_oldest():
    backlog: Backlog[str] = Backlog(10)
    for key, u in (("a", 0.2), ("b", 0.9), ("c", 0.5), ("d", 0.9), ("e", 0.0)):
        assert backlog.offer(key, u) == (True, None)
    assert len(backlog) == 5 and "c" in backlog and "z" not in backlog
    assert [backlog.pop() for _ in range(6)] == ["b", "d", "c", "a", "e", None]
    assert len(backlog) == 0


def test_a_full_backlog_gives_up_its_least_uncertain_newest_item_for_a_more_uncertain_offer():
    backlog: Backlog[str] = Backlog(3)
    for key, u in (("old", 0.1), ("mid", 0.5), ("new", 0.1)):
        backlog.offer(key, u)
    # As uncertain as the least uncertain item: dropped; the backlog is unchanged.
    assert backlog.offer("same", 0.1) == (False, None) and "same" not in backlog
    # More uncertain: the newest of the two least uncertain goes.
    assert backlog.offer("more", 0.3) == (True, "new")
    assert backlog.offer("most", 0.9) == (True, "old")
    assert [backlog.pop() for _ in range(3)] == ["most", "mid", "more"]


def test_a_key_waiting_already_and_a_backlog_without_room_are_refused():
    backlog: Backlog[str] = Backlog(2)
    backlog.offer("a", 0.5)
    with pytest.raises(ValueError, match="'a' is waiting already"):
        backlog.offer("a", 0.9)
    with pytest.raises(ValueError, match="at least 1 item, got 0"):
        Backlog(0)


def test_the_rule_as_sort_keys():
    assert ask_rank(0.9, 5) < ask_rank(0.5, 1) and ask_rank(0.5, 1) < ask_rank(0.5, 2)
    assert evict_rank(0.1, 5) < evict_rank(0.5, 1) and evict_rank(0.5, 2) < evict_rank(0.5, 1)
    assert displaces(0.6, 0.5) and not displaces(0.5, 0.5) and not displaces(0.4, 0.5)


@pytest.mark.parametrize("seed", range(5))
def test_many_offers_and_pops_follow_the_rule(seed):
    """Thousands of offers (repeated uncertainties, keys offered again after they were asked or
    given up) and pops, against the model; the heaps are rebuilt many times on the way."""
    rng = random.Random(seed)
    capacity = rng.choice([1, 3, 50])
    backlog: Backlog[int] = Backlog(capacity)
    model: list[tuple[float, int, int]] = []  # (uncertainty, offer number, key)
    for n in range(4000):
        if rng.random() < 0.3:
            expected = min(model, key=lambda e: ask_rank(e[0], e[1]))[2] if model else None
            assert backlog.pop() == expected
            model = [e for e in model if e[2] != expected]
            continue
        key = rng.randrange(200)
        if any(e[2] == key for e in model):
            assert key in backlog
            continue
        u = rng.choice([0.0, 0.25, 0.5, 1.0, rng.random()])
        evicted = None
        if len(model) >= capacity:
            worst = min(model, key=lambda e: evict_rank(e[0], e[1]))
            if u <= worst[0]:
                assert backlog.offer(key, u) == (False, None)
                continue
            evicted = worst[2]
            model.remove(worst)
        assert backlog.offer(key, u) == (True, evicted)
        model.append((u, n, key))
        assert len(backlog) == len(model)

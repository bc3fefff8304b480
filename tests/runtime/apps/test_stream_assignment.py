"""Vehicle -> worker assignment of ``graphsim-stream --workers N``: balanced when first seen,
sticky while active, back to its worker when it returns soon, deterministic."""

import zlib
from collections import Counter

import pytest

from graphsim.runtime.apps.stream_assignment import VehicleAssignment

# Eight ids that a CRC-32-modulo-2 rule puts six on one worker and two on the other.
UNEVEN = ("car0", "car1", "car2", "car3", "car8", "car9", "car4", "car5")
REMEMBER_S = 30.0


def _held(a: VehicleAssignment, vehicles, now_s: float = 0.0) -> dict[str, int]:
    """Route each vehicle's first message, in order, and hold it on its worker (as its worker declares it)."""
    workers = {}
    for v in vehicles:
        workers[v] = a.route(v, now_s)
        a.hold(v, workers[v])
    return workers


def test_eight_ids_a_hash_splits_six_to_two_are_four_and_four():
    assert Counter(zlib.crc32(v.encode()) % 2 for v in UNEVEN) == {0: 6, 1: 2}  # the ids are a hash's bad case
    a = VehicleAssignment(2, REMEMBER_S)
    assert Counter(_held(a, UNEVEN).values()) == {0: 4, 1: 4}
    assert a.active_vehicles() == [4, 4]
    assert sorted(Counter(_held(VehicleAssignment(3, REMEMBER_S), UNEVEN).values()).values()) == [2, 3, 3]


def test_the_same_arrival_order_gives_the_same_workers():
    assert _held(VehicleAssignment(2, REMEMBER_S), UNEVEN) == _held(VehicleAssignment(2, REMEMBER_S), UNEVEN)


def test_an_active_vehicle_stays_on_its_worker_however_unbalanced():
    a = VehicleAssignment(2, REMEMBER_S)
    workers = _held(a, ["a", "b", "c", "d"])
    for v in ["b", "d"]:  # worker 1's vehicles are forgotten there
        a.release(v, 1.0)
    assert a.active_vehicles() == [2, 0]
    for _ in range(5):
        assert a.route("a", 2.0) == workers["a"] == 0 and a.route("c", 2.0) == 0


def test_newcomers_go_where_vehicles_left_and_one_back_soon_returns_to_its_worker():
    a = VehicleAssignment(2, REMEMBER_S)
    workers = _held(a, ["a", "b", "c", "d"])
    a.release("b", 1.0)
    a.release("d", 1.0)
    assert a.worker_of("b") == 1  # remembered, not active
    assert _held(a, ["e", "f"], 2.0) == {"e": 1, "f": 1}  # the worker with fewer vehicles
    assert a.active_vehicles() == [2, 2]
    assert a.route("b", 1.0 + REMEMBER_S) == workers["b"] == 1  # back in time: where its worker knows it
    assert a.active_vehicles() == [2, 3]
    assert a.route("d", 1.0 + REMEMBER_S + 0.1) == 0  # back too late: balanced like a newcomer
    assert a.active_vehicles() == [3, 3]


def test_newcomers_fill_the_emptier_worker_first_then_alternate():
    a = VehicleAssignment(2, REMEMBER_S)
    _held(a, ["real0", "real1", "real2"])  # 2 on worker 0, 1 on worker 1
    a.release("real1", 1.0)  # forgotten by worker 1
    assert a.active_vehicles() == [2, 0]
    flood = _held(a, [f"new{k}" for k in range(7)], 2.0)
    assert [flood[f"new{k}"] for k in range(7)] == [1, 1, 0, 1, 0, 1, 0]
    assert a.active_vehicles() == [5, 4]
    assert a.route("late", 3.0) == 1  # the fewest, whoever they are


def test_a_refused_message_leaves_nothing_active_and_settling_releases():
    a = VehicleAssignment(2, REMEMBER_S)
    w = a.route("a", 0.0)
    a.release("a", 0.0, 0)  # its message was refused: nothing on the way
    assert a.active_vehicles() == [0, 0] and a.worker_of("a") == w
    assert a.route("a", 0.5) == w
    a.hold("a", w, 2)  # two messages queued
    a.release("a", 1.0)
    assert a.active_vehicles()[w] == 1
    a.release("a", 1.0)
    assert a.active_vehicles() == [0, 0]


def test_remembered_ids_are_bounded_in_number_and_time_least_recent_first():
    a = VehicleAssignment(2, REMEMBER_S, remembered=3)
    for k in range(5):
        a.route(f"id{k}", float(k))
        a.release(f"id{k}", float(k), 0)
    assert [a.worker_of(f"id{k}") for k in range(5)] == [None, None, 0, 1, 0]
    a.route("late", 3.0 + REMEMBER_S + 1.0)
    a.release("late", 3.0 + REMEMBER_S + 1.0, 0)  # id2 and id3 expired by now
    assert [a.worker_of(f"id{k}") for k in range(2, 5)] == [None, None, 0]


def test_a_declaration_keeps_the_vehicle_on_the_declaring_worker():
    a = VehicleAssignment(2, REMEMBER_S)
    a.hold("x", 1)  # held by worker 1 though the parent had no route (kept where it lives)
    assert a.route("x", 0.0) == 1 and a.active_vehicles() == [0, 1]


def test_settings_are_validated():
    with pytest.raises(ValueError, match="workers"):
        VehicleAssignment(0, REMEMBER_S)
    with pytest.raises(ValueError, match="remember_s"):
        VehicleAssignment(2, -1.0)

"""Per-vehicle waiting queues of the stream: round robin, shedding, caps, new vehicles."""

import math

import pytest

from graphsim.runtime.apps.stream_queues import MessageKind, PutResult, QueuedMessage, VehicleQueues
from graphsim.runtime.common.errors import GraphsimInputError

T, M = MessageKind.TRACKS, MessageKind.MAP


def msg(vehicle: str, k: int, kind: MessageKind = T, size: int = 10) -> QueuedMessage:
    return QueuedMessage(kind, vehicle, bytes([k % 256]) * size, k)


def names(round_):
    return [(v, [m.received_ns for m in ms]) for v, ms in round_]


def test_a_round_serves_every_ready_vehicle_once_in_turn():
    q = VehicleQueues(100, 10_000, 8)
    for k, v in enumerate(["a", "a", "b", "a", "c"]):
        assert q.put(msg(v, k)) == (PutResult.QUEUED, None)
    assert names(q.take_round(0.0)) == [("a", [0, 1, 3]), ("b", [2]), ("c", [4])]
    assert q.depth == 0 and q.queued_bytes == 0
    assert q.take_round(0.0) == []


def test_one_frame_per_vehicle_per_round_keeps_the_rest_and_sends_served_vehicles_back():
    q = VehicleQueues(100, 10_000, 8)
    for k, v in enumerate(["a", "a", "b", "a"]):
        q.put(msg(v, k))
    q.put(msg("a", 4, M))
    assert names(q.take_round(0.0, max_frames_per_vehicle=1)) == [("a", [0]), ("b", [2])]
    q.put(msg("c", 5))
    assert names(q.take_round(0.0, max_frames_per_vehicle=1)) == [("a", [1]), ("c", [5])]
    assert names(q.take_round(0.0, max_frames_per_vehicle=1)) == [("a", [3, 4])]  # the map after it comes along


def test_a_full_vehicle_sheds_its_oldest_frame_and_keeps_its_maps():
    q = VehicleQueues(100, 10_000, 2)
    q.put(msg("a", 0, M))
    q.put(msg("a", 1))
    q.put(msg("a", 2))
    result, shed = q.put(msg("a", 3))
    assert result is PutResult.QUEUED and shed.received_ns == 1
    assert q.put(msg("b", 4)) == (PutResult.QUEUED, None)  # other vehicles are unaffected
    assert names(q.take_round(0.0)) == [("a", [0, 2, 3]), ("b", [4])]


def test_message_and_byte_caps_refuse_without_shedding():
    q = VehicleQueues(3, 10_000, 8)
    for k in range(3):
        q.put(msg("a", k))
    assert q.put(msg("b", 3)) == (PutResult.FULL, None)
    q = VehicleQueues(100, 25, 8)
    q.put(msg("a", 0))
    q.put(msg("a", 1))
    assert q.put(msg("a", 2)) == (PutResult.FULL, None)
    assert q.depth == 2 and q.queued_bytes == 20


def test_new_vehicles_have_few_places_and_few_turns_per_round():
    q = VehicleQueues(100, 10_000, 8, max_new_messages=3, new_per_round=2)
    for k in range(5):
        expected = PutResult.QUEUED if k < 3 else PutResult.FULL
        assert q.put(msg(f"n{k}", k), known=False)[0] is expected
    assert q.put(msg("known", 5), known=True)[0] is PutResult.QUEUED  # the new ones cannot fill the queue
    assert names(q.take_round(0.0)) == [("known", [5]), ("n0", [0]), ("n1", [1])]
    assert names(q.take_round(0.0)) == [("n2", [2])]


def test_a_known_message_promotes_a_new_vehicle_with_its_waiting_messages():
    q = VehicleQueues(100, 10_000, 8, max_new_messages=1, new_per_round=1)
    q.put(msg("x", 0), known=False)
    q.put(msg("y", 1), known=False)  # refused: the one new place is taken
    q.put(msg("x", 2), known=True)
    assert q.put(msg("z", 3), known=False)[0] is PutResult.QUEUED  # x's place is free again
    assert names(q.take_round(0.0)) == [("x", [0, 2]), ("z", [3])]


def test_new_vehicles_get_a_turn_at_most_new_per_s_after_a_first_few_at_once():
    now = [0.0]
    q = VehicleQueues(100, 10_000, 8, max_new_messages=3, new_per_round=2, new_per_s=2.0, clock=lambda: now[0])
    for k in range(3):
        q.put(msg(f"n{k}", k), known=False)
    assert names(q.take_round(0.0)) == [("n0", [0]), ("n1", [1])]
    q.put(msg("n3", 3), known=False)
    assert names(q.take_round(0.0)) == [("n2", [2])]  # the third of the first ones at once
    assert q.take_round(0.0) == [] and q.servable_in_s() == pytest.approx(0.5)  # n3 waits for its turn
    q.put(msg("known", 4))
    assert names(q.take_round(0.0)) == [("known", [4])]  # a known vehicle never waits for one
    now[0] = 0.5
    assert q.servable_in_s() == 0.0 and names(q.take_round(0.0)) == [("n3", [3])]
    assert q.servable_in_s() == math.inf


def test_bounds_are_validated():
    with pytest.raises(GraphsimInputError, match="max_frames_per_vehicle=0"):
        VehicleQueues(10, 10, 0)
    with pytest.raises(GraphsimInputError, match="new_per_s must be > 0"):
        VehicleQueues(10, 10, 1, new_per_s=0.0)

"""The server-timing attachment format shared by graphsim-stream and the zenoh bench."""

import pytest

from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.zenohio import ServerTiming


def test_server_timing_round_trips_and_rejects_bad_attachments():
    timing = ServerTiming(10, 20, 30, 31, 0.25, 1.5, 2.75, 0.125, 4.0)
    data = timing.to_bytes()
    assert len(data) == 72
    assert ServerTiming.from_bytes(data) == timing
    with pytest.raises(GraphsimInputError, match="72 bytes, got 71"):
        ServerTiming.from_bytes(data[:-1])
    with pytest.raises(GraphsimInputError, match="out of order"):
        ServerTiming(10, 20, 15, 31, 0.0, 0.0, 0.0, 0.0, 0.0)

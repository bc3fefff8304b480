"""The server-timing attachment format shared by graphsim-stream and the zenoh bench."""

import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.zenoh_keys import ServerTiming


def test_server_timing_round_trips_and_rejects_bad_attachments():
    timing = ServerTiming(10, 20, 30, 31, 0.25, 1.5, 2.75, 0.125, 4.0)
    data = timing.to_bytes()
    assert len(data) == 72
    assert ServerTiming.from_bytes(data) == timing
    with pytest.raises(GraphsimInputError, match="72 bytes, got 71"):
        ServerTiming.from_bytes(data[:-1])
    with pytest.raises(GraphsimInputError, match="out of order"):
        ServerTiming(10, 20, 15, 31, 0.0, 0.0, 0.0, 0.0, 0.0)


def _endpoints(config, key):
    import json

    return json.loads(config.get_json(key))


def test_without_flags_a_peer_listens_on_loopback_only_and_does_not_scout_by_multicast():
    from graphsim.runtime.io.zenoh_keys import DEFAULT_STREAM_ENDPOINT, ZenohSettings, make_config

    stream = make_config(ZenohSettings(), default_listen=(DEFAULT_STREAM_ENDPOINT,))
    assert _endpoints(stream, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _endpoints(stream, "scouting/multicast/enabled") is False
    replay = make_config(ZenohSettings(), default_connect=(DEFAULT_STREAM_ENDPOINT,))
    assert _endpoints(replay, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _endpoints(replay, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    # --listen alone changes the endpoint, not the scouting.
    listen = make_config(ZenohSettings(listen=("tcp/127.0.0.1:9000",)))
    assert _endpoints(listen, "listen/endpoints") == ["tcp/127.0.0.1:9000"]
    assert _endpoints(listen, "scouting/multicast/enabled") is False
    assert _endpoints(make_config(ZenohSettings(multicast_scouting=True)), "scouting/multicast/enabled") is True


def test_a_zenoh_config_file_keeps_its_own_endpoints_and_scouting_unless_a_flag_overrides(tmp_path):
    from graphsim.runtime.io.zenoh_keys import ZenohSettings, make_config

    cfg = tmp_path / "zenoh.json5"
    cfg.write_text('{ listen: { endpoints: ["tls/127.0.0.1:7448"] }, scouting: { multicast: { enabled: true } } }\n')
    kept = make_config(ZenohSettings(config_file=str(cfg)), default_listen=("tcp/127.0.0.1:7447",))
    assert _endpoints(kept, "listen/endpoints") == ["tls/127.0.0.1:7448"]
    assert _endpoints(kept, "scouting/multicast/enabled") is True
    off = make_config(ZenohSettings(config_file=str(cfg), multicast_scouting=False))
    assert _endpoints(off, "scouting/multicast/enabled") is False


def test_the_stream_cli_exposes_nothing_beyond_loopback_by_default():
    import argparse

    from graphsim.runtime.apps.stream_cli import add_arguments, stream_config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = stream_config_from_args(parser.parse_args([]))
    assert config.zenoh.listen == () and config.zenoh.multicast_scouting is None  # -> the loopback defaults
    assert stream_config_from_args(parser.parse_args(["--multicast-scouting"])).zenoh.multicast_scouting is True
    assert stream_config_from_args(parser.parse_args(["--no-multicast-scouting"])).zenoh.multicast_scouting is False
    zc = stream_config_from_args(parser.parse_args(["--zenoh-config", "z.json5"])).zenoh
    assert zc.config_file == "z.json5"


def test_the_documented_tls_config_is_valid_zenoh_json5_and_no_example_listens_on_every_interface(tmp_path):
    import re
    from pathlib import Path

    import zenoh

    doc = (Path(__file__).resolve().parents[3] / "docs" / "runtime.md").read_text()
    (block,) = re.findall(r"```json5\n(.*?)```", doc, flags=re.S)
    path = tmp_path / "stream-tls.json5"
    path.write_text(block)
    config = zenoh.Config.from_file(str(path))
    assert _endpoints(config, "transport/link/tls/enable_mtls") is True
    assert _endpoints(config, "access_control/default_permission") == "deny"
    assert _endpoints(config, "scouting/multicast/enabled") is False
    assert "0.0.0.0" not in doc and "[::]" not in doc

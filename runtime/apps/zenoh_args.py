"""The zenoh session flags of the CLIs (``graphsim-stream``, ``graphsim replay``):
:func:`add_zenoh_arguments` declares them, :func:`zenoh_overrides` applies those given to a
``ZenohSettings`` dict."""

from __future__ import annotations

import argparse
from typing import Any

from graphsim.runtime.io.zenoh_keys import ZenohMode


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The zenoh session flags shared by ``graphsim-stream`` and ``graphsim replay``."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--prefix", help="key prefix (default graphsim)")
    group.add_argument("--mode", choices=[m.value for m in ZenohMode], help="zenoh session mode (default peer)")
    group.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to (repeatable)")
    group.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on (repeatable)")
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="zenoh JSON5 config file (TLS / mTLS, access control, ...); the flags here override its values",
    )
    scouting = group.add_mutually_exclusive_group()
    scouting.add_argument(
        "--multicast-scouting",
        action="store_true",
        default=None,
        help="discover peers by UDP multicast on the local network (default: off, unless --zenoh-config turns it on)",
    )
    scouting.add_argument(
        "--no-multicast-scouting",
        dest="multicast_scouting",
        action="store_false",
        default=None,
        help="do not discover peers by UDP multicast, even if --zenoh-config turns it on",
    )
    group.add_argument("--no-gossip", action="store_true", help="do not learn peers from peers")


def zenoh_overrides(args: argparse.Namespace, base: dict[str, Any]) -> dict[str, Any]:
    """``base`` (a ``ZenohSettings`` dict) with the zenoh flags that were given applied."""
    out = dict(base)
    if args.mode is not None:
        out["mode"] = args.mode
    if args.connect:
        out["connect"] = list(args.connect)
    if args.listen:
        out["listen"] = list(args.listen)
    if args.zenoh_config is not None:
        out["config_file"] = args.zenoh_config
    if args.multicast_scouting is not None:
        out["multicast_scouting"] = args.multicast_scouting
    if args.no_gossip:
        out["gossip_scouting"] = False
    return out

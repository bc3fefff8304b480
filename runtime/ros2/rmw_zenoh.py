"""ROS 2 over rmw_zenoh: topic keys, discovery tokens, sample attachments, the stream adapter, replay.

rmw_zenoh maps a topic to the key ``<domain_id>/<topic without its leading />/<DDS type name>/<type
hash>`` (e.g. ``0/perception/object_recognition/tracking/objects/autoware_perception_msgs::msg::dds_::
TrackedObjects_/RIHS01_…``) whose payload is the CDR message with its 4-byte encapsulation header.
Every sample carries an attachment (sequence number, source timestamp, 16-byte publisher gid,
zenoh-serialised). Discovery is by liveliness tokens::

    @ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>
    @ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP|MS/<enclave>/<namespace>/<node name>/<topic>/<type>/<hash>/<qos>

with ``/`` in names written ``%`` and default QoS fields left empty (``::,:,:,:,,``). graphsim
declares a node, a subscription per input topic and a publisher of ``graphsim_msgs/msg/
CrossingPredictions``, so ``ros2 node list`` / ``ros2 topic list`` on the same rmw_zenoh router see it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.state import DropReason, FrameRejectedError, VehicleState
from graphsim.runtime.io.mcap_log import iter_mcap
from graphsim.runtime.io.zenoh_keys import TRACKS, ZenohSettings, declare_publisher, open_session, wait_for_subscriber
from graphsim.runtime.preprocessing.tracks import FrameFields
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2 import cdr, types
from graphsim.runtime.ros2.cdr import PoseStamp
from graphsim.runtime.ros2.convert import EgoOptions, tracks_fields, uuid_of_track
from graphsim.runtime.ros2.ego import EgoBuffer
from graphsim.runtime.ros2.options import (
    TOPIC_AUTOWARE_KINEMATIC_STATE,
    TOPIC_AUTOWARE_TRACKS,
    TOPIC_ROS2_CROSSING,
    EgoSource,
)

log = logging.getLogger(__name__)

EGO = "ego"  # the stream leaf of ego samples (tracks samples use zenohio.TRACKS)
ADMIN_SPACE = "@ros2_lv"
DEFAULT_QOS = "::,:,:,:,,"
NODE_NAME = "graphsim_stream"


def mangle(name: str) -> str:
    """A ROS name as one key chunk (rmw_zenoh writes ``/`` as ``%``)."""
    return name.replace("/", "%")


def topic_key(domain_id: int, topic: str, typename: str, type_hash: str | None) -> str:
    """The rmw_zenoh key of a topic; ``type_hash=None`` gives a subscription matching any hash."""
    return f"{domain_id}/{topic.strip('/')}/{types.dds_type_name(typename)}/{type_hash or '*'}"


def node_token(domain_id: int, zid: str, node_id: int, node_name: str, namespace: str = "/") -> str:
    """Liveliness key of a node."""
    return f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{node_id}/NN/%/{mangle(namespace)}/{node_name}"


def endpoint_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    node_name: str,
    topic: str,
    typename: str,
    namespace: str = "/",
) -> str:
    """Liveliness key of a publisher (``kind="MP"``) or subscription (``"MS"``) with default QoS."""
    if kind not in ("MP", "MS"):
        raise GraphsimInputError(f"endpoint kind must be MP or MS, got '{kind}'")
    return (
        f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(namespace)}/{node_name}/"
        f"{mangle(topic)}/{types.dds_type_name(typename)}/{types.type_hash(typename)}/{DEFAULT_QOS}"
    )


def gid_of(token: str) -> bytes:
    """A 16-byte publisher gid derived from its liveliness key (rmw_zenoh hashes the key too)."""
    return hashlib.blake2b(token.encode(), digest_size=16).digest()


def rmw_attachment(sequence: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The rmw_zenoh sample attachment: int64 sequence, int64 source timestamp (ns), 16-byte gid
    (zenoh serialisation: little-endian integers, the gid with its LEB128 length)."""
    return struct.pack("<qqB", sequence, source_timestamp_ns, len(gid)) + gid


class Ros2Publisher:
    """A zenoh publisher on an rmw_zenoh topic key, announced by its liveliness token; each
    ``put`` carries the rmw_zenoh attachment (and no graphsim timing attachment)."""

    def __init__(
        self, session: zenoh.Session, domain_id: int, topic: str, typename: str, node_id: int, entity_id: int
    ) -> None:
        self.key = topic_key(domain_id, topic, typename, types.type_hash(typename))
        token = endpoint_token(domain_id, str(session.info.zid()), node_id, entity_id, "MP", NODE_NAME, topic, typename)
        self._publisher = declare_publisher(session, self.key)
        self._token = session.liveliness().declare_token(token)
        self._gid = gid_of(token)
        self._sequence = 0

    @property
    def publisher(self) -> zenoh.Publisher:
        return self._publisher

    def put(self, data: bytes, attachment: bytes | None = None) -> None:
        """Publish CDR bytes (a graphsim timing ``attachment`` is not sent: rmw_zenoh's own is)."""
        self._sequence += 1
        self._publisher.put(data, attachment=rmw_attachment(self._sequence, time.time_ns(), self._gid))

    def undeclare(self) -> None:
        self._token.undeclare()
        self._publisher.undeclare()


@dataclass(frozen=True)
class Ros2StreamOptions:
    """The rmw_zenoh side of ``graphsim-stream --ros2``.

    Attributes:
        domain_id: ``ROS_DOMAIN_ID``.
        tracks_topic: Autoware ``TrackedObjects`` topic.
        ego_topic: The ego's topic: ``nav_msgs/msg/Odometry`` or, with ``ego_source`` TF,
            ``tf2_msgs/msg/TFMessage``.
        ego_source: :class:`EgoSource`: Odometry, or the TF transforms from the tracks' frame
            (``header.frame_id``, ``map`` until a frame says otherwise) to ``ego_frame``.
        ego_frame: The ego's TF frame (``child_frame_id``) with ``ego_source`` TF.
        predictions_topic: Output ``graphsim_msgs/msg/CrossingPredictions`` topic.
        exact_type_hash: Subscribe only to the shipped definitions' type hashes (else any hash:
            a publisher of another release still matches, and decodes if its layout agrees).
        ego: Ego id, size and largest pose age.
        ego_wait_s: A frame newer than every ego pose waits this long for one (the ego arrives on
            another subscription, so it may trail the frame it belongs to by a moment).
    """

    domain_id: int = 0
    tracks_topic: str = TOPIC_AUTOWARE_TRACKS
    ego_topic: str = TOPIC_AUTOWARE_KINEMATIC_STATE
    ego_source: EgoSource = EgoSource.ODOMETRY
    ego_frame: str = "base_link"
    predictions_topic: str = TOPIC_ROS2_CROSSING
    exact_type_hash: bool = False
    ego: EgoOptions = field(default_factory=EgoOptions)
    ego_wait_s: float = 0.05

    def __post_init__(self) -> None:
        if not self.ego_wait_s >= 0:
            raise GraphsimInputError(f"ego_wait_s must be >= 0, got {self.ego_wait_s}")
        if not 0 <= self.domain_id <= 232:
            raise GraphsimInputError(f"ROS 2 domain id must be in [0, 232], got {self.domain_id}")
        for t in (self.tracks_topic, self.ego_topic, self.predictions_topic):
            if not t.startswith("/") or t.endswith("/") or "//" in t or "*" in t:
                raise GraphsimInputError(f"ROS 2 topic '{t}' must be absolute ('/a/b'), without wildcards")
        if not self.ego_frame or "/" in self.ego_frame.strip("/"):
            raise GraphsimInputError(f"ego_frame must be one TF frame name, got '{self.ego_frame}'")

    @property
    def ego_type(self) -> str:
        """The ROS 2 type of ``ego_topic``."""
        return types.ODOMETRY if self.ego_source is EgoSource.ODOMETRY else types.TF_MESSAGE

    @property
    def vehicle(self) -> str:
        """The stream's vehicle id for this domain (one domain is one vehicle)."""
        return f"domain{self.domain_id}"


class _SharedEgo:
    """The ego poses of a domain, added on a zenoh thread and read by the stream's worker."""

    def __init__(self) -> None:
        self._buffer = EgoBuffer()
        self._newest_ns: int | None = None
        self._changed = threading.Condition()
        self.tracks_frame = "map"  # the parent frame of TF ego poses: the latest tracks frame's

    def add(self, pose: PoseStamp) -> None:
        with self._changed:
            self._buffer.add(pose)
            self._newest_ns = pose.stamp_ns
            self._changed.notify_all()

    def at(self, stamp_ns: int, wait_s: float, max_gap_ns: int) -> PoseStamp | None:
        """The pose at ``stamp_ns``, first waiting up to ``wait_s`` for one stamped at or after it."""
        with self._changed:
            self._changed.wait_for(lambda: self._newest_ns is not None and self._newest_ns >= stamp_ns, wait_s)
            return self._buffer.at(stamp_ns, max_gap_ns)


class _VehicleDecoder:
    """Turns one vehicle's CDR frames into answers, with the domain's ego poses."""

    def __init__(self, options: Ros2StreamOptions, ego: _SharedEgo) -> None:
        self.options = options
        self.ego = ego
        self.frame_id = "map"
        self._decode_ms = 0.0

    def decode(self, payload: bytes) -> FrameFields:
        """The graphsim frame of a CDR ``TrackedObjects`` (its ego from the shared ego poses), decoded
        straight into the fields the vehicle's state validates (no protobuf in between);
        :meth:`encode` adds the time this took to the answer's timing.

        Raises:
            FrameRejectedError: Undecodable CDR or no ego pose (``MALFORMED``).
        """
        start = time.perf_counter()
        what = f"TrackedObjects on '{self.options.tracks_topic}'"
        try:
            tracked = cdr.decode_tracked_arrays(payload, what)
            ego = self.ego.at(tracked.stamp_ns, self.options.ego_wait_s, round(2e9 * self.options.ego.max_age_s))
            if ego is None:
                raise GraphsimInputError(f"{what}: no ego pose on '{self.options.ego_topic}' yet")
            fields = tracks_fields(tracked, ego, self.options.ego, what)
        except GraphsimInputError as exc:
            raise FrameRejectedError(str(exc), DropReason.MALFORMED) from exc
        self.frame_id = tracked.frame_id or self.frame_id
        self.ego.tracks_frame = self.frame_id.lstrip("/")
        self._decode_ms = (time.perf_counter() - start) * 1e3
        return fields

    def encode(self, state: VehicleState, answer: pb.CrossingPredictions) -> bytes:
        """The CDR ``CrossingPredictions`` of an answer; the decode and encode times are added to
        ``state.last_timing``."""
        t0 = time.perf_counter()
        data = cdr.encode_crossing_predictions(
            answer.timestamp_ns,
            self.frame_id,
            answer.model_id,
            [(uuid_of_track(p.track_id), p.probability, p.crossing) for p in answer.pedestrians],
        )
        timing = state.last_timing
        state.last_timing = dataclasses.replace(
            timing,
            decode_ms=timing.decode_ms + self._decode_ms,
            encode_ms=timing.encode_ms + (time.perf_counter() - t0) * 1e3,
        )
        return data


class Ros2StreamAdapter:
    """What :class:`~graphsim.runtime.apps.stream.StreamServer` asks when it speaks rmw_zenoh instead
    of graphsim keys: which keys to subscribe, which stream leaf and vehicle a key is, how a
    vehicle publishes and how its frames are decoded and answered."""

    def __init__(self, options: Ros2StreamOptions) -> None:
        types.typestore()  # fail now, naming the extra, if rosbags is missing
        self.options = options
        o = options
        hashed = types.type_hash if o.exact_type_hash else (lambda _name: None)
        self._keys = {
            TRACKS: topic_key(o.domain_id, o.tracks_topic, types.TRACKED_OBJECTS, hashed(types.TRACKED_OBJECTS)),
            EGO: topic_key(o.domain_id, o.ego_topic, o.ego_type, hashed(o.ego_type)),
        }
        self._prefixes = {leaf: key.rsplit("/", 1)[0] + "/" for leaf, key in self._keys.items()}
        self._entities = 10
        self._ego = _SharedEgo()

    def subscriptions(self) -> list[str]:
        """Key expressions to subscribe."""
        return list(self._keys.values())

    def route(self, key: str) -> tuple[str, str] | None:
        """``(leaf, vehicle)`` of a sample's key, ``None`` when it is not an input."""
        for leaf, prefix in self._prefixes.items():
            if key.startswith(prefix) and "/" not in key[len(prefix) :]:
                return leaf, self.options.vehicle
        return None

    def declare_extras(self, session: zenoh.Session) -> list[Any]:
        """The node and subscription liveliness tokens."""
        o, zid = self.options, str(session.info.zid())
        tokens = [node_token(o.domain_id, zid, 0, NODE_NAME)]
        tokens.append(endpoint_token(o.domain_id, zid, 0, 1, "MS", NODE_NAME, o.tracks_topic, types.TRACKED_OBJECTS))
        tokens.append(endpoint_token(o.domain_id, zid, 0, 2, "MS", NODE_NAME, o.ego_topic, o.ego_type))
        return [session.liveliness().declare_token(t) for t in tokens]

    def declare_publisher(self, session: zenoh.Session, vehicle: str) -> Ros2Publisher:
        """The vehicle's predictions publisher."""
        self._entities += 1
        o = self.options
        return Ros2Publisher(session, o.domain_id, o.predictions_topic, types.CROSSING_PREDICTIONS, 0, self._entities)

    def side_input(self, leaf: str, payload: bytes) -> None:
        """An ego sample (on a zenoh thread): an Odometry, or a TFMessage whose transforms from the
        tracks' frame to ``ego_frame`` are ego poses (the others, e.g. sensor frames, are ignored).

        Raises:
            GraphsimInputError: The CDR does not decode.
        """
        o = self.options
        if o.ego_source is EgoSource.ODOMETRY:
            self._ego.add(cdr.decode_odometry(payload, f"Odometry on '{o.ego_topic}'"))
            return
        child, parent = o.ego_frame.strip("/"), self._ego.tracks_frame
        for pose in cdr.decode_tf_message(payload, f"TFMessage on '{o.ego_topic}'"):
            if pose.child_frame_id == child and pose.frame_id == parent:
                self._ego.add(pose)

    def vehicle_decoder(self) -> _VehicleDecoder:
        """A new vehicle's decoder."""
        return _VehicleDecoder(self.options, self._ego)


# --- replay ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ros2ReplaySummary:
    """What one ROS 2 replay published.

    Attributes:
        frames: Tracks messages published.
        ego_messages: Ego messages (Odometry, or TFMessage with ``ego_source`` TF) published.
        ego_poses: Those that hold an ego pose: every Odometry; a TFMessage with a transform to
            ``ego_frame`` (a replay whose ``/tf`` never has one feeds a stream nothing to answer with).
        log_span_s: Log time from the first to the last published message, s.
        wall_s: Wall time of the same, s.
        subscriber_matched: Whether a subscriber matched the tracks key before publishing.
    """

    frames: int
    ego_messages: int
    ego_poses: int
    log_span_s: float
    wall_s: float
    subscriber_matched: bool


def _wait_for_readers(pubs: dict[str, Ros2Publisher], options: Ros2StreamOptions, wait_subscriber_s: float) -> bool:
    """Wait for a subscriber on the tracks key (then on the ego key); whether the tracks one matched."""
    matched = wait_for_subscriber(pubs[options.tracks_topic].publisher, wait_subscriber_s)
    if matched:
        wait_for_subscriber(pubs[options.ego_topic].publisher, wait_subscriber_s)
    else:
        log.warning(
            "no subscriber on %s after %.1f s; publishing anyway", pubs[options.tracks_topic].key, wait_subscriber_s
        )
    return matched


def _bag_messages(path: Path, wanted: dict[str, str]) -> Iterator[tuple[str, Any]]:
    """``(topic, mcap message)`` of the bag's ``wanted`` topics (topic -> type name), in log-time order.

    Raises:
        GraphsimInputError: The bag is unreadable, corrupt or truncated, or a topic carries another type.
    """
    for _, schema, channel, message in iter_mcap(path, list(wanted)):
        if schema is None or schema.name != wanted[channel.topic]:
            raise GraphsimInputError(
                f"{path}: channel '{channel.topic}' has type "
                f"'{None if schema is None else schema.name}', expected '{wanted[channel.topic]}'"
            )
        yield channel.topic, message


def _check_bag(path: Path, wanted: dict[str, str]) -> None:
    """Read the whole bag once, before any session opens: a corrupt one fails at once, not after
    the wait for a subscriber (the same error as :func:`_bag_messages`)."""
    for _ in _bag_messages(path, wanted):
        pass


def _publish_bag(
    path: Path,
    pubs: dict[str, Ros2Publisher],
    wanted: dict[str, str],
    tracks_topic: str,
    speed: float,
    stop: threading.Event | None,
    on_frame: Callable[[int], None] | None,
    is_ego_pose: Callable[[bytes], bool],
) -> tuple[int, int, int, float, float]:
    """Publish the bag's ``wanted`` topics (topic -> type name) paced by log time / ``speed``.

    Returns:
        (tracks messages, other messages, those of them ``is_ego_pose`` holds for, log span s, wall
        span s) of what was published.
    """
    frames = egos = poses = 0
    first_log = last_log = None
    t_start = t_end = time.monotonic()
    for topic, message in _bag_messages(path, wanted):
        if stop is not None and stop.is_set():
            break
        if first_log is None:
            first_log, t_start = message.log_time, time.monotonic()
        delay = t_start + (message.log_time - first_log) / 1e9 / speed - time.monotonic()
        if delay > 0 and (stop.wait(delay) if stop is not None else time.sleep(delay) or False):
            break
        pubs[topic].put(bytes(message.data))
        last_log, t_end = message.log_time, time.monotonic()
        if topic == tracks_topic:
            frames += 1
            if on_frame is not None:
                on_frame(frames)
        else:
            egos += 1
            poses += is_ego_pose(message.data)
    if first_log is None:
        return frames, egos, poses, 0.0, 0.0
    return frames, egos, poses, (last_log - first_log) / 1e9, t_end - t_start


def _ego_pose_test(options: Ros2StreamOptions) -> Callable[[bytes], bool]:
    """Whether an ego message holds an ego pose (an undecodable one does not)."""
    if options.ego_source is EgoSource.ODOMETRY:
        return lambda _data: True
    child = options.ego_frame.strip("/")

    def has_ego_transform(data: bytes) -> bool:
        try:
            return any(p.child_frame_id == child for p in cdr.decode_tf_message(data, "TFMessage"))
        except GraphsimInputError:
            return False

    return has_ego_transform


def replay_ros2(
    path: str | Path,
    zenoh_settings: ZenohSettings,
    options: Ros2StreamOptions | None = None,
    speed: float = 1.0,
    wait_subscriber_s: float = 10.0,
    stop: threading.Event | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> Ros2ReplaySummary:
    """Publish a ROS 2 bag's tracks and ego messages (``options.ego_source``: Odometry, or every
    TFMessage of ``options.ego_topic``) on their rmw_zenoh keys (raw CDR, never re-encoded), in
    log-time order, paced by the log times divided by ``speed``. A TF replay none of whose messages
    holds a transform to ``options.ego_frame`` is warned about (a stream would refuse every frame).

    The whole bag is read once before the zenoh session opens, so a corrupt bag fails at once.

    Raises:
        GraphsimInputError: The bag is unreadable, or the topics carry other types.
    """
    options = options or Ros2StreamOptions()
    if not speed > 0:
        raise GraphsimInputError(f"replay speed must be > 0, got {speed}")
    path = Path(path)
    if not path.is_file():
        raise GraphsimInputError(f"{path}: bag not found")
    wanted = {options.tracks_topic: types.TRACKED_OBJECTS, options.ego_topic: options.ego_type}
    _check_bag(path, wanted)
    session = open_session(zenoh_settings)
    try:
        zid = str(session.info.zid())
        pubs = {
            topic: Ros2Publisher(session, options.domain_id, topic, typename, 0, k + 1)
            for k, (topic, typename) in enumerate(wanted.items())
        }
        node = session.liveliness().declare_token(node_token(options.domain_id, zid, 0, "graphsim_replay"))
        matched = _wait_for_readers(pubs, options, wait_subscriber_s)
        frames, egos, poses, span_s, wall_s = _publish_bag(
            path, pubs, wanted, options.tracks_topic, speed, stop, on_frame, _ego_pose_test(options)
        )
        node.undeclare()
        for p in pubs.values():
            p.undeclare()
    finally:
        session.close()
    if frames and not poses:
        log.warning(
            "no message on '%s' holds an ego pose (%s): a stream gets no ego for any frame",
            options.ego_topic,
            "Odometry" if options.ego_source is EgoSource.ODOMETRY else f"a transform to '{options.ego_frame}'",
        )
    return Ros2ReplaySummary(frames, egos, poses, span_s, wall_s, matched)

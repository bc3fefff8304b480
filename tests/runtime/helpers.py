"""Small builders for hand-made frames and maps in runtime tests."""

from collections.abc import Sequence

from graphsim.runtime.proto import pb


def obj(
    track_id: str,
    category: int,
    x: float,
    y: float,
    yaw: float = 0.0,
    length: float = 0.5,
    width: float = 0.5,
) -> pb.TrackedObject:
    return pb.TrackedObject(track_id=track_id, category=category, x=x, y=y, yaw=yaw, length=length, width=width)


def frame(
    timestamp_ns: int,
    ego_xy: tuple[float, float],
    objects: Sequence[pb.TrackedObject],
    ego_yaw: float = 0.0,
) -> pb.TrackedObjects:
    ego = pb.TrackedObject(
        track_id="ego", category=pb.VEHICLE, x=ego_xy[0], y=ego_xy[1], yaw=ego_yaw, length=4.5, width=1.9
    )
    return pb.TrackedObjects(timestamp_ns=timestamp_ns, frame_id="map", ego=ego, objects=list(objects))


def straight_lane_map(length_m: float = 200.0, width_m: float = 3.5) -> pb.LaneMap:
    """One eastbound lane along y = 0 from x = -length/2 to +length/2, drivable ±width/2."""
    half = length_m / 2
    lane = pb.Lane(
        id="east",
        centerline=[pb.Point2(x=-half, y=0.0), pb.Point2(x=0.0, y=0.0), pb.Point2(x=half, y=0.0)],
        width=width_m,
    )
    area = pb.Polygon(
        id="road",
        points=[
            pb.Point2(x=-half, y=-width_m / 2),
            pb.Point2(x=half, y=-width_m / 2),
            pb.Point2(x=half, y=width_m / 2),
            pb.Point2(x=-half, y=width_m / 2),
        ],
    )
    return pb.LaneMap(frame_id="map", lanes=[lane], drivable_areas=[area])

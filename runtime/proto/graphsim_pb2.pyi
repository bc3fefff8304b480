from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Category(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CATEGORY_UNSPECIFIED: _ClassVar[Category]
    PEDESTRIAN: _ClassVar[Category]
    VEHICLE: _ClassVar[Category]
    BICYCLE: _ClassVar[Category]
    OTHER: _ClassVar[Category]
CATEGORY_UNSPECIFIED: Category
PEDESTRIAN: Category
VEHICLE: Category
BICYCLE: Category
OTHER: Category

class TrackedObject(_message.Message):
    __slots__ = ("track_id", "category", "x", "y", "z", "yaw", "vx", "vy", "length", "width", "height")
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    CATEGORY_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    YAW_FIELD_NUMBER: _ClassVar[int]
    VX_FIELD_NUMBER: _ClassVar[int]
    VY_FIELD_NUMBER: _ClassVar[int]
    LENGTH_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    track_id: str
    category: Category
    x: float
    y: float
    z: float
    yaw: float
    vx: float
    vy: float
    length: float
    width: float
    height: float
    def __init__(self, track_id: _Optional[str] = ..., category: _Optional[_Union[Category, str]] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., yaw: _Optional[float] = ..., vx: _Optional[float] = ..., vy: _Optional[float] = ..., length: _Optional[float] = ..., width: _Optional[float] = ..., height: _Optional[float] = ...) -> None: ...

class TrackedObjects(_message.Message):
    __slots__ = ("timestamp_ns", "frame_id", "ego", "objects")
    TIMESTAMP_NS_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    EGO_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    timestamp_ns: int
    frame_id: str
    ego: TrackedObject
    objects: _containers.RepeatedCompositeFieldContainer[TrackedObject]
    def __init__(self, timestamp_ns: _Optional[int] = ..., frame_id: _Optional[str] = ..., ego: _Optional[_Union[TrackedObject, _Mapping]] = ..., objects: _Optional[_Iterable[_Union[TrackedObject, _Mapping]]] = ...) -> None: ...

class Point2(_message.Message):
    __slots__ = ("x", "y")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ...) -> None: ...

class Polygon(_message.Message):
    __slots__ = ("id", "points")
    ID_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    id: str
    points: _containers.RepeatedCompositeFieldContainer[Point2]
    def __init__(self, id: _Optional[str] = ..., points: _Optional[_Iterable[_Union[Point2, _Mapping]]] = ...) -> None: ...

class Lane(_message.Message):
    __slots__ = ("id", "centerline", "width", "successors", "predecessors")
    ID_FIELD_NUMBER: _ClassVar[int]
    CENTERLINE_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    SUCCESSORS_FIELD_NUMBER: _ClassVar[int]
    PREDECESSORS_FIELD_NUMBER: _ClassVar[int]
    id: str
    centerline: _containers.RepeatedCompositeFieldContainer[Point2]
    width: float
    successors: _containers.RepeatedScalarFieldContainer[str]
    predecessors: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, id: _Optional[str] = ..., centerline: _Optional[_Iterable[_Union[Point2, _Mapping]]] = ..., width: _Optional[float] = ..., successors: _Optional[_Iterable[str]] = ..., predecessors: _Optional[_Iterable[str]] = ...) -> None: ...

class LaneMap(_message.Message):
    __slots__ = ("frame_id", "lanes", "drivable_areas", "crosswalks")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    LANES_FIELD_NUMBER: _ClassVar[int]
    DRIVABLE_AREAS_FIELD_NUMBER: _ClassVar[int]
    CROSSWALKS_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    lanes: _containers.RepeatedCompositeFieldContainer[Lane]
    drivable_areas: _containers.RepeatedCompositeFieldContainer[Polygon]
    crosswalks: _containers.RepeatedCompositeFieldContainer[Polygon]
    def __init__(self, frame_id: _Optional[str] = ..., lanes: _Optional[_Iterable[_Union[Lane, _Mapping]]] = ..., drivable_areas: _Optional[_Iterable[_Union[Polygon, _Mapping]]] = ..., crosswalks: _Optional[_Iterable[_Union[Polygon, _Mapping]]] = ...) -> None: ...

class PedestrianPrediction(_message.Message):
    __slots__ = ("track_id", "probability", "crossing")
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    CROSSING_FIELD_NUMBER: _ClassVar[int]
    track_id: str
    probability: float
    crossing: bool
    def __init__(self, track_id: _Optional[str] = ..., probability: _Optional[float] = ..., crossing: _Optional[bool] = ...) -> None: ...

class CrossingPredictions(_message.Message):
    __slots__ = ("timestamp_ns", "model_id", "pedestrians")
    TIMESTAMP_NS_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    PEDESTRIANS_FIELD_NUMBER: _ClassVar[int]
    timestamp_ns: int
    model_id: str
    pedestrians: _containers.RepeatedCompositeFieldContainer[PedestrianPrediction]
    def __init__(self, timestamp_ns: _Optional[int] = ..., model_id: _Optional[str] = ..., pedestrians: _Optional[_Iterable[_Union[PedestrianPrediction, _Mapping]]] = ...) -> None: ...

class PedestrianLabel(_message.Message):
    __slots__ = ("track_id", "crossing", "crossing_start_ns", "crossing_end_ns", "front_view_start_ns", "front_view_end_ns", "derived")
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    CROSSING_FIELD_NUMBER: _ClassVar[int]
    CROSSING_START_NS_FIELD_NUMBER: _ClassVar[int]
    CROSSING_END_NS_FIELD_NUMBER: _ClassVar[int]
    FRONT_VIEW_START_NS_FIELD_NUMBER: _ClassVar[int]
    FRONT_VIEW_END_NS_FIELD_NUMBER: _ClassVar[int]
    DERIVED_FIELD_NUMBER: _ClassVar[int]
    track_id: str
    crossing: bool
    crossing_start_ns: int
    crossing_end_ns: int
    front_view_start_ns: int
    front_view_end_ns: int
    derived: bool
    def __init__(self, track_id: _Optional[str] = ..., crossing: _Optional[bool] = ..., crossing_start_ns: _Optional[int] = ..., crossing_end_ns: _Optional[int] = ..., front_view_start_ns: _Optional[int] = ..., front_view_end_ns: _Optional[int] = ..., derived: _Optional[bool] = ...) -> None: ...

class CrossingLabels(_message.Message):
    __slots__ = ("pedestrians",)
    PEDESTRIANS_FIELD_NUMBER: _ClassVar[int]
    pedestrians: _containers.RepeatedCompositeFieldContainer[PedestrianLabel]
    def __init__(self, pedestrians: _Optional[_Iterable[_Union[PedestrianLabel, _Mapping]]] = ...) -> None: ...

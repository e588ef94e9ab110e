from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Iterable as _Iterable, Mapping as _Mapping, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ScalarType(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SCALAR_TYPE_UNSPECIFIED: _ClassVar[ScalarType]
    SCALAR_TYPE_INT8: _ClassVar[ScalarType]
    SCALAR_TYPE_UINT8: _ClassVar[ScalarType]
    SCALAR_TYPE_INT16: _ClassVar[ScalarType]
    SCALAR_TYPE_UINT16: _ClassVar[ScalarType]
    SCALAR_TYPE_INT32: _ClassVar[ScalarType]
    SCALAR_TYPE_UINT32: _ClassVar[ScalarType]
    SCALAR_TYPE_FLOAT32: _ClassVar[ScalarType]
    SCALAR_TYPE_FLOAT64: _ClassVar[ScalarType]

class OutlierAction(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    OUTLIER_ACTION_UNSPECIFIED: _ClassVar[OutlierAction]
    OUTLIER_ACTION_KEEP: _ClassVar[OutlierAction]
    OUTLIER_ACTION_CLASSIFY: _ClassVar[OutlierAction]
    OUTLIER_ACTION_REMOVE: _ClassVar[OutlierAction]
SCALAR_TYPE_UNSPECIFIED: ScalarType
SCALAR_TYPE_INT8: ScalarType
SCALAR_TYPE_UINT8: ScalarType
SCALAR_TYPE_INT16: ScalarType
SCALAR_TYPE_UINT16: ScalarType
SCALAR_TYPE_INT32: ScalarType
SCALAR_TYPE_UINT32: ScalarType
SCALAR_TYPE_FLOAT32: ScalarType
SCALAR_TYPE_FLOAT64: ScalarType
OUTLIER_ACTION_UNSPECIFIED: OutlierAction
OUTLIER_ACTION_KEEP: OutlierAction
OUTLIER_ACTION_CLASSIFY: OutlierAction
OUTLIER_ACTION_REMOVE: OutlierAction

class Attribute(_message.Message):
    __slots__ = ("name", "type", "components", "data")
    NAME_FIELD_NUMBER: _ClassVar[int]
    TYPE_FIELD_NUMBER: _ClassVar[int]
    COMPONENTS_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    name: str
    type: ScalarType
    components: int
    data: bytes
    def __init__(self, name: _Optional[str] = ..., type: _Optional[_Union[ScalarType, str]] = ..., components: _Optional[int] = ..., data: _Optional[bytes] = ...) -> None: ...

class Cloud(_message.Message):
    __slots__ = ("num_points", "positions", "positions_f64", "attributes")
    NUM_POINTS_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_F64_FIELD_NUMBER: _ClassVar[int]
    ATTRIBUTES_FIELD_NUMBER: _ClassVar[int]
    num_points: int
    positions: bytes
    positions_f64: bool
    attributes: _containers.RepeatedCompositeFieldContainer[Attribute]
    def __init__(self, num_points: _Optional[int] = ..., positions: _Optional[bytes] = ..., positions_f64: bool = ..., attributes: _Optional[_Iterable[_Union[Attribute, _Mapping]]] = ...) -> None: ...

class FilterOptions(_message.Message):
    __slots__ = ("alpha", "iterations", "outliers", "outlier_k", "outlier_multiplier", "outlier_class", "emit_displacement")
    ALPHA_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    OUTLIERS_FIELD_NUMBER: _ClassVar[int]
    OUTLIER_K_FIELD_NUMBER: _ClassVar[int]
    OUTLIER_MULTIPLIER_FIELD_NUMBER: _ClassVar[int]
    OUTLIER_CLASS_FIELD_NUMBER: _ClassVar[int]
    EMIT_DISPLACEMENT_FIELD_NUMBER: _ClassVar[int]
    alpha: float
    iterations: int
    outliers: OutlierAction
    outlier_k: int
    outlier_multiplier: float
    outlier_class: int
    emit_displacement: bool
    def __init__(self, alpha: _Optional[float] = ..., iterations: _Optional[int] = ..., outliers: _Optional[_Union[OutlierAction, str]] = ..., outlier_k: _Optional[int] = ..., outlier_multiplier: _Optional[float] = ..., outlier_class: _Optional[int] = ..., emit_displacement: bool = ...) -> None: ...

class FilterRequest(_message.Message):
    __slots__ = ("frame_id", "cloud", "options")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    cloud: Cloud
    options: FilterOptions
    def __init__(self, frame_id: _Optional[str] = ..., cloud: _Optional[_Union[Cloud, _Mapping]] = ..., options: _Optional[_Union[FilterOptions, _Mapping]] = ...) -> None: ...

class Timings(_message.Message):
    __slots__ = ("queue_seconds", "inference_seconds", "total_seconds")
    QUEUE_SECONDS_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_SECONDS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    queue_seconds: float
    inference_seconds: float
    total_seconds: float
    def __init__(self, queue_seconds: _Optional[float] = ..., inference_seconds: _Optional[float] = ..., total_seconds: _Optional[float] = ...) -> None: ...

class FilterResponse(_message.Message):
    __slots__ = ("frame_id", "cloud", "timings")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    cloud: Cloud
    timings: Timings
    def __init__(self, frame_id: _Optional[str] = ..., cloud: _Optional[_Union[Cloud, _Mapping]] = ..., timings: _Optional[_Union[Timings, _Mapping]] = ...) -> None: ...

class CloudChunk(_message.Message):
    __slots__ = ("header", "data")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    header: ChunkHeader
    data: bytes
    def __init__(self, header: _Optional[_Union[ChunkHeader, _Mapping]] = ..., data: _Optional[bytes] = ...) -> None: ...

class ChunkHeader(_message.Message):
    __slots__ = ("frame_id", "cloud", "options", "timings")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    cloud: Cloud
    options: FilterOptions
    timings: Timings
    def __init__(self, frame_id: _Optional[str] = ..., cloud: _Optional[_Union[Cloud, _Mapping]] = ..., options: _Optional[_Union[FilterOptions, _Mapping]] = ..., timings: _Optional[_Union[Timings, _Mapping]] = ...) -> None: ...

from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class CheckpointInfo(_message.Message):
    __slots__ = ("id", "size_bytes", "sha256", "update", "env_steps", "config_json")
    ID_FIELD_NUMBER: _ClassVar[int]
    SIZE_BYTES_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    UPDATE_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    id: str
    size_bytes: int
    sha256: str
    update: int
    env_steps: int
    config_json: str
    def __init__(self, id: _Optional[str] = ..., size_bytes: _Optional[int] = ..., sha256: _Optional[str] = ..., update: _Optional[int] = ..., env_steps: _Optional[int] = ..., config_json: _Optional[str] = ...) -> None: ...

class ListCheckpointsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListCheckpointsResponse(_message.Message):
    __slots__ = ("checkpoints",)
    CHECKPOINTS_FIELD_NUMBER: _ClassVar[int]
    checkpoints: _containers.RepeatedCompositeFieldContainer[CheckpointInfo]
    def __init__(self, checkpoints: _Optional[_Iterable[_Union[CheckpointInfo, _Mapping]]] = ...) -> None: ...

class GetCheckpointRequest(_message.Message):
    __slots__ = ("id", "chunk_bytes")
    ID_FIELD_NUMBER: _ClassVar[int]
    CHUNK_BYTES_FIELD_NUMBER: _ClassVar[int]
    id: str
    chunk_bytes: int
    def __init__(self, id: _Optional[str] = ..., chunk_bytes: _Optional[int] = ...) -> None: ...

class CheckpointChunk(_message.Message):
    __slots__ = ("data", "offset", "info")
    DATA_FIELD_NUMBER: _ClassVar[int]
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    INFO_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    offset: int
    info: CheckpointInfo
    def __init__(self, data: _Optional[bytes] = ..., offset: _Optional[int] = ..., info: _Optional[_Union[CheckpointInfo, _Mapping]] = ...) -> None: ...

class WatchCheckpointsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Tensor(_message.Message):
    __slots__ = ("shape", "data")
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    shape: _containers.RepeatedScalarFieldContainer[int]
    data: bytes
    def __init__(self, shape: _Optional[_Iterable[int]] = ..., data: _Optional[bytes] = ...) -> None: ...

class ActRequest(_message.Message):
    __slots__ = ("tpm", "poses", "greedy", "checkpoint_id", "remaining_fraction")
    TPM_FIELD_NUMBER: _ClassVar[int]
    POSES_FIELD_NUMBER: _ClassVar[int]
    GREEDY_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_ID_FIELD_NUMBER: _ClassVar[int]
    REMAINING_FRACTION_FIELD_NUMBER: _ClassVar[int]
    tpm: Tensor
    poses: Tensor
    greedy: bool
    checkpoint_id: str
    remaining_fraction: float
    def __init__(self, tpm: _Optional[_Union[Tensor, _Mapping]] = ..., poses: _Optional[_Union[Tensor, _Mapping]] = ..., greedy: _Optional[bool] = ..., checkpoint_id: _Optional[str] = ..., remaining_fraction: _Optional[float] = ...) -> None: ...

class ActResponse(_message.Message):
    __slots__ = ("actions", "controls", "checkpoint_id")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    CONTROLS_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_ID_FIELD_NUMBER: _ClassVar[int]
    actions: _containers.RepeatedScalarFieldContainer[int]
    controls: _containers.RepeatedScalarFieldContainer[float]
    checkpoint_id: str
    def __init__(self, actions: _Optional[_Iterable[int]] = ..., controls: _Optional[_Iterable[float]] = ..., checkpoint_id: _Optional[str] = ...) -> None: ...

class StartMissionRequest(_message.Message):
    __slots__ = ("mission_yaml", "belief_tpm", "checkpoint_id", "greedy")
    MISSION_YAML_FIELD_NUMBER: _ClassVar[int]
    BELIEF_TPM_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_ID_FIELD_NUMBER: _ClassVar[int]
    GREEDY_FIELD_NUMBER: _ClassVar[int]
    mission_yaml: str
    belief_tpm: Tensor
    checkpoint_id: str
    greedy: bool
    def __init__(self, mission_yaml: _Optional[str] = ..., belief_tpm: _Optional[_Union[Tensor, _Mapping]] = ..., checkpoint_id: _Optional[str] = ..., greedy: _Optional[bool] = ...) -> None: ...

class UavPose(_message.Message):
    __slots__ = ("lat", "lon", "bearing_deg")
    LAT_FIELD_NUMBER: _ClassVar[int]
    LON_FIELD_NUMBER: _ClassVar[int]
    BEARING_DEG_FIELD_NUMBER: _ClassVar[int]
    lat: float
    lon: float
    bearing_deg: float
    def __init__(self, lat: _Optional[float] = ..., lon: _Optional[float] = ..., bearing_deg: _Optional[float] = ...) -> None: ...

class StepRequest(_message.Message):
    __slots__ = ("session_id", "uavs", "detected")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    UAVS_FIELD_NUMBER: _ClassVar[int]
    DETECTED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    uavs: _containers.RepeatedCompositeFieldContainer[UavPose]
    detected: _containers.RepeatedScalarFieldContainer[bool]
    def __init__(self, session_id: _Optional[str] = ..., uavs: _Optional[_Iterable[_Union[UavPose, _Mapping]]] = ..., detected: _Optional[_Iterable[bool]] = ...) -> None: ...

class MissionStep(_message.Message):
    __slots__ = ("session_id", "step", "steps", "step_s", "actions", "controls", "waypoints", "pod", "done", "found", "checkpoint_id")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    STEP_S_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    CONTROLS_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    POD_FIELD_NUMBER: _ClassVar[int]
    DONE_FIELD_NUMBER: _ClassVar[int]
    FOUND_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    step: int
    steps: int
    step_s: float
    actions: _containers.RepeatedScalarFieldContainer[int]
    controls: _containers.RepeatedScalarFieldContainer[float]
    waypoints: _containers.RepeatedCompositeFieldContainer[UavPose]
    pod: float
    done: bool
    found: bool
    checkpoint_id: str
    def __init__(self, session_id: _Optional[str] = ..., step: _Optional[int] = ..., steps: _Optional[int] = ..., step_s: _Optional[float] = ..., actions: _Optional[_Iterable[int]] = ..., controls: _Optional[_Iterable[float]] = ..., waypoints: _Optional[_Iterable[_Union[UavPose, _Mapping]]] = ..., pod: _Optional[float] = ..., done: _Optional[bool] = ..., found: _Optional[bool] = ..., checkpoint_id: _Optional[str] = ...) -> None: ...

class EndMissionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class EndMissionResponse(_message.Message):
    __slots__ = ("step", "pod")
    STEP_FIELD_NUMBER: _ClassVar[int]
    POD_FIELD_NUMBER: _ClassVar[int]
    step: int
    pod: float
    def __init__(self, step: _Optional[int] = ..., pod: _Optional[float] = ...) -> None: ...

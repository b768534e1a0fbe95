from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class DType(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DTYPE_UNSPECIFIED: _ClassVar[DType]
    DTYPE_UINT8: _ClassVar[DType]
    DTYPE_FLOAT32: _ClassVar[DType]
DTYPE_UNSPECIFIED: DType
DTYPE_UINT8: DType
DTYPE_FLOAT32: DType

class RawImage(_message.Message):
    __slots__ = ("data", "height", "width", "channels", "dtype")
    DATA_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    CHANNELS_FIELD_NUMBER: _ClassVar[int]
    DTYPE_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    height: int
    width: int
    channels: int
    dtype: DType
    def __init__(self, data: _Optional[bytes] = ..., height: _Optional[int] = ..., width: _Optional[int] = ..., channels: _Optional[int] = ..., dtype: _Optional[_Union[DType, str]] = ...) -> None: ...

class Image(_message.Message):
    __slots__ = ("encoded", "raw")
    ENCODED_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    encoded: bytes
    raw: RawImage
    def __init__(self, encoded: _Optional[bytes] = ..., raw: _Optional[_Union[RawImage, _Mapping]] = ...) -> None: ...

class EpisodeStart(_message.Message):
    __slots__ = ("session_id", "task", "fps", "resume", "origin_timestamp", "return_normalized", "owner_token")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    RESUME_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    RETURN_NORMALIZED_FIELD_NUMBER: _ClassVar[int]
    OWNER_TOKEN_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    task: str
    fps: float
    resume: bool
    origin_timestamp: float
    return_normalized: bool
    owner_token: str
    def __init__(self, session_id: _Optional[str] = ..., task: _Optional[str] = ..., fps: _Optional[float] = ..., resume: _Optional[bool] = ..., origin_timestamp: _Optional[float] = ..., return_normalized: _Optional[bool] = ..., owner_token: _Optional[str] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("index", "timestamp", "image")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    index: int
    timestamp: float
    image: Image
    def __init__(self, index: _Optional[int] = ..., timestamp: _Optional[float] = ..., image: _Optional[_Union[Image, _Mapping]] = ...) -> None: ...

class EpisodeEnd(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ScoreRequest(_message.Message):
    __slots__ = ("start", "frame", "end")
    START_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    start: EpisodeStart
    frame: Frame
    end: EpisodeEnd
    def __init__(self, start: _Optional[_Union[EpisodeStart, _Mapping]] = ..., frame: _Optional[_Union[Frame, _Mapping]] = ..., end: _Optional[_Union[EpisodeEnd, _Mapping]] = ...) -> None: ...

class SessionStarted(_message.Message):
    __slots__ = ("session_id", "resumed", "next_index", "last_grid_step", "origin_timestamp", "server_id", "normalized_pooled")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    RESUMED_FIELD_NUMBER: _ClassVar[int]
    NEXT_INDEX_FIELD_NUMBER: _ClassVar[int]
    LAST_GRID_STEP_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    SERVER_ID_FIELD_NUMBER: _ClassVar[int]
    NORMALIZED_POOLED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    resumed: bool
    next_index: int
    last_grid_step: int
    origin_timestamp: float
    server_id: str
    normalized_pooled: bool
    def __init__(self, session_id: _Optional[str] = ..., resumed: _Optional[bool] = ..., next_index: _Optional[int] = ..., last_grid_step: _Optional[int] = ..., origin_timestamp: _Optional[float] = ..., server_id: _Optional[str] = ..., normalized_pooled: _Optional[bool] = ...) -> None: ...

class FrameError(_message.Message):
    __slots__ = ("code", "message")
    class Code(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        CODE_UNSPECIFIED: _ClassVar[FrameError.Code]
        UNDECODABLE: _ClassVar[FrameError.Code]
        BAD_SHAPE: _ClassVar[FrameError.Code]
        BAD_DTYPE: _ClassVar[FrameError.Code]
        TOO_LARGE: _ClassVar[FrameError.Code]
        NOT_FINITE: _ClassVar[FrameError.Code]
        OUT_OF_ORDER: _ClassVar[FrameError.Code]
        MISSING_IMAGE: _ClassVar[FrameError.Code]
        OUT_OF_RANGE: _ClassVar[FrameError.Code]
        GAP_TOO_LARGE: _ClassVar[FrameError.Code]
        INDEX_CONFLICT: _ClassVar[FrameError.Code]
        INTERNAL: _ClassVar[FrameError.Code]
    CODE_UNSPECIFIED: FrameError.Code
    UNDECODABLE: FrameError.Code
    BAD_SHAPE: FrameError.Code
    BAD_DTYPE: FrameError.Code
    TOO_LARGE: FrameError.Code
    NOT_FINITE: FrameError.Code
    OUT_OF_ORDER: FrameError.Code
    MISSING_IMAGE: FrameError.Code
    OUT_OF_RANGE: FrameError.Code
    GAP_TOO_LARGE: FrameError.Code
    INDEX_CONFLICT: FrameError.Code
    INTERNAL: FrameError.Code
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: FrameError.Code
    message: str
    def __init__(self, code: _Optional[_Union[FrameError.Code, str]] = ..., message: _Optional[str] = ...) -> None: ...

class Timing(_message.Message):
    __slots__ = ("queue_ms", "decode_ms", "compute_ms", "total_ms")
    QUEUE_MS_FIELD_NUMBER: _ClassVar[int]
    DECODE_MS_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_MS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_MS_FIELD_NUMBER: _ClassVar[int]
    queue_ms: float
    decode_ms: float
    compute_ms: float
    total_ms: float
    def __init__(self, queue_ms: _Optional[float] = ..., decode_ms: _Optional[float] = ..., compute_ms: _Optional[float] = ..., total_ms: _Optional[float] = ...) -> None: ...

class FrameScore(_message.Message):
    __slots__ = ("index", "ready", "raw", "angular", "magnitude", "log_ratio", "normalized", "grid_step", "error", "timing", "progress", "familiarity")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    READY_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    ANGULAR_FIELD_NUMBER: _ClassVar[int]
    MAGNITUDE_FIELD_NUMBER: _ClassVar[int]
    LOG_RATIO_FIELD_NUMBER: _ClassVar[int]
    NORMALIZED_FIELD_NUMBER: _ClassVar[int]
    GRID_STEP_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    FAMILIARITY_FIELD_NUMBER: _ClassVar[int]
    index: int
    ready: bool
    raw: float
    angular: float
    magnitude: float
    log_ratio: float
    normalized: float
    grid_step: int
    error: FrameError
    timing: Timing
    progress: float
    familiarity: float
    def __init__(self, index: _Optional[int] = ..., ready: _Optional[bool] = ..., raw: _Optional[float] = ..., angular: _Optional[float] = ..., magnitude: _Optional[float] = ..., log_ratio: _Optional[float] = ..., normalized: _Optional[float] = ..., grid_step: _Optional[int] = ..., error: _Optional[_Union[FrameError, _Mapping]] = ..., timing: _Optional[_Union[Timing, _Mapping]] = ..., progress: _Optional[float] = ..., familiarity: _Optional[float] = ...) -> None: ...

class ScoreResponse(_message.Message):
    __slots__ = ("started", "score")
    STARTED_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    started: SessionStarted
    score: FrameScore
    def __init__(self, started: _Optional[_Union[SessionStarted, _Mapping]] = ..., score: _Optional[_Union[FrameScore, _Mapping]] = ...) -> None: ...

class EpisodeHeader(_message.Message):
    __slots__ = ("task", "fps", "return_normalized")
    TASK_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    RETURN_NORMALIZED_FIELD_NUMBER: _ClassVar[int]
    task: str
    fps: float
    return_normalized: bool
    def __init__(self, task: _Optional[str] = ..., fps: _Optional[float] = ..., return_normalized: _Optional[bool] = ...) -> None: ...

class ScoreEpisodeRequest(_message.Message):
    __slots__ = ("header", "frame")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    header: EpisodeHeader
    frame: Frame
    def __init__(self, header: _Optional[_Union[EpisodeHeader, _Mapping]] = ..., frame: _Optional[_Union[Frame, _Mapping]] = ...) -> None: ...

class ScoreEpisodeResponse(_message.Message):
    __slots__ = ("scores", "mean_raw")
    SCORES_FIELD_NUMBER: _ClassVar[int]
    MEAN_RAW_FIELD_NUMBER: _ClassVar[int]
    scores: _containers.RepeatedCompositeFieldContainer[FrameScore]
    mean_raw: float
    def __init__(self, scores: _Optional[_Iterable[_Union[FrameScore, _Mapping]]] = ..., mean_raw: _Optional[float] = ...) -> None: ...

class GetModelInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Limits(_message.Message):
    __slots__ = ("max_frame_bytes", "max_pixels", "max_sessions", "session_ttl_s", "max_batch_size", "max_message_bytes", "max_episode_frames", "max_gap_s", "max_gap_steps", "max_task_bytes", "max_session_id_bytes", "max_timestamp_s", "max_frame_index", "max_episode_pixels", "start_timeout_s", "max_fps", "max_sessions_per_client", "max_streams")
    MAX_FRAME_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_PIXELS_FIELD_NUMBER: _ClassVar[int]
    MAX_SESSIONS_FIELD_NUMBER: _ClassVar[int]
    SESSION_TTL_S_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    MAX_MESSAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_EPISODE_FRAMES_FIELD_NUMBER: _ClassVar[int]
    MAX_GAP_S_FIELD_NUMBER: _ClassVar[int]
    MAX_GAP_STEPS_FIELD_NUMBER: _ClassVar[int]
    MAX_TASK_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_SESSION_ID_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_TIMESTAMP_S_FIELD_NUMBER: _ClassVar[int]
    MAX_FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    MAX_EPISODE_PIXELS_FIELD_NUMBER: _ClassVar[int]
    START_TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    MAX_FPS_FIELD_NUMBER: _ClassVar[int]
    MAX_SESSIONS_PER_CLIENT_FIELD_NUMBER: _ClassVar[int]
    MAX_STREAMS_FIELD_NUMBER: _ClassVar[int]
    max_frame_bytes: int
    max_pixels: int
    max_sessions: int
    session_ttl_s: float
    max_batch_size: int
    max_message_bytes: int
    max_episode_frames: int
    max_gap_s: float
    max_gap_steps: int
    max_task_bytes: int
    max_session_id_bytes: int
    max_timestamp_s: float
    max_frame_index: int
    max_episode_pixels: int
    start_timeout_s: float
    max_fps: float
    max_sessions_per_client: int
    max_streams: int
    def __init__(self, max_frame_bytes: _Optional[int] = ..., max_pixels: _Optional[int] = ..., max_sessions: _Optional[int] = ..., session_ttl_s: _Optional[float] = ..., max_batch_size: _Optional[int] = ..., max_message_bytes: _Optional[int] = ..., max_episode_frames: _Optional[int] = ..., max_gap_s: _Optional[float] = ..., max_gap_steps: _Optional[int] = ..., max_task_bytes: _Optional[int] = ..., max_session_id_bytes: _Optional[int] = ..., max_timestamp_s: _Optional[float] = ..., max_frame_index: _Optional[int] = ..., max_episode_pixels: _Optional[int] = ..., start_timeout_s: _Optional[float] = ..., max_fps: _Optional[float] = ..., max_sessions_per_client: _Optional[int] = ..., max_streams: _Optional[int] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("model_version", "server_version", "vision_encoder", "language_encoder", "latent_shape", "history", "horizon", "offsets", "fps", "ode_steps", "input_size", "calibrated", "readout", "limits", "precompute", "batching", "threads", "field_call_sizes", "encoder_call_sizes", "torch_version", "reward", "motion_floor", "flow_target", "server_id", "history_stride", "progress_weight", "has_progress_head", "inference_overrides", "training", "familiarity_threshold")
    class InferenceOverridesEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SERVER_VERSION_FIELD_NUMBER: _ClassVar[int]
    VISION_ENCODER_FIELD_NUMBER: _ClassVar[int]
    LANGUAGE_ENCODER_FIELD_NUMBER: _ClassVar[int]
    LATENT_SHAPE_FIELD_NUMBER: _ClassVar[int]
    HISTORY_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    OFFSETS_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    ODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    INPUT_SIZE_FIELD_NUMBER: _ClassVar[int]
    CALIBRATED_FIELD_NUMBER: _ClassVar[int]
    READOUT_FIELD_NUMBER: _ClassVar[int]
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    PRECOMPUTE_FIELD_NUMBER: _ClassVar[int]
    BATCHING_FIELD_NUMBER: _ClassVar[int]
    THREADS_FIELD_NUMBER: _ClassVar[int]
    FIELD_CALL_SIZES_FIELD_NUMBER: _ClassVar[int]
    ENCODER_CALL_SIZES_FIELD_NUMBER: _ClassVar[int]
    TORCH_VERSION_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    MOTION_FLOOR_FIELD_NUMBER: _ClassVar[int]
    FLOW_TARGET_FIELD_NUMBER: _ClassVar[int]
    SERVER_ID_FIELD_NUMBER: _ClassVar[int]
    HISTORY_STRIDE_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_WEIGHT_FIELD_NUMBER: _ClassVar[int]
    HAS_PROGRESS_HEAD_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_OVERRIDES_FIELD_NUMBER: _ClassVar[int]
    TRAINING_FIELD_NUMBER: _ClassVar[int]
    FAMILIARITY_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    model_version: str
    server_version: str
    vision_encoder: str
    language_encoder: str
    latent_shape: _containers.RepeatedScalarFieldContainer[int]
    history: int
    horizon: int
    offsets: _containers.RepeatedScalarFieldContainer[int]
    fps: float
    ode_steps: int
    input_size: int
    calibrated: bool
    readout: str
    limits: Limits
    precompute: bool
    batching: bool
    threads: int
    field_call_sizes: CallSizes
    encoder_call_sizes: CallSizes
    torch_version: str
    reward: RewardParams
    motion_floor: float
    flow_target: str
    server_id: str
    history_stride: int
    progress_weight: float
    has_progress_head: bool
    inference_overrides: _containers.ScalarMap[str, str]
    training: TrainingScope
    familiarity_threshold: float
    def __init__(self, model_version: _Optional[str] = ..., server_version: _Optional[str] = ..., vision_encoder: _Optional[str] = ..., language_encoder: _Optional[str] = ..., latent_shape: _Optional[_Iterable[int]] = ..., history: _Optional[int] = ..., horizon: _Optional[int] = ..., offsets: _Optional[_Iterable[int]] = ..., fps: _Optional[float] = ..., ode_steps: _Optional[int] = ..., input_size: _Optional[int] = ..., calibrated: _Optional[bool] = ..., readout: _Optional[str] = ..., limits: _Optional[_Union[Limits, _Mapping]] = ..., precompute: _Optional[bool] = ..., batching: _Optional[bool] = ..., threads: _Optional[int] = ..., field_call_sizes: _Optional[_Union[CallSizes, _Mapping]] = ..., encoder_call_sizes: _Optional[_Union[CallSizes, _Mapping]] = ..., torch_version: _Optional[str] = ..., reward: _Optional[_Union[RewardParams, _Mapping]] = ..., motion_floor: _Optional[float] = ..., flow_target: _Optional[str] = ..., server_id: _Optional[str] = ..., history_stride: _Optional[int] = ..., progress_weight: _Optional[float] = ..., has_progress_head: _Optional[bool] = ..., inference_overrides: _Optional[_Mapping[str, str]] = ..., training: _Optional[_Union[TrainingScope, _Mapping]] = ..., familiarity_threshold: _Optional[float] = ...) -> None: ...

class TrainingScope(_message.Message):
    __slots__ = ("tasks", "viewpoints", "episodes")
    TASKS_FIELD_NUMBER: _ClassVar[int]
    VIEWPOINTS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    tasks: _containers.RepeatedScalarFieldContainer[str]
    viewpoints: _containers.RepeatedScalarFieldContainer[str]
    episodes: int
    def __init__(self, tasks: _Optional[_Iterable[str]] = ..., viewpoints: _Optional[_Iterable[str]] = ..., episodes: _Optional[int] = ...) -> None: ...

class RewardParams(_message.Message):
    __slots__ = ("eps_num", "tau_m", "lambda_pen", "eps_rest")
    EPS_NUM_FIELD_NUMBER: _ClassVar[int]
    TAU_M_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_PEN_FIELD_NUMBER: _ClassVar[int]
    EPS_REST_FIELD_NUMBER: _ClassVar[int]
    eps_num: float
    tau_m: float
    lambda_pen: float
    eps_rest: float
    def __init__(self, eps_num: _Optional[float] = ..., tau_m: _Optional[float] = ..., lambda_pen: _Optional[float] = ..., eps_rest: _Optional[float] = ...) -> None: ...

class CallSizes(_message.Message):
    __slots__ = ("lo", "hi")
    LO_FIELD_NUMBER: _ClassVar[int]
    HI_FIELD_NUMBER: _ClassVar[int]
    lo: int
    hi: int
    def __init__(self, lo: _Optional[int] = ..., hi: _Optional[int] = ...) -> None: ...

"""Limits on everything a client controls, checked where a request enters the server.

Each limit is one setting (serving.settings) and is reported in ModelInfo.limits. A violation
is a typed error that names the limit and says what to send instead: a ServingError (the
call ends with its status) for episode-level values, a FrameRejected (a per-frame error, the
stream stays usable) for a frame's index and timestamp. Grid errors raised later, on the
model thread, are turned into frame errors by `grid_rejection`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import grpc

from dream2reward.foundations.errors import InputError
from dream2reward.model.grid import GridGapError, TimestampOrderError, TimestampRangeError
from dream2reward.serving.codec import FrameRejected
from dream2reward.serving.errors import ServingError
from dream2reward.serving.settings import ServerSettings
from dream2reward_client.proto import pb

Code = pb.FrameError.Code
INVALID = grpc.StatusCode.INVALID_ARGUMENT


@dataclass(frozen=True)
class RequestLimits:
    settings: ServerSettings
    grid_fps: float  # the model's grid rate

    @property
    def max_gap_steps(self) -> int:
        return self.settings.max_gap_steps(self.grid_fps)

    # -- episode-level values (EpisodeStart, EpisodeHeader) ---------------------------------
    def task(self, text: str, field: str = "EpisodeStart.task") -> str:
        self._bytes(
            text,
            self.settings.max_task_bytes,
            field,
            "max_task_bytes",
            "send a short goal text (the language encoder reads only its first few hundred tokens)",
        )
        task = text.strip()
        if not task:
            raise ServingError(INVALID, f"{field} is empty; send the goal text of the episode")
        return task

    def session_id(self, sid: str) -> str:
        self._bytes(
            sid,
            self.settings.max_session_id_bytes,
            "session_id",
            "max_session_id_bytes",
            "use a shorter id (or none: the server assigns one)",
        )
        return sid

    @staticmethod
    def _bytes(text: str, limit: int, field: str, setting: str, advice: str) -> None:
        # a str has at most as many characters as UTF-8 bytes: no 12 MB encode to refuse one
        size = len(text) if len(text) > limit else len(text.encode())
        if size > limit:
            raise ServingError(
                INVALID, f"{field} is {size} bytes, more than {setting}={limit}; {advice}"
            )

    def stream_fps(self, fps: float, field: str = "EpisodeStart.fps") -> float:
        """The stream rate for frames without timestamps (0: the model's grid rate)."""
        if fps < 0 or not math.isfinite(fps):
            raise ServingError(
                INVALID,
                f"{field} must be a positive rate (or 0 for the model's "
                f"{self.grid_fps:g} fps), got {fps}",
            )
        if fps > self.settings.max_fps:
            raise ServingError(
                INVALID,
                f"{field}={fps:g} is above max_fps={self.settings.max_fps:g}; send the "
                f"camera's real rate (0 for the model's {self.grid_fps:g} fps) or timestamps",
            )
        if fps and 1.0 / fps > self.settings.max_gap_s:
            raise ServingError(
                INVALID,
                f"{field}={fps:g} puts frames {1.0 / fps:g}s apart, more than "
                f"max_gap_s={self.settings.max_gap_s:g}; send fps >= "
                f"{1.0 / self.settings.max_gap_s:g} (frames per second), or timestamps",
            )
        return fps or self.grid_fps

    def origin(self, start: pb.EpisodeStart) -> float | None:
        if not start.HasField("origin_timestamp"):
            return None
        t = start.origin_timestamp
        if not self._time_ok(t):
            raise ServingError(
                INVALID,
                f"EpisodeStart.origin_timestamp is {t!r}; send finite seconds with "
                f"|t| <= max_timestamp_s={self.settings.max_timestamp_s:g} (or leave it unset)",
            )
        return t

    # -- frame-level values -----------------------------------------------------------------
    def frame_time(self, frame: pb.Frame, position: int, fps: float) -> float:
        """The frame's timestamp (given, or position / fps), or FrameRejected."""
        limit = self.settings.max_frame_index
        if frame.index > limit:
            raise FrameRejected(
                Code.OUT_OF_RANGE,
                f"frame index {frame.index} is more than max_frame_index={limit}; number "
                "frames from 0 within an episode (start a new episode to restart)",
            )
        t = frame.timestamp if frame.HasField("timestamp") else position / fps
        if not self._time_ok(t):
            raise FrameRejected(
                Code.OUT_OF_RANGE,
                f"timestamp {t!r} is not a finite number of seconds with |t| <= "
                f"max_timestamp_s={self.settings.max_timestamp_s:g}; send seconds "
                "(not milliseconds) since any fixed origin",
            )
        return t

    def _time_ok(self, t: float) -> bool:
        return math.isfinite(t) and abs(t) <= self.settings.max_timestamp_s

    def grid_rejection(self, e: InputError) -> FrameRejected:
        """A placement error from the grid clock as a frame error naming its limit."""
        if isinstance(e, GridGapError):
            return FrameRejected(
                Code.GAP_TOO_LARGE,
                f"{e}; the limit is max_gap_s={self.settings.max_gap_s:g} "
                f"({e.limit} steps at {self.grid_fps:g} fps): send frames at least every "
                f"{self.settings.max_gap_s:g}s with timestamps in seconds (not milliseconds), "
                "or end this episode and start a new one",
            )
        if isinstance(e, TimestampRangeError):
            return FrameRejected(Code.OUT_OF_RANGE, str(e))
        if isinstance(e, TimestampOrderError):
            return FrameRejected(Code.OUT_OF_ORDER, str(e))
        return FrameRejected(Code.OUT_OF_ORDER, str(e))

    def to_proto(self) -> pb.Limits:
        s = self.settings
        return pb.Limits(
            max_frame_bytes=s.max_frame_bytes,
            max_pixels=s.max_pixels,
            max_sessions=s.max_sessions,
            max_sessions_per_client=s.max_sessions_per_client,
            session_ttl_s=s.session_ttl_s,
            max_batch_size=s.max_batch_size,
            max_message_bytes=s.max_message_bytes,
            max_episode_frames=s.max_episode_frames,
            max_gap_s=s.max_gap_s,
            max_gap_steps=self.max_gap_steps,
            max_task_bytes=s.max_task_bytes,
            max_session_id_bytes=s.max_session_id_bytes,
            max_timestamp_s=s.max_timestamp_s,
            max_frame_index=s.max_frame_index,
            max_episode_pixels=s.max_episode_pixels,
            start_timeout_s=s.start_timeout_s,
            max_fps=s.max_fps,
            max_streams=s.max_streams,
        )

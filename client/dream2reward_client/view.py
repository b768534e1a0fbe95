"""What the model's training frames looked like, and the check the wrappers make against it.

The default model (`metaworld-mt50-v8`, as v7 before it) was trained on Meta-World's `corner`
camera, 224×224 renders, flipped upright (MuJoCo's offscreen frames come upside down), shrunk
to its 128 px input. A frame from another camera, upside down, or of another shape is not what
the reward was learned on, and its rewards mean little; the wrappers say so on the first frame
of each env (`on_mismatch`: "raise", the default, "warn" or "ignore"). For the default model
the camera, the orientation and a side of at least its input size are checked; the 224 px
training size is not (larger renders score as well: docs/eval-hard-test, AUC by camera; they
cost more to render).

ModelInfo does not (yet) carry the training view, so `TrainingView.for_model` knows the
embedded Meta-World models by name and checks only the input size of any other model; pass
`expect=TrainingView(...)` for your own.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

from dream2reward_client.types import ModelInfo, ViewMismatchError

ON_MISMATCH = ("raise", "warn", "ignore")
DEFAULT_CAMERA = "<default camera>"  # a MuJoCo env rendering no named camera


@dataclass(frozen=True)
class View:
    """How an env makes its frames (None: not known)."""

    # MuJoCo camera name.
    camera: str | None = None
    # Whether the frames, as sent, are upright.
    upright: bool | None = None


@dataclass(frozen=True)
class TrainingView:
    """The training frames; None fields are not checked."""

    # MuJoCo camera name of the training renders.
    camera: str | None = None
    # The training frames were upright.
    upright: bool | None = None
    # (width, height) of the training renders.
    size: tuple[int, int] | None = None
    # The model's input side (ModelInfo.input_size): smaller frames get upsampled.
    min_side: int = 0

    @classmethod
    def for_model(cls, info: ModelInfo) -> TrainingView:
        if info.model_version.startswith("metaworld-"):  # the embedded default models
            # trained on 224 px renders, but the size is not enforced: on the hard test set
            # 160, 224 and 640x480 renders all score; a side below the input size is refused
            return cls(camera="corner", upright=True, min_side=info.input_size)
        return cls(min_side=info.input_size)

    def problems(self, view: View, height: int, width: int) -> list[str]:
        """What differs between frames of `view` and shape (height, width) and training."""
        out = []
        if self.camera is not None and view.camera is not None and view.camera != self.camera:
            out.append(
                f"frames come from camera {view.camera!r}, the model was trained on "
                f"{self.camera!r}: make the env with camera_name={self.camera!r}"
            )
        if self.upright and view.upright is False:
            out.append(
                "frames are upside down (Meta-World's offscreen renders are), the model was "
                "trained on upright frames: leave flip=None (flips Meta-World) or pass flip=True"
            )
        if self.size is not None and (width, height) != self.size:
            w, h = self.size
            out.append(
                f"frames are {width}x{height}, the model was trained on {w}x{h} renders: make "
                f"the env with width={w}, height={h} (rendering costs grow with the pixels)"
            )
        elif min(height, width) < self.min_side:
            s = self.min_side
            out.append(
                f"frames are {width}x{height}, smaller than the model's {s} px input (the server "
                f"would upsample them): render at least {s}x{s}"
            )
        return out

    def check(self, view: View, height: int, width: int, on_mismatch: str, env: str = "") -> None:
        """Raise ViewMismatchError (or warn) when the frames differ from training."""
        problems = self.problems(view, height, width)
        if not problems or on_mismatch == "ignore":
            return
        where = f"{env}: " if env else ""
        message = (
            where
            + "; ".join(problems)
            + " (on_mismatch='warn' or 'ignore' goes on with these frames)"
        )
        if on_mismatch == "warn":
            warnings.warn(message, stacklevel=3)
        else:
            raise ViewMismatchError(message)

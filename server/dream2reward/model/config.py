"""Model configuration: frozen dataclasses, one definition per setting, stored in checkpoints."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from dataclasses import field as dc_field
from typing import Any

from dream2reward.encoders.base import EncoderSpec
from dream2reward.model.reward import Readout, RewardParams
from dream2reward.model.target import TargetSpace

FORMAT_VERSION = 1
# The most grid steps a context (and so a session replay) may reach back: (H-1)·s + max K + 1.
MAX_CONTEXT_SPAN = 256
# The ModelConfig settings `with_inference` may override besides the reward constants
# (nothing the weights depend on), with the type a value from a command line is read as.
INFERENCE_SETTINGS = {
    "noise_scale": float,
    "readout": Readout,
    "horizon": int,
    "ode_steps": int,
    "progress_weight": float,
}
# the largest progress weight w (p_t ∈ [0, 1] is added as w·p_t to a reward in [-1, 1])
MAX_PROGRESS_WEIGHT = 10.0


@dataclass(frozen=True)
class FieldConfig:
    """Size of the velocity field v_θ (a FiLM-conditioned residual conv net; see model.field)."""

    # Channels of the residual trunk.
    width: int = 128
    # Number of residual blocks (two 3×3 convs each).
    depth: int = 4
    # Width of the conditioning vector that drives FiLM (goal, τ, κ).
    cond_dim: int = 256
    # Sinusoidal features for τ and for κ.
    freq_dim: int = 64


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild a Dream2Reward model around its weights."""

    # Frozen visual encoder E_ψ.
    vision: EncoderSpec = dc_field(
        default_factory=lambda: EncoderSpec("efficientnet-lite0", options={"crop": "center"})
    )
    # Frozen language encoder.
    language: EncoderSpec = dc_field(default_factory=lambda: EncoderSpec("minilm"))
    # (C, h, w) of one visual latent, as produced by `vision`.
    latent_shape: tuple[int, int, int] = (112, 8, 8)
    # Dimension of the goal embedding produced by `language`.
    text_dim: int = 384
    # Temporal grid (frames per second) the model runs on; inputs are resampled onto it.
    fps: float = 4.0
    # H: number of context latents z_{t-κ-(H-1)s} .. z_{t-κ} (see model.context).
    history: int = 4
    # s: grid steps between consecutive context latents (1 = the paper's consecutive frames).
    history_stride: int = 1
    # h: deployment horizon (grid steps) of the scored transition z_t - z_{t-h}.
    horizon: int = 2
    # K: training offsets κ.
    offsets: tuple[int, ...] = (1, 2, 4, 8, 16)
    # Euler steps from τ=0 (noise) to τ=1 (endpoint latent).
    ode_steps: int = 10
    # Seed of the frozen global initial-noise tensor x_0 (the tensor itself is stored too).
    noise_seed: int = 0
    # The sampler starts from noise_scale · x_0 (1 = the paper's sample from N(0, I)).
    noise_scale: float = 1.0
    # The flow's variable: the endpoint latent (the paper) or the scaled displacement from
    # the newest context latent (see model.target).
    target: TargetSpace = TargetSpace.ENDPOINT
    # False trains and runs the field without the goal text (no-language ablation).
    use_language: bool = True
    # Field architecture.
    field: FieldConfig = dc_field(default_factory=FieldConfig)
    # Reward constants ε_num, τ_m, λ_pen.
    reward: RewardParams = dc_field(default_factory=RewardParams)
    # Which score is returned as `raw` (full; angle / magnitude for ablations).
    readout: Readout = Readout.FULL
    # w: the served raw reward is r_t + w·p_t with p_t the checkpoint's progress head
    # (model.progress_head, model.reward.with_progress); 0 is the paper's reward.
    progress_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.horizon not in self.offsets:
            raise ValueError(f"deployment horizon h={self.horizon} must be one of K={self.offsets}")
        s = self.history_stride
        if isinstance(s, bool) or not isinstance(s, int) or s < 1:
            raise ValueError(f"history_stride must be a whole number >= 1, got {s!r}")
        span = (self.history - 1) * s + max(self.offsets) + 1
        if span > MAX_CONTEXT_SPAN:
            raise ValueError(
                f"history {self.history} at stride {s} reaches back {span} grid steps at the "
                f"longest offset; at most {MAX_CONTEXT_SPAN} (a session replay resends them)"
            )
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if not 0.0 <= self.progress_weight <= MAX_PROGRESS_WEIGHT:
            raise ValueError(
                f"progress_weight must be in 0..{MAX_PROGRESS_WEIGHT:g}, got {self.progress_weight}"
            )
        if not 1 <= self.ode_steps <= 100:
            raise ValueError(f"ode_steps must be in 1..100 Euler steps, got {self.ode_steps}")

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["vision"], d["language"] = self.vision.to_dict(), self.language.to_dict()
        d["field"], d["reward"] = asdict(self.field), asdict(self.reward)
        d["readout"], d["target"] = self.readout.value, self.target.value
        d["latent_shape"], d["offsets"] = list(self.latent_shape), list(self.offsets)
        d["format_version"] = FORMAT_VERSION
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        d = dict(d)
        d.pop("format_version", None)
        return cls(
            **{
                k: v
                for k, v in d.items()
                if k
                not in (
                    "vision",
                    "language",
                    "field",
                    "reward",
                    "readout",
                    "target",
                    "latent_shape",
                    "offsets",
                )
            },
            vision=EncoderSpec.from_dict(d["vision"]),
            language=EncoderSpec.from_dict(d["language"]),
            latent_shape=tuple(d["latent_shape"]),
            offsets=tuple(d["offsets"]),
            field=FieldConfig(**d.get("field", {})),
            reward=RewardParams(**d.get("reward", {})),
            readout=Readout(d.get("readout", "full")),
            target=TargetSpace(d.get("target", "endpoint")),
        )

    def with_inference(self, settings: dict[str, Any] | None) -> ModelConfig:
        """This config with inference-only settings overridden (nothing the weights depend
        on): `noise_scale`, `readout`, the deployment horizon `horizon` (one of the trained
        offsets K), the Euler steps `ode_steps`, the progress weight `progress_weight`, and the
        reward constants `eps_num`, `tau_m`, `lambda_pen`, `eps_rest`. Values may be strings
        (from a command line)."""
        if not settings:
            return self
        from dataclasses import replace

        reward_keys = {f.name for f in fields(RewardParams)}
        # __post_init__ checks horizon is a trained offset and ode_steps is in range
        unknown = set(settings) - reward_keys - set(INFERENCE_SETTINGS)
        if unknown:
            raise ValueError(
                f"cannot override {sorted(unknown)} at inference; choose from "
                f"{sorted(reward_keys | set(INFERENCE_SETTINGS))}"
            )
        reward = {k: _setting(k, v, float) for k, v in settings.items() if k in reward_keys}
        mine = {
            k: _setting(k, v, INFERENCE_SETTINGS[k])
            for k, v in settings.items()
            if k in INFERENCE_SETTINGS
        }
        return replace(self, reward=replace(self.reward, **reward), **mine)

    def inference_settings(self) -> dict[str, Any]:
        """The values of every setting `with_inference` may override, as JSON values: what
        decides a reward besides the weights."""
        d = self.to_dict()
        return {k: d[k] for k in INFERENCE_SETTINGS} | d["reward"]

    def changed_settings(self, other: ModelConfig) -> list[str]:
        """The inference settings whose values differ between this config and `other`."""
        a, b = self.inference_settings(), other.inference_settings()
        return sorted(k for k in a if a[k] != b[k])

    def replace(self, **changes: Any) -> ModelConfig:
        from dataclasses import replace

        return replace(self, **changes)


def _setting(key: str, v: Any, kind: type) -> Any:
    """An inference setting's value (a string from a command line, or JSON) as `kind`: float,
    int or an Enum; a ValueError naming the setting otherwise. JSON true/false, NaN and
    infinities are refused, and a whole number is never made by truncating a fraction (2.5 is
    not 2; 8.0 is 8)."""
    try:
        if isinstance(v, bool):
            raise ValueError
        if kind is float and not math.isfinite(float(v)):
            raise ValueError
        if kind is not int or isinstance(v, int):
            return kind(v)
        x = int(v) if isinstance(v, str) and v.strip().lstrip("+-").isdigit() else float(v)
        if x != int(x):
            raise ValueError
        return int(x)
    except (TypeError, ValueError, OverflowError):
        choices = "" if kind in (int, float) else ", ".join(m.value for m in kind)
        what = {float: "a finite number", int: "a whole number"}.get(kind, f"one of {choices}")
        raise ValueError(f"{key}={v!r} is not {what}") from None

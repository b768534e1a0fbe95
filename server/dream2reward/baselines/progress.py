"""Progress regression in the style of ROBOMETER / ReWiND: predict normalised time of a
successful demonstration from the current latent, its H-1 predecessors and the goal.

Labels (`LABELS`): "time" is ReWiND's y_t = t / (T - 1) over the whole clip; "success" is
y_t = min(1, t / t*), with t* the first grid step at which the demonstration is successful
(`success_step`), so a demonstration that keeps running after success labels its whole tail 1:
a finished, held task is complete, whatever the tail's length. "done" is half of each:
y_t = min(1, t / t*) / 2 + [t ≥ t*] / 2, so the label jumps from 1/2 to 1 at success and the
regressor must tell a finished task from one stopped just short of it (the frames before t*
of the same successful demonstrations are its negatives).

Rewind augmentation: with probability `rewind_p` a training sequence runs forward to a split
point k, then backwards for L ≤ k steps, labelled with the (decreasing) progress of the
frames it revisits, so the regressor learns that undoing progress lowers the reward. With a
`rewind_cost` c > 1 a rewound frame is labelled max(0, y_k − c (y_k − y_s)) instead of y_s
(c = 1, ReWiND's): undoing costs c times what it undid, so the same state scores lower when the
recent frames show it being reached backwards, and the regressor must read the direction of
motion from its history.
Instruction mismatch (`Mismatch`, ReWiND's video-language mismatch): with probability p a drawn
sequence is paired with another task's instruction and labelled 0, since the clip makes no
progress on a task it does not do (only approximately so when tasks share steps: a push
demonstration also reaches the puck); `near` K draws that task from the K whose demonstrations
start most alike (hard negatives: Meta-World's reach, push and pick-place share one scene), so
the head cannot answer from the scene alone and must read what the instruction asks of it.
The native reward is the predicted progress p_t ∈ [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dream2reward.baselines.common import BaselineScorer
from dream2reward.baselines.labels import LABELS, MAX_MISMATCH_P, MAX_REWIND_COST  # noqa: F401
from dream2reward.foundations.errors import D2RError
from dream2reward.model.progress_head import ProgressNet


class ProgressRegression(BaselineScorer):
    kind = "progress"

    def __init__(self, meta: dict, tensors: dict[str, torch.Tensor], path: Path | None = None):
        super().__init__(meta, tensors, path)
        self.history = int(meta["history"])
        self.net = ProgressNet(
            tuple(meta["latent_shape"]), self.history, self.language.dim, **meta.get("net", {})
        )
        self.net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        self.net.eval()

    @torch.no_grad()
    def grid_scores(self, latents: torch.Tensor, task: str) -> np.ndarray:
        k = len(latents)
        idx = np.maximum(np.arange(k)[:, None] + np.arange(-self.history + 1, 1)[None], 0)
        goal = self.language.embed_one(task)
        logits = self.net(latents[torch.from_numpy(idx)], goal.expand(k, -1))
        return torch.sigmoid(logits).double().numpy()


@dataclass(frozen=True)
class Mismatch:
    """Instruction-mismatch negatives: with probability `p` a sequence gets another task's
    instruction and label 0; that task is drawn from the `near` tasks whose first frames are
    closest (0: from every other task)."""

    p: float = 0.0
    near: int = 0

    def __post_init__(self):
        if not 0 <= self.p <= MAX_MISMATCH_P or self.near < 0:
            raise D2RError(
                f"instruction mismatch p={self.p}, near={self.near} is out of range; give p in "
                f"0..{MAX_MISMATCH_P:g} (0: none) and near >= 0 (0: any other task)"
            )
        if self.near and not self.p:
            raise D2RError("instruction mismatch near > 0 needs p > 0 (the share to mismatch)")

    def check(self, tasks: int) -> None:
        """Refuse a mismatch the demonstrations' `tasks` distinct tasks cannot supply."""
        if self.p and tasks < 2:
            raise D2RError(
                "instruction mismatch needs demonstrations of at least two tasks; add another "
                "task's demonstrations (a second --data) or leave out --mismatch-p"
            )
        if self.near >= tasks > 1:
            raise D2RError(
                f"instruction mismatch near={self.near}: the demonstrations hold {tasks} tasks; "
                f"give 1..{tasks - 1} nearest, or 0 for every other task"
            )

    def others(self, first: np.ndarray) -> list[np.ndarray]:
        """Per task (rows of `first`, its demonstrations' mean first latent, flattened) the
        indices of the tasks its mismatched instruction is drawn from."""
        n = len(first)
        d = ((first[:, None] - first[None]) ** 2).sum(-1)
        order = [np.array([j for j in np.argsort(d[i], kind="stable") if j != i]) for i in range(n)]
        return [o[: self.near] if self.near else np.sort(o) for o in order]

    def apply(
        self, tasks: np.ndarray, labels: np.ndarray, others: list[np.ndarray], rng
    ) -> tuple[np.ndarray, np.ndarray]:
        """(n,) instruction (task) indices and (n,) labels after mismatching; `rng` is the
        mismatch's own, so the sequences drawn do not depend on `p`."""
        if self.p == 0:
            return tasks, labels
        hit = rng.random(len(tasks)) < self.p
        picks = rng.random(len(tasks))
        swapped = np.array(
            [others[t][int(u * len(others[t]))] for t, u in zip(tasks, picks, strict=True)]
        )
        return np.where(hit, swapped, tasks), np.where(hit, 0.0, labels)


def success_step(timestamps: np.ndarray, steps, fps: float) -> int | None:
    """t*: the grid step of the first on-grid frame (frames placed on a grid of `fps` as
    GridClock places them) taken at or after the observation that follows the first env step
    flagged successful. None when the episode recorded no success flags, none is set, or no
    frame was taken after the success."""
    from dream2reward.model.grid import GridClock

    if steps is None or steps.success is None or not steps.success.any():
        return None
    t = float(steps.timestamps[int(np.argmax(steps.success)) + 1])  # observation after step i
    clock = GridClock(fps)
    for ts in timestamps:
        p = clock.place(float(ts))
        if p.step is not None and ts >= t - 1e-9:
            return p.step
    return None


@dataclass(frozen=True)
class LabelRule:
    """How rewind_batch labels a frame. `ends`: per episode the grid step t* whose label
    reaches 1 (labels min(1, t / t*)); None: each clip's last step (ReWiND's t / (T - 1)).
    `done`: the "done" label, min(1, t / t*) / 2 + [t ≥ t*] / 2. `rewind_cost` c: a rewound
    frame s after split point k is labelled max(0, y_k − c (y_k − y_s)); c = 1 is ReWiND's y_s."""

    ends: np.ndarray | None = None
    done: bool = False
    rewind_cost: float = 1.0

    def end(self, episode: int, length: int) -> int:
        """The grid step at which episode `episode` (of `length` grid steps) is labelled 1."""
        return length - 1 if self.ends is None else int(self.ends[episode])

    def label(self, seq: np.ndarray, pos: int, end: int) -> float:
        """y of frame seq[pos] of a drawn sequence (forward, or forward to k then rewound)."""
        y = self._y(seq[pos], end)
        if self.rewind_cost == 1.0:  # ReWiND's label: the frame's own
            return y
        k = int(seq.argmax())  # the split point; a forward sequence's last frame
        if pos > k:
            top = self._y(seq[k], end)
            y = max(0.0, top - self.rewind_cost * (top - y))
        return y

    def _y(self, t: int, end: int) -> float:
        y = min(1.0, t / max(1, end))
        return y / 2 + (t >= end) / 2 if self.done else y


def rewind_batch(
    lengths: np.ndarray,
    starts: np.ndarray,
    history: int,
    n: int,
    rewind_p: float,
    rng: np.random.Generator,
    rule: LabelRule = LabelRule(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, H) flat latent indices, (n,) episode ids, (n,) progress labels (`rule`)."""
    probs = lengths / lengths.sum()
    idx, eps, labels = np.empty((n, history), np.int64), np.empty(n, np.int64), np.empty(n)
    for i in range(n):
        e = rng.choice(len(lengths), p=probs)
        t_len = int(lengths[e])
        if t_len >= 3 and rng.random() < rewind_p:
            k = int(rng.integers(1, t_len))
            back = int(rng.integers(1, k + 1))
            seq = np.concatenate([np.arange(k + 1), np.arange(k - 1, k - back - 1, -1)])
        else:
            seq = np.arange(t_len)
        pos = int(rng.integers(len(seq)))
        hist = seq[np.maximum(np.arange(pos - history + 1, pos + 1), 0)]
        idx[i], eps[i] = starts[e] + hist, e
        labels[i] = rule.label(seq, pos, rule.end(e, t_len))
    return idx, eps, labels

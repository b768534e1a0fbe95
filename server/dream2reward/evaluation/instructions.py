"""Scoring the same episodes under other wordings of their instruction (`d2r eval --instructions`).

The frames stay as they were recorded; only the text the reward is conditioned on changes, so
a report under `held-out` wordings is paired, episode by episode, with one under `canonical`
ones (`d2r compare`). Each episode gets one wording of the split, chosen by a hash of its id;
its task is read from the record's `env` (Meta-World datasets record it) or recognised from
its recorded text when that is one of the table's wordings.
"""

from __future__ import annotations

import zlib

from dream2reward.data.dataset import EpisodeRecord
from dream2reward.data.metaworld_tasks import ALL_TASKS
from dream2reward.data.wordings import SPLITS, wordings
from dream2reward.foundations.errors import InputError


class Instructions:
    """Rewrites records' `task` text with wordings of one split (`data.wordings.SPLITS`)."""

    def __init__(self, split: str):
        if split not in SPLITS:
            raise InputError(f"--instructions {split!r}: choose one of {', '.join(SPLITS)}")
        self.split = split
        self._env_of = {w: t for t in ALL_TASKS for s in SPLITS for w in wordings(t, s)}

    def env(self, rec: EpisodeRecord, recorded_env: str | None) -> str:
        env = recorded_env or self._env_of.get(rec.task)
        if env not in ALL_TASKS:
            raise InputError(
                f"episode {rec.id}: its task {rec.task!r} is not a Meta-World task the wording "
                "table knows, and the record has no `env`; --instructions only applies to "
                "Meta-World datasets (`d2r data metaworld`)"
            )
        return env

    def text(self, rec: EpisodeRecord, env: str) -> str:
        texts = wordings(env, self.split)
        return texts[zlib.crc32(rec.id.encode()) % len(texts)]

    def apply(self, recs: list[EpisodeRecord], meta: list[dict]) -> list[EpisodeRecord]:
        out = []
        for rec, m in zip(recs, meta, strict=True):
            env = self.env(rec, m.get("env"))
            update = {"task": self.text(rec, env), "wordings": self.split, "env": env}
            out.append(rec.model_copy(update=update))
        return out

"""The paraphrase table of data.wordings: complete, distinct, well-formed, split by wordings()."""

from __future__ import annotations

import pytest

from dream2reward.data.metaworld_tasks import ALL_TASKS, INSTRUCTIONS
from dream2reward.data.wordings import HELD_OUT_WORDINGS, SPLITS, TRAIN_WORDINGS, wordings
from dream2reward.foundations.errors import D2RError


def all_paraphrases() -> list[str]:
    return [w for table in (TRAIN_WORDINGS, HELD_OUT_WORDINGS) for ws in table.values() for w in ws]


def test_every_task_has_two_train_and_two_held_out_wordings_in_table_order():
    assert list(TRAIN_WORDINGS) == list(ALL_TASKS)
    assert list(HELD_OUT_WORDINGS) == list(ALL_TASKS)
    for task in ALL_TASKS:
        assert len(TRAIN_WORDINGS[task]) == 2, task
        assert len(HELD_OUT_WORDINGS[task]) == 2, task


def test_paraphrases_are_unique_and_never_a_canonical_instruction():
    texts = all_paraphrases()
    assert len(texts) == 4 * len(ALL_TASKS)
    assert len(set(texts)) == len(texts), sorted(t for t in set(texts) if texts.count(t) > 1)
    assert not set(texts) & set(INSTRUCTIONS.values())


def test_paraphrases_are_lower_case_trimmed_and_short():
    for text in all_paraphrases():
        assert text == text.lower(), text
        assert text == text.strip() and "  " not in text, text
        assert not text.endswith("."), text
        assert 0 < len(text) < 120, text


def test_wordings_per_split():
    assert SPLITS == ("canonical", "train", "held-out")
    for task in ALL_TASKS:
        assert wordings(task, "canonical") == (INSTRUCTIONS[task],)
        assert wordings(task, "train") == (INSTRUCTIONS[task], *TRAIN_WORDINGS[task])
        assert wordings(task, "held-out") == HELD_OUT_WORDINGS[task]
        assert not set(wordings(task, "train")) & set(wordings(task, "held-out"))


def test_unknown_split_or_task_raises():
    with pytest.raises(D2RError, match="held-out"):
        wordings("reach-v3", "test")
    with pytest.raises(D2RError, match="ALL_TASKS"):
        wordings("reach-v2", "train")

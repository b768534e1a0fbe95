"""`d2r label --ray ADDRESS`: the labelling of `offline.labeling`, as a Ray Data pipeline.

    pending episode ids ──from_items──▶ map_batches(_Labeller, one RewardModel per actor,
    `episodes_per_batch` episodes a call) ──▶ each actor writes OUT/<id>.npz atomically and
    returns the index lines ──iter_batches──▶ the driver appends them to OUT/index.jsonl

The pending episodes are those `label_dataset` would label (same resume rule), the actors
score and write through the same `label_batch`, with the model loaded from the same path at
the same intra-op `threads` and inference settings, and the order is preserved: the output
is bitwise that of the single-process path. A killed run resumes by episode.

On a cluster of several machines DATA, OUT and a `--model` checkpoint must be at the same
paths on every node (a shared file system); the embedded model is resolved on each node.
Ray is an optional extra, imported only here, only when called.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.foundations.errors import ClusterError, D2RError, InputError, MissingExtraError
from dream2reward.offline.labeling import (
    append_index,
    label_batch,
    pending_before_load,
    progress_bar,
)
from dream2reward_client.step_reward import RewardSettings

# variables the actors must see whatever the cluster was started with: never reach for a hub
OFFLINE_ENV = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")
START_HINT = "start a head with `ray start --head` and pass its address, or pass --ray local"


def label_dataset_on_ray(
    data: str | Path,
    out: str | Path,
    address: str = "local",
    model: str | Path | None = None,
    threads: int = 1,
    inference: dict | None = None,
    actors: int = 1,
    episodes_per_batch: int = 8,
    progress: bool = True,
    settings: RewardSettings | None = None,
) -> int:
    """Label every episode of `data` not yet in OUT/index.jsonl on the Ray cluster at
    `address` ("auto", "HOST:PORT", "ray://HOST:PORT", or "local" to start one in-process),
    with `actors` actors of `threads` CPUs each; returns how many episodes were labelled.
    `model` is a Dream2Reward checkpoint path (None: the embedded model; not a baseline),
    loaded once per actor. DataError, before any cluster is reached, if OUT was labelled by
    another model or settings (`offline.labeller`)."""
    ray = _import_ray()
    data, out = Path(data).resolve(), Path(out).resolve()
    settings = settings or RewardSettings()
    ds = Dataset(data)
    _refuse_baseline(model)
    todo = pending_before_load(ds, out, model, inference or {}, settings, threads)
    if not todo:
        return 0
    labeller_args = {
        "data": str(data),
        "out": str(out),
        "model": None if model is None else str(Path(model).resolve()),
        "threads": threads,
        "inference": inference or {},
        "settings": asdict(settings),
    }
    with _connected(ray, address), _data_context(ray), _original_errors(ray):
        labelled = ray.data.from_items([{"id": r.id} for r in todo]).map_batches(
            _Labeller,
            fn_constructor_kwargs=labeller_args,
            batch_size=episodes_per_batch,
            batch_format="numpy",
            compute=ray.data.ActorPoolStrategy(size=actors),
            num_cpus=threads,
        )
        with progress_bar(ds, todo, progress) as bar:
            for batch in labelled.iter_batches(batch_size=None, batch_format="numpy"):
                lines = [str(x) for x in batch["line"]]
                append_index(out, lines)
                bar.update(len(lines))
    return len(todo)


def _refuse_baseline(model: str | Path | None) -> None:
    """Ray actors load Dream2Reward models only (`label_dataset` also scores baselines)."""
    from dream2reward.baselines import is_baseline

    if model is not None and is_baseline(Path(model).resolve()):
        raise InputError(
            f"{Path(model).resolve()} is a baseline: label it without --ray (Ray actors load "
            "Dream2Reward models)"
        )


class _Labeller:
    """A Ray Data actor: one RewardModel, loaded once, scoring a batch of episode ids."""

    def __init__(
        self,
        data: str,
        out: str,
        model: str | None,
        threads: int,
        inference: dict,
        settings: dict,
    ):
        for var in OFFLINE_ENV:
            os.environ.setdefault(var, "1")
        from dream2reward.model.reward_model import RewardModel

        self.ds, self.out = Dataset(data), Path(out)
        self.settings = RewardSettings(**settings)
        self.records = {r.id: r for r in self.ds}
        # a model that won't load fails the first batch: Ray keeps a task's exception (which
        # the driver raises as itself) but only the text of an actor constructor's
        self.error: D2RError | None = None
        try:
            self.model = RewardModel.load(model, threads=threads, inference=inference)
        except D2RError as e:
            self.error = e

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.error is not None:
            raise self.error
        recs = [self.records[str(i)] for i in batch["id"]]
        lines = label_batch(self.model, self.ds, recs, self.out, self.settings)
        return {"id": batch["id"], "line": np.array(lines, dtype=object)}


def _import_ray():
    try:
        import ray
        import ray.data
    except ImportError:
        raise MissingExtraError.needs("labelling on Ray needs Ray", "ray") from None
    return ray


@contextlib.contextmanager
def _connected(ray, address: str) -> Iterator[None]:
    """Connect this driver to `address` (or start a local Ray) unless already connected;
    disconnect after, if this call connected."""
    if ray.is_initialized():
        yield
        return
    _check_reachable(address)
    env = {var: os.environ.get(var, "1") for var in OFFLINE_ENV}
    try:
        ray.init(
            address=None if address == "local" else address,
            runtime_env={"env_vars": env},
            include_dashboard=False if address == "local" else None,
            logging_level="WARNING",
            log_to_driver=False,
        )
    except ConnectionError as e:
        raise ClusterError(f"{str(e).rstrip('.')}; {START_HINT}") from None
    try:
        yield
    finally:
        ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail in seconds, not after Ray's many minutes of retries, when nothing listens at a
    HOST:PORT or ray://HOST:PORT address."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto", "local": Ray finds the cluster or starts one
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ClusterError(f"no Ray cluster answers at {address} ({e}); {START_HINT}") from None


@contextlib.contextmanager
def _data_context(ray) -> Iterator[None]:
    """Ray Data with results in input order (the index order of the single-process path),
    the actors' own exceptions (not UserCodeException), no progress bars (the driver has
    one) and no INFO logs nor the notice that its bars are off; restored after."""
    ctx = ray.data.DataContext.get_current()
    opts = ctx.execution_options
    before = opts.preserve_order, ctx.raise_original_map_exception, ctx.enable_progress_bars
    opts.preserve_order, ctx.raise_original_map_exception, ctx.enable_progress_bars = (
        True,
        True,
        False,
    )
    logs = {"ray.data": logging.WARNING, "ray.data._internal.progress": logging.ERROR}
    levels = {name: logging.getLogger(name).level for name in logs}
    for name, level in logs.items():
        logging.getLogger(name).setLevel(level)
    try:
        yield
    finally:
        opts.preserve_order, ctx.raise_original_map_exception, ctx.enable_progress_bars = before
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)


@contextlib.contextmanager
def _original_errors(ray) -> Iterator[None]:
    """An actor's D2RError (a bad episode file, a checkpoint that won't load) raised here as
    itself, so the CLI prints its one line instead of Ray's remote traceback."""
    try:
        yield
    except ray.exceptions.RayTaskError as e:
        if isinstance(e.cause, D2RError):
            raise e.cause from None
        raise

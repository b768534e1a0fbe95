"""IQL (TorchRL's `IQLLoss`) and behaviour cloning on one task's transitions.

IQL: Kostrikov et al. 2021, the TorchRL implementation (expectile value loss, twin Q with a
soft-updated target, advantage-weighted actor); the settings are TorchRL's offline
Meta-World / D4RL defaults (256x2 MLPs, lr 3e-4, batch 256, expectile 0.7, temperature 3,
gamma 0.99, tau 0.005). BC: the same actor trained by maximum likelihood on every action.
Observations are standardised with the dataset's statistics; actions are clamped to
±ACTION_BOUND (a TanhNormal's log-density at ±1 is -inf); rewards are standardised per
reward source (a shift changes nothing without terminal states, a scale would change IQL's
temperature), so every reward gets the same algorithm with the same settings.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import IQLLoss, SoftUpdate

ACTION_BOUND = 0.999


@dataclass(frozen=True)
class Transitions:
    """One task's data: the episode index of each transition (N,), obs (N, O), action (N, A),
    next_obs (N, O), reward (N,), terminated (N,)."""

    episode: np.ndarray
    obs: np.ndarray
    action: np.ndarray
    next_obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 10_000
    batch_size: int = 256
    hidden: int = 256
    lr: float = 3e-4
    expectile: float = 0.7
    temperature: float = 3.0
    gamma: float = 0.99
    tau: float = 0.005


class Policy:
    """The trained actor, deterministic (the tanh of its mean), on raw observations."""

    def __init__(self, actor: ProbabilisticActor, mean: np.ndarray, std: np.ndarray):
        self.actor, self.mean, self.std = actor, mean, std

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor((obs - self.mean) / self.std, dtype=torch.float32)
        dist = self.actor.get_dist(TensorDict({"observation": x[None]}, [1]))
        return dist.deterministic_sample[0].numpy().astype(np.float64)


def standardised(reward: np.ndarray) -> np.ndarray:
    """A reward source's step rewards at mean 0 and standard deviation 1 (a constant one at 0)."""
    return (reward - reward.mean()) / (reward.std() + 1e-8)


def train(
    data: Transitions,
    algo: str,
    seed: int,
    cfg: TrainConfig = TrainConfig(),
    every: int = 0,
    callback: Callable[[int, Policy], None] | None = None,
) -> Policy:
    """'iql' or 'bc' on `data`, seeded; returns the policy. `callback(step, policy)` runs every
    `every` gradient steps and after the last."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    mean = data.obs.mean(0)
    std = data.obs.std(0) + 1e-3
    r = standardised(data.reward)
    t = TensorDict(
        {
            "observation": _f((data.obs - mean) / std),
            # tanh policies have no density at +-1, where Meta-World's clipped actions often
            # sit (30 % of components here): both losses see them just inside
            "action": _f(data.action).clamp(-ACTION_BOUND, ACTION_BOUND),
            "next": {
                "observation": _f((data.next_obs - mean) / std),
                "reward": _f(r)[:, None],
                "done": torch.as_tensor(data.terminated)[:, None],
                "terminated": torch.as_tensor(data.terminated)[:, None],
            },
        },
        [len(data.obs)],
    )
    n_obs, n_act = data.obs.shape[1], data.action.shape[1]
    if algo not in ("iql", "bc"):
        raise ValueError(f"algo must be 'iql' or 'bc', got {algo!r}")
    actor = _actor(n_obs, n_act, cfg.hidden)
    policy = Policy(actor, mean, std)
    step = _bc_step(actor, cfg) if algo == "bc" else _iql_step(actor, n_obs, n_act, cfg)
    for i in range(1, cfg.steps + 1):
        step(t[rng.integers(0, len(t), cfg.batch_size)])
        if callback is not None and ((every and i % every == 0) or i == cfg.steps):
            callback(i, policy)
    return policy


def _bc_step(actor: ProbabilisticActor, cfg: TrainConfig) -> Callable[[TensorDict], None]:
    opt = torch.optim.Adam(actor.parameters(), cfg.lr)

    def step(b: TensorDict) -> None:
        loss = -actor.get_dist(b).log_prob(b["action"]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step


def _iql_step(actor, n_obs: int, n_act: int, cfg: TrainConfig) -> Callable[[TensorDict], None]:
    qvalue = ValueOperator(
        MLP(in_features=n_obs + n_act, out_features=1, num_cells=[cfg.hidden] * 2),
        in_keys=["observation", "action"],
    )
    value = ValueOperator(
        MLP(in_features=n_obs, out_features=1, num_cells=[cfg.hidden] * 2),
        in_keys=["observation"],
    )
    loss = IQLLoss(
        actor,
        qvalue,
        value,
        num_qvalue_nets=2,
        expectile=cfg.expectile,
        temperature=cfg.temperature,
        loss_function="l2",
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    target = SoftUpdate(loss, tau=cfg.tau)
    opt = torch.optim.Adam(loss.parameters(), cfg.lr)

    def step(b: TensorDict) -> None:
        out = loss(b)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
        opt.zero_grad()
        total.backward()
        opt.step()
        target.step()

    return step


def _actor(n_obs: int, n_act: int, hidden: int) -> ProbabilisticActor:
    net = nn.Sequential(
        MLP(in_features=n_obs, out_features=2 * n_act, num_cells=[hidden] * 2),
        NormalParamExtractor(),
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=Bounded(-torch.ones(n_act), torch.ones(n_act), (n_act,)),
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
    )


def _f(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32)

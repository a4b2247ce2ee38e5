"""Helpers of distill_mix.py: the env, the networks, the scripted human proxy and evaluation."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import (
    Compose,
    EnvBase,
    ExplorationType,
    GymEnv,
    InitTracker,
    RewardSum,
    TransformedEnv,
)
from torchrl.envs.utils import set_exploration_type
from torchrl.modules import MLP, QValueActor


def make_env(env_name: str, seed: int) -> EnvBase:
    """A seeded gymnasium env with integer actions and the episode return at "episode_reward"
    (``InitTracker`` marks episode starts, which torchrl's Q-value actors ask for)."""
    env = TransformedEnv(
        GymEnv(env_name, categorical_action_encoding=True), Compose(InitTracker(), RewardSum())
    )
    env.set_seed(seed)
    return env


def make_teacher(env: EnvBase, num_cells: list[int]) -> QValueActor:
    """The DQN teacher: an MLP of Q-values, acting greedily; writes "action_value"."""
    n_actions = env.action_spec.space.n
    actor = QValueActor(
        MLP(out_features=n_actions, num_cells=list(num_cells)),
        spec=env.action_spec,
        in_keys=["observation"],
    )
    actor(env.reset())  # initialises the lazy layers
    return actor


class _Greedy(torch.nn.Module):
    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        return logits.argmax(-1)


def make_student(
    env: EnvBase, num_cells: list[int]
) -> tuple[TensorDictModule, TensorDictSequential]:
    """The student network (observation -> "logits", what DistillMixLoss trains) and its
    greedy policy (logits -> "action", what is evaluated)."""
    n_actions = env.action_spec.space.n
    obs_dim = env.observation_spec["observation"].shape[-1]
    network = TensorDictModule(
        MLP(in_features=obs_dim, out_features=n_actions, num_cells=list(num_cells)),
        in_keys=["observation"],
        out_keys=["logits"],
    )
    policy = TensorDictSequential(network, TensorDictModule(_Greedy(), ["logits"], ["action"]))
    return network, policy


class CartPoleHumanProxy(torch.nn.Module):
    """A scripted, weaker and noisy stand-in for a human player of CartPole (not a human).

    It pushes the cart towards where the pole is falling (the sign of angle + ``lookahead`` *
    angular velocity, a rule of thumb a person learns quickly) and, with probability ``noise``,
    presses a random key instead, as a distracted player would.
    """

    def __init__(self, lookahead: float, noise: float, seed: int) -> None:
        super().__init__()
        self.lookahead = lookahead
        self.noise = noise
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        angle, angular_velocity = observation[..., 2], observation[..., 3]
        action = (angle + self.lookahead * angular_velocity > 0).long()
        shape = action.shape
        slip = torch.rand(shape, generator=self.generator) < self.noise
        random_action = torch.randint(0, 2, shape, generator=self.generator)
        return torch.where(slip, random_action, action)


def make_human_proxy(lookahead: float, noise: float, seed: int) -> TensorDictModule:
    proxy = CartPoleHumanProxy(lookahead, noise, seed)
    return TensorDictModule(proxy, ["observation"], ["action"])


@torch.no_grad()
def evaluate(
    env: EnvBase, policy: TensorDictModule | None, episodes: int, max_steps: int
) -> list[float]:
    """Returns of ``episodes`` episodes of ``policy`` (``None``: uniformly random actions)."""
    returns = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout: TensorDictBase = env.rollout(
                max_steps, policy, break_when_any_done=True, auto_cast_to_device=False
            )
            returns.append(float(rollout["next", "reward"].sum()))
    return returns

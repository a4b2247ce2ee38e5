"""Pendulum-v1 parts shared by the GAIL examples: the env, a scripted expert controller, a
scripted human proxy, the PPO actor-critic and the discriminator.

examples/mixed_gail/pendulum_utils.py and examples/trainer_hooks/pendulum_utils.py are the same
file, so that each example folder can be copied on its own (tests/examples checks they match).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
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
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

# Pendulum-v1's physics (gymnasium defaults): angular acceleration = 15 sin(theta) + 3 u.
_GRAVITY_TERM = 15.0
_TORQUE_GAIN = 3.0
_MAX_TORQUE = 2.0


def make_env(env_name: str, seed: int) -> EnvBase:
    """A seeded env with the episode return at "episode_reward" (read by ScoreHook)."""
    env = TransformedEnv(GymEnv(env_name), Compose(InitTracker(), RewardSum()))
    env.set_seed(seed)
    return env


class EnergySwingUp(torch.nn.Module):
    """A scripted swing-up controller for Pendulum-v1 (an expert, not a trained agent).

    Far from the top it pumps energy, pushing with the swing (``u = u_max sign(theta_dot)``)
    while the energy :math:`E = \\tfrac12 \\dot\\theta^2 + 15 (\\cos\\theta - 1)` (0 at rest on
    top) is short of the top's and braking once past it; near the top a PD law
    ``u = -(k_p theta + k_d theta_dot)`` balances it.

    The human proxy is the same controller played badly: with probability ``hold`` it repeats
    its previous torque (a slow reaction), and Gaussian noise of std ``noise`` is added to the
    torque (an unsteady hand). ``hold = noise = 0`` is the expert.
    """

    def __init__(
        self,
        *,
        kp: float = 10.0,
        kd: float = 2.0,
        capture_angle: float = 0.5,
        hold: float = 0.0,
        noise: float = 0.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.kp, self.kd, self.capture_angle = kp, kd, capture_angle
        self.hold, self.noise = hold, noise
        self.generator = torch.Generator().manual_seed(seed)
        self.previous: torch.Tensor | None = None

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        cos, sin, velocity = observation.unbind(-1)
        angle = torch.atan2(sin, cos)
        energy = 0.5 * velocity**2 + _GRAVITY_TERM * (cos - 1)
        direction = torch.where(velocity >= 0, 1.0, -1.0)
        pump = torch.where(energy < 0, direction, -direction) * _MAX_TORQUE
        balance = -(self.kp * angle + self.kd * velocity)
        torque = torch.where(angle.abs() < self.capture_angle, balance, pump)
        if self.noise:
            torque = torque + self.noise * torch.randn(torque.shape, generator=self.generator)
        if self.hold and self.previous is not None and self.previous.shape == torque.shape:
            keep = torch.rand(torque.shape, generator=self.generator) < self.hold
            torque = torch.where(keep, self.previous, torque)
        self.previous = torque
        return torque.clamp(-_MAX_TORQUE, _MAX_TORQUE).unsqueeze(-1)


def make_controller(**kwargs: float) -> TensorDictModule:
    """:class:`EnergySwingUp` as a torchrl policy (observation -> action)."""
    return TensorDictModule(EnergySwingUp(**kwargs), ["observation"], ["action"])


def make_ppo_models(env: EnvBase, num_cells: list[int]) -> tuple[ProbabilisticActor, ValueOperator]:
    """A TanhNormal actor within the action bounds and a state-value critic."""
    obs_dim = env.observation_spec["observation"].shape[-1]
    action_dim = env.action_spec.shape[-1]
    actor_net = torch.nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=list(num_cells)),
        NormalParamExtractor(),
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=env.action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
        return_log_prob=True,
    )
    critic = ValueOperator(
        MLP(in_features=obs_dim, out_features=1, num_cells=list(num_cells)), ["observation"]
    )
    return actor, critic


class Discriminator(torch.nn.Module):
    """Raw logits of (observation, action) pairs: positive = expert-like (no sigmoid)."""

    def __init__(self, obs_dim: int, action_dim: int, num_cells: list[int]) -> None:
        super().__init__()
        self.net = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(num_cells))

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], -1))


def make_discriminator(env: EnvBase, num_cells: list[int]) -> TensorDictModule:
    obs_dim = env.observation_spec["observation"].shape[-1]
    action_dim = env.action_spec.shape[-1]
    return TensorDictModule(
        Discriminator(obs_dim, action_dim, num_cells), ["observation", "action"], ["d_logits"]
    )


@torch.no_grad()
def evaluate(
    env: EnvBase, policy: TensorDictModule | None, episodes: int, max_steps: int
) -> list[float]:
    """Env returns of ``episodes`` episodes of ``policy`` (``None``: uniformly random actions);
    a stochastic actor plays its mode."""
    returns = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout: TensorDictBase = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(rollout["next", "reward"].sum()))
    return returns

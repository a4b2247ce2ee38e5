"""``TorcsTorchRLEnv``: :class:`~hybrid_torchrl.envs.torcs.TorcsEnv` as a native torchrl env.

A native ``EnvBase`` rather than ``GymWrapper(TorcsEnv)`` + ``InitTracker`` + an info dict
reader: that stack's per-step Python costs more than the simulator's own step, and this env
leaves it out (``benchmarks/bench_torcs_env.py`` measures both).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from hybrid_torchrl.envs.torcs.env import INFO_KEYS, OBSERVATION_DIM, TorcsEnv


class TorcsTorchRLEnv(EnvBase):
    """The real TORCS as a torchrl env: ``"observation"`` (65 float32), ``"action"``
    (``[steer, throttle]`` in ``[-1, 1]``), ``"reward"`` (metres raced), done flags, ``"is_init"``
    (True on the first step of an episode, as torchrl's ``InitTracker`` writes it) and the
    :data:`~hybrid_torchrl.envs.torcs.INFO_KEYS` as float64 scalars.

    Args:
        device: device of the tensordicts.
        **kwargs: :class:`TorcsEnv` arguments (track, car, obstacles, time limit, ...).

    Examples:
        It races on the real TORCS (``hybrid-torchrl torcs install``); 100 random actions:

        >>> env = TorcsTorchRLEnv(track="g-track-1")
        >>> rollout = env.rollout(100)
        >>> rollout["next", "distance_raced"].shape, rollout["next", "reward"].shape
        (torch.Size([100]), torch.Size([100, 1]))
        >>> env.close()
    """

    def __init__(self, *, device: str | torch.device = "cpu", **kwargs: Any) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        self.torcs = TorcsEnv(**kwargs)
        bool_flag = Categorical(2, shape=(1,), dtype=torch.bool, device=self.device)
        self.observation_spec = Composite(
            observation=Unbounded(
                shape=(OBSERVATION_DIM,), dtype=torch.float32, device=self.device
            ),
            is_init=bool_flag.clone(),
            **{
                key: Unbounded(shape=(), dtype=torch.float64, device=self.device)
                for key in INFO_KEYS
            },
            device=self.device,
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(2,), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=bool_flag.clone(),
            terminated=bool_flag.clone(),
            truncated=bool_flag.clone(),
            device=self.device,
        )

    def _result(
        self,
        obs: np.ndarray,
        info: dict[str, Any],
        *,
        first: bool,
        terminated: bool,
        truncated: bool,
    ) -> dict[str, torch.Tensor]:
        values = torch.tensor([info[key] for key in INFO_KEYS], dtype=torch.float64)
        out = {key: values[i] for i, key in enumerate(INFO_KEYS)}
        out["observation"] = torch.from_numpy(obs)
        out["is_init"] = torch.tensor([first])
        out["terminated"] = torch.tensor([terminated])
        out["truncated"] = torch.tensor([truncated])
        out["done"] = torch.tensor([terminated or truncated])
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        obs, info = self.torcs.reset()
        out = self._result(obs, info, first=True, terminated=False, truncated=False)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().to("cpu").numpy()
        obs, reward, terminated, truncated, info = self.torcs.step(action)
        out = self._result(obs, info, first=False, terminated=terminated, truncated=truncated)
        out["reward"] = torch.tensor([reward], dtype=torch.float32)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> int | None:
        # TORCS's physics has no randomness; the seed places the obstacles of each episode.
        if seed is not None:
            self.torcs.set_placement_seed(seed)
        return seed

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.torcs.close()
        super().close(raise_if_closed=raise_if_closed)


def make_torcs_env(*, device: str | torch.device = "cpu", **kwargs: Any) -> TorcsTorchRLEnv:
    """A torchrl env on the real TORCS: :class:`TorcsTorchRLEnv` (see there for the keys).

    Args:
        device: device of the tensordicts.
        **kwargs: :class:`TorcsEnv` arguments.
    """
    return TorcsTorchRLEnv(device=device, **kwargs)

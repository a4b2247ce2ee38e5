"""What the trainers share besides their loop skeleton (which builds their collectors): the env
factory they take, env checks and transforms, the TD losses' batch tensors and their optimiser,
configs and weights read back from a run folder (the first and last steps of every ``load_*``)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import EnvBase, InitTracker, RewardSum, Transform, TransformedEnv

__all__ = [
    "CONFIG_FILE",
    "EnvFactory",
    "append_transforms",
    "check_continuous_env",
    "config_from_dict",
    "fused_adam",
    "td_tensors",
    "load_trained",
    "read_config",
    "trained_run",
    "with_training_transforms",
    "write_config",
]

EnvFactory = Callable[[int, int, "str | torch.device"], EnvBase]
"""``make_env(num_envs, seed, device) -> EnvBase``: a batched env of ``num_envs`` copies, seeded
with ``seed``, with its tensors on ``device``. For the ``multiprocess`` and ``ray`` collector
backends it must be picklable (a ``functools.partial`` of a module-level function, not a
lambda)."""

CONFIG_FILE = "config.json"
_OBS_KEY = "observation"
_EPISODE_REWARD_KEY = "episode_reward"
_IS_INIT_KEY = "is_init"

Config = TypeVar("Config")
Module = TypeVar("Module", bound=nn.Module)


def config_from_dict(cls: type[Config], values: dict[str, Any]) -> Config:
    """``cls(**values)`` for a config dataclass, refusing keys it does not have.

    Raises:
        ValueError: naming the unknown keys and the known ones.
    """
    known = {field.name for field in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} keys {unknown}; expected some of {sorted(known)}")
    return cls(**values)


def write_config(out_dir: str | Path, config: Any) -> None:
    """Writes the dataclass ``config`` as ``out_dir/config.json``, next to the weights."""
    (Path(out_dir) / CONFIG_FILE).write_text(json.dumps(dataclasses.asdict(config), indent=2))


def read_config(cls: type[Config], out_dir: str | Path) -> Config:
    """The config :func:`write_config` saved in ``out_dir``.

    Raises:
        FileNotFoundError: ``out_dir`` has no ``config.json``.
        ValueError: it holds keys ``cls`` does not have.
    """
    file = Path(out_dir) / CONFIG_FILE
    if not file.is_file():
        raise FileNotFoundError(f"no {CONFIG_FILE} in {out_dir}; pass the training config")
    return config_from_dict(cls, json.loads(file.read_text()))


def trained_run(
    out_dir: str | Path,
    file_name: str,
    cls: type[Config],
    config: Config | None,
    *,
    trainer: str,
) -> tuple[Path, Config]:
    """The weights file ``trainer`` saved as ``out_dir/file_name`` and the config it trained
    with: ``config``, or when ``None`` the one :func:`write_config` saved beside the weights.

    A ``load_*`` builds its untrained network from the config between this and
    :func:`load_trained`.

    Raises:
        FileNotFoundError: the weights are missing (naming ``trainer``, the function that writes
            them), or ``config`` is ``None`` and ``config.json`` is missing.
        ValueError: ``config.json`` holds keys ``cls`` does not have.
    """
    file = Path(out_dir) / file_name
    if not file.is_file():
        raise FileNotFoundError(f"no trained weights at {file} (run {trainer} first)")
    if config is None:
        config = read_config(cls, out_dir)
    return file, config


def load_trained(module: Module, file: Path, device: str | torch.device, *, fits: str) -> Module:
    """The freshly built ``module`` on ``device`` with the state dict saved at ``file``, in eval
    mode.

    Raises:
        ValueError: the weights do not fit ``module``, naming ``fits``, what the env offers.
    """
    module = module.to(device)
    state = torch.load(file, map_location=device, weights_only=True)
    try:
        module.load_state_dict(state)
    except RuntimeError as error:
        raise ValueError(f"the weights in {file} do not fit {fits}: {error}") from error
    return module.eval()


def check_continuous_env(env: EnvBase) -> tuple[int, int]:
    """Checks that ``env`` has a flat float observation and an action in ``[-1, 1]^d``.

    Returns:
        ``(obs_dim, action_dim)``.

    Raises:
        ValueError: naming the spec that does not fit.
    """
    obs_spec = env.observation_spec.get(_OBS_KEY, None)
    if obs_spec is None:
        raise ValueError(
            f"the env has no {_OBS_KEY!r} observation; it has "
            f"{sorted(map(str, env.observation_spec.keys(True, True)))}"
        )
    obs_shape = obs_spec.shape[env.batch_dims :]
    if len(obs_shape) != 1 or not obs_spec.dtype.is_floating_point:
        raise ValueError(
            f"the env's {_OBS_KEY!r} must be a flat float vector, got shape {tuple(obs_shape)} "
            f"and dtype {obs_spec.dtype} (add DoubleToFloat / FlattenObservation transforms)"
        )
    action_spec = env.action_spec_unbatched
    action_shape = action_spec.shape
    low = getattr(getattr(action_spec, "space", None), "low", None)
    high = getattr(getattr(action_spec, "space", None), "high", None)
    if (
        len(action_shape) != 1
        or not action_spec.dtype.is_floating_point
        or low is None
        or not torch.allclose(low.float().cpu(), torch.full_like(low.float().cpu(), -1.0))
        or not torch.allclose(high.float().cpu(), torch.full_like(high.float().cpu(), 1.0))
    ):
        raise ValueError(
            "the env's action must be a float vector bounded to [-1, 1]^d, got "
            f"{type(action_spec).__name__} of shape {tuple(action_shape)}, dtype "
            f"{action_spec.dtype}, low={None if low is None else low.tolist()}, "
            f"high={None if high is None else high.tolist()} "
            "(rescale it with torchrl.envs.transforms.ActionScaling)"
        )
    return int(obs_shape[0]), int(action_shape[0])


def append_transforms(env: EnvBase, *transforms: Transform) -> EnvBase:
    """``env`` with ``transforms`` appended: to its own chain when it is a ``TransformedEnv``
    (torchrl warns about a TransformedEnv nested in another and unwraps it the same way)."""
    for transform in transforms:
        env = (
            env.append_transform(transform)
            if isinstance(env, TransformedEnv)
            else TransformedEnv(env, transform)
        )
    return env


def with_training_transforms(env: EnvBase, *, init_tracker: bool) -> EnvBase:
    """Adds RewardSum (and InitTracker) unless the env already writes their keys."""
    keys = env.observation_spec.keys(True, True)
    needed: list[Transform] = []
    if _EPISODE_REWARD_KEY not in keys:
        # Sums the env's own reward: any learned reward is written later, into collected batches.
        needed.append(RewardSum())
    if init_tracker and _IS_INIT_KEY not in keys:
        needed.append(InitTracker())
    return append_transforms(env, *needed)


def td_tensors(batch: TensorDictBase, obs_key: str, gamma: float) -> tuple[torch.Tensor, ...]:
    """What a one-step or n-step TD loss reads from a replay batch, as plain tensors:
    ``(obs, action, next_obs, reward, bootstrap)`` with the reward's trailing 1 squeezed and
    ``bootstrap = gamma ** k * (1 - terminated)``, ``k`` the batch's ``steps_to_next_obs``
    (written by torchrl's ``MultiStepTransform``) or 1. Leading dims are kept: index them to
    split a ``[batches, batch_size]`` draw."""
    reward = batch.get(("next", "reward"))
    steps = batch.get("steps_to_next_obs", None)
    discount = (
        torch.full_like(reward, gamma)
        if steps is None
        else gamma ** steps.to(reward.dtype).view_as(reward)
    )
    not_terminated = (~batch.get(("next", "terminated"))).to(reward.dtype)
    return (
        batch.get(obs_key),
        batch.get("action"),
        batch.get(("next", obs_key)),
        reward.squeeze(-1),
        (discount * not_terminated).squeeze(-1),
    )


def fused_adam(params: Any, lr: float) -> torch.optim.Adam:
    """torch's fused Adam: one kernel per step over every parameter tensor.

    On the CPU torch defaults to its single-tensor loop, a dozen small ops per parameter tensor
    at every step; on small networks (GAIL's, the compact-state DQN teacher's) that per-op cost
    is most of the step (the foreach path, one op over all tensors, takes about half as long, the
    fused kernel about a sixth, on GAIL's).
    The fused kernel computes Adam's update in another order of operations, so its weights
    differ from the single-tensor path's by float rounding (a test bounds it) and a seeded run
    follows another trajectory than with torch's default.
    """
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except RuntimeError:  # a device torch has no fused Adam kernel for
        return torch.optim.Adam(params, lr=lr, foreach=True)

"""The Apple game as a native, batched torchrl environment.

``AppleGameEnv`` steps any number of games at once as tensors (no Python loop over the batch),
on CPU or CUDA, using the pure dynamics of :mod:`hybrid_torchrl.envs.apple.game`.

The end of an episode (15 s of game time) is reported as ``terminated``, not ``truncated``: it is
a rule of the game, and the time left is part of the game's state (feature 6 of ``"state"``, and
the time bar drawn in the frames), so a value function should not bootstrap past it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import CatFrames, EnvBase, RewardSum, StepCounter, TransformedEnv

from hybrid_torchrl.envs.apple.game import (
    NUM_ACTIONS,
    STATE_DIM,
    AppleGameConfig,
    GameState,
    check_frame_size,
    encode_state,
    render_gray,
    reset_games,
    step_games,
)

OBS_TYPES = ("pixels", "state")


class AppleGameEnv(EnvBase):
    """A batch of Apple games (Dossa et al., section IV-A) as a torchrl ``EnvBase``.

    Keys (``*B`` is ``batch_size``):

    - ``"observation"``: uint8 ``[*B, 1, S, S]`` grayscale frame when ``obs_type="pixels"``
      (see :func:`~hybrid_torchrl.envs.apple.game.render_gray`), float32 ``[*B, 7]`` the compact
      state when ``obs_type="state"``.
    - ``"state"``: float32 ``[*B, 7]`` compact state, always present (layout in
      :mod:`hybrid_torchrl.envs.apple.game`).
    - ``"score"``: int64 ``[*B, 1]`` apples taken so far in the episode.
    - ``"action"``: int64 ``[*B]``, ``Categorical(9)`` in the order of
      :data:`~hybrid_torchrl.envs.apple.game.ACTIONS`.
    - ``("next", "reward")``: float32 ``[*B, 1]``, 1.0 per apple taken.
    - ``"done"``, ``"terminated"``, ``"truncated"``: bool ``[*B, 1]``; the time limit sets
      ``terminated`` (and ``done``), ``truncated`` stays False.

    Partial resets through a ``"_reset"`` mask restart only the selected games. Randomness comes
    from a ``torch.Generator`` owned by the env on its device: the same seed and actions give the
    same trajectory.

    Args:
        batch_size: shape of the batch of games, e.g. ``(4096,)`` or ``()`` for a single game.
        obs_type: ``"pixels"`` or ``"state"``: what ``"observation"`` holds.
        frame_size: side of the square frame in pixels (pixels only).
        config: game rules.
        device: where every tensor lives.
        seed: seed of the env's generator (None: a non-deterministic seed).

    Examples:
        >>> env = AppleGameEnv((8,), obs_type="state", seed=0)
        >>> rollout = env.rollout(150)
        >>> rollout["next", "reward"].shape
        torch.Size([8, 150, 1])
    """

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (),
        *,
        obs_type: str = "pixels",
        frame_size: int = 84,
        config: AppleGameConfig | None = None,
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ) -> None:
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}")
        config = AppleGameConfig() if config is None else config
        if not isinstance(config, AppleGameConfig):
            raise ValueError(f"config must be an AppleGameConfig, got {type(config).__name__}")
        if obs_type == "pixels":
            check_frame_size(frame_size, config)
        try:
            batch_size = torch.Size(batch_size)
        except TypeError as error:
            raise ValueError(f"batch_size must be a tuple of ints, got {batch_size!r}") from error
        if any(dim < 1 for dim in batch_size):
            raise ValueError(f"batch_size dimensions must be >= 1, got {tuple(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.obs_type = obs_type
        self.frame_size = frame_size
        self.config = config
        self.num_games = batch_size.numel()
        self._rng = torch.Generator(device=self.device)
        self._game: GameState | None = None
        self._make_specs()
        self._set_seed(seed)

    def _make_specs(self) -> None:
        shape = self.batch_size
        device = self.device
        state_spec = Bounded(
            low=0.0, high=1.0, shape=(*shape, STATE_DIM), dtype=torch.float32, device=device
        )
        if self.obs_type == "pixels":
            size = self.frame_size
            observation_spec = Bounded(
                low=0, high=255, shape=(*shape, 1, size, size), dtype=torch.uint8, device=device
            )
        else:
            observation_spec = state_spec.clone()
        self.observation_spec = Composite(
            observation=observation_spec,
            state=state_spec,
            score=Unbounded(shape=(*shape, 1), dtype=torch.int64, device=device),
            shape=shape,
            device=device,
        )
        self.action_spec = Categorical(NUM_ACTIONS, shape=shape, dtype=torch.int64, device=device)
        self.reward_spec = Unbounded(shape=(*shape, 1), dtype=torch.float32, device=device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device),
            terminated=Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device),
            truncated=Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device),
            shape=shape,
            device=device,
        )

    @property
    def game_state(self) -> GameState | None:
        """The current games, flattened to ``[numel(batch_size)]`` (None before the first reset)."""
        return self._game

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._rng.seed()
        else:
            self._rng.manual_seed(int(seed))

    def _noise(self, *shape: int) -> torch.Tensor:
        return torch.rand(shape, generator=self._rng, device=self.device, dtype=torch.float64)

    def _observe(self, game: GameState) -> TensorDict:
        shape = self.batch_size
        state = encode_state(game, self.config)
        if self.obs_type == "pixels":
            observation = render_gray(game, self.config, self.frame_size)
            observation = observation.reshape(*shape, *observation.shape[1:])
        else:
            observation = state.reshape(*shape, STATE_DIM).clone()
        return TensorDict(
            {
                "observation": observation,
                "state": state.reshape(*shape, STATE_DIM),
                "score": game.score.reshape(*shape, 1),
            },
            batch_size=shape,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_games).to(self.device, torch.bool)
        if self._game is None:
            mask = None
        # Noise for every game, so the random stream does not depend on which games reset.
        self._game = reset_games(self._game, self.config, self._noise(self.num_games, 2), mask)
        out = self._observe(self._game)
        done = (self._game.t >= self.config.episode_steps).reshape(*self.batch_size, 1)
        out.set("done", done.clone())
        out.set("terminated", done.clone())
        out.set("truncated", torch.zeros_like(done))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._game is None:
            raise RuntimeError("AppleGameEnv.step called before reset")
        action = tensordict.get("action").reshape(self.num_games).to(self.device)
        self._game, reward, terminated = step_games(
            self._game, action, self.config, self._noise(self.num_games)
        )
        out = self._observe(self._game)
        terminated = terminated.reshape(*self.batch_size, 1)
        out.set("reward", reward.reshape(*self.batch_size, 1))
        out.set("done", terminated.clone())
        out.set("terminated", terminated)
        out.set("truncated", torch.zeros_like(terminated))
        return out


FRAME_PADDINGS = ("same", "zeros")
"""How :func:`make_apple_env` fills a frame stack at an episode's start."""


def make_apple_env(
    num_envs: int = 1,
    *,
    obs_type: str = "pixels",
    frame_stack: int = 4,
    frame_size: int = 84,
    config: AppleGameConfig | None = None,
    device: torch.device | str = "cpu",
    seed: int | None = None,
    step_counter: bool = True,
    frame_padding: str = "same",
) -> TransformedEnv:
    """A batch of Apple games with the paper's preprocessing, as a ``TransformedEnv``.

    Transforms: ``CatFrames(N=frame_stack, dim=-3)`` on ``"observation"`` for pixels (Table I's
    history length 4, giving uint8 ``[num_envs, 4, S, S]``), ``RewardSum()`` (writes
    ``"episode_reward"``) and, when ``step_counter``, ``StepCounter()`` (``"step_count"``).
    Frames are drawn at ``frame_size`` directly, so no resize transform is needed.

    Args:
        num_envs: number of games stepped together; the batch size is ``(num_envs,)``.
        obs_type: ``"pixels"`` or ``"state"``.
        frame_stack: frames stacked for pixels (1: no stacking); ignored for ``"state"``.
        frame_size: side of the frames in pixels.
        config: game rules (default :class:`AppleGameConfig()`).
        device: device of every tensor.
        seed: seed of the env's generator.
        step_counter: append a ``StepCounter`` transform.
        frame_padding: what fills the stack's older frames at an episode's start: copies of
            the first frame (``"same"``, torchrl's default) or blank frames (``"zeros"``). With
            ``"same"`` the first steps look like a player standing still under an apple; with
            ``"zeros"`` they look like a new episode (no real frame is blank: walls are drawn).

    Returns:
        The transformed env.
    """
    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    if not isinstance(frame_stack, int) or isinstance(frame_stack, bool) or frame_stack < 1:
        raise ValueError(f"frame_stack must be an int >= 1, got {frame_stack!r}")
    if frame_padding not in FRAME_PADDINGS:
        raise ValueError(f"frame_padding must be one of {FRAME_PADDINGS}, got {frame_padding!r}")
    base = AppleGameEnv(
        (num_envs,),
        obs_type=obs_type,
        frame_size=frame_size,
        config=config,
        device=device,
        seed=seed,
    )
    env = TransformedEnv(base)
    if obs_type == "pixels" and frame_stack > 1:
        padding = {"padding": "constant", "padding_value": 0} if frame_padding == "zeros" else {}
        env.append_transform(CatFrames(N=frame_stack, dim=-3, in_keys=["observation"], **padding))
    env.append_transform(RewardSum())
    if step_counter:
        env.append_transform(StepCounter())
    return env

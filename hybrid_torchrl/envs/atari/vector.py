"""One batched torchrl env around ale-py's C++ ``AtariVectorEnv``.

ale-py's vector interface steps every game in C++ threads and does the DQN preprocessing there
(frame skip, max-pool over the last two frames, grayscale, 84x84 area resize, frame stack,
no-op starts). Wrapping it as a single :class:`~torchrl.envs.EnvBase` with ``batch_size=[N]``
keeps Python out of the per-game work: one ``send``/``recv`` pair per batched step.

Reset semantics follow torchrl, not gymnasium's autoreset: the C++ side runs in ``NextStep``
mode, but torchrl's collectors reset every finished game through ``"_reset"`` before stepping
it again, and :meth:`AtariVectorEnvWrapper._reset` does that reset explicitly in C++. So
``("next", "observation")`` of a final step is the real last frame of the episode and the root
``"observation"`` after the reset is the first frame of the new one. A game stepped while done,
without that reset, is restarted by the C++ side instead (that step's action is ignored and its
reward is 0), as gymnasium's ``NextStep`` autoreset does.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from hybrid_torchrl.envs.atari.constants import (
    DEFAULT_MAX_EPISODE_STEPS,
    FRAME_SIZE,
    check_preprocessing_arguments,
)


class _GamesState:
    """What the wrapper remembers between calls about its games."""

    def __init__(self, num_envs: int) -> None:
        self.started = False
        # Set by seeding, which already restarted every game: the next reset only reads them.
        self.fresh = False
        # Games whose last step lost a life but not the game: a torchrl reset continues them.
        self.life_lost_only = np.zeros(num_envs, dtype=bool)
        self.last_obs: torch.Tensor | None = None


class AtariVectorEnvWrapper(EnvBase):
    """A batch of Atari games stepped by ale-py's C++ vector interface.

    Observations are ``uint8`` stacks ``[N, frame_stack, 84, 84]`` (oldest frame first; right
    after a reset the older slots are zeros), rewards are real, unclipped game scores as
    ``float32`` ``[N, 1]``, and ``done = terminated | truncated``.

    Args:
        game: ale-py ROM name in snake case, e.g. ``"gopher"``.
        num_envs: number of games in the batch (the env's ``batch_size`` is ``[num_envs]``).

    Keyword Args:
        device: where the output tensors live. The emulators always run on the CPU.
        noop_max: an episode starts after a uniform number of no-op frames in
            ``[0, noop_max - 1]`` (ale-py's convention).
        frame_skip: emulator frames per agent step; the action is repeated and the rewards summed.
        frame_stack: number of stacked 84x84 frames in an observation.
        terminal_on_life_loss: if ``True``, losing a life (a carrot in Gopher) sets ``terminated``;
            the game then goes on from where it was when torchrl resets that env, as in
            DeepMind's ``EpisodicLifeEnv``. A real reset happens only on game over.
        sticky_actions: probability that the emulator repeats the previous action in a frame.
        full_action_space: use all 18 Atari actions instead of the game's minimal set.
        max_episode_steps: an episode is truncated after this many agent steps.
        num_threads: C++ worker threads; ``0`` lets ale-py use one per core.
        thread_affinity_offset: ``-1`` (default) leaves the C++ worker threads to the OS
            scheduler; ``k >= 0`` pins worker ``i`` to core ``k + i`` (ale-py's option). With
            Python work between steps, as a collector and a policy do, an unpinned worker can
            wake on a busy core: on a 2-core machine pinning cut a step followed by the compact
            state's computation from 7.0 to 6.0 ms, while back-to-back steps did not change
            (``benchmarks/bench_gopher_env.py`` times both). Pin only where one process owns the
            cores: every pinned env of every process shares cores ``k, k + 1, ...``.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = AtariVectorEnvWrapper("gopher", 2)
        >>> _ = env.set_seed(0)
        >>> check_env_specs(env)
        >>> env.rollout(3)["next", "observation"].shape
        torch.Size([2, 3, 4, 84, 84])
    """

    # The C++ side already repeats each action ``frame_skip`` times. Without this flag torchrl
    # 0.15 sees the ``frame_skip`` attribute and wraps the env in a second FrameSkipTransform.
    _has_frame_skip = True

    def __init__(
        self,
        game: str,
        num_envs: int,
        *,
        device: torch.device | str = "cpu",
        noop_max: int = 30,
        frame_skip: int = 4,
        frame_stack: int = 4,
        terminal_on_life_loss: bool = False,
        sticky_actions: float = 0.0,
        full_action_space: bool = False,
        max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
        num_threads: int = 0,
        thread_affinity_offset: int = -1,
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if not isinstance(num_threads, int) or num_threads < 0:
            raise ValueError(f"num_threads must be an int >= 0, got {num_threads!r}")
        if (
            isinstance(thread_affinity_offset, bool)
            or not isinstance(thread_affinity_offset, int)
            or thread_affinity_offset < -1
        ):
            raise ValueError(
                "thread_affinity_offset must be -1 (no pinning) or a core index >= 0, got "
                f"{thread_affinity_offset!r}"
            )
        check_preprocessing_arguments(
            noop_max=noop_max,
            frame_skip=frame_skip,
            frame_stack=frame_stack,
            sticky_actions=sticky_actions,
            max_episode_steps=max_episode_steps,
        )
        # Lazy: ale-py is the optional `atari` extra; the rest of the package imports without it.
        from ale_py.vector_env import AtariVectorEnv

        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.game = game
        self.num_envs = num_envs
        self.frame_stack = frame_stack
        self.frame_skip = frame_skip
        self.terminal_on_life_loss = terminal_on_life_loss
        self._vector = AtariVectorEnv(
            game,
            num_envs,
            num_threads=num_threads,
            thread_affinity_offset=thread_affinity_offset,
            max_num_frames_per_episode=max_episode_steps * frame_skip,
            repeat_action_probability=sticky_actions,
            full_action_space=full_action_space,
            autoreset_mode="NextStep",
            img_height=FRAME_SIZE,
            img_width=FRAME_SIZE,
            grayscale=True,
            stack_num=frame_stack,
            frameskip=frame_skip,
            maxpool=True,
            noop_max=noop_max,
            episodic_life=False,
            life_loss_info=terminal_on_life_loss,
            # Scores stay real game scores; any clipping belongs to the loss.
            reward_clipping=False,
            # Gopher starts without FIRE; pressing it would change the first frames.
            use_fire_reset=False,
        )
        # The raw interface skips the Python-side assertions of ``AtariVectorEnv.step``.
        self._ale = self._vector.ale
        self.num_actions = int(self._vector.single_action_space.n)
        self._paddle_strength = np.ones(num_envs, dtype=np.float32)
        self._cpu = self.device is None or torch.device(self.device).type == "cpu"
        # Mutable per-step state lives in a plain object: attribute writes on an EnvBase go
        # through nn.Module.__setattr__, which costs microseconds on every step.
        self._games = _GamesState(num_envs)
        self._make_specs()

    def _make_specs(self) -> None:
        batch = self.batch_size
        obs_shape = (*batch, self.frame_stack, FRAME_SIZE, FRAME_SIZE)
        self.observation_spec = Composite(
            observation=Bounded(0, 255, shape=obs_shape, dtype=torch.uint8, device=self.device),
            shape=batch,
        )
        self.action_spec = Categorical(
            self.num_actions, shape=batch, dtype=torch.int64, device=self.device
        )
        self.reward_spec = Unbounded(shape=(*batch, 1), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=self.device),
            terminated=Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=self.device),
            truncated=Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=self.device),
            shape=batch,
        )

    def _to_device(self, tensor: torch.Tensor) -> torch.Tensor:
        if self._cpu:
            return tensor
        return tensor.to(self.device, non_blocking=True)

    def _set_seed(self, seed: int | None) -> None:
        # Seeding reloads every ROM with seeds seed, seed + 1, ...; the games are then fresh,
        # and the next full reset only reads their first observations.
        seeds = None if seed is None else np.arange(seed, seed + self.num_envs, dtype=np.int64)
        self._full_reset(seeds)
        self._games.fresh = True

    def _full_reset(self, seeds: np.ndarray | None) -> None:
        if seeds is None:
            seeds = np.full(self.num_envs, -1, dtype=np.int64)
        obs, _ = self._ale.reset(np.arange(self.num_envs, dtype=np.int64), seeds)
        self._games.last_obs = torch.from_numpy(obs)
        self._games.life_lost_only[:] = False
        self._games.started = True

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            mask = np.ones(self.num_envs, dtype=bool)
            # A reset without a mask starts every game afresh, lives lost or not.
            self._games.life_lost_only[:] = False
        else:
            mask = reset.reshape(self.num_envs).cpu().numpy()
        if not self._games.started:
            self._full_reset(None)
        elif not self._games.fresh:
            # Games that only lost a life go on: DeepMind's EpisodicLifeEnv convention.
            restart = mask & ~self._games.life_lost_only
            if restart.all():
                self._full_reset(None)
            elif restart.any():
                indices = np.flatnonzero(restart).astype(np.int64)
                obs, _ = self._ale.reset(indices, np.full(len(indices), -1, dtype=np.int64))
                self._games.last_obs = torch.from_numpy(obs)
        self._games.life_lost_only[mask] = False
        self._games.fresh = False
        zeros = torch.zeros((self.num_envs, 1), dtype=torch.bool)
        return TensorDict(
            {
                "observation": self._to_device(self._games.last_obs),
                "done": self._to_device(zeros),
                "terminated": self._to_device(zeros.clone()),
                "truncated": self._to_device(zeros.clone()),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if not self._cpu:
            action = action.cpu()
        actions = action.numpy().reshape(-1)
        # ale-py's C++ side deadlocks on an out-of-range action instead of raising.
        if (
            actions.shape[0] != self.num_envs
            or actions.dtype.kind not in "iu"
            or actions.min() < 0
            or actions.max() >= self.num_actions
        ):
            raise ValueError(
                f"action must hold {self.num_envs} integer ids in [0, {self.num_actions}), "
                f"got {action.dtype} {tuple(action.shape)} values {actions.tolist()}"
            )
        self._ale.send(actions, self._paddle_strength)
        obs, reward, terminated, truncated, info = self._ale.recv()
        if self.terminal_on_life_loss:
            # With life_loss_info the C++ side reports a lost life as terminated; only a
            # game with lives left continues after torchrl's reset.
            np.logical_and(terminated, info["lives"] > 0, out=self._games.life_lost_only)
        obs_t = torch.from_numpy(obs)
        self._games.last_obs = obs_t
        # Shapes and dtypes are fixed by the specs, so the small conversions stay in numpy and
        # the output skips TensorDict's validation, as torchrl's own GymLikeEnv._step does: the
        # C++ batched step is short enough that every few microseconds of Python show.
        terminated = terminated.reshape(self.num_envs, 1)
        truncated = truncated.reshape(self.num_envs, 1)
        out = {
            "observation": obs_t,
            "reward": torch.from_numpy(reward.astype(np.float32).reshape(self.num_envs, 1)),
            "done": torch.from_numpy(terminated | truncated),
            "terminated": torch.from_numpy(terminated),
            "truncated": torch.from_numpy(truncated),
        }
        if not self._cpu:
            out = {key: self._to_device(value) for key, value in out.items()}
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # EnvBase reshapes rewards and fills in missing done keys here; ``_step`` already
        # returns every key in its spec's shape and dtype (check_env_specs in the tests), so
        # the per-step pass over the specs is skipped.
        return next_tensordict

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._vector = None
        self._ale = None
        super().close(raise_if_closed=raise_if_closed)

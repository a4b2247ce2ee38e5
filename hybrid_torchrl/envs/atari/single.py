"""One Atari game as a torchrl env, with the DQN preprocessing done in torch.

This mirrors, step for step, what ale-py's C++ vector env does for each of its games (see
:mod:`hybrid_torchrl.envs.atari.vector`), so that data recorded here (keyboard play, human-proxy
rollouts) looks exactly like what an agent trained on the batched path sees.

Why not ``GymEnv("ALE/Gopher-v5")`` plus transforms: max-pooling needs the last *two* frames of
each skipped step, which both ALE's native frame skip and torchrl's ``frame_skip`` drop;
gymnasium's ``AtariPreprocessing`` needs OpenCV and torchrl's ``Resize`` needs torchvision (which
does not import here); and torchrl resets the base env before any transform runs, so a game
cannot go on after a lost life. Owning the emulator (``ale_py.ALEInterface``) solves all three
and also gives the keyboard player the colour screen and the human proxy the RAM.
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
    RAW_HEIGHT,
    RAW_WIDTH,
    check_preprocessing_arguments,
)


def area_resize_weights(source: int, target: int) -> torch.Tensor:
    """Returns the ``[target, source]`` matrix of OpenCV's ``INTER_AREA`` downscaling.

    Each output pixel averages the input pixels its footprint covers, partially covered ones
    weighted by the covered fraction, so that ``W @ x`` resizes a column vector ``x``. ale-py's
    C++ preprocessing calls ``cv::resize(..., INTER_AREA)``; applying these weights along both
    axes reproduces it without OpenCV.

    Args:
        source: input length in pixels.
        target: output length in pixels, at most ``source``.

    Returns:
        A float64 tensor whose rows sum to 1.
    """
    if not 1 <= target <= source:
        raise ValueError(f"area resize needs 1 <= target <= source, got {target=} {source=}")
    scale = source / target
    weights = torch.zeros(target, source, dtype=torch.float64)
    for out in range(target):
        start, stop = out * scale, (out + 1) * scale
        cell = min(scale, source - start)
        first, last = int(np.ceil(start)), int(np.floor(stop))
        last = min(last, source - 1)
        first = min(first, last)
        # OpenCV ignores slivers under 1e-3 of a pixel at both ends.
        if first - start > 1e-3:
            weights[out, first - 1] = (first - start) / cell
        weights[out, first:last] = 1.0 / cell
        if stop - last > 1e-3:
            weights[out, last] = min(min(stop - last, 1.0), cell) / cell
    return weights


def _taps(weights: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Splits a resize matrix into per-output source indices and weights, ascending."""
    width = int((weights > 0).sum(dim=1).max())
    index = np.zeros((weights.shape[0], width), dtype=np.int64)
    value = np.zeros((weights.shape[0], width), dtype=np.float32)
    for out, row in enumerate(weights):
        nonzero = torch.nonzero(row).flatten()
        index[out, : len(nonzero)] = nonzero.numpy()
        value[out, : len(nonzero)] = row[nonzero].numpy()
    return index, value


class AreaResize:
    """Resizes ``uint8`` grayscale frames ``[H, W]`` to ``[h, w]`` like ``cv2.INTER_AREA``.

    Works on the few source pixels each output pixel covers (at most 3 columns and 4 rows for
    210x160 -> 84x84), summed in float32 in OpenCV's order (columns first, then rows, ascending),
    so the result matches ale-py's frames except for rare one-level rounding differences. A dense
    matmul would be simpler but hands tiny products to multithreaded BLAS, which on a busy
    machine costs milliseconds per frame.

    Args:
        source: input ``(height, width)``.
        target: output ``(height, width)``.
    """

    def __init__(self, source: tuple[int, int], target: tuple[int, int]) -> None:
        self.source = tuple(source)
        self.target = tuple(target)
        self._row_index, self._row_weight = _taps(area_resize_weights(source[0], target[0]))
        self._col_index, self._col_weight = _taps(area_resize_weights(source[1], target[1]))

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        if frame.shape != self.source:
            raise ValueError(f"expected a frame of shape {self.source}, got {frame.shape}")
        pixels = frame.astype(np.float32)
        # Columns: [H, w, taps] products, accumulated tap by tap.
        products = pixels[:, self._col_index] * self._col_weight
        columns = products[..., 0].copy()
        for tap in range(1, products.shape[-1]):
            columns += products[..., tap]
        # Rows: [h, taps, w] products, accumulated the same way.
        products = columns[self._row_index] * self._row_weight[..., None]
        rows = products[:, 0].copy()
        for tap in range(1, products.shape[1]):
            rows += products[:, tap]
        # OpenCV saturates with round-half-to-even, as np.rint does.
        return np.clip(np.rint(rows), 0, 255).astype(np.uint8)


class AtariSingleEnv(EnvBase):
    """One Atari game with DQN preprocessing, ``batch_size=[]``.

    Same observation, reward and done conventions as
    :class:`~hybrid_torchrl.envs.atari.vector.AtariVectorEnvWrapper`: ``uint8``
    ``[frame_stack, 84, 84]`` stacks (oldest first, zeros before the first frame), real game
    scores as ``float32`` ``[1]``, and a lost life continuing the game when
    ``terminal_on_life_loss`` is set.

    Args:
        game: ale-py ROM name in snake case, e.g. ``"gopher"``.

    Keyword Args:
        device: where the output tensors live.
        noop_max: an episode starts after a uniform number of no-op frames in
            ``[0, noop_max - 1]``, as in ale-py's vector env.
        frame_skip: emulator frames per agent step.
        frame_stack: stacked frames per observation.
        terminal_on_life_loss: report a lost life as ``terminated`` (the game goes on).
        sticky_actions: probability that the emulator repeats the previous action in a frame.
        full_action_space: use all 18 Atari actions instead of the game's minimal set.
        max_episode_steps: an episode is truncated after this many agent steps.
        seed: seeds the emulator and the no-op draws now, sparing the second ROM load that a
            later ``set_seed`` costs; ``None`` draws a seed.

    Attributes:
        ale: the ``ale_py.ALEInterface``; read its screen (``getScreenRGB``) or RAM (``getRAM``)
            but step it only through the env.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = AtariSingleEnv("gopher")
        >>> _ = env.set_seed(0)
        >>> check_env_specs(env)
    """

    # Frame skipping happens in ``_step``; without this flag torchrl 0.15 would see the
    # ``frame_skip`` attribute and add a second FrameSkipTransform.
    _has_frame_skip = True

    def __init__(
        self,
        game: str,
        *,
        device: torch.device | str = "cpu",
        noop_max: int = 30,
        frame_skip: int = 4,
        frame_stack: int = 4,
        terminal_on_life_loss: bool = False,
        sticky_actions: float = 0.0,
        full_action_space: bool = False,
        max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
        seed: int | None = None,
    ) -> None:
        check_preprocessing_arguments(
            noop_max=noop_max,
            frame_skip=frame_skip,
            frame_stack=frame_stack,
            sticky_actions=sticky_actions,
            max_episode_steps=max_episode_steps,
        )
        # Lazy: ale-py is the optional `atari` extra; the rest of the package imports without it.
        import ale_py

        rom_path = ale_py.roms.get_rom_path(game)
        if rom_path is None:
            raise ValueError(
                f"unknown ale-py ROM {game!r}; expected a snake_case name like 'gopher'"
            )
        super().__init__(device=device, batch_size=torch.Size([]))
        self.game = game
        self.noop_max = noop_max
        self.frame_skip = frame_skip
        self.frame_stack = frame_stack
        self.terminal_on_life_loss = terminal_on_life_loss
        self.max_episode_frames = max_episode_steps * frame_skip
        self._rom_path = str(rom_path)
        self.ale = ale_py.ALEInterface()
        self.ale.setLoggerMode(ale_py.LoggerMode.Error)
        self.ale.setFloat("repeat_action_probability", float(sticky_actions))
        self._load(seed)
        self.action_set = (
            self.ale.getLegalActionSet() if full_action_space else self.ale.getMinimalActionSet()
        )
        self._noop = ale_py.Action.NOOP
        self._resize = AreaResize((RAW_HEIGHT, RAW_WIDTH), (FRAME_SIZE, FRAME_SIZE))
        self._raw = [np.zeros((RAW_HEIGHT, RAW_WIDTH), dtype=np.uint8) for _ in range(2)]
        self._stack = torch.zeros((frame_stack, FRAME_SIZE, FRAME_SIZE), dtype=torch.uint8)
        self._elapsed_frames = 0
        self._lives = 0
        self._life_lost_only = False
        self._pending_seed: int | None = None
        self._make_specs()

    def _make_specs(self) -> None:
        shape = (self.frame_stack, FRAME_SIZE, FRAME_SIZE)
        self.observation_spec = Composite(
            observation=Bounded(0, 255, shape=shape, dtype=torch.uint8, device=self.device)
        )
        self.action_spec = Categorical(
            len(self.action_set), shape=(), dtype=torch.int64, device=self.device
        )
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool, device=self.device),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool, device=self.device),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool, device=self.device),
        )

    def _load(self, seed: int | None) -> None:
        # Same seeding as ale-py's C++ env: the seed goes to the emulator before the ROM loads
        # and also drives the number of no-ops.
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0] & 0x7FFFFFFF)
        self.ale.setInt("random_seed", seed)
        self.ale.loadROM(self._rom_path)
        self._rng = np.random.default_rng(seed)

    def _set_seed(self, seed: int | None) -> None:
        self._pending_seed = seed

    def _grab(self, slot: int) -> None:
        self.ale.getScreenGrayscale(self._raw[slot])

    def _push_frame(self) -> torch.Tensor:
        # In place, as ale-py does: a step cut short by game over reuses these buffers.
        np.maximum(self._raw[0], self._raw[1], out=self._raw[0])
        frame = torch.from_numpy(self._resize(self._raw[0]))
        # A new tensor every step: earlier observations may be stored by a collector.
        self._stack = torch.cat([self._stack[1:], frame.unsqueeze(0)])
        return self._stack

    def _output(self, tensors: dict[str, torch.Tensor]) -> TensorDict:
        return TensorDict(tensors, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        requested = tensordict is not None and "_reset" in tensordict.keys()
        if self._life_lost_only and requested and self._pending_seed is None:
            # A lost life ended the torchrl episode but not the game: carry on from here.
            stack = self._stack
        else:
            if self._pending_seed is not None:
                self._load(self._pending_seed)
                self._pending_seed = None
            self.ale.reset_game()
            noops = int(self._rng.integers(0, self.noop_max)) if self.noop_max > 0 else 0
            for _ in range(noops):
                self.ale.act(self._noop)
                if self.ale.game_over():
                    self.ale.reset_game()
            self._stack = torch.zeros_like(self._stack)
            self._grab(0)
            self._raw[1].fill(0)
            stack = self._push_frame()
            self._elapsed_frames = 0
        self._lives = self.ale.lives()
        self._life_lost_only = False
        false = torch.zeros(1, dtype=torch.bool)
        return self._output(
            {
                "observation": stack,
                "done": false,
                "terminated": false.clone(),
                "truncated": false.clone(),
            }
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action_id = int(tensordict.get("action"))
        if not 0 <= action_id < len(self.action_set):
            raise ValueError(f"action must be in [0, {len(self.action_set)}), got {action_id}")
        action = self.action_set[action_id]
        reward = 0
        game_over = life_lost = False
        # Same loop as ale-py's PreprocessedEnv::step, so both backends agree frame for frame.
        for frames_left in range(self.frame_skip, 0, -1):
            reward += self.ale.act(action)
            self._elapsed_frames += 1
            game_over = self.ale.game_over()
            lives = self.ale.lives()
            life_lost = 0 < lives < self._lives
            if (
                game_over
                or self._elapsed_frames >= self.max_episode_frames
                or (self.terminal_on_life_loss and life_lost)
            ):
                break
            if frames_left <= 2:
                self._grab(frames_left - 1)
        stack = self._push_frame()
        self._lives = self.ale.lives()
        terminated = game_over or (self.terminal_on_life_loss and life_lost)
        truncated = self._elapsed_frames >= self.max_episode_frames and not terminated
        self._life_lost_only = terminated and not game_over
        return self._output(
            {
                "observation": stack,
                "reward": torch.tensor([reward], dtype=torch.float32),
                "done": torch.tensor([terminated or truncated]),
                "terminated": torch.tensor([terminated]),
                "truncated": torch.tensor([truncated]),
            }
        )

    def rgb_frame(self) -> np.ndarray:
        """Returns the current colour screen, ``uint8`` ``[210, 160, 3]``."""
        return self.ale.getScreenRGB()

    def ram(self) -> np.ndarray:
        """Returns the console's 128 bytes of RAM."""
        return self.ale.getRAM()

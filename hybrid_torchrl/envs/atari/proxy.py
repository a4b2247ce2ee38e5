"""A scripted stand-in for a person playing Gopher, labelled ``human_proxy``.

The proxy reads the game from the agent's own observation (the newest 84x84 frame), so it runs
as a torchrl policy over the batched vector env, which exposes no RAM. It plays the way the game
is meant to be played: it bonks a gopher that has surfaced, walks to the nearest hole that is
open to the surface and taps the shovel over it (only open holes can be filled, 20 points each,
and the shovel swings once per press), and otherwise shadows the gopher in its tunnel. To play
like a person rather than like a bot it

- reacts late: it heads for what the screen showed ``reaction_delay_steps`` agent steps ago
  (3 steps = 200 ms at the game's 15 agent steps per second), while steering its own farmer
  without delay, as people do by anticipation;
- aims imprecisely: an aiming error that is redrawn from time to time, and a dead zone in which
  it stops instead of on the exact pixel;
- taps the shovel only some of the time when close, and now and then presses a random key.

How the game state is read: the farmer is the only non-black object in the sky band (84x84 rows
38-57); the gopher is the only dark-but-not-black object (grayscale 20-90) in the ground band
(rows 59-79), where carrots are >= 100, soil 157 and dug-out earth 184; a hole is a column of
dug-out earth above the tunnel (rows 65-72, 8 rows when open). To check the sprite detectors we
located both sprites by their colours on raw RGB screens of 20,000 frames of random play and
correlated every one of the 128 RAM bytes with their positions: RAM[0x9F] (index 31) is the
farmer's x (correlation 0.9997; frame x = RAM - 4, within 1-2 px) and RAM[0xA9] (index 41) is the
gopher's x (correlation 0.94 over all frames; the misses are frames where the gopher wraps
around a screen edge). ``tests/envs/test_atari_proxy.py`` compares the frame detectors with
these bytes on the single env, which exposes the RAM. Where the shovel acts (open holes only,
one fill per press, within ~2 px of the hole) was found by replaying saved emulator states
with different key sequences.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from hybrid_torchrl.envs.atari.constants import (
    FIRE,
    FRAME_SIZE,
    GOPHER_ACTIONS,
    LEFT,
    LEFTFIRE,
    NOOP,
    RAW_WIDTH,
    RIGHT,
    RIGHTFIRE,
    UPFIRE,
)

SOURCE = "human_proxy"
"""Dataset label of everything this policy produces: a scripted proxy, never ``human``."""

FARMER_X_RAM_INDEX = 0x9F - 0x80
"""RAM byte holding the farmer's x position (screen x of the farmer's body ~ value - 4)."""

GOPHER_X_RAM_INDEX = 0xA9 - 0x80
"""RAM byte holding the gopher's x position (screen x of the gopher's centre ~ value + 4)."""

# Bands of the 84x84 frame: the sky where the farmer walks, everything below the surface line,
# the grass strip (a gopher here has surfaced) and the soil that holes are dug through.
FARMER_ROWS = slice(38, 58)
GOPHER_ROWS = slice(59, 80)
SURFACE_ROWS = slice(59, 65)
SOIL_ROWS = slice(65, 73)
FARMER_MIN_GRAY = 20
# The gopher is dark brown (47 at its core); black (the screen between lives) is not a gopher.
GOPHER_MIN_GRAY, GOPHER_MAX_GRAY = 20, 90
# Soil is 157, dug-out earth 184 and their blurred edges ~165-176.
HOLE_MIN_GRAY = 162
OPEN_HOLE_DEPTH = SOIL_ROWS.stop - SOIL_ROWS.start
# The farmer's body stays within these screen x (measured by walking him to both ends).
FARMER_MIN_X, FARMER_MAX_X = 17.0, 143.0
_COLUMN_X = ((np.arange(FRAME_SIZE) + 0.5) * (RAW_WIDTH / FRAME_SIZE)).astype(np.float32)
_FIRING = np.isin(np.arange(len(GOPHER_ACTIONS)), [FIRE, UPFIRE, RIGHTFIRE, LEFTFIRE])

# [move + 1, fire] -> action id; move is -1 (left), 0 or 1 (right).
_ACTIONS = np.array([[LEFT, LEFTFIRE], [NOOP, FIRE], [RIGHT, RIGHTFIRE]], dtype=np.int64)

# The proxy works on numpy arrays: its few dozen tiny operations per step cost ~1 us each there
# against ~10 us as torch ops, which made it slower than the emulator it plays.


def _check_frames(frames: torch.Tensor | np.ndarray) -> np.ndarray:
    if tuple(frames.shape[-2:]) != (FRAME_SIZE, FRAME_SIZE):
        raise ValueError(f"expected frames [..., 84, 84], got shape {tuple(frames.shape)}")
    if isinstance(frames, torch.Tensor):
        frames = frames.detach().cpu().numpy()
    return frames


def _mean_column_x(mask: np.ndarray) -> np.ndarray:
    count = mask.sum(-1)
    total = (mask * _COLUMN_X).sum(-1, dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.float32(np.nan)).astype(np.float32)


def _gopher_pixels(pixels: np.ndarray) -> np.ndarray:
    return (pixels > GOPHER_MIN_GRAY) & (pixels < GOPHER_MAX_GRAY)


def _locate(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    farmer = frames[..., FARMER_ROWS, :].max(-2) > FARMER_MIN_GRAY
    gopher = _gopher_pixels(frames[..., GOPHER_ROWS, :]).any(-2)
    return _mean_column_x(farmer), _mean_column_x(gopher)


def _depths(frames: np.ndarray) -> np.ndarray:
    soil = frames[..., SOIL_ROWS, :]
    # The gopher climbing a hole darkens it: count it as dug.
    dug = (soil >= HOLE_MIN_GRAY) | _gopher_pixels(soil)
    # Contiguous dug rows from the bottom of the soil band upwards.
    return np.logical_and.accumulate(dug[..., ::-1, :], axis=-2).sum(-2)


def locate_sprites(frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Finds the farmer and the gopher in preprocessed Gopher frames.

    Args:
        frames: ``uint8`` grayscale frames ``[..., 84, 84]`` as the env produces them.

    Returns:
        ``(farmer_x, gopher_x)``, each ``float32`` ``[...]`` in raw screen pixels (0-160),
        ``NaN`` where the sprite is not on screen.
    """
    farmer_x, gopher_x = _locate(_check_frames(frames))
    return torch.as_tensor(farmer_x), torch.as_tensor(gopher_x)


def hole_depths(frames: torch.Tensor) -> torch.Tensor:
    """Measures how far up each column of soil has been dug.

    Args:
        frames: ``uint8`` grayscale frames ``[..., 84, 84]``.

    Returns:
        ``int64`` ``[..., 84]``: for each frame column, the number of dug-out rows counted
        upwards from the tunnel; 8 means the hole is open to the surface.
    """
    return torch.as_tensor(_depths(_check_frames(frames)).astype(np.int64))


class GopherHumanProxy(TensorDictModuleBase):
    """Scripted human-like Gopher player; a torchrl policy writing ``"action"``.

    Works on any batch shape; each game in the batch has its own memory (what it saw in the
    last steps, its current aiming error, whether it is holding the shovel button), cleared
    when a new episode starts (detected from the observation: the second-newest frame of a
    stack is all zeros only right after a reset).

    Args:
        reaction_delay_steps: agent steps between seeing and acting.
        aim_noise_px: standard deviation of the aiming error, in screen pixels.
        aim_change_probability: per-step chance of drawing a new aiming error.
        dead_zone_px: the farmer stops when the aim point is this close.
        fire_distance_px: tap the shovel when the aim point is this close ...
        fire_probability: ... with this probability per step (a press, then a release).
        slip_probability: per-step chance of pressing a random key instead.
        min_hole_depth: holes at least this deep (of 8 rows; 8 = open) are walked to.
        seed: seeds the proxy's own randomness; ``None`` draws a seed.

    Examples:
        >>> from hybrid_torchrl.envs.atari import make_gopher_env
        >>> env = make_gopher_env(2, seed=0)
        >>> rollout = env.rollout(10, GopherHumanProxy(seed=0))
        >>> rollout["action"].shape
        torch.Size([2, 10])
    """

    source = SOURCE

    def __init__(
        self,
        *,
        reaction_delay_steps: int = 3,
        aim_noise_px: float = 2.0,
        aim_change_probability: float = 0.1,
        dead_zone_px: float = 2.0,
        fire_distance_px: float = 4.0,
        fire_probability: float = 0.7,
        slip_probability: float = 0.03,
        min_hole_depth: int = OPEN_HOLE_DEPTH,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        if (
            isinstance(reaction_delay_steps, bool)
            or not isinstance(reaction_delay_steps, int)
            or reaction_delay_steps < 0
        ):
            raise ValueError(
                f"reaction_delay_steps must be an int >= 0, got {reaction_delay_steps!r}"
            )
        for name, value in (
            ("aim_noise_px", aim_noise_px),
            ("dead_zone_px", dead_zone_px),
            ("fire_distance_px", fire_distance_px),
        ):
            if not value >= 0:
                raise ValueError(f"{name} must be >= 0 pixels, got {value!r}")
        for name, value in (
            ("aim_change_probability", aim_change_probability),
            ("fire_probability", fire_probability),
            ("slip_probability", slip_probability),
        ):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        if not isinstance(min_hole_depth, int) or not 1 <= min_hole_depth <= OPEN_HOLE_DEPTH:
            raise ValueError(
                f"min_hole_depth must be an int in [1, {OPEN_HOLE_DEPTH}], got {min_hole_depth!r}"
            )
        self.in_keys = ["observation"]
        self.out_keys = ["action"]
        self.reaction_delay_steps = reaction_delay_steps
        self.aim_noise_px = float(aim_noise_px)
        self.aim_change_probability = float(aim_change_probability)
        self.dead_zone_px = float(dead_zone_px)
        self.fire_distance_px = float(fire_distance_px)
        self.fire_probability = float(fire_probability)
        self.slip_probability = float(slip_probability)
        self.min_hole_depth = min_hole_depth
        self._rng = np.random.default_rng(seed)
        self._memory: _Memory | None = None

    def reset_memory(self, which: np.ndarray | torch.Tensor | None = None) -> None:
        """Forgets what the given games (a bool mask; all if ``None``) saw so far."""
        if self._memory is not None:
            self._memory.forget(None if which is None else np.asarray(which, dtype=bool))

    def _perceive(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns the farmer's x and the point a player would head for, per frame.

        In order of urgency: a gopher on the surface (bonk it), the nearest hole at least
        ``min_hole_depth`` deep (only open holes can be filled), else the gopher in its tunnel.
        """
        farmer_x, gopher_x = _locate(frames)
        surfaced = _gopher_pixels(frames[:, SURFACE_ROWS, :]).any(axis=(1, 2))
        depth = _depths(frames)
        deep = depth >= self.min_hole_depth
        # Number the runs of adjacent deep columns, then take the run nearest the farmer.
        starts = deep.copy()
        starts[:, 1:] &= ~deep[:, :-1]
        run = np.cumsum(starts, axis=1) * deep
        near = np.where(np.isnan(farmer_x), RAW_WIDTH / 2, farmer_x)[:, None]
        gap = np.where(deep, np.abs(_COLUMN_X - near), np.inf)
        chosen = run[np.arange(len(run)), gap.argmin(1)]
        in_run = (run == chosen[:, None]) & deep
        with np.errstate(invalid="ignore"):
            hole_x = (in_run * _COLUMN_X).sum(1) / in_run.sum(1)
        target_x = np.where(deep.any(1), hole_x, gopher_x)
        target_x = np.where(surfaced & ~np.isnan(gopher_x), gopher_x, target_x)
        # The gopher runs off-screen, the farmer cannot: aim at the nearest reachable point.
        return farmer_x, np.clip(target_x, FARMER_MIN_X, FARMER_MAX_X)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get("observation")
        if observation.ndim < 3 or tuple(observation.shape[-2:]) != (FRAME_SIZE, FRAME_SIZE):
            raise ValueError(
                f"expected an observation stack [..., frames, 84, 84], got {tuple(observation.shape)}"
            )
        batch_shape = observation.shape[:-3]
        stacks = observation.reshape(-1, *observation.shape[-3:]).cpu().numpy()
        num_games = stacks.shape[0]
        if self._memory is None or self._memory.num_games != num_games:
            self._memory = _Memory(num_games, self.reaction_delay_steps)
        memory = self._memory
        if stacks.shape[1] > 1:
            memory.forget(~stacks[:, -2].reshape(num_games, -1).any(1))

        farmer_x, target_x = self._perceive(stacks[:, -1])
        # What the player saw reaction_delay_steps ago; early in an episode, the last known aim.
        seen_target = memory.remember(target_x)

        rng = self._rng
        redraw = rng.random(num_games) < self.aim_change_probability
        fresh_error = rng.standard_normal(num_games) * self.aim_noise_px
        memory.aim_error = np.where(redraw, fresh_error, memory.aim_error)

        offset = seen_target + memory.aim_error - farmer_x
        offset[np.isnan(offset)] = 0.0
        distance = np.abs(offset)
        move = np.where(distance > self.dead_zone_px, np.sign(offset), 0).astype(np.int64)
        # The shovel swings once per press: tap, do not hold.
        fire = (
            (distance < self.fire_distance_px)
            & ~memory.fired
            & (rng.random(num_games) < self.fire_probability)
        )
        action = _ACTIONS[move + 1, fire.astype(np.int64)]
        slip = rng.random(num_games) < self.slip_probability
        action = np.where(slip, rng.integers(0, len(GOPHER_ACTIONS), num_games), action)
        memory.fired = _FIRING[action]
        action_t = torch.from_numpy(action).reshape(batch_shape).to(observation.device)
        tensordict.set("action", action_t)
        return tensordict


class _Memory:
    """What the proxy remembers about each game of a batch."""

    def __init__(self, num_games: int, delay: int) -> None:
        self.num_games = num_games
        # Ring buffer of aim points; ``newest`` indexes the latest.
        self.seen = np.full((delay + 1, num_games), np.nan, dtype=np.float32)
        self.newest = 0
        self.last_target = np.full(num_games, RAW_WIDTH / 2, dtype=np.float32)
        self.aim_error = np.zeros(num_games)
        self.fired = np.zeros(num_games, dtype=bool)

    def forget(self, which: np.ndarray | None) -> None:
        which = slice(None) if which is None else which
        self.seen[:, which] = np.nan
        self.last_target[which] = RAW_WIDTH / 2
        self.aim_error[which] = 0.0
        self.fired[which] = False

    def remember(self, target_x: np.ndarray) -> np.ndarray:
        """Stores this step's aim points and returns those seen ``delay`` steps ago."""
        self.newest = (self.newest + 1) % self.seen.shape[0]
        self.seen[self.newest] = target_x
        oldest = self.seen[(self.newest + 1) % self.seen.shape[0]]
        seen = np.where(np.isnan(oldest), self.last_target, oldest)
        self.last_target = seen
        return seen

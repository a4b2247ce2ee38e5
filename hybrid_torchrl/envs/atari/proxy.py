"""A scripted stand-in for a person playing Gopher, labelled ``human_proxy``.

The proxy reads the game from the agent's own observation (the newest 84x84 frame), so it runs
as a torchrl policy over the batched vector env, which exposes no RAM. It walks the farmer
towards the gopher and swings the shovel when close, which fills the holes the gopher digs
and bonks it when it surfaces. To play like a person rather than like a bot it

- reacts late: it acts on what the screen showed ``reaction_delay_steps`` agent steps ago
  (3 steps = 200 ms at the game's 15 agent steps per second);
- aims imprecisely: it steers at the gopher plus an aiming error that drifts from time to
  time, and stops inside a dead zone instead of on the exact pixel;
- swings the shovel only some of the time when close, and now and then presses a random key.

How the sprites were found: the farmer is the only non-black object in the sky band (84x84
rows 38-57) and the gopher is the only dark object (grayscale < 90) in the ground band
(rows 59-79), where carrots are >= 100 and soil >= 150. To check these detectors we located both
sprites by their colours on raw RGB screens of 20,000 frames of random play and correlated every
one of the 128 RAM bytes with their positions: RAM[0x9F] (index 31) is the farmer's x
(correlation 0.9997, frame x = RAM - 4 +- 1 px) and RAM[0xA9] (index 41) is the gopher's x
(correlation 0.94 over all frames; the misses are frames where the gopher wraps around the
screen edge). ``tests/envs/test_atari_proxy.py`` compares the frame detectors with these bytes.
"""

from __future__ import annotations

import math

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
SOIL_TOP, SOIL_BOTTOM = 65, 72
GOPHER_MAX_GRAY = 90
# The farmer's body stays within these screen x (measured by walking him to both ends).
FARMER_MIN_X, FARMER_MAX_X = 17.0, 143.0
FARMER_MIN_GRAY = 20
# Soil is 157, a dug hole 184 and their blurred edges ~165-176.
HOLE_MIN_GRAY = 162
_PIXEL = RAW_WIDTH / FRAME_SIZE
_COLUMN_X = (torch.arange(FRAME_SIZE, dtype=torch.float32) + 0.5) * _PIXEL

# [move + 1, fire] -> action id; move is -1 (left), 0 or 1 (right).
_ACTIONS = torch.tensor([[LEFT, LEFTFIRE], [NOOP, FIRE], [RIGHT, RIGHTFIRE]], dtype=torch.int64)


def _mean_column_x(mask: torch.Tensor) -> torch.Tensor:
    count = mask.sum(-1)
    x = (mask.float() * _COLUMN_X).sum(-1) / count.clamp(min=1)
    return torch.where(count > 0, x, torch.full_like(x, math.nan))


def locate_sprites(frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Finds the farmer and the gopher in preprocessed Gopher frames.

    Args:
        frames: ``uint8`` grayscale frames ``[..., 84, 84]`` as the env produces them.

    Returns:
        ``(farmer_x, gopher_x)``, each ``float32`` ``[...]`` in raw screen pixels (0-160),
        ``NaN`` where the sprite is not on screen.
    """
    if frames.shape[-2:] != (FRAME_SIZE, FRAME_SIZE):
        raise ValueError(f"expected frames [..., 84, 84], got shape {tuple(frames.shape)}")
    farmer = frames[..., FARMER_ROWS, :].amax(-2) > FARMER_MIN_GRAY
    gopher = (frames[..., GOPHER_ROWS, :] < GOPHER_MAX_GRAY).any(-2)
    return _mean_column_x(farmer), _mean_column_x(gopher)


def hole_depths(frames: torch.Tensor) -> torch.Tensor:
    """Measures how far up each column of soil has been dug.

    Args:
        frames: ``uint8`` grayscale frames ``[..., 84, 84]``.

    Returns:
        ``int64`` ``[..., 84]``: for each frame column, the number of dug-out rows counted
        upwards from the tunnel; 8 means the hole is open to the surface.
    """
    if frames.shape[-2:] != (FRAME_SIZE, FRAME_SIZE):
        raise ValueError(f"expected frames [..., 84, 84], got shape {tuple(frames.shape)}")
    soil = frames[..., SOIL_TOP : SOIL_BOTTOM + 1, :] >= HOLE_MIN_GRAY
    # The gopher climbing a hole darkens it: count it as dug.
    soil |= frames[..., SOIL_TOP : SOIL_BOTTOM + 1, :] < GOPHER_MAX_GRAY
    # Contiguous dug rows from the bottom of the soil band upwards.
    return soil.flip(-2).long().cumprod(-2).sum(-2)


class GopherHumanProxy(TensorDictModuleBase):
    """Scripted human-like Gopher player; a torchrl policy writing ``"action"``.

    Works on any batch shape; each game in the batch has its own memory (what it saw in the
    last steps, its current aiming error), cleared when a new episode starts (detected from the
    observation: the second-newest frame of a stack is all zeros only right after a reset).

    Args:
        reaction_delay_steps: agent steps between seeing and acting.
        aim_noise_px: standard deviation of the aiming error, in screen pixels.
        aim_change_probability: per-step chance of drawing a new aiming error.
        dead_zone_px: the farmer stops when the aim point is this close.
        fire_distance_px: swing the shovel when the aim point is this close ...
        fire_probability: ... with this probability per step.
        slip_probability: per-step chance of pressing a random key instead.
        min_hole_depth: holes at least this deep (rows of 8) are worth walking to.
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
        min_hole_depth: int = 8,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(reaction_delay_steps, int) or reaction_delay_steps < 0:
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
        self._generator = torch.Generator()
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(seed)
        self._num_games = -1

    def _allocate(self, num_games: int) -> None:
        self._num_games = num_games
        # Ring buffer of aim points, newest at index ``self._step``.
        self._seen = torch.full((self.reaction_delay_steps + 1, num_games), math.nan)
        self._step = 0
        self._last_target_x = torch.full((num_games,), RAW_WIDTH / 2)
        self._aim_error = torch.zeros(num_games)
        self._fired = torch.zeros(num_games, dtype=torch.bool)

    def reset_memory(self, which: torch.Tensor | None = None) -> None:
        """Forgets what the given games (a bool mask; all if ``None``) saw so far."""
        if self._num_games < 0:
            return
        if which is None:
            which = torch.ones(self._num_games, dtype=torch.bool)
        self._seen[:, which] = math.nan
        self._last_target_x[which] = RAW_WIDTH / 2
        self._aim_error[which] = 0.0
        self._fired[which] = False

    def _perceive(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns the farmer's x and the point a player would head for in each frame.

        In order of urgency: a gopher on the surface (bonk it), the nearest hole open to the
        surface (only open holes can be filled), the deepest hole at least ``min_hole_depth``
        rows deep (be there when it opens), else the gopher in its tunnel.
        """
        farmer_x, gopher_x = locate_sprites(frames)
        surfaced = (frames[:, SURFACE_ROWS, :] < GOPHER_MAX_GRAY).flatten(1).any(-1)
        depth = hole_depths(frames)
        deepest = depth.amax(-1, keepdim=True)
        is_deepest = (depth == deepest) & (deepest > 0)
        # Number the runs of adjacent deepest columns, then take the run nearest the farmer.
        starts = is_deepest & ~torch.nn.functional.pad(is_deepest[:, :-1], (1, 0))
        run = torch.cumsum(starts.long(), -1) * is_deepest.long()
        near = torch.nan_to_num(farmer_x, nan=RAW_WIDTH / 2).unsqueeze(-1)
        gap = torch.where(
            is_deepest, (_COLUMN_X - near).abs(), torch.full_like(depth, 1e9, dtype=torch.float32)
        )
        chosen = run.gather(-1, gap.argmin(-1, keepdim=True))
        in_run = (run == chosen) & is_deepest
        hole_x = (in_run.float() * _COLUMN_X).sum(-1) / in_run.sum(-1).clamp(min=1)
        deepest = deepest.squeeze(-1)
        target_x = torch.where(deepest >= self.min_hole_depth, hole_x, gopher_x)
        target_x = torch.where(surfaced & ~gopher_x.isnan(), gopher_x, target_x)
        # The gopher runs off-screen, the farmer cannot: aim at the nearest reachable point.
        return farmer_x, target_x.clamp(FARMER_MIN_X, FARMER_MAX_X)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get("observation")
        if observation.ndim < 3 or observation.shape[-2:] != (FRAME_SIZE, FRAME_SIZE):
            raise ValueError(
                f"expected an observation stack [..., frames, 84, 84], got {tuple(observation.shape)}"
            )
        batch_shape = observation.shape[:-3]
        frames = observation.reshape(-1, *observation.shape[-3:]).cpu()
        num_games = frames.shape[0]
        if num_games != self._num_games:
            self._allocate(num_games)
        if frames.shape[1] > 1:
            self.reset_memory((frames[:, -2] == 0).flatten(1).all(-1))

        farmer_x, target_x = self._perceive(frames[:, -1])
        self._step = (self._step + 1) % self._seen.shape[0]
        self._seen[self._step] = target_x
        # The oldest slot of the ring is what the player saw reaction_delay_steps ago. The
        # player's own farmer is not delayed: people steer their avatar by anticipation.
        seen_target = self._seen[(self._step + 1) % self._seen.shape[0]]
        seen_target = torch.where(seen_target.isnan(), self._last_target_x, seen_target)
        self._last_target_x = seen_target

        generator = self._generator
        redraw = torch.rand(num_games, generator=generator) < self.aim_change_probability
        fresh_error = torch.randn(num_games, generator=generator) * self.aim_noise_px
        self._aim_error = torch.where(redraw, fresh_error, self._aim_error)

        offset = torch.nan_to_num(seen_target + self._aim_error - farmer_x, nan=0.0)
        distance = offset.abs()
        move = torch.where(distance > self.dead_zone_px, offset.sign(), torch.zeros_like(offset))
        # The shovel swings once per press: tap, do not hold.
        fire = (
            (distance < self.fire_distance_px)
            & ~self._fired
            & (torch.rand(num_games, generator=generator) < self.fire_probability)
        )
        action = _ACTIONS[(move + 1).long(), fire.long()]
        slip = torch.rand(num_games, generator=generator) < self.slip_probability
        random_action = torch.randint(0, len(GOPHER_ACTIONS), (num_games,), generator=generator)
        action = torch.where(slip, random_action, action)
        self._fired = (
            (action == FIRE) | (action == LEFTFIRE) | (action == RIGHTFIRE) | (action == UPFIRE)
        )
        tensordict.set("action", action.reshape(batch_shape).to(observation.device))
        return tensordict

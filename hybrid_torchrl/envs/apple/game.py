"""The Apple game of Dossa et al. (section IV-A) as pure, batched tensor functions.

The arena is a grid of ``width x height`` cells surrounded by walls. There is exactly one apple
at a time (save for an optional respawn gap, off by default): it disappears when the player steps
onto it (reward 1) or when its lifetime runs out, and reappears at a uniformly random cell that
is not under the player. The player picks one of 9 actions each tick: rest or one of the 8 moves,
clipped at the walls. An episode lasts ``episode_seconds`` of game time at ``ticks_per_second``.

Every function here works on a batch of ``N`` games held in a :class:`GameState` of tensors, with
no Python loop over the batch, on whatever device the tensors live on. Randomness is passed in
as uniform noise tensors, so the dynamics are deterministic functions of (state, action, noise):
the torchrl env and the gymnasium env draw that noise from their own ``torch.Generator`` and share
these functions.

Action order (the paper's, row-major over ``(dy, dx)``, with y pointing down the screen)::

    index:  0        1       2        3      4     5      6          7       8
    move:   up-left  up      up-right left   rest  right  down-left  down    down-right
    (dx,dy) (-1,-1)  (0,-1)  (1,-1)   (-1,0) (0,0) (1,0)  (-1,1)     (0,1)   (1,1)

so ``index = 3 * (dy + 1) + (dx + 1)`` and :data:`REST` is 4.

Compact state vector (``STATE_DIM = 7`` float32 features, all in ``[0, 1]``)::

    0 player x / (width - 1)          1 player y / (height - 1)
    2 apple x / (width - 1)           3 apple y / (height - 1)      (0 while no apple is present)
    4 apple present (1.0 or 0.0)      5 apple age / apple lifetime  (0 while no apple is present)
    6 time left: (episode_steps - t) / episode_steps
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import torch

ACTIONS: tuple[tuple[int, int], ...] = tuple((dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1))
"""``ACTIONS[i] = (dx, dy)``: the paper's order, ``i = 3 * (dy + 1) + (dx + 1)``; y points down."""

ACTION_NAMES: tuple[str, ...] = (
    "up-left",
    "up",
    "up-right",
    "left",
    "rest",
    "right",
    "down-left",
    "down",
    "down-right",
)
REST = 4
NUM_ACTIONS = 9
STATE_DIM = 7
STATE_FEATURES: tuple[str, ...] = (
    "player_x",
    "player_y",
    "apple_x",
    "apple_y",
    "apple_present",
    "apple_age",
    "time_left",
)

# Grayscale intensities of the observation frame: distinct for each kind of thing drawn.
FLOOR_VALUE = 0
WALL_VALUE = 80
TIME_BAR_VALUE = 150
PLAYER_VALUE = 200
APPLE_VALUE = 255


def action_index(dx: int, dy: int) -> int:
    """Index of the move ``(dx, dy)`` in :data:`ACTIONS`.

    Args:
        dx: horizontal step in ``{-1, 0, 1}`` (positive: right).
        dy: vertical step in ``{-1, 0, 1}`` (positive: down).

    Returns:
        The action index in ``[0, 9)``.
    """
    if dx not in (-1, 0, 1) or dy not in (-1, 0, 1):
        raise ValueError(f"move (dx, dy) must have components in {{-1, 0, 1}}, got ({dx}, {dy})")
    return 3 * (dy + 1) + (dx + 1)


@dataclass(frozen=True)
class AppleGameConfig:
    """Rules of the Apple game.

    The defaults are calibrated so that the greedy (optimal) policy takes about 37 apples an
    episode and :class:`~hybrid_torchrl.envs.apple.proxy.AppleHumanProxy` about half as many,
    as DQN (36.3) and the human (18.7) did in the paper's Table V.

    Args:
        width: arena width in cells (at least 2).
        height: arena height in cells (at least 2).
        ticks_per_second: game ticks (env steps) per second of game time.
        episode_seconds: length of an episode in seconds of game time; ``episode_seconds *
            ticks_per_second`` must be a whole number of ticks.
        apple_lifetime: ticks an apple stays before vanishing if nobody takes it (at least 1).
        respawn_delay: ticks without any apple between one apple vanishing and the next
            appearing (0: the next apple appears in the same tick, so there is always one).
    """

    width: int = 9
    height: int = 8
    ticks_per_second: int = 10
    episode_seconds: float = 15.0
    apple_lifetime: int = 30
    respawn_delay: int = 0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 2:
                raise ValueError(f"AppleGameConfig.{name} must be an int >= 2, got {value!r}")
        if (
            not isinstance(self.ticks_per_second, int)
            or isinstance(self.ticks_per_second, bool)
            or self.ticks_per_second < 1
        ):
            raise ValueError(
                f"AppleGameConfig.ticks_per_second must be an int >= 1, got {self.ticks_per_second!r}"
            )
        if not isinstance(self.episode_seconds, (int, float)) or not self.episode_seconds > 0:
            raise ValueError(
                f"AppleGameConfig.episode_seconds must be a number > 0, got {self.episode_seconds!r}"
            )
        ticks = self.episode_seconds * self.ticks_per_second
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
            raise ValueError(
                "AppleGameConfig.episode_seconds * ticks_per_second must be a whole number of "
                f"ticks >= 1, got {self.episode_seconds!r} * {self.ticks_per_second!r} = {ticks!r}"
            )
        if (
            not isinstance(self.apple_lifetime, int)
            or isinstance(self.apple_lifetime, bool)
            or self.apple_lifetime < 1
        ):
            raise ValueError(
                f"AppleGameConfig.apple_lifetime must be an int >= 1, got {self.apple_lifetime!r}"
            )
        if (
            not isinstance(self.respawn_delay, int)
            or isinstance(self.respawn_delay, bool)
            or self.respawn_delay < 0
        ):
            raise ValueError(
                f"AppleGameConfig.respawn_delay must be an int >= 0, got {self.respawn_delay!r}"
            )

    @property
    def episode_steps(self) -> int:
        """Number of ticks (env steps) in an episode."""
        return round(self.episode_seconds * self.ticks_per_second)

    @property
    def num_cells(self) -> int:
        """Number of cells in the arena."""
        return self.width * self.height


class GameState(NamedTuple):
    """A batch of ``N`` games. All tensors share a device.

    Attributes:
        player: int64 ``[N, 2]`` player cell ``(x, y)``.
        apple: int64 ``[N, 2]`` apple cell ``(x, y)`` (meaningless while no apple is present).
        apple_present: bool ``[N]``.
        apple_age: int64 ``[N]``: ticks since the apple appeared while present; ticks left until
            the next apple appears while absent.
        t: int64 ``[N]`` ticks played in the episode.
        score: int64 ``[N]`` apples taken in the episode.
    """

    player: torch.Tensor
    apple: torch.Tensor
    apple_present: torch.Tensor
    apple_age: torch.Tensor
    t: torch.Tensor
    score: torch.Tensor

    @property
    def batch(self) -> int:
        """Number of games in the batch."""
        return self.t.shape[0]


def action_deltas(device: torch.device | str = "cpu") -> torch.Tensor:
    """int64 ``[9, 2]`` table of ``(dx, dy)`` per action index, on ``device``."""
    return _action_deltas(torch.device(device))


@functools.lru_cache(maxsize=16)
def _action_deltas(device: torch.device) -> torch.Tensor:
    return torch.tensor(ACTIONS, dtype=torch.int64, device=device)


def _cells_from_noise(
    noise: torch.Tensor, config: AppleGameConfig, exclude: torch.Tensor | None
) -> torch.Tensor:
    # One uniform number picks a cell exactly uniformly; skipping the excluded cell by shifting
    # the indices at and above it keeps the choice uniform over the remaining cells.
    count = config.num_cells - (0 if exclude is None else 1)
    # Truncation is floor here: the noise is non-negative.
    index = (noise * count).to(torch.int64).clamp_(0, count - 1)
    if exclude is not None:
        excluded = exclude[:, 1] * config.width + exclude[:, 0]
        index = index + (index >= excluded).to(torch.int64)
    return torch.stack((index % config.width, index // config.width), dim=-1)


def new_games(config: AppleGameConfig, noise: torch.Tensor) -> GameState:
    """Fresh games: player on a uniform random cell, an apple on another one.

    Args:
        config: game rules.
        noise: float ``[N, 2]`` uniform numbers in ``[0, 1)``: column 0 places the player, column
            1 the apple.

    Returns:
        The new :class:`GameState` on ``noise.device``.
    """
    if noise.ndim != 2 or noise.shape[1] != 2:
        raise ValueError(f"noise must have shape [N, 2], got {tuple(noise.shape)}")
    n, device = noise.shape[0], noise.device
    player = _cells_from_noise(noise[:, 0], config, None)
    apple = _cells_from_noise(noise[:, 1], config, player)
    zeros = torch.zeros(n, dtype=torch.int64, device=device)
    return GameState(
        player=player,
        apple=apple,
        apple_present=torch.ones(n, dtype=torch.bool, device=device),
        apple_age=zeros,
        t=zeros.clone(),
        score=zeros.clone(),
    )


def reset_games(
    state: GameState | None,
    config: AppleGameConfig,
    noise: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> GameState:
    """Starts new episodes in the games selected by ``mask`` (all of them when ``mask`` is None).

    Args:
        state: current games, or None to create ``noise.shape[0]`` new ones.
        config: game rules.
        noise: float ``[N, 2]`` uniform numbers in ``[0, 1)`` (see :func:`new_games`); drawn for
            every game so that the random stream does not depend on which games reset.
        mask: bool ``[N]``: which games to reset.

    Returns:
        The updated :class:`GameState` (a new object; ``state`` is not modified).
    """
    fresh = new_games(config, noise)
    if state is None or mask is None:
        return fresh
    if mask.shape != (state.batch,):
        raise ValueError(f"reset mask must have shape [{state.batch}], got {tuple(mask.shape)}")
    column = mask[:, None]
    return GameState(
        player=torch.where(column, fresh.player, state.player),
        apple=torch.where(column, fresh.apple, state.apple),
        apple_present=torch.where(mask, fresh.apple_present, state.apple_present),
        apple_age=torch.where(mask, fresh.apple_age, state.apple_age),
        t=torch.where(mask, fresh.t, state.t),
        score=torch.where(mask, fresh.score, state.score),
    )


def step_games(
    state: GameState, action: torch.Tensor, config: AppleGameConfig, noise: torch.Tensor
) -> tuple[GameState, torch.Tensor, torch.Tensor]:
    """Advances every game by one tick.

    Order within a tick: the player moves (clipped at the walls); if it lands on the apple it
    takes it (reward 1); otherwise the apple ages and vanishes when its age reaches the lifetime;
    a vanished apple reappears at once (or after ``respawn_delay`` ticks) on a random cell that is
    not under the player; the clock advances and the episode ends after ``episode_steps`` ticks.

    Args:
        state: current games.
        action: int ``[N]`` action indices (see :data:`ACTIONS`).
        config: game rules.
        noise: float ``[N]`` uniform numbers in ``[0, 1)`` placing any apple that appears this
            tick; drawn for every game so the random stream does not depend on what happened.

    Returns:
        ``(next_state, reward, terminated)``: reward float32 ``[N]`` (1.0 per apple taken) and
        terminated bool ``[N]`` (the episode's time is up).
    """
    n = state.batch
    if action.shape != (n,):
        raise ValueError(f"action must have shape [{n}], got {tuple(action.shape)}")
    if noise.shape != (n,):
        raise ValueError(f"noise must have shape [{n}], got {tuple(noise.shape)}")
    action = action.to(torch.int64)
    if bool(((action < 0) | (action >= NUM_ACTIONS)).any()):
        bad = action[(action < 0) | (action >= NUM_ACTIONS)][0].item()
        raise ValueError(f"actions must be in [0, {NUM_ACTIONS}), got {bad}")
    deltas = action_deltas(state.player.device)[action]
    player = state.player + deltas
    player[:, 0].clamp_(0, config.width - 1)
    player[:, 1].clamp_(0, config.height - 1)

    present = state.apple_present
    taken = present & (player == state.apple).all(dim=-1)
    aged = state.apple_age + 1
    expired = present & ~taken & (aged >= config.apple_lifetime)
    gone = taken | expired
    countdown = state.apple_age - 1
    # Without a respawn gap the next apple appears in the tick the last one went away.
    spawn = gone if config.respawn_delay == 0 else ~present & (countdown <= 0)
    stays = present & ~gone

    new_cell = _cells_from_noise(noise, config, player)
    apple = torch.where(spawn[:, None], new_cell, state.apple)
    apple_age = torch.where(
        stays,
        aged,
        torch.where(
            spawn, torch.zeros_like(aged), torch.where(gone, config.respawn_delay, countdown)
        ),
    )
    t = state.t + 1
    next_state = GameState(
        player=player,
        apple=apple,
        apple_present=stays | spawn,
        apple_age=apple_age,
        t=t,
        score=state.score + taken.to(torch.int64),
    )
    return next_state, taken.to(torch.float32), t >= config.episode_steps


def encode_state(state: GameState, config: AppleGameConfig) -> torch.Tensor:
    """The compact float32 ``[N, STATE_DIM]`` state vector (layout in the module docstring)."""
    present = state.apple_present.to(torch.float32)
    scale = torch.tensor(
        [config.width - 1, config.height - 1], dtype=torch.float32, device=state.player.device
    )
    player = state.player.to(torch.float32) / scale
    apple = state.apple.to(torch.float32) / scale * present[:, None]
    age = state.apple_age.to(torch.float32) / config.apple_lifetime * present
    time_left = (config.episode_steps - state.t).clamp(min=0).to(torch.float32)
    time_left = time_left / config.episode_steps
    return torch.cat((player, apple, present[:, None], age[:, None], time_left[:, None]), dim=-1)


def decode_state(vector: torch.Tensor, config: AppleGameConfig) -> GameState:
    """Inverse of :func:`encode_state` (score is not in the vector and comes back as 0).

    Args:
        vector: float ``[N, STATE_DIM]`` state vectors.
        config: the rules the vectors were recorded under.

    Returns:
        The :class:`GameState` the vectors describe.
    """
    if vector.ndim != 2 or vector.shape[-1] != STATE_DIM:
        raise ValueError(
            f"state vectors must have shape [N, {STATE_DIM}], got {tuple(vector.shape)}"
        )
    vector = vector.to(torch.float32)
    scale = torch.tensor([config.width - 1, config.height - 1], device=vector.device)
    player = (vector[:, 0:2] * scale).round().to(torch.int64)
    apple = (vector[:, 2:4] * scale).round().to(torch.int64)
    present = vector[:, 4] > 0.5
    age = (vector[:, 5] * config.apple_lifetime).round().to(torch.int64)
    t = ((1.0 - vector[:, 6]) * config.episode_steps).round().to(torch.int64)
    return GameState(
        player=player,
        apple=apple,
        apple_present=present,
        apple_age=age,
        t=t,
        score=torch.zeros_like(t),
    )


class _FrameGeometry(NamedTuple):
    background: torch.Tensor  # uint8 [S * S]
    player_offsets: torch.Tensor  # int64 [P] flat offsets inside a cell
    apple_offsets: torch.Tensor  # int64 [A]
    cell: int
    x0: int
    y0: int
    bar_top: int  # first row of the bottom wall, where the time bar starts


@functools.lru_cache(maxsize=16)
def _frame_geometry(
    config: AppleGameConfig, frame_size: int, device: torch.device
) -> _FrameGeometry:
    size = frame_size
    cell = min((size - 2) // config.width, (size - 2) // config.height)
    x0 = (size - config.width * cell) // 2
    y0 = (size - config.height * cell) // 2
    background = torch.full((size, size), WALL_VALUE, dtype=torch.uint8)
    background[y0 : y0 + config.height * cell, x0 : x0 + config.width * cell] = FLOOR_VALUE
    ys, xs = torch.meshgrid(torch.arange(cell), torch.arange(cell), indexing="ij")
    player_offsets = (ys * size + xs).flatten()
    # The apple is a disc, the player a full square, so they differ in shape as well as shade.
    centre = (cell - 1) / 2
    disc = (ys - centre) ** 2 + (xs - centre) ** 2 <= (cell / 2) ** 2 * 0.8 + 1e-6
    apple_offsets = (ys * size + xs)[disc]
    return _FrameGeometry(
        background=background.flatten().to(device),
        player_offsets=player_offsets.to(device),
        apple_offsets=apple_offsets.to(device),
        cell=cell,
        x0=x0,
        y0=y0,
        bar_top=y0 + config.height * cell,
    )


def check_frame_size(frame_size: int, config: AppleGameConfig) -> None:
    """Raises ValueError unless ``frame_size`` leaves every cell at least one pixel and a wall."""
    minimum = max(config.width, config.height) + 2
    if not isinstance(frame_size, int) or isinstance(frame_size, bool) or frame_size < minimum:
        raise ValueError(
            f"frame_size must be an int >= {minimum} for a {config.width}x{config.height} arena, "
            f"got {frame_size!r}"
        )


def render_gray(state: GameState, config: AppleGameConfig, frame_size: int = 84) -> torch.Tensor:
    """Draws the grayscale observation frames, uint8 ``[N, 1, S, S]``, with no loop over N.

    Walls are gray (80), the floor black (0), the player a filled square (200), the apple a disc
    (255). The bottom wall holds a time bar (150) whose lit width is the fraction of time left,
    so the end of the episode can be seen in the frames, not only in the state vector.

    Args:
        state: the games to draw.
        config: game rules (arena size).
        frame_size: side ``S`` of the square frame in pixels.

    Returns:
        uint8 ``[N, 1, S, S]`` frames on the state's device.
    """
    check_frame_size(frame_size, config)
    device = state.player.device
    geometry = _frame_geometry(config, frame_size, device)
    n, size = state.batch, frame_size
    frames = geometry.background.expand(n, size * size).clone()

    if geometry.bar_top < size:
        time_left = (config.episode_steps - state.t).clamp(min=0)
        lit = (time_left * size + config.episode_steps - 1) // config.episode_steps
        columns = torch.arange(size, device=device)
        bar = torch.where(columns[None, :] < lit[:, None], TIME_BAR_VALUE, WALL_VALUE)
        # The bar rows are the bottom rows: a slice assignment, not an index_put.
        frames.view(n, size, size)[:, geometry.bar_top :, :] = bar.to(torch.uint8)[:, None, :]

    def origin(cells: torch.Tensor) -> torch.Tensor:
        rows = geometry.y0 + cells[:, 1] * geometry.cell
        cols = geometry.x0 + cells[:, 0] * geometry.cell
        return rows * size + cols

    apple_pixels = origin(state.apple)[:, None] + geometry.apple_offsets[None, :]
    # An absent apple is drawn as floor: its last cell is inside the arena, so that is a no-op.
    apple_value = torch.where(state.apple_present, APPLE_VALUE, FLOOR_VALUE).to(torch.uint8)
    frames.scatter_(1, apple_pixels, apple_value[:, None].expand_as(apple_pixels))
    player_pixels = origin(state.player)[:, None] + geometry.player_offsets[None, :]
    frames.scatter_(
        1, player_pixels, torch.full_like(player_pixels, PLAYER_VALUE, dtype=torch.uint8)
    )
    return frames.view(n, 1, size, size)


# Colours of the picture made for people (rgb_array / human rendering and recorded clips).
_RGB_FLOOR = (236, 230, 206)
_RGB_GRID = (214, 206, 178)
_RGB_WALL = (92, 74, 56)
_RGB_PLAYER = (40, 92, 200)
_RGB_PLAYER_EDGE = (18, 40, 110)
_RGB_APPLE = (214, 36, 36)
_RGB_LEAF = (52, 150, 52)
_RGB_TIME = (240, 190, 60)
# How far an apple at the end of its lifetime has faded toward the floor colour.
_APPLE_FADE = 0.6


class _PictureGeometry(NamedTuple):
    background: torch.Tensor  # uint8 [H, W, 3]: walls, floor and grid
    player_mask: torch.Tensor  # bool [c, c]
    player_rgb: torch.Tensor  # float32 [c, c, 3]
    apple_mask: torch.Tensor  # bool [c, c]
    apple_rgb: torch.Tensor  # float32 [c, c, 3]
    bar_rows: tuple[int, int]  # rows of the time bar in the bottom wall


@functools.lru_cache(maxsize=8)
def _picture_geometry(config: AppleGameConfig, c: int, device: torch.device) -> _PictureGeometry:
    # Everything static is drawn once here; per frame only two sprites and the bar are placed.
    height, width = (config.height + 2) * c, (config.width + 2) * c

    def colour(rgb: tuple[int, int, int]) -> torch.Tensor:
        return torch.tensor(rgb, dtype=torch.float32)

    ys = torch.arange(height, dtype=torch.float32)[:, None]
    xs = torch.arange(width, dtype=torch.float32)[None, :]
    inside = (ys >= c) & (ys < height - c) & (xs >= c) & (xs < width - c)
    grid = inside & ((((ys - c) % c) == 0) | (((xs - c) % c) == 0))
    background = torch.where(inside[..., None], colour(_RGB_FLOOR), colour(_RGB_WALL))
    background = torch.where(grid[..., None], colour(_RGB_GRID), background)

    sy = torch.arange(c, dtype=torch.float32)[:, None]
    sx = torch.arange(c, dtype=torch.float32)[None, :]
    mid = (c - 1) / 2
    disc = (sx - mid) ** 2 + (sy - mid - c * 0.05) ** 2 <= (c * 0.36) ** 2
    leaf = ((sx - mid - c * 0.12) ** 2) / 2.0 + (sy - mid + c * 0.33) ** 2 <= (c * 0.11) ** 2
    apple_rgb = torch.where(leaf[..., None], colour(_RGB_LEAF), colour(_RGB_APPLE))
    half = c * 0.40
    corner = half * 0.5
    rounded = ((sx - mid).abs().clamp(min=corner) - corner) ** 2 + (
        (sy - mid).abs().clamp(min=corner) - corner
    ) ** 2
    body = rounded <= corner**2
    edge = body & (rounded >= (corner - max(1.0, c * 0.06)) ** 2)
    player_rgb = torch.where(edge[..., None], colour(_RGB_PLAYER_EDGE), colour(_RGB_PLAYER))
    return _PictureGeometry(
        background=background.round().to(torch.uint8).to(device),
        player_mask=body.to(device),
        player_rgb=player_rgb.to(device),
        apple_mask=(disc | leaf).to(device),
        apple_rgb=apple_rgb.to(device),
        bar_rows=(height - c + c // 3, height - c // 3),
    )


def render_rgb(state: GameState, config: AppleGameConfig, cell_pixels: int = 40) -> torch.Tensor:
    """Draws colour pictures of the games for people, uint8 ``[N, H, W, 3]``.

    A framed arena with a grid, a blue rounded player, a red apple with a leaf that fades as it
    ages, and a yellow time bar in the bottom wall. ``H = (height + 2) * cell_pixels`` and
    ``W = (width + 2) * cell_pixels``. Vectorised over the batch.

    Args:
        state: the games to draw.
        config: game rules (arena size, lifetime, episode length).
        cell_pixels: side of one cell in pixels (at least 4).

    Returns:
        uint8 ``[N, H, W, 3]`` pictures on the state's device.
    """
    if not isinstance(cell_pixels, int) or isinstance(cell_pixels, bool) or cell_pixels < 4:
        raise ValueError(f"cell_pixels must be an int >= 4, got {cell_pixels!r}")
    device = state.player.device
    c = cell_pixels
    geometry = _picture_geometry(config, c, device)
    n = state.batch
    pictures = geometry.background.expand(n, *geometry.background.shape).clone()
    width = pictures.shape[2]

    # Time bar in the bottom wall, as long as the fraction of time left.
    top, bottom = geometry.bar_rows
    time_left = (config.episode_steps - state.t).clamp(min=0).to(torch.float32)
    bar_end = c + time_left / config.episode_steps * (width - 2 * c)
    columns = torch.arange(width, device=device, dtype=torch.float32)
    lit = (columns[None, :] >= c) & (columns[None, :] < bar_end[:, None])
    bar = pictures[:, top:bottom]
    time_rgb = torch.tensor(_RGB_TIME, dtype=torch.uint8, device=device)
    pictures[:, top:bottom] = torch.where(lit[:, None, :, None], time_rgb, bar)

    frame_index = torch.arange(n, device=device)[:, None, None]
    span = torch.arange(c, device=device)

    def place(cells: torch.Tensor, mask: torch.Tensor, rgb: torch.Tensor, show: torch.Tensor):
        rows = ((cells[:, 1] + 1) * c)[:, None] + span  # [N, c]
        cols = ((cells[:, 0] + 1) * c)[:, None] + span
        index = (frame_index, rows[:, :, None], cols[:, None, :])
        box = pictures[index]  # [N, c, c, 3]
        draw = (mask[None] & show[:, None, None])[..., None]
        pictures[index] = torch.where(draw, rgb.round().clamp(0, 255).to(torch.uint8), box)

    fade = (state.apple_age.to(torch.float32) / config.apple_lifetime).clamp(0, 1) * _APPLE_FADE
    fade = fade[:, None, None, None]
    floor = torch.tensor(_RGB_FLOOR, dtype=torch.float32, device=device)
    apple_rgb = geometry.apple_rgb[None] * (1 - fade) + floor * fade
    place(state.apple, geometry.apple_mask, apple_rgb, state.apple_present)
    always = torch.ones(n, dtype=torch.bool, device=device)
    place(state.player, geometry.player_mask, geometry.player_rgb[None], always)
    return pictures


def render_frames(
    states: torch.Tensor,
    config: AppleGameConfig | None = None,
    cell_pixels: int = 40,
) -> torch.Tensor:
    """Colour frames ``uint8 [T, H, W, 3]`` from recorded compact ``"state"`` rows.

    Lets any recorded episode be turned into a clip later (for a blind test, a GIF or an MP4).

    Args:
        states: float ``[T, STATE_DIM]`` rows of the ``"state"`` key, or a TensorDict holding a
            ``"state"`` entry of that shape.
        config: the rules the states were recorded under (default: :class:`AppleGameConfig()`).
        cell_pixels: side of one cell in pixels.

    Returns:
        uint8 ``[T, H, W, 3]`` frames on the CPU.
    """
    config = AppleGameConfig() if config is None else config
    if not isinstance(states, torch.Tensor):
        if "state" not in states.keys():
            raise ValueError("render_frames needs a tensor or a TensorDict with a 'state' entry")
        states = states.get("state")
    states = torch.as_tensor(states).cpu()
    if states.ndim == 1:
        states = states[None]
    return render_rgb(decode_state(states, config), config, cell_pixels)

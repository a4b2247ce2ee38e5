"""Reading Gopher's game from its preprocessed 84x84 frames, and a compact state built on it.

The vector env exposes no RAM, so whatever needs the game's objects reads them off the frames:
the human proxy (:mod:`hybrid_torchrl.envs.atari.proxy`) and :class:`GopherStateTransform`, the
compact state vector that the ``cpu`` profile's DQN teacher sees instead of frames (as the
Apple game's ``cpu`` teacher sees its compact state).

How the game is read: the farmer is the only non-black object in the sky band (84x84 rows
38-57); the gopher is the only dark-but-not-black object (grayscale 20-90) in the ground band
(rows 59-79), where carrots are >= 100, soil 157 and dug-out earth 184; a hole is a column of
dug-out earth above the tunnel (rows 65-72, 8 rows when open). The proxy's module docstring says
how these detectors were checked against the RAM.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from hybrid_torchrl.envs.atari.constants import FRAME_SIZE, GOPHER_ACTIONS, RAW_WIDTH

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
# The farmer's body stays within these screen x: he cannot walk further to either side.
FARMER_MIN_X, FARMER_MAX_X = 17.0, 143.0
COLUMN_X = ((np.arange(FRAME_SIZE) + 0.5) * (RAW_WIDTH / FRAME_SIZE)).astype(np.float32)


# The ``*_np`` readers work on numpy arrays: the proxy's few dozen tiny operations per step are
# several times cheaper there than as torch ops. ``locate_sprites`` and ``hole_depths`` wrap them.


def check_frames(frames: torch.Tensor | np.ndarray) -> np.ndarray:
    """``frames`` as a numpy array, after checking they are ``[..., 84, 84]``."""
    if tuple(frames.shape[-2:]) != (FRAME_SIZE, FRAME_SIZE):
        raise ValueError(f"expected frames [..., 84, 84], got shape {tuple(frames.shape)}")
    if isinstance(frames, torch.Tensor):
        frames = frames.detach().cpu().numpy()
    return frames


def _mean_column_x(mask: np.ndarray) -> np.ndarray:
    count = mask.sum(-1)
    total = (mask * COLUMN_X).sum(-1, dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.float32(np.nan)).astype(np.float32)


def gopher_pixels(pixels: np.ndarray) -> np.ndarray:
    """Where the gopher's dark brown is (black, the screen between lives, is not)."""
    return (pixels > GOPHER_MIN_GRAY) & (pixels < GOPHER_MAX_GRAY)


def locate_np(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`locate_sprites` on numpy frames."""
    farmer = frames[..., FARMER_ROWS, :].max(-2) > FARMER_MIN_GRAY
    gopher = gopher_pixels(frames[..., GOPHER_ROWS, :]).any(-2)
    return _mean_column_x(farmer), _mean_column_x(gopher)


def hole_depths_np(frames: np.ndarray) -> np.ndarray:
    """:func:`hole_depths` on numpy frames."""
    soil = frames[..., SOIL_ROWS, :]
    # The gopher climbing a hole darkens it: count it as dug.
    dug = (soil >= HOLE_MIN_GRAY) | gopher_pixels(soil)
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
    farmer_x, gopher_x = locate_np(check_frames(frames))
    return torch.as_tensor(farmer_x), torch.as_tensor(gopher_x)


def hole_depths(frames: torch.Tensor) -> torch.Tensor:
    """Measures how far up each column of soil has been dug.

    Args:
        frames: ``uint8`` grayscale frames ``[..., 84, 84]``.

    Returns:
        ``int64`` ``[..., 84]``: for each frame column, the number of dug-out rows counted
        upwards from the tunnel; 8 means the hole is open to the surface.
    """
    return torch.as_tensor(hole_depths_np(check_frames(frames)).astype(np.int64))


NEAR_COLUMNS = 10
"""Frame columns either side of the farmer's in the state's egocentric view of the holes (10
columns: 19 screen pixels; the shovel reaches about 2)."""

STATE_FIELDS = (
    "farmer_x",
    "farmer_missing",
    "gopher_x",
    "gopher_missing",
    "gopher_dx",
    "gopher_row",
    "gopher_surfaced",
    "gopher_minus_farmer_x",
    *(f"last_action_{name}" for name in GOPHER_ACTIONS),
    *(f"hole_depth_near_{offset}" for offset in range(-NEAR_COLUMNS, NEAR_COLUMNS + 1)),
    *(f"hole_depth_{column}" for column in range(FRAME_SIZE)),
)
"""What :func:`gopher_state` writes, in order."""
STATE_SIZE = len(STATE_FIELDS)


def gopher_state(
    stacks: torch.Tensor | np.ndarray, last_action: torch.Tensor | np.ndarray | None = None
) -> torch.Tensor:
    """The compact state of Gopher frame stacks, one ``float32`` vector per stack.

    The last action is part of it because the shovel swings once per press: whether FIRE is
    still held decides whether pressing it now does anything, and no frame shows that.

    Args:
        stacks: ``uint8`` ``[..., F, 84, 84]`` with ``F >= 2`` (the env's observation).
        last_action: ``int`` ``[...]``, the action that led to these frames; ``None`` right
            after a reset (its one-hot is then all zeros).

    Returns:
        ``float32`` ``[..., STATE_SIZE]`` in the order of :data:`STATE_FIELDS`, each in
        ``[-1, 1]`` except ``gopher_dx``: x positions over the screen width (0.5 when the
        sprite is not seen, with a 1 in its ``*_missing`` field), the gopher's x change since
        the previous frame in units of 16 pixels, its mean row in the ground band (0 at the
        surface, 1 at the bottom), a 1 when it has surfaced, the gopher's x minus the farmer's,
        the last action one-hot, the depths of the holes in the farmer's frame column and the
        :data:`NEAR_COLUMNS` either side (0 off screen, or when he is not seen), and the depth
        of the hole in each of the 84 frame columns (0 to 1, 1 = open to the surface).

        The egocentric columns repeat what the 84 columns hold, seen from the farmer: whether
        the shovel is over an open hole is then one input, where from the absolute columns an
        MLP would first have to learn to match his x against 84 positions.
    """
    stacks = check_frames(stacks)
    if stacks.ndim < 3 or stacks.shape[-3] < 2:
        raise ValueError(f"expected stacks [..., F >= 2, 84, 84], got shape {stacks.shape}")
    batch = stacks.shape[:-3]
    stacks = stacks.reshape(-1, *stacks.shape[-3:])
    newest, previous = stacks[:, -1], stacks[:, -2]
    farmer_x, gopher_x = locate_np(newest)
    _, previous_gopher_x = locate_np(previous)
    gopher_rows = gopher_pixels(newest[:, GOPHER_ROWS, :]).any(-1)
    count = gopher_rows.sum(-1)
    row_index = np.arange(gopher_rows.shape[-1], dtype=np.float32)
    gopher_row = (gopher_rows * row_index).sum(-1) / np.maximum(count, 1) / (len(row_index) - 1)
    surfaced = gopher_pixels(newest[:, SURFACE_ROWS, :]).any((1, 2))
    farmer = farmer_x / RAW_WIDTH
    gopher = gopher_x / RAW_WIDTH
    fields = [
        np.nan_to_num(farmer, nan=0.5),
        np.isnan(farmer),
        np.nan_to_num(gopher, nan=0.5),
        np.isnan(gopher),
        np.nan_to_num((gopher_x - previous_gopher_x) / 16.0, nan=0.0),
        np.where(count > 0, gopher_row, 0.0),
        surfaced,
        np.nan_to_num(gopher - farmer, nan=0.0),
    ]
    actions = np.zeros((len(stacks), len(GOPHER_ACTIONS)), dtype=np.float32)
    if last_action is not None:
        if isinstance(last_action, torch.Tensor):
            last_action = last_action.detach().cpu().numpy()
        last_action = np.asarray(last_action).reshape(-1)
        if last_action.shape[0] != len(stacks):
            raise ValueError(
                f"last_action has {last_action.shape[0]} entries for {len(stacks)} stacks"
            )
        actions[np.arange(len(stacks)), last_action] = 1.0
    depths = hole_depths_np(newest).astype(np.float32) / OPEN_HOLE_DEPTH
    state = np.concatenate(
        [np.stack(fields, 1).astype(np.float32), actions, _near_farmer(depths, farmer_x), depths],
        1,
    )
    return torch.from_numpy(state).reshape(*batch, STATE_SIZE)


def _near_farmer(depths: np.ndarray, farmer_x: np.ndarray) -> np.ndarray:
    """``depths [N, 84]`` at the columns ``-NEAR_COLUMNS..NEAR_COLUMNS`` around the farmer's."""
    padded = np.pad(depths, ((0, 0), (NEAR_COLUMNS, NEAR_COLUMNS)))
    column = np.floor(np.nan_to_num(farmer_x, nan=-1.0) * (FRAME_SIZE / RAW_WIDTH)).astype(np.int64)
    seen = (column >= 0) & (column < FRAME_SIZE)
    offsets = np.arange(2 * NEAR_COLUMNS + 1)
    near = np.take_along_axis(padded, np.clip(column, 0, FRAME_SIZE - 1)[:, None] + offsets, 1)
    return np.where(seen[:, None], near, np.float32(0.0)).astype(np.float32)


class GopherStateTransform(Transform):
    """Writes ``"state"``, :func:`gopher_state` of ``"observation"`` and of the action just
    taken, after resets and steps.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from hybrid_torchrl.envs.atari import make_gopher_env
        >>> env = TransformedEnv(make_gopher_env(2, seed=0), GopherStateTransform())
        >>> env.rollout(3)["next", "state"].shape
        torch.Size([2, 3, 121])
    """

    def __init__(self, in_key: str = "observation", out_key: str = "state") -> None:
        super().__init__(in_keys=[in_key], out_keys=[out_key])

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        observation = tensordict_reset.get(self.in_keys[0])
        state = gopher_state(observation).to(observation.device)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        previous = None if tensordict is None else tensordict.get(self.out_keys[0], None)
        if reset is not None and previous is not None:
            # Games not being reset keep their state, last action included.
            state = torch.where(reset.reshape(*state.shape[:-1], 1), state, previous)
        return tensordict_reset.set(self.out_keys[0], state)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        observation = next_tensordict.get(self.in_keys[0])
        state = gopher_state(observation, tensordict.get("action"))
        return next_tensordict.set(self.out_keys[0], state.to(observation.device))

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=(*observation_spec.shape, STATE_SIZE),
            dtype=torch.float32,
            device=observation_spec.device,
        )
        return observation_spec

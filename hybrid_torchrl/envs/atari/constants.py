"""Facts about Gopher and the DQN preprocessing (Table I of the paper) shared by both backends."""

from __future__ import annotations

GOPHER_ENV_ID = "ALE/Gopher-v5"
"""The gymnasium id recorded in datasets and used by the single-env backend."""

GOPHER_ROM = "gopher"
"""ale-py's ROM name, used by the C++ vector backend."""

GOPHER_ACTIONS: tuple[str, ...] = (
    "NOOP",  # 0: stand still
    "FIRE",  # 1: swing the shovel (once per press): fills an open hole under the farmer, bonks the gopher
    "UP",  # 2: joystick up; in our tests it changed no pixel and no game state but the input byte
    "RIGHT",  # 3: walk right
    "LEFT",  # 4: walk left
    "UPFIRE",  # 5: shovel, as FIRE
    "RIGHTFIRE",  # 6: walk right while swinging the shovel
    "LEFTFIRE",  # 7: walk left while swinging the shovel
)
"""Gopher's minimal action set, index = action id, as ``ale.getMinimalActionSet()`` lists it."""

NOOP, FIRE, UP, RIGHT, LEFT, UPFIRE, RIGHTFIRE, LEFTFIRE = range(len(GOPHER_ACTIONS))

FRAME_SIZE = 84
"""Side of the square grayscale frame an agent sees (Table I: image size 84x84)."""

RAW_HEIGHT, RAW_WIDTH = 210, 160
"""Atari 2600 screen size in pixels."""

DEFAULT_MAX_EPISODE_STEPS = 27_000
"""108,000 emulator frames at frame skip 4: ALE's 30-minute cap on an episode."""


def check_preprocessing_arguments(
    *,
    noop_max: int,
    frame_skip: int,
    frame_stack: int,
    sticky_actions: float,
    max_episode_steps: int,
) -> None:
    """Raises ``ValueError`` naming the first bad preprocessing argument.

    Args:
        noop_max: upper bound (exclusive) of no-op frames at reset; an int >= 0.
        frame_skip: emulator frames per agent step; an int >= 1.
        frame_stack: stacked frames per observation; an int >= 1.
        sticky_actions: repeat-action probability in ``[0, 1]``.
        max_episode_steps: truncation horizon in agent steps; an int >= 1.
    """
    for name, value, low in (
        ("noop_max", noop_max, 0),
        ("frame_skip", frame_skip, 1),
        ("frame_stack", frame_stack, 1),
        ("max_episode_steps", max_episode_steps, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    if not isinstance(sticky_actions, (int, float)) or not 0.0 <= sticky_actions <= 1.0:
        raise ValueError(f"sticky_actions must be a probability in [0, 1], got {sticky_actions!r}")

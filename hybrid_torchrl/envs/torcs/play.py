"""``hybrid-torchrl play torcs --record PATH``: a person drives TORCS, 60 s episodes are recorded.

TORCS runs with its 3D view (it needs ``$DISPLAY``) and the car is driven by this project's
``hybridscr`` robot, whose actions come from this process: a small pygame window reads the
keyboard (arrow keys: steer, accelerate, brake; focus that window) or a gamepad (left stick
steers, right trigger / stick up accelerates, left trigger / stick down brakes; works while the
TORCS window has the focus). TORCS's own human driver is not used: it would bypass the robot, and
the robot is what computes the 65 observation features.

In TORCS's menu start the race with *Race > Quick Race > New Race* (the race is prepared: track,
car, obstacles); after each episode TORCS shows its results screen, continue from there to the
next race. Every finished episode is appended to the dataset with source ``"human"``; an episode
cut short by quitting is not recorded. Episodes last 60 s of simulated time and are not ended by
going off the track (people recover), as the paper's recordings.

The recording loop, :func:`play_episodes`, takes any input source, so it is tested headless
with a scripted one; the 3D view and the devices are what a test cannot drive.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from hybrid_torchrl.envs.torcs.env import ENV_ID, TorcsEnv
from hybrid_torchrl.envs.torcs.race import DEFAULT_CAR, DEFAULT_TRACK

InputSource = Callable[[np.ndarray], np.ndarray]
"""Maps the 65-feature observation to ``[steer, throttle]`` (a person's devices or a script)."""

STEER_RATE = 4.0
"""Steer units per second a held arrow key moves the wheel (a full lock in 0.25 s)."""


class KeyboardGamepadInput:
    """Reads a person's steering and throttle from pygame: a gamepad if one is plugged in, else
    the arrow keys of its window. Keys ramp the wheel at :data:`STEER_RATE` and let it return
    to the centre when released, as a keyboard player expects.

    Args:
        tick_seconds: simulated seconds per call, for the key ramp.
    """

    def __init__(self, tick_seconds: float = 0.02) -> None:
        os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
        import pygame

        self.pygame = pygame
        pygame.init()
        self.screen = pygame.display.set_mode((360, 90))
        pygame.display.set_caption("hybrid-torchrl TORCS input (arrows / gamepad, Esc quits)")
        pygame.joystick.init()
        self.joystick = pygame.joystick.Joystick(0) if pygame.joystick.get_count() else None
        self.tick_seconds = tick_seconds
        self.steer = 0.0
        self.quit = False
        self.font = pygame.font.Font(None, 22)

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        pg = self.pygame
        for event in pg.event.get():
            if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                self.quit = True
        if self.joystick is not None:
            action = gamepad_action(
                [self.joystick.get_axis(i) for i in range(self.joystick.get_numaxes())]
            )
        else:
            keys = pg.key.get_pressed()
            self.steer, throttle = keyboard_action(
                self.steer,
                left=keys[pg.K_LEFT],
                right=keys[pg.K_RIGHT],
                up=keys[pg.K_UP],
                down=keys[pg.K_DOWN],
                dt=self.tick_seconds,
            )
            action = np.array([self.steer, throttle])
        self._draw(action)
        return action

    def _draw(self, action: np.ndarray) -> None:
        self.screen.fill((20, 20, 20))
        text = f"steer {action[0]:+.2f}   throttle {action[1]:+.2f}   (Esc: quit)"
        self.screen.blit(self.font.render(text, True, (230, 230, 230)), (10, 35))
        self.pygame.display.flip()

    def close(self) -> None:
        self.pygame.quit()


def keyboard_action(
    steer: float, *, left: bool, right: bool, up: bool, down: bool, dt: float
) -> tuple[float, float]:
    """The new ``(steer, throttle)`` after ``dt`` seconds of the given arrow keys.

    A held key moves the wheel toward its lock at :data:`STEER_RATE` per second; with neither
    (or both) held it returns toward the centre at the same rate. Up accelerates fully, down
    brakes fully, both cancel.
    """
    target = (1.0 if left else 0.0) - (1.0 if right else 0.0)
    step = STEER_RATE * dt
    steer = min(steer + step, target) if steer < target else max(steer - step, target)
    throttle = (1.0 if up else 0.0) - (1.0 if down else 0.0)
    return steer, throttle


def gamepad_action(axes: list[float], dead_zone: float = 0.08) -> np.ndarray:
    """``[steer, throttle]`` from gamepad axes (SDL order: 0 left x, 1 left y, 2/5 triggers).

    Steer is minus the left stick's x (stick left = steer left = positive). Throttle is the
    right trigger minus the left trigger when the pad has them (SDL reports triggers in
    ``[-1, 1]``, -1 released), else minus the left stick's y.
    """
    x = axes[0] if axes else 0.0
    steer = -x if abs(x) > dead_zone else 0.0
    if len(axes) >= 6:
        throttle = (axes[5] + 1.0) / 2.0 - (axes[2] + 1.0) / 2.0
    else:
        y = axes[1] if len(axes) > 1 else 0.0
        throttle = -y if abs(y) > dead_zone else 0.0
    return np.clip(np.array([steer, throttle], dtype=np.float64), -1.0, 1.0)


def episode_tensordict(
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, bool, bool]],
) -> TensorDict:
    """A ``[T]`` TensorDict with the keys an ExpertDataset stores, from (obs, action, next_obs,
    reward, terminated, truncated) rows."""
    obs, action, next_obs, reward, terminated, truncated = zip(*rows, strict=True)
    length = len(rows)
    term = torch.tensor(terminated, dtype=torch.bool).reshape(length, 1)
    trunc = torch.tensor(truncated, dtype=torch.bool).reshape(length, 1)
    return TensorDict(
        {
            "observation": torch.as_tensor(np.stack(obs), dtype=torch.float32),
            "action": torch.as_tensor(np.stack(action), dtype=torch.float32),
            "next": {
                "observation": torch.as_tensor(np.stack(next_obs), dtype=torch.float32),
                "reward": torch.tensor(reward, dtype=torch.float32).reshape(length, 1),
                "done": term | trunc,
                "terminated": term,
                "truncated": trunc,
            },
        },
        batch_size=[length],
    )


def play_episodes(
    env: TorcsEnv,
    source: InputSource,
    *,
    episodes: int,
    writer: Any = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> list[dict[str, float]]:
    """Plays ``episodes`` episodes (0: until ``should_stop``) with ``source`` driving.

    Each finished episode is passed to ``writer.add_episode`` (if a writer is given) before the
    next one starts; an episode interrupted by ``should_stop`` is dropped.

    Returns:
        One summary per finished episode: steps, distance, mean speed, return.
    """
    summaries: list[dict[str, float]] = []
    while episodes == 0 or len(summaries) < episodes:
        if should_stop():
            break
        obs, info = env.reset()
        rows = []
        speeds = []
        while True:
            action = np.clip(np.asarray(source(obs), dtype=np.float64).reshape(2), -1.0, 1.0)
            next_obs, reward, terminated, truncated, info = env.step(action)
            rows.append((obs, action, next_obs, reward, terminated, truncated))
            speeds.append(info["speed"])
            obs = next_obs
            if terminated or truncated or should_stop():
                break
        if not (terminated or truncated):
            break  # interrupted: a partial episode is not a 60 s demonstration
        if writer is not None:
            writer.add_episode(episode_tensordict(rows))
        summaries.append(
            {
                "steps": float(len(rows)),
                "distance_raced": info["distance_raced"],
                "mean_speed": float(np.mean(speeds)),
                "return": float(sum(row[3] for row in rows)),
            }
        )
    return summaries


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the TORCS recording session (``hybrid-torchrl torcs play`` has them all)."""
    parser.add_argument("--track", default=DEFAULT_TRACK)
    parser.add_argument("--car", default=DEFAULT_CAR)
    parser.add_argument("--obstacles", type=int, default=0, help="parked cars on the track (0-9)")
    parser.add_argument("--seconds", type=float, default=60.0, help="episode length (simulated)")
    parser.add_argument(
        "--player", default=None, help="pseudonym stored as the dataset's policy_id"
    )


def play(args: argparse.Namespace) -> int:
    """Runs a recording session; returns the exit code.

    Raises:
        ValueError: no display, or bad options.
    """
    if not os.environ.get("DISPLAY"):
        raise ValueError(
            "play torcs shows TORCS's 3D view and needs an X display, but $DISPLAY is not set: run "
            "it in a desktop session (or `ssh -X`); headless machines record scripted drivers "
            "with TorcsEnv instead"
        )
    from hybrid_torchrl.data import ExpertDataset

    track = getattr(args, "track", DEFAULT_TRACK)
    car = getattr(args, "car", DEFAULT_CAR)
    obstacles = getattr(args, "obstacles", 0)
    seconds = getattr(args, "seconds", 60.0)
    env = TorcsEnv(
        track=track,
        car=car,
        obstacles=obstacles,
        max_episode_seconds=seconds,
        offtrack_seconds=None,
        reverse_seconds=None,
        stuck_seconds=None,
        gui=True,
        start_timeout=3600.0,
        step_timeout=600.0,
    )
    devices = KeyboardGamepadInput()
    writer = None
    if args.record:
        writer = ExpertDataset.writer(
            args.record,
            source="human",
            env_id=ENV_ID,
            policy_id=getattr(args, "player", None),
            metadata={
                "track": track,
                "car": car,
                "obstacles": obstacles,
                "episode_seconds": seconds,
            },
        )
    print(
        "play torcs: in TORCS choose Race > Quick Race > New Race; drive with the arrows or a "
        "gamepad"
    )
    try:
        summaries = play_episodes(
            env, devices, episodes=args.episodes, writer=writer, should_stop=lambda: devices.quit
        )
    finally:
        devices.close()
        env.close()
        if writer is not None:
            writer.close()
    for i, summary in enumerate(summaries):
        print(
            f"episode {i}: {summary['distance_raced']:.0f} m in {summary['steps']:.0f} steps, "
            f"mean speed {summary['mean_speed']:.1f} km/h"
        )
    if writer is not None:
        print(f"play torcs: {len(summaries)} episode(s) recorded to {args.record}")
    return 0

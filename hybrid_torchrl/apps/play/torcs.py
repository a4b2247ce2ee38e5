"""``hybrid-torchrl play torcs --record PATH``: a person drives TORCS, each episode is recorded.

TORCS runs with its 3D view (it needs ``$DISPLAY``) and the car is driven by this project's
``hybridscr`` robot, whose actions come from this process. TORCS's own human driver is not used:
it would bypass the robot, and the robot is what computes the 65 observation features.

How a session goes:

1. The command opens a small input window and starts TORCS, which shows its main menu.
2. In TORCS's window start the prepared race (track, car and obstacles are set up) with
   *Race > Quick Race > New Race*: press Enter three times. TORCS 1.3.7 has no command-line
   option that starts a race with its 3D view, so this is the one step done in its menu.
3. Drive. Keyboard: the arrow keys steer, accelerate and brake. They are read from the X
   keyboard, so they work while TORCS's window has the focus (and while the input window has
   it). Gamepad (plugged in before or during the session): the left stick steers, the right
   trigger accelerates and the left trigger brakes (a pad without triggers: stick up and
   down); it works whichever window has the focus. Both may be used; a held key wins.
4. After ``--seconds`` of simulated time (60 s by default, as the paper's recordings) the
   episode is appended to the dataset with source ``"human"`` and TORCS shows its results:
   press Enter until the next race is on (results > Quick Race > New Race).
5. Esc in TORCS's window opens its *Race Stopped* menu: *Restart Race* (or *Abandon Race*, then
   a new race) drops the episode in progress and records the new race as the next one.
6. Stop with Esc in the input window, by closing it, with *Quit Game* (then *Yes, Let's Quit*)
   in TORCS's Race Stopped menu, or with Ctrl+C in the terminal. The episode in progress is dropped (it is not a full demonstration); every
   finished episode is already on disk. ``--episodes N`` stops by itself after N episodes.

Episodes are not ended by going off the track (people recover), as the paper's recordings.

The recording loop, :func:`play_episodes`, takes any input source, so it is also tested with a
scripted driver; ``tests/apps/play/test_torcs_play.py`` runs this command on a virtual X display
and drives it with synthetic X key events.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import os
import signal
import sys
import time
from collections.abc import Callable, Collection, Iterator, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from hybrid_torchrl.apps.play.devices import load_pygame
from hybrid_torchrl.apps.play.session import OnEpisode, record_session
from hybrid_torchrl.data import DatasetWriter
from hybrid_torchrl.envs.torcs.env import ENV_ID, TorcsEnv
from hybrid_torchrl.envs.torcs.process import BridgeLink, TorcsBridgeError
from hybrid_torchrl.envs.torcs.protocol import FLAG_FIRST, Observation
from hybrid_torchrl.envs.torcs.race import DEFAULT_CAR, DEFAULT_TRACK

SOURCE = "human"
"""Recordings made here come from a person at the controls."""

InputSource = Callable[[np.ndarray], np.ndarray]
"""Maps the 65-feature observation to ``[steer, throttle]`` (a person's devices or a script)."""

STEER_RATE = 4.0
"""Steer units per second a held arrow key moves the wheel (a full lock in 0.25 s)."""

ARROWS = ("left", "right", "up", "down")

WINDOW_CLASS = "hybrid-torchrl-input"
"""X window class of the input window."""

WAITING_TEXT = "waiting for the race: in TORCS press Enter (Race > Quick Race > New Race)"

_PATIENCE_S = 30 * 24 * 3600.0
"""How long the session waits for TORCS: a person may sit in its menus or pause a race for as
long as they like, and a TORCS that hangs is ended with Esc; one that dies is noticed at once."""


class SessionEnded(Exception):
    """The session is over: Esc in (or closing) the input window, or a signal (Ctrl+C), while
    the command waited for TORCS."""


class EpisodeAbandoned(Exception):
    """The race of the episode in progress is over before its time: in TORCS's menu (Esc) the
    person chose *Restart Race*, or *Abandon Race* and then a new race. The episode is dropped
    and the new race is the next episode."""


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


def gamepad_action(
    axes: Sequence[float],
    dead_zone: float = 0.08,
    *,
    triggers_touched: tuple[bool, bool] = (True, True),
) -> np.ndarray:
    """``[steer, throttle]`` from gamepad axes (SDL order: 0 left x, 1 left y, 2/5 triggers).

    Steer is minus the left stick's x (stick left = steer left = positive). Throttle is the
    right trigger minus the left trigger when the pad has them (SDL reports triggers in
    ``[-1, 1]``, -1 released), else minus the left stick's y.

    Args:
        axes: the pad's axis values.
        dead_zone: stick and trigger travel that counts as released.
        triggers_touched: whether the (left, right) trigger has moved yet. SDL's joystick API
            reports an untouched trigger as 0 (half pressed) until its first event, so an
            untouched trigger counts as released.
    """
    x = axes[0] if axes else 0.0
    steer = -x if abs(x) > dead_zone else 0.0
    if len(axes) >= 6:
        brake = (axes[2] + 1.0) / 2.0 if triggers_touched[0] else 0.0
        accel = (axes[5] + 1.0) / 2.0 if triggers_touched[1] else 0.0
        brake = brake if brake > dead_zone else 0.0
        accel = accel if accel > dead_zone else 0.0
        throttle = accel - brake
    else:
        y = axes[1] if len(axes) > 1 else 0.0
        throttle = -y if abs(y) > dead_zone else 0.0
    return np.clip(np.array([steer, throttle], dtype=np.float64), -1.0, 1.0)


def merge_actions(
    keyboard: tuple[float, float],
    keys: Collection[str],
    gamepad: np.ndarray | None,
) -> np.ndarray:
    """One ``[steer, throttle]`` from the keyboard's and the gamepad's, channel by channel.

    A channel whose arrow key is held takes the keyboard's value; otherwise the gamepad's when
    the pad is off its rest position there; otherwise the keyboard's (a wheel still returning
    to the centre after a key was released).

    Args:
        keyboard: the keyboard's ``(steer, throttle)`` (see :func:`keyboard_action`).
        keys: the arrow keys held (names from :data:`ARROWS`).
        gamepad: the gamepad's ``[steer, throttle]``, or None without a pad.
    """
    steer, throttle = keyboard
    if gamepad is not None:
        if not ({"left", "right"} & set(keys)) and gamepad[0] != 0.0:
            steer = float(gamepad[0])
        if not ({"up", "down"} & set(keys)) and gamepad[1] != 0.0:
            throttle = float(gamepad[1])
    return np.clip(np.array([steer, throttle], dtype=np.float64), -1.0, 1.0)


class XKeyboard:
    """The arrow keys held on an X display's keyboard, whichever window has the focus.

    It asks the X server (``XQueryKeymap`` of libX11, which SDL's X11 driver loads anyway), so a
    person steers while TORCS's window has the focus; X delivers key events only to the
    focused window, which is rarely the input window.

    Args:
        display: the X display name; ``$DISPLAY`` if None.

    Raises:
        OSError: libX11 is missing or the display cannot be opened.
    """

    _KEYSYMS = {"left": 0xFF51, "up": 0xFF52, "right": 0xFF53, "down": 0xFF54}

    def __init__(self, display: str | None = None) -> None:
        name = ctypes.util.find_library("X11") or "libX11.so.6"
        x11 = ctypes.CDLL(name)
        x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
        x11.XOpenDisplay.restype = ctypes.c_void_p
        x11.XKeysymToKeycode.argtypes = [ctypes.c_void_p, ctypes.c_ulong]
        x11.XKeysymToKeycode.restype = ctypes.c_ubyte
        x11.XQueryKeymap.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
        handle = x11.XOpenDisplay(display.encode() if display else None)
        if not handle:
            raise OSError(f"cannot open X display {display or os.environ.get('DISPLAY')!r}")
        self._x11 = x11
        self._display: int | None = handle
        self._codes = {key: x11.XKeysymToKeycode(handle, sym) for key, sym in self._KEYSYMS.items()}

    def held(self) -> frozenset[str]:
        """The arrow keys (names from :data:`ARROWS`) held now."""
        if self._display is None:
            return frozenset()
        bits = ctypes.create_string_buffer(32)
        self._x11.XQueryKeymap(self._display, bits)
        raw = bits.raw
        return frozenset(
            key for key, code in self._codes.items() if code and raw[code // 8] >> (code % 8) & 1
        )

    def close(self) -> None:
        if self._display is not None:
            self._x11.XCloseDisplay(self._display)
            self._display = None


class KeyboardGamepadInput:
    """A person's steering and throttle: arrow keys (see :class:`XKeyboard`) and a gamepad.

    A small pygame window shows what is sent and reads Esc (quit). Keys ramp the wheel at
    :data:`STEER_RATE` and let it return to the centre when released, as a keyboard player
    expects; gamepads may come and go during the session.

    Args:
        tick_seconds: simulated seconds per call, for the key ramp.
    """

    def __init__(self, tick_seconds: float = 0.02) -> None:
        # The pad must work while TORCS's window, not ours, has the focus.
        os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
        # A stable X window class, whatever the interpreter's name (tools find the window by it).
        os.environ.setdefault("SDL_VIDEO_X11_WMCLASS", WINDOW_CLASS)
        # TORCS draws on X, so the window goes there too: without this SDL falls back to an
        # invisible driver when $DISPLAY cannot be opened.
        os.environ.setdefault("SDL_VIDEODRIVER", "x11")
        pygame = load_pygame()
        self.pygame = pygame
        # Display, fonts and joysticks only: the mixer would open a sound device for nothing.
        try:
            pygame.display.init()
            self.screen = pygame.display.set_mode((560, 60))
        except pygame.error as error:
            pygame.quit()
            raise ValueError(
                f"cannot open the input window on DISPLAY={os.environ.get('DISPLAY')!r}: {error}"
            ) from error
        pygame.font.init()
        pygame.joystick.init()
        pygame.display.set_caption("hybrid-torchrl TORCS input (arrows / gamepad, Esc quits)")
        self.font = pygame.font.Font(None, 22)
        try:
            self.x_keyboard: XKeyboard | None = XKeyboard()
        except OSError:
            self.x_keyboard = None  # not X11 (Wayland-only, macOS): keys reach our window only
        self.joystick: Any = None
        self._touched = [False, False]
        if pygame.joystick.get_count():
            self._open_joystick(0)
        self.tick_seconds = tick_seconds
        self.steer = 0.0
        self.quit = False
        self.status = WAITING_TEXT

    @property
    def devices(self) -> str:
        """``"keyboard"`` or ``"keyboard+gamepad"``: what the session reads now (the dataset
        stores what it read when the session began)."""
        return "keyboard+gamepad" if self.joystick is not None else "keyboard"

    def new_episode(self) -> None:
        """Centres the wheel: a new race starts with the car's wheels straight."""
        self.steer = 0.0

    def _open_joystick(self, index: int) -> None:
        self.joystick = self.pygame.joystick.Joystick(index)
        self._touched = [False, False]

    def pump(self, *, draw: bool = True) -> None:
        """Handles window and device events (Esc, close, pads plugged in or out); redraws the
        status line if ``draw``."""
        pg = self.pygame
        for event in pg.event.get():
            if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                self.quit = True
            elif event.type == pg.JOYDEVICEADDED and self.joystick is None:
                self._open_joystick(event.device_index)
            elif (
                event.type == pg.JOYDEVICEREMOVED
                and self.joystick is not None
                and event.instance_id == self.joystick.get_instance_id()
            ):
                self.joystick = None
        if draw:
            self._draw(self.status)

    def held_keys(self) -> frozenset[str]:
        """Arrow keys held, from the X keyboard and from our window's own key state."""
        pg = self.pygame
        pressed = pg.key.get_pressed()
        own = {
            key
            for key, code in zip(ARROWS, (pg.K_LEFT, pg.K_RIGHT, pg.K_UP, pg.K_DOWN), strict=True)
            if pressed[code]
        }
        shared = self.x_keyboard.held() if self.x_keyboard is not None else frozenset()
        return frozenset(own) | shared

    def gamepad(self) -> np.ndarray | None:
        """The pad's ``[steer, throttle]``, or None without a pad."""
        if self.joystick is None:
            return None
        axes = [self.joystick.get_axis(i) for i in range(self.joystick.get_numaxes())]
        if len(axes) >= 6:
            for slot, axis in enumerate((2, 5)):
                self._touched[slot] = self._touched[slot] or axes[axis] != 0.0
        return gamepad_action(axes, triggers_touched=(self._touched[0], self._touched[1]))

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        self.pump(draw=False)
        keys = self.held_keys()
        keyboard = keyboard_action(
            self.steer,
            left="left" in keys,
            right="right" in keys,
            up="up" in keys,
            down="down" in keys,
            dt=self.tick_seconds,
        )
        action = merge_actions(keyboard, keys, self.gamepad())
        # The wheel ramps on from where the pad left it.
        self.steer = float(action[0])
        self._draw(
            f"steer {action[0]:+.2f}   throttle {action[1]:+.2f}   ({self.devices}, Esc quits)"
        )
        return action

    def _draw(self, text: str) -> None:
        self.screen.fill((20, 20, 20))
        self.screen.blit(self.font.render(text, True, (230, 230, 230)), (10, 22))
        self.pygame.display.flip()

    def close(self) -> None:
        if self.x_keyboard is not None:
            self.x_keyboard.close()
        self.pygame.quit()


class TorcsClosed(SessionEnded):
    """TORCS exited: a person quit it from its menu (code 0), or it failed.

    Args:
        returncode: TORCS's exit status.
        log_tail: the last lines TORCS printed.
    """

    def __init__(self, returncode: int | None, log_tail: str = "") -> None:
        super().__init__(f"TORCS exited with code {returncode}; its log ends with:\n{log_tail}")
        self.returncode = returncode
        self.log_tail = log_tail


class _AttentiveLink(BridgeLink):
    """The env's UDP link, keeping the input window alive while TORCS sends nothing, and
    noticing a race that TORCS's menu restarted.

    TorcsEnv waits on this link for TORCS's observations; between races that is as long as the
    person stays in TORCS's menus, and a window that handles no events looks frozen and cannot
    be quit. So every quiet 0.1 s the input is pumped, and Esc ends the wait.

    A race restarted from TORCS's menu sends the first observation of a new episode while the
    env waits for the next tick of the old one, which would never come: that observation is
    kept for the env's next reset and :class:`EpisodeAbandoned` ends the step.
    """

    def __init__(self, devices: KeyboardGamepadInput) -> None:
        super().__init__()
        self.devices = devices
        self.racing_episode: int | None = None
        """The episode a step is waiting on (None between episodes)."""
        self.pending: Observation | None = None

    def receive(self, timeout: float) -> Observation | None:
        if self.pending is not None:
            packet, self.pending = self.pending, None
            return packet
        left = timeout
        while True:
            if self.devices.quit:
                raise SessionEnded("the input window was closed")
            packet = super().receive(min(left, 0.1))
            left -= 0.1
            if (
                packet is not None
                and self.racing_episode is not None
                and packet.flags & FLAG_FIRST
                and packet.episode != self.racing_episode
            ):
                self.pending = packet
                raise EpisodeAbandoned(
                    f"race {self.racing_episode} was ended in TORCS; race {packet.episode} began"
                )
            if packet is not None or left <= 0:
                return packet
            self.devices.pump()


class _SessionEnv(TorcsEnv):
    """TorcsEnv for a person's session: one TORCS, waited on with the input window alive.

    A TorcsEnv starts a new TORCS when its TORCS is gone, which is right for training; here a
    TORCS that is gone was quit by the person (or crashed), so the session ends instead of
    opening a new 3D view.

    Args:
        devices: the person's input, pumped while TORCS sends nothing.
        **kwargs: TorcsEnv's arguments.
    """

    def __init__(self, devices: KeyboardGamepadInput, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # No TORCS has started yet: the env's plain link gives way to one that pumps the window.
        self._link.close()
        self.attentive_link = _AttentiveLink(devices)
        self._link = self.attentive_link
        self.torcs: Any = None
        """The session's TORCS process, once started."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        link = self.attentive_link
        link.racing_episode = self.raw.episode if self.raw is not None else None
        try:
            return super().step(action)
        finally:
            link.racing_episode = None

    def _launch(self) -> None:
        if self.torcs is not None:
            raise TorcsClosed(self.torcs.returncode, self.torcs.log_tail())
        super()._launch()
        self.torcs = self.process

    def _await(self, accept: Any, timeout: float) -> Observation:
        try:
            return super()._await(accept, timeout)
        except TorcsBridgeError as error:
            # A TORCS that is gone ends the session here, before TorcsEnv would try another.
            torcs = self.torcs
            if torcs is not None and torcs.returncode is not None:
                raise TorcsClosed(torcs.returncode, torcs.log_tail()) from error
            raise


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
    writer: DatasetWriter | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    on_event: Callable[[str, list[dict[str, float]]], None] = lambda event, summaries: None,
) -> list[dict[str, float]]:
    """Plays ``episodes`` episodes (0: until ``should_stop``) with ``source`` driving.

    Each finished episode is passed to ``writer.add_episode`` (if a writer is given) before the
    next one starts; an episode interrupted by ``should_stop``, or cut by a TORCS that failed
    (``info["bridge_error"]``), is dropped and ends the loop; one whose race was ended by
    :class:`EpisodeAbandoned` is dropped and the loop goes on with the next race.

    Args:
        env: the TORCS env.
        source: the driver.
        episodes: how many episodes to finish; 0 for no limit.
        writer: an ExpertDataset writer, or None to record nothing.
        should_stop: polled before each episode and after each step.
        on_event: called with ``"started"`` when an episode is on, ``"recorded"`` once it is
            finished and written, ``"abandoned"`` when it was dropped for a new race, and with
            the summaries so far (the list this function
            returns, so a caller keeps them should the session end by an exception).

    Returns:
        One summary per finished episode: steps, distance, mean speed, return.
    """
    summaries: list[dict[str, float]] = []
    while episodes == 0 or len(summaries) < episodes:
        if should_stop():
            break
        obs, info = env.reset()
        on_event("started", summaries)
        rows = []
        speeds = []
        try:
            while True:
                action = np.clip(np.asarray(source(obs), dtype=np.float64).reshape(2), -1.0, 1.0)
                next_obs, reward, terminated, truncated, info = env.step(action)
                rows.append((obs, action, next_obs, reward, terminated, truncated))
                speeds.append(info["speed"])
                obs = next_obs
                if terminated or truncated or should_stop():
                    break
        except EpisodeAbandoned:
            on_event("abandoned", summaries)
            continue
        if not (terminated or truncated) or info.get("bridge_error", 0.0):
            break  # interrupted: a partial episode is not a full demonstration
        if writer is not None:
            writer.add_episode(episode_tensordict(rows))
        summaries.append(
            {
                "steps": float(len(rows)),
                "distance_raced": float(info["distance_raced"]),
                "mean_speed": float(np.mean(speeds)),
                "return": float(sum(row[3] for row in rows)),
            }
        )
        on_event("recorded", summaries)
    return summaries


DEFAULT_OBSTACLES = 3
"""Parked cars of a recorded session: the number every TORCS profile races with, so that a
person's recording fits the experiment it is given to (``reproduce torcs --human PATH``)."""


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``play torcs`` beyond the dispatcher's ``--record/--episodes/--seed``."""
    parser.add_argument("--track", default=DEFAULT_TRACK)
    parser.add_argument("--car", default=DEFAULT_CAR)
    parser.add_argument(
        "--obstacles",
        type=int,
        default=DEFAULT_OBSTACLES,
        help=f"parked cars on the track (0-9; default {DEFAULT_OBSTACLES}, as the experiment's)",
    )
    parser.add_argument(
        "--seconds", type=float, default=60.0, help="episode length in simulated seconds"
    )
    parser.add_argument(
        "--player", default=None, help="pseudonym stored as the dataset's policy_id"
    )


@contextlib.contextmanager
def _stop_on_signals(devices: KeyboardGamepadInput) -> Iterator[None]:
    """Ctrl+C, a closed terminal or ``kill`` end the session like Esc: the episode in progress
    is dropped and the dataset closed. A second signal interrupts at once."""

    first: list[float] = []

    def handler(signum: int, frame: Any) -> None:
        # One kill may arrive twice (to the process and to its group, as `timeout` sends it):
        # only a signal a second after the first one is a person insisting.
        now = time.monotonic()
        if first:
            if now - first[0] > 1.0:
                raise KeyboardInterrupt
            return
        first.append(now)
        devices.quit = True

    watched = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {signum: signal.signal(signum, handler) for signum in watched}
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


class _DrivingSession:
    """The episode loop of ``play torcs`` for :func:`record_session`, and how it ended.

    Args:
        devices: the person's input.
        episodes: how many episodes to record (0: until the person stops).
        **env_kwargs: the race (track, car, obstacles, episode length) for :class:`_SessionEnv`.
    """

    def __init__(self, devices: KeyboardGamepadInput, *, episodes: int, **env_kwargs: Any) -> None:
        self.devices = devices
        self.episodes = episodes
        self.env_kwargs = env_kwargs
        self.failed: TorcsClosed | None = None
        """TORCS's exit when it failed (None when the session ended normally)."""

    def run(self, writer: DatasetWriter | None, on_episode: OnEpisode) -> list[float]:
        """Plays until the episodes are done or the person stops; returns the distances raced."""
        devices = self.devices
        verb = "recorded" if writer is not None else "finished"
        summaries: list[dict[str, float]] = []

        def on_event(event: str, so_far: list[dict[str, float]]) -> None:
            nonlocal summaries
            summaries = so_far
            if event == "abandoned":
                _say(f"episode {len(so_far) + 1} dropped: its race was ended in TORCS's menu")
            elif event == "started":
                devices.new_episode()
                devices.status = ""
                _say(f"episode {len(so_far) + 1} started: drive (arrows or gamepad)")
            else:
                last = so_far[-1]
                on_episode(len(so_far), last["distance_raced"])
                devices.status = f"episode {verb}: in TORCS press Enter until the next race is on"
                devices.pump()
                _say(
                    f"episode {len(so_far)} {verb} ({last['steps']:.0f} steps, mean speed "
                    f"{last['mean_speed']:.1f} km/h); in TORCS press Enter until the next race "
                    "is on"
                )

        env = _SessionEnv(
            devices,
            offtrack_seconds=None,
            reverse_seconds=None,
            stuck_seconds=None,
            gui=True,
            start_timeout=_PATIENCE_S,
            step_timeout=_PATIENCE_S,
            on_bridge_error="raise",
            **self.env_kwargs,
        )
        ended = "all episodes done"
        try:
            _say(f"TORCS is starting; {WAITING_TEXT}")
            play_episodes(
                env,
                devices,
                episodes=self.episodes,
                writer=writer,
                should_stop=lambda: devices.quit,
                on_event=on_event,
            )
            if devices.quit:
                ended = "stopped"
        except TorcsClosed as closed:
            ended = f"TORCS exited (code {closed.returncode})"
            # Quit Game in TORCS ends a session; any other exit is a failure to report.
            self.failed = closed if closed.returncode != 0 else None
        except SessionEnded:
            ended = "stopped"
        finally:
            env.close()
        _say(ended)
        return [summary["distance_raced"] for summary in summaries]


def play(args: argparse.Namespace) -> int:
    """Runs a recording session (see the module docstring); returns the exit code.

    The dataset stores the race (``track``, ``car``, ``obstacles``, ``episode_seconds``) and the
    devices read when the session began (``recorded_with``); each episode's score is the
    distance raced, in metres.

    Raises:
        ValueError: no display, or bad options.
    """
    if not os.environ.get("DISPLAY"):
        raise ValueError(
            "play torcs shows TORCS's 3D view and needs an X display, but $DISPLAY is not set: run "
            "it in a desktop session (or `ssh -X`); headless machines record scripted drivers "
            "with TorcsEnv instead"
        )
    track = getattr(args, "track", DEFAULT_TRACK)
    car = getattr(args, "car", DEFAULT_CAR)
    obstacles = getattr(args, "obstacles", DEFAULT_OBSTACLES)
    seconds = getattr(args, "seconds", 60.0)
    episodes = getattr(args, "episodes", 0)
    if not isinstance(episodes, int) or episodes < 0:
        raise ValueError(f"--episodes must be an int >= 0 (0: until Esc), got {episodes!r}")
    devices = KeyboardGamepadInput()
    session = _DrivingSession(
        devices,
        episodes=episodes,
        track=track,
        car=car,
        obstacles=obstacles,
        max_episode_seconds=seconds,
    )
    try:
        with _stop_on_signals(devices):
            record_session(
                args,
                session.run,
                game="torcs",
                env_id=ENV_ID,
                source=SOURCE,
                metadata={
                    "track": track,
                    "car": car,
                    "obstacles": obstacles,
                    "episode_seconds": seconds,
                    "recorded_with": devices.devices,
                },
                score_unit=" m",
            )
    finally:
        devices.close()
    if session.failed is not None:
        print(f"play torcs: {session.failed}", file=sys.stderr)
        return 1
    return 0


def _say(text: str) -> None:
    print(f"play torcs: {text}", flush=True)

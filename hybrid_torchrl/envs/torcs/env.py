"""``TorcsEnv``: the real TORCS 1.3.7 as a gymnasium env, and ``make_torcs_env`` for torchrl.

Each env owns one headless TORCS process (``torcs -r race.xml``: no window, no sound), running
as fast as the machine allows, and talks to it through the ``hybridscr`` robot's binary
lock-step protocol over UDP on ports of its own, so several envs run side by side. A reset ends
the current race and the race engine starts the next one in the same process (tens of
milliseconds); a TORCS that dies, stops answering or sends non-finite values (its physics can
blow up) is killed and started anew. "Stops answering" is judged by TORCS's CPU time, not the
wall clock (:class:`~hybrid_torchrl.envs.torcs.process.HangWatch`), so a TORCS that gets little
of a loaded machine's CPU is waited for, as it would be on an idle one.

Observation: the paper's 65 features (from the authors' released code), float32::

    angle / pi                (1)   car heading relative to the track axis
    track / 200               (19)  rangefinders to the track edges (-1/200 when off track)
    trackPos                  (1)   0 centre, +1 left edge, -1 right edge
    speedX, speedY, speedZ / 300 (3)  km/h
    wheelSpinVel / 100        (4)   rad/s
    rpm / 10000               (1)   SCR's unit (engine rad/s x 10)
    opponents / 200           (36)  nearest car in each 10-degree sector

Action: ``[steer, throttle]`` in ``[-1, 1]^2``; steer > 0 turns left, throttle > 0 accelerates and
< 0 brakes. The robot shifts gears itself (up at 90 % of the red line, down with a 4 m/s
hysteresis), so the action has no gear.

Reward: the distance raced during the step in metres (negative when driving backwards).

An episode ends (terminated) when the car is off the track (``|trackPos| > 1``) for
``offtrack_seconds``, faces backwards (``|angle| > pi/2``) while its distance raced decreases
for ``reverse_seconds``, makes less than ``stuck_distance`` metres of progress in
``stuck_seconds``, or is out of the race (damage at TORCS's limit of 10,000, or out of fuel).
It is truncated after ``max_episode_seconds`` of simulated time (60 s, as the paper's
recordings).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np

from hybrid_torchrl.envs.registration import TORCS_ENV_ID
from hybrid_torchrl.envs.torcs.paths import require_torcs
from hybrid_torchrl.envs.torcs.process import (
    BridgeLink,
    HangWatch,
    TorcsBridgeError,
    TorcsProcess,
)
from hybrid_torchrl.envs.torcs.protocol import (
    CMD_DRIVE,
    CMD_QUIT,
    CMD_RESTART,
    DEFAULT_RANGEFINDER_ANGLES,
    FIELD_SLICES,
    FLAG_CAR_OUT,
    FLAG_FIRST,
    TICK_SECONDS,
    Observation,
    encode_action,
)
from hybrid_torchrl.envs.torcs.race import (
    CAR_OUT_DAMAGE,
    DEFAULT_CAR,
    DEFAULT_TRACK,
    ObstacleGrid,
    RaceSpec,
    obstacle_grid,
)

ENV_ID = TORCS_ENV_ID
"""The gymnasium id of :class:`TorcsEnv`, registered by ``import hybrid_torchrl``."""
OBSERVATION_DIM = 65

_FEATURES: tuple[tuple[str, float], ...] = (
    ("angle", 1.0 / math.pi),
    ("track", 1.0 / 200.0),
    ("trackPos", 1.0),
    ("speedX", 1.0 / 300.0),
    ("speedY", 1.0 / 300.0),
    ("speedZ", 1.0 / 300.0),
    ("wheelSpinVel", 1.0 / 100.0),
    ("rpm", 1.0 / 10000.0),
    ("opponents", 1.0 / 200.0),
)


def _feature_layout() -> tuple[np.ndarray, np.ndarray, tuple[str, ...], dict[str, slice]]:
    index: list[int] = []
    scale: list[float] = []
    names: list[str] = []
    slices: dict[str, slice] = {}
    for field, factor in _FEATURES:
        part = FIELD_SLICES[field]
        size = part.stop - part.start
        slices[field] = slice(len(index), len(index) + size)
        index.extend(range(part.start, part.stop))
        scale.extend([factor] * size)
        names.extend([field] if size == 1 else [f"{field}_{i}" for i in range(size)])
    return np.asarray(index), np.asarray(scale), tuple(names), slices


_FEATURE_INDEX, _FEATURE_SCALE, FEATURE_NAMES, FEATURE_SLICES = _feature_layout()
"""FEATURE_NAMES: the name of each of the 65 entries (``track_9``); FEATURE_SLICES: where each
SCR field sits among them."""

TERMINATION_REASONS = ("", "off_track", "reversed", "stuck", "car_out")
"""``info["termination_code"]`` indexes this tuple ("" = not terminated)."""

OBSTACLE_CONTACT_DISTANCE = 6.0
"""Metres (centre to centre, the opponent sensors' measure) within which a damage increase is
put down to a parked car: ``car1-trb1`` is 4.52 m by 1.94 m, so two touching cars' centres are
1.9-4.9 m apart, and nothing else stands that close to a car on the track."""

INFO_KEYS = (
    "distance_raced",
    "laps",
    "speed",
    "damage",
    "collisions",
    "obstacle_collisions",
    "offtrack_events",
    "time",
    "termination_code",
    "bridge_error",
)
"""Numeric ``info`` entries of every step (``make_torcs_env`` copies them into tensordicts)."""

log = logging.getLogger(__name__)


def is_obstacle_contact(damage_gain: float, opponents: np.ndarray) -> bool:
    """Whether a tick's damage increase came from a parked car: the damage grew while the
    nearest car the opponent sensors see (metres) is within :data:`OBSTACLE_CONTACT_DISTANCE`.

    ``collisions`` counts every tick whose damage grows (walls, kerbs, cars);
    ``obstacle_collisions`` counts those of them that this rule puts down to a parked car.
    """
    return damage_gain > 0.0 and float(np.min(opponents)) < OBSTACLE_CONTACT_DISTANCE


def paper_features(values: np.ndarray) -> np.ndarray:
    """The 65 scaled features of a raw observation vector (see the module docstring)."""
    return (values[_FEATURE_INDEX] * _FEATURE_SCALE).astype(np.float32)


class TorcsEnv(gym.Env):
    """The real TORCS racing simulator, headless, one car driven by the agent.

    Args:
        track: TORCS track name (``hybrid-torchrl torcs tracks`` lists them).
        car: car model of the driven car.
        obstacles: parked cars standing on the track ahead of the car (0-9), as the paper's
            stationary bots.
        obstacle_spacing: mean metres between consecutive parked cars.
        obstacle_jitter: in ``[0, 1)``: how far each episode's gaps may stray from their mean
            (:func:`~hybrid_torchrl.envs.torcs.race.obstacle_grid`).
        start_spread: metres (needs obstacles): each episode's whole grid, the car and its
            parked cars, starts further back along the track by a distance drawn in
            ``[0, start_spread]`` from the same ``(seed, episode)``; 0: every episode starts at
            the same place.
        seed: seed of the obstacle placements (``reset(seed=...)`` sets it anew): episode ``k``
            after seeding parks its cars by ``obstacle_grid`` of ``(seed, k)``, whether or not
            TORCS was restarted in between.
        max_episode_seconds: simulated seconds before truncation.
        action_repeat: robot ticks per step (0.02 or 0.022 s of simulated time each, 0.0211 s on
            average: TORCS rounds its 10 simulation steps of 0.002 s).
        offtrack_seconds: off the track this long terminates; None never terminates for it.
        reverse_seconds: facing backwards while going backwards this long terminates; None: never.
        stuck_seconds: window for the progress check; None disables it.
        stuck_distance: metres of progress required within ``stuck_seconds``.
        rangefinder_angles: the 19 track rangefinder angles in degrees (positive = right).
        races_per_process: resets served by one TORCS process before it is started anew.
        step_timeout: how long TORCS may take to answer before it counts as hung: seconds of
            its CPU time, or of wall time in which it sat nearly idle (:class:`HangWatch`), so
            that a busy machine does not change which step a slow TORCS is given up at.
        start_timeout: the same for a new TORCS process's first observation.
        on_bridge_error: ``"truncate"``: a dead or hung TORCS, or one whose simulation sent
            non-finite values, ends the episode as truncated with ``info["bridge_error"] == 1``
            (the observation is the last finite one) and the next reset starts a new TORCS;
            ``"raise"``:
            step raises :class:`TorcsBridgeError` (the next reset still recovers).
        gui: run TORCS's 3D interface (needs ``$DISPLAY``; a person starts the race in its menu).
        robot_timeout: seconds the robot waits for an action before TORCS leaves by itself;
            None (the default): it waits as long as this process lives, so an env may sit idle
            while a learner trains (a TORCS whose client process died leaves within a second).

    Raises:
        TorcsNotInstalledError: TORCS or the robot is missing (run
            ``hybrid-torchrl torcs install``).
        ValueError: a bad argument, naming it.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        *,
        track: str = DEFAULT_TRACK,
        car: str = DEFAULT_CAR,
        obstacles: int = 0,
        obstacle_spacing: float = 80.0,
        obstacle_jitter: float = 0.5,
        start_spread: float = 0.0,
        seed: int = 0,
        max_episode_seconds: float = 60.0,
        action_repeat: int = 1,
        offtrack_seconds: float | None = 0.5,
        reverse_seconds: float | None = 0.2,
        stuck_seconds: float | None = 5.0,
        stuck_distance: float = 2.0,
        rangefinder_angles: Sequence[float] = DEFAULT_RANGEFINDER_ANGLES,
        races_per_process: int = 500,
        step_timeout: float = 10.0,
        start_timeout: float = 60.0,
        on_bridge_error: str = "truncate",
        gui: bool = False,
        robot_timeout: float | None = None,
    ) -> None:
        super().__init__()
        if not max_episode_seconds > 0:
            raise ValueError(f"max_episode_seconds must be > 0, got {max_episode_seconds!r}")
        if not isinstance(action_repeat, int) or action_repeat < 1:
            raise ValueError(f"action_repeat must be an int >= 1, got {action_repeat!r}")
        for name, value in (
            ("offtrack_seconds", offtrack_seconds),
            ("reverse_seconds", reverse_seconds),
            ("stuck_seconds", stuck_seconds),
        ):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be > 0 or None, got {value!r}")
        if len(rangefinder_angles) != 19 or not all(-180 <= a <= 180 for a in rangefinder_angles):
            raise ValueError(
                f"rangefinder_angles must be 19 angles in [-180, 180], got {rangefinder_angles!r}"
            )
        if on_bridge_error not in ("truncate", "raise"):
            raise ValueError(
                f"on_bridge_error must be 'truncate' or 'raise', got {on_bridge_error!r}"
            )
        for name, value in (
            ("step_timeout", step_timeout),
            ("start_timeout", start_timeout),
            ("robot_timeout", 1.0 if robot_timeout is None else robot_timeout),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0 seconds, got {value!r}")
        self.spec_race = RaceSpec(
            track=track,
            car=car,
            obstacles=obstacles,
            obstacle_spacing=obstacle_spacing,
            obstacle_jitter=obstacle_jitter,
            start_spread=start_spread,
            races=races_per_process,
            seed=seed,
        )
        self.installation = require_torcs()
        self.spec_race.validate(self.installation)
        self.max_episode_seconds = float(max_episode_seconds)
        self.action_repeat = action_repeat
        self._offtrack_ticks = _ticks(offtrack_seconds)
        self._reverse_ticks = _ticks(reverse_seconds)
        self._stuck_ticks = _ticks(stuck_seconds)
        self.stuck_distance = float(stuck_distance)
        self.rangefinder_angles = tuple(float(a) for a in rangefinder_angles)
        self.step_timeout = float(step_timeout)
        self.start_timeout = float(start_timeout)
        self.on_bridge_error = on_bridge_error
        self.gui = gui
        self.robot_timeout = None if robot_timeout is None else float(robot_timeout)
        self.resend_interval = 0.25

        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBSERVATION_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

        self._link = BridgeLink()
        self._process: TorcsProcess | None = None
        self._last: Observation | None = None
        self._features = np.zeros(OBSERVATION_DIM, np.float32)
        self._episode_over = True
        self.restarts = 0
        """TORCS processes started after the first one (crashes, hangs, exhausted race files)."""
        self.placement_seed = seed
        self.episode_index = -1
        """Episodes started since the placement seed was set, minus one: the current one."""
        self._races_planned: tuple[int, int, int] | None = None  # seed, first episode, races
        self._races_done = 0
        self.termination_reason = ""
        self._start_time = 0.0
        self._reset_counters(0.0, 0.0)

    # -- gymnasium API ----------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode: a new race in the running TORCS, or a new TORCS if it is gone.

        ``options={"relaunch": True}`` forces a new TORCS process. ``seed`` sets the obstacle
        placements' seed and counts episodes from it anew; with obstacles, a running TORCS whose
        race file holds other placements is then started anew (seconds, not milliseconds).
        """
        super().reset(seed=seed)
        if seed is not None:
            self.set_placement_seed(seed)
        episode = self.episode_index + 1
        relaunch = bool(options and options.get("relaunch")) or not self._plans(episode)
        errors: list[str] = []
        for _ in range(3):
            try:
                if relaunch or self._process is None or not self._process.alive():
                    self._launch()
                    timeout = self.start_timeout
                else:
                    self._request_restart()
                    timeout = self.step_timeout
                old = self._last.episode if self._last is not None else None
                obs = self._await(
                    lambda o, old=old: bool(o.flags & FLAG_FIRST) and o.episode != old, timeout
                )
                self._races_done += 1
                # A race can start from a blown-up state as well as reach one; its NaN features
                # would reach the agent's networks and come back as NaN actions.
                _check_finite(obs)
                break
            except TorcsBridgeError as error:
                errors.append(str(error))
                finished = self._process is not None and self._process.returncode == 0
                self._drop_process()
                # A TORCS that ran out of races leaves with 0: start the next one quietly.
                relaunch = True
                if not finished:
                    log.warning("TORCS failed, starting it again: %s", error)
        else:
            raise TorcsBridgeError(
                "TORCS could not start an episode 3 times:\n" + "\n---\n".join(errors)
            )
        self.episode_index = episode
        self._last = obs
        self._episode_over = False
        self.termination_reason = ""
        self._reset_counters(obs["distRaced"], obs["damage"])
        self._start_time = obs["time"]
        self._features = paper_features(obs.values)
        return self._features.copy(), self._info(obs, 0)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._episode_over or self._last is None:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,):
            raise ValueError(
                f"action must be 2 numbers [steer, throttle], got shape {action.shape}"
            )
        steer, throttle = float(action[0]), float(action[1])
        if not (math.isfinite(steer) and math.isfinite(throttle)):
            raise ValueError(f"action must be 2 finite numbers [steer, throttle], got {action!r}")
        steer = min(max(steer, -1.0), 1.0)
        throttle = min(max(throttle, -1.0), 1.0)
        accel, brake = max(throttle, 0.0), max(-throttle, 0.0)
        reward, code = 0.0, 0
        obs = self._last
        try:
            for _ in range(self.action_repeat):
                if obs.flags & FLAG_CAR_OUT:
                    break
                self._link.send(
                    encode_action(
                        obs.episode,
                        obs.tick,
                        CMD_DRIVE,
                        steer=steer,
                        accel=accel,
                        brake=brake,
                    )
                )
                episode, tick = obs.episode, obs.tick + 1
                obs = self._await(
                    lambda o, e=episode, t=tick: o.episode == e and o.tick == t, self.step_timeout
                )
                _check_finite(obs)
                gained, code = self._advance(obs)
                reward += gained
                if code or self._out_of_time(obs):
                    break
        except TorcsBridgeError as error:
            self._drop_process()
            self._episode_over = True
            if self.on_bridge_error == "raise":
                raise
            log.warning("TORCS failed mid-episode, truncating it: %s", error)
            info = self._info(self._last, 0)
            info["bridge_error"] = np.float64(1.0)
            return self._features.copy(), reward, False, True, info
        self._last = obs
        self._features = paper_features(obs.values)
        terminated = code != 0
        truncated = not terminated and self._out_of_time(obs)
        self._episode_over = terminated or truncated
        self.termination_reason = TERMINATION_REASONS[code]
        return self._features.copy(), reward, terminated, truncated, self._info(obs, code)

    def close(self) -> None:
        if self._process is not None and self._process.alive() and self._last is not None:
            with contextlib.suppress(OSError):
                self._link.send(encode_action(self._last.episode, self._last.tick, CMD_QUIT))
        self._drop_process()
        self._link.close()
        super().close()

    def __del__(self) -> None:
        # At interpreter teardown there is nobody left to report an error to.
        with contextlib.suppress(Exception):
            self._drop_process()

    # -- what the bridge knows beyond the 65 features ---------------------------------------------

    @property
    def raw(self) -> Observation | None:
        """The last raw observation (every SCR field plus position, time, laps)."""
        return self._last

    @property
    def process(self) -> TorcsProcess | None:
        """The running TORCS process (tests kill it to check recovery)."""
        return self._process

    def set_placement_seed(self, seed: int) -> None:
        """Seeds the obstacle placements; the next episode is episode 0 of ``seed``."""
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        self.placement_seed, self.episode_index = int(seed), -1

    @property
    def obstacle_grid(self) -> ObstacleGrid:
        """Where the current episode's parked cars stand (see :func:`obstacle_grid`)."""
        return obstacle_grid(
            replace(self.spec_race, seed=self.placement_seed), max(self.episode_index, 0)
        )

    # -- internals --------------------------------------------------------------------------------

    def _plans(self, episode: int) -> bool:
        """Whether the running TORCS's next race is episode ``episode`` of the placement seed."""
        if self._process is None or self._races_planned is None:
            return True  # nothing runs: the next reset launches anyway
        if not self.spec_race.obstacles:
            return True  # every race is the same
        seed, first, races = self._races_planned
        return seed == self.placement_seed and first + self._races_done == episode

    def _launch(self) -> None:
        if self._process is not None:
            self._drop_process()
            self.restarts += 1
        elif self._last is not None:
            self.restarts += 1
        self._link.robot = None
        self._link.last_sent = None
        self._last = None
        episode = self.episode_index + 1
        spec = replace(self.spec_race, seed=self.placement_seed, first_episode=episode)
        self._races_planned = (self.placement_seed, episode, spec.races)
        self._races_done = 0
        self._process = TorcsProcess(
            self.installation,
            spec,
            {
                "HYBRID_TORCS_MODE": "binary",
                "HYBRID_TORCS_HOST": self._link.host,
                "HYBRID_TORCS_PORT": str(self._link.port),
                "HYBRID_TORCS_TIMEOUT": str(self.robot_timeout or 0),
                "HYBRID_TORCS_ANGLES": ",".join(f"{a:g}" for a in self.rangefinder_angles),
            },
            gui=self.gui,
        )

    def _request_restart(self) -> None:
        last = self._last
        assert last is not None
        self._link.send(encode_action(last.episode, last.tick, CMD_RESTART))

    def _drop_process(self) -> None:
        if self._process is not None:
            self._process.close()
            self._process = None

    def _await(self, accept: Any, timeout: float) -> Observation:
        """The first observation ``accept`` takes; TorcsBridgeError if TORCS dies or hangs."""
        process = self._process
        assert process is not None
        link = self._link
        watch = HangWatch(timeout, process.cpu_seconds, now=_now)
        while True:
            # Receive before judging: an answer already waiting is taken however long this
            # process itself was held up.
            obs = link.receive(self.resend_interval)
            if obs is not None and accept(obs):
                return obs
            if obs is None and not process.alive():
                raise TorcsBridgeError(
                    f"TORCS (pid {process.pid}) exited with code {process.returncode}; its log "
                    f"ends with:\n{process.log_tail()}"
                )
            hung = watch.verdict()
            if hung is not None:
                raise TorcsBridgeError(
                    f"TORCS (pid {process.pid}) {hung}; its log {process.log_path} ends "
                    f"with:\n{process.log_tail()}"
                )
            last = self._last
            if obs is None:
                if last is not None:
                    link.ask_resend(last.episode, last.tick)
            elif last is not None and obs.episode == last.episode and obs.tick == last.tick:
                link.resend_last()  # the robot did not get our answer to this observation

    def _out_of_time(self, obs: Observation) -> bool:
        # Simulated time, not ticks: TORCS calls robots every 0.02 s or 0.022 s (float rounding
        # of 10 simulation steps of 0.002 s), 0.0211 s on average.
        return float(obs.values[_TIME]) - self._start_time >= self.max_episode_seconds - 1e-6

    def _reset_counters(self, distance: float, damage: float) -> None:
        self._offtrack_run = 0
        self._reverse_run = 0
        self._offtrack_events = 0
        self._collisions = 0
        self._obstacle_collisions = 0
        self._prev_distance = distance
        self._prev_damage = damage
        self._was_off = False
        self._history: collections.deque[float] = collections.deque(
            [distance], maxlen=(self._stuck_ticks or 0) + 1
        )

    def _advance(self, obs: Observation) -> tuple[float, int]:
        """Counts one tick into the episode; returns (distance gained, termination code)."""
        values = obs.values
        distance = float(values[_DIST])
        gained = distance - self._prev_distance
        self._prev_distance = distance
        damage = float(values[_DAMAGE])
        if damage > self._prev_damage:
            self._collisions += 1
            if is_obstacle_contact(damage - self._prev_damage, values[_OPPONENTS]):
                self._obstacle_collisions += 1
        self._prev_damage = damage
        off = abs(float(values[_TRACK_POS])) > 1.0
        if off and not self._was_off:
            self._offtrack_events += 1
        self._was_off = off
        self._offtrack_run = self._offtrack_run + 1 if off else 0
        backwards = math.cos(float(values[_ANGLE])) < 0.0 and gained < 0.0
        self._reverse_run = self._reverse_run + 1 if backwards else 0
        self._history.append(distance)
        if obs.flags & FLAG_CAR_OUT or damage >= CAR_OUT_DAMAGE:
            return gained, 4
        if self._offtrack_ticks and self._offtrack_run >= self._offtrack_ticks:
            return gained, 1
        if self._reverse_ticks and self._reverse_run >= self._reverse_ticks:
            return gained, 2
        if (
            self._stuck_ticks
            and len(self._history) == self._history.maxlen
            and distance - self._history[0] < self.stuck_distance
        ):
            return gained, 3
        return gained, 0

    def _info(self, obs: Observation, code: int) -> dict[str, Any]:
        values = obs.values
        # numpy scalars (floats to gymnasium users) because torchrl's info reader wants dtypes.
        info: dict[str, Any] = {
            "distance_raced": values[_DIST],
            "laps": values[_LAPS],
            "speed": values[_SPEED],
            "damage": values[_DAMAGE],
            "collisions": self._collisions,
            "obstacle_collisions": self._obstacle_collisions,
            "offtrack_events": self._offtrack_events,
            "time": values[_TIME],
            "termination_code": code,
            "bridge_error": 0.0,
        }
        info = {key: np.float64(value) for key, value in info.items()}
        info["termination_reason"] = TERMINATION_REASONS[code]
        return info


_DIST = FIELD_SLICES["distRaced"].start
_DAMAGE = FIELD_SLICES["damage"].start
_OPPONENTS = FIELD_SLICES["opponents"]
_TRACK_POS = FIELD_SLICES["trackPos"].start
_ANGLE = FIELD_SLICES["angle"].start
_LAPS = FIELD_SLICES["laps"].start
_SPEED = FIELD_SLICES["speedX"].start
_TIME = FIELD_SLICES["time"].start


def _check_finite(obs: Observation) -> None:
    """Raises TorcsBridgeError when TORCS sent non-finite values. Its physics can blow up (seen
    in a race with parked cars, 18 s in: position, speed and angle became NaN and the damage
    read -2^31); the race cannot go on from such a state, and NaN features would reach the
    agent's networks."""
    if np.isfinite(obs.values).all():
        return
    bad = [name for name, part in FIELD_SLICES.items() if not np.isfinite(obs.values[part]).all()]
    raise TorcsBridgeError(
        f"TORCS's simulation sent non-finite values at tick {obs.tick} of race {obs.episode} "
        f"(its physics blew up) in {', '.join(bad)}"
    )


def _ticks(seconds: float | None) -> int:
    return 0 if seconds is None else max(1, round(seconds / TICK_SECONDS))


_now = time.monotonic

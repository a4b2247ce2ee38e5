"""Scripted TORCS drivers that read the 65-feature observation and write ``[steer, throttle]``.

:class:`CenterLineDriver` is a strong, deterministic baseline: it steers toward the track axis
and sets its speed from the free distance straight ahead. :class:`TorcsHumanProxy` is a scripted
stand-in for a person (a *human proxy*, not a human: data it records is labelled
``"human_proxy"``): it sees the road late (delayed observations), corners slower, brakes earlier,
steers smoothly but with a wandering error, and drives around parked cars: when one comes within
``avoid_distance`` ahead, it judges (with an error) where the car stands across the road, picks
the wider side once and holds that line until it has passed (:func:`sight_obstacle`).

Both are torchrl policies (``TensorDictModuleBase``: ``"observation"`` in, ``"action"`` out) and
work on any batch shape. They assume :data:`DEFAULT_RANGEFINDER_ANGLES`: the rangefinder straight
ahead is ``track_9``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from hybrid_torchrl.envs.torcs.env import FEATURE_SLICES, OBSERVATION_DIM
from hybrid_torchrl.envs.torcs.protocol import DEFAULT_RANGEFINDER_ANGLES

SOURCE = "human_proxy"
"""Dataset source label of :class:`TorcsHumanProxy` recordings."""

_ANGLE = FEATURE_SLICES["angle"].start
_TRACK = FEATURE_SLICES["track"]
_TRACK_POS = FEATURE_SLICES["trackPos"].start
_SPEED_X = FEATURE_SLICES["speedX"].start
_AHEAD = _TRACK.start + 9  # the 0-degree rangefinder
_OPPONENTS = FEATURE_SLICES["opponents"]
_RAY_ANGLES = np.radians(DEFAULT_RANGEFINDER_ANGLES)  # positive: right of the heading
# The opponent sensors' 36 sectors of 10 degrees, clockwise (right) from straight behind: the
# bearing of each sector's middle, positive to the right of the heading.
_SECTOR_BEARINGS = np.radians(-175.0 + 10.0 * np.arange(36))
_PASSING_DISTANCE = 15.0
"""Metres within which a parked car beside or ahead of the car (bearing within 90 degrees) still
counts as being passed: the driver holds its line until the car is behind it."""
_MAX_LINE = 0.8
"""The farthest from the centre (``|trackPos|``) that a driver puts its line around a car."""
_MAX_PASSING_HEADING = 0.15
"""Radians (8.6 degrees): the steepest heading to the track axis a driver takes toward its
passing line; steeper, a driver acting 0.12 s late overshoots the line and leaves the road."""


@dataclass(frozen=True)
class DriverParams:
    """How a scripted driver drives.

    Args:
        steer_lock: radians of wheel angle at full steer (``car1-trb1``: 0.366), to turn a heading
            error into a steer command.
        centre_gain: steer toward the centre line per unit of ``trackPos``.
        steer_gain: multiplies the steer command; below 1 a driver corrects more gently (which a
            driver with a long reaction time needs, or it weaves).
        max_speed: km/h on a free road.
        corner_speed: km/h the driver allows where the road ahead is short.
        deceleration: m/s^2 the driver plans to brake with: how early it slows for a bend.
        margin: metres of road ahead kept free when planning a stop.
        speed_gain: throttle per km/h of speed error.
        reaction_steps: steps between what happens and what the driver acts on (0: none).
        steer_smoothing: in ``[0, 1)``: share of the previous steer kept each step.
        steer_noise: standard deviation of a slowly wandering steer error.
        noise_correlation: in ``[0, 1)``: share of the previous error kept each step.
        avoid_distance: metres: a parked car ahead (within ``avoid_cone``) closer than this makes
            the driver pick a side to pass it on, late and once (0: it never steers around cars;
            :class:`CenterLineDriver` does not).
        avoid_cone: degrees either side of the heading within which a car counts as ahead.
        avoid_gain: radians of heading toward the chosen line per unit of ``trackPos`` off it
            (in place of ``centre_gain`` while passing a car), at most 0.15 rad.
        avoid_noise: standard deviation of the error, as a share of the road's width, in where
            the driver judges a parked car to stand when it picks its side: sometimes it picks a
            line too close and brushes the car.
    """

    steer_lock: float = 0.366
    centre_gain: float = 0.5
    steer_gain: float = 1.0
    max_speed: float = 230.0
    corner_speed: float = 75.0
    deceleration: float = 9.0
    margin: float = 15.0
    speed_gain: float = 0.08
    reaction_steps: int = 0
    steer_smoothing: float = 0.0
    steer_noise: float = 0.0
    noise_correlation: float = 0.0
    avoid_distance: float = 0.0
    avoid_cone: float = 30.0
    avoid_gain: float = 1.0
    avoid_noise: float = 0.0

    def __post_init__(self) -> None:
        positive = (
            "steer_lock",
            "steer_gain",
            "max_speed",
            "corner_speed",
            "deceleration",
            "speed_gain",
            "avoid_gain",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        for name in ("centre_gain", "margin", "steer_noise", "avoid_distance", "avoid_noise"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not value >= 0:
                raise ValueError(f"{name} must be a number >= 0, got {value!r}")
        for name in ("steer_smoothing", "noise_correlation"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0 <= value < 1:
                raise ValueError(f"{name} must be in [0, 1), got {value!r}")
        if not isinstance(self.avoid_cone, (int, float)) or not 0 < self.avoid_cone <= 90:
            raise ValueError(
                f"avoid_cone must be a number in (0, 90] degrees, got {self.avoid_cone!r}"
            )
        if self.avoid_distance > 200.0:
            raise ValueError(
                "avoid_distance must be <= 200 m (the opponent sensors' range), got "
                f"{self.avoid_distance!r}"
            )
        if not isinstance(self.reaction_steps, int) or self.reaction_steps < 0:
            raise ValueError(f"reaction_steps must be an int >= 0, got {self.reaction_steps!r}")


HUMAN_PROXY_PARAMS = DriverParams(
    steer_gain=0.5,
    max_speed=170.0,
    corner_speed=65.0,
    deceleration=7.0,
    margin=25.0,
    speed_gain=0.05,
    reaction_steps=6,  # 0.12 s at one step per tick
    steer_smoothing=0.2,
    steer_noise=0.03,
    noise_correlation=0.97,
    avoid_distance=40.0,
    avoid_noise=0.05,
)
"""The proxy's defaults: corner speed 65 instead of 75 km/h, braking planned at 7 instead of
9 m/s^2, top speed 170 km/h, 0.12 s reaction time, half the steering gain (a longer delay or a
stiffer hand makes a delayed driver weave off the road), a drifting steering error: slower and
less steady than the centre-line driver, and still on the road. Parked cars: it picks its side
40 m before one (about 2 s at its usual speed there), misjudging where the car stands by 5 % of
the road's width (0.75 m on g-track-1) on average."""


def sight_obstacle(
    features: np.ndarray, params: DriverParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a driver sees of parked cars in 65-feature observations ``[..., 65]``.

    Returns ``(ahead, across, near)``: the distance in metres of the nearest car within
    ``params.avoid_cone`` of the heading (NaN: none); where it
    stands across the road, as a share of the road's width from the left edge (0) to the right
    edge (1) (NaN: none, or the road's edges not in sight); and the distance of the nearest car
    with a bearing within 90 degrees (NaN: none), the one being passed.

    The opponent sensors give a car's distance and a 10-degree sector; the car is put at the
    sector's middle. The track rangefinders give points of the road's edges: sweeping from
    the leftmost ray to the rightmost, the rays hit the left edge up to the longest one and the
    right edge after it, also in a bend. The edges' lateral positions at the car's distance
    ahead (interpolated between those points) place it across the road.
    """
    batch = features.shape[:-1]
    flat = features.reshape(-1, features.shape[-1])
    ahead = np.full(len(flat), np.nan)
    across = np.full(len(flat), np.nan)
    near = np.full(len(flat), np.nan)
    if params.avoid_distance <= 0:
        return ahead.reshape(batch), across.reshape(batch), near.reshape(batch)
    opponents = flat[:, _OPPONENTS] * 200.0
    front = np.abs(_SECTOR_BEARINGS) < math.pi / 2
    cone = np.abs(_SECTOR_BEARINGS) < math.radians(params.avoid_cone)
    for row in np.flatnonzero(opponents[:, front].min(axis=1) < 199.0):
        seen = opponents[row]
        near[row] = seen[front].min()
        in_cone = np.where(cone, seen, np.inf)
        sector = int(np.argmin(in_cone))
        distance = in_cone[sector]
        if distance >= 199.0:
            continue
        ahead[row] = distance
        across[row] = _across_road(flat[row, _TRACK] * 200.0, distance, _SECTOR_BEARINGS[sector])
    return ahead.reshape(batch), across.reshape(batch), near.reshape(batch)


def _across_road(rays: np.ndarray, distance: float, bearing: float) -> float:
    """Where a point ``distance`` m away at ``bearing`` (radians, right positive) stands across
    the road seen by ``rays`` (metres along :data:`_RAY_ANGLES`): 0 left edge, 1 right edge."""
    if np.any(rays < 0):
        return math.nan  # off the track: no edges in sight
    far = int(np.argmax(rays))
    x, y = rays * np.cos(_RAY_ANGLES), rays * np.sin(_RAY_ANGLES)
    left, right = slice(0, far), slice(far + 1, len(rays))
    if far == 0 or far == len(rays) - 1:
        return math.nan
    px, py = distance * math.cos(bearing), distance * math.sin(bearing)
    order_left, order_right = np.argsort(x[left]), np.argsort(x[right])
    xl, yl = x[left][order_left], y[left][order_left]
    xr, yr = x[right][order_right], y[right][order_right]
    y_left, y_right = np.interp(px, xl, yl), np.interp(px, xr, yr)
    # Beyond the last point of one edge (few rays reach it, e.g. the outer one when the car
    # points across the road), that edge runs beside the other at the width seen where both
    # are in sight.
    if px > xr[-1] and xl[-1] > xr[-1]:
        y_right = y_left + (yr[-1] - np.interp(xr[-1], xl, yl))
    elif px > xl[-1] and xr[-1] > xl[-1]:
        y_left = y_right - (np.interp(xl[-1], xr, yr) - yl[-1])
    if not y_right > y_left:
        return math.nan
    return float(np.clip((py - y_left) / (y_right - y_left), 0.0, 1.0))


def passing_line(across: np.ndarray) -> np.ndarray:
    """The ``trackPos`` to pass a car standing at ``across`` (0 left edge, 1 right edge): the
    middle of the wider gap beside it, at most :data:`_MAX_LINE` from the centre."""
    share = np.where(across > 0.5, across / 2.0, (1.0 + across) / 2.0)
    return np.clip(1.0 - 2.0 * share, -_MAX_LINE, _MAX_LINE)


def control(
    features: np.ndarray,
    params: DriverParams,
    line: np.ndarray | None = None,
    obstacle: np.ndarray | None = None,
) -> np.ndarray:
    """``[steer, throttle]`` for 65-feature observations of any batch shape ``[..., 65]``.

    ``line``: the ``trackPos`` to steer to, per batch entry (NaN: the centre line, steered to
    with ``centre_gain``; else with ``avoid_gain``). ``obstacle``: metres to a parked car the
    driver is passing (NaN: none), whose speed it plans as for a bend that close.
    """
    angle = features[..., _ANGLE] * math.pi
    track_pos = features[..., _TRACK_POS]
    speed = features[..., _SPEED_X] * 300.0
    ahead = features[..., _AHEAD] * 200.0
    off_track = ahead < 0  # rangefinders read -1 off the track
    if line is None:
        lateral = params.centre_gain * track_pos
    else:
        passing = ~np.isnan(line)
        toward = params.avoid_gain * (track_pos - np.where(passing, line, 0.0))
        toward = np.clip(toward, -_MAX_PASSING_HEADING, _MAX_PASSING_HEADING)
        lateral = np.where(passing, toward, params.centre_gain * track_pos)
    steer = params.steer_gain * (angle - lateral) / params.steer_lock
    if obstacle is not None:
        ahead = np.where(np.isnan(obstacle) | off_track, ahead, np.fmin(ahead, obstacle))
    free = np.maximum(ahead - params.margin, 0.0)
    # Fastest speed from which the driver can still slow to corner speed in the free distance.
    corner = params.corner_speed / 3.6
    target = np.sqrt(corner * corner + 2.0 * params.deceleration * free) * 3.6
    target = np.minimum(target, params.max_speed)
    target = np.where(off_track, 0.5 * params.corner_speed, target)
    throttle = np.clip((target - speed) * params.speed_gain, -1.0, 1.0)
    return np.stack([np.clip(steer, -1.0, 1.0), throttle], axis=-1)


class _ScriptedDriver(TensorDictModuleBase):
    """A torchrl policy reading ``"observation"`` and writing ``"action"``."""

    def __init__(self, params: DriverParams) -> None:
        super().__init__()
        if not isinstance(params, DriverParams):
            raise ValueError(f"params must be a DriverParams, got {type(params).__name__}")
        self.params = params
        self.in_keys = ["observation"]
        self.out_keys = ["action"]

    def act(self, features: np.ndarray, is_init: np.ndarray | None = None) -> np.ndarray:
        """``[..., 2]`` actions for ``[..., 65]`` features; ``is_init`` marks new episodes."""
        return control(np.asarray(features, dtype=np.float64), self.params)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        if obs.shape[-1] != OBSERVATION_DIM:
            raise ValueError(
                f"observation must have {OBSERVATION_DIM} features, got shape {list(obs.shape)}"
            )
        is_init = tensordict.get("is_init", None)
        init = None if is_init is None else is_init.detach().cpu().numpy().reshape(obs.shape[:-1])
        action = self.act(obs.detach().cpu().numpy().astype(np.float64), init)
        tensordict.set("action", torch.as_tensor(action, dtype=torch.float32, device=obs.device))
        return tensordict


class CenterLineDriver(_ScriptedDriver):
    """Follows the track axis at the speed the road ahead allows; deterministic, no memory.

    Args:
        params: driving parameters; the defaults make a fast, clean driver.

    Examples:
        >>> import numpy as np
        >>> driver = CenterLineDriver()
        >>> driver.act(np.zeros(65)).shape
        (2,)
    """

    def __init__(self, params: DriverParams | None = None) -> None:
        super().__init__(params or DriverParams())


class TorcsHumanProxy(_ScriptedDriver):
    """A scripted human-like driver (a human proxy): late, cautious and a little unsteady.

    It acts on the observation of ``reaction_steps`` steps ago, low-passes its steering and adds
    a slowly drifting steering error, and plans with a lower corner speed and gentler braking
    than :class:`CenterLineDriver`. A parked car within ``avoid_distance`` ahead makes it pick,
    once, the wider side of the road beside where it judges the car to stand (judged with an
    ``avoid_noise`` error, so some lines are too close), steer to the middle of that gap and hold
    it until the car is behind it (:func:`sight_obstacle`, :func:`passing_line`); a car further
    on that comes into sight next gets a side of its own. Its memory restarts where ``"is_init"`` is set (add torchrl's
    ``InitTracker``, as :func:`make_torcs_env` does) or when the batch shape changes.

    Args:
        params: driving parameters; defaults to :data:`HUMAN_PROXY_PARAMS`.
        seed: seed of the steering error.
    """

    source = SOURCE

    def __init__(self, params: DriverParams | None = None, *, seed: int = 0) -> None:
        super().__init__(params or HUMAN_PROXY_PARAMS)
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self._judge_rng = np.random.default_rng([seed, 1])  # apart from the steering error's
        self._history: np.ndarray | None = None  # [reaction_steps + 1, *batch, 65]
        self._steer: np.ndarray | None = None
        self._noise: np.ndarray | None = None
        self._line: np.ndarray | None = None  # trackPos to pass the car in sight; NaN: none
        self._passing: np.ndarray | None = None  # distance of the car being passed; NaN: none
        self._watched: np.ndarray | None = None  # distance of the car watched ahead; NaN: none
        self._watch_sum: np.ndarray | None = None  # weighted sum of where it seemed to stand
        self._watch_n: np.ndarray | None = None  # sum of the weights
        self._error: np.ndarray | None = None  # misjudgement of where it stands

    def reset(self) -> None:
        """Forgets everything seen so far (a new episode for every batch entry)."""
        self._history = self._steer = self._noise = None
        self._line = self._passing = self._watched = self._watch_sum = None
        self._watch_n = self._error = None

    def with_params(self, **changes: float) -> TorcsHumanProxy:
        """A new proxy with some parameters changed."""
        return TorcsHumanProxy(replace(self.params, **changes), seed=self.seed)

    def act(self, features: np.ndarray, is_init: np.ndarray | None = None) -> np.ndarray:
        features = np.asarray(features, dtype=np.float64)
        batch = features.shape[:-1]
        p = self.params
        if self._history is None or self._history.shape[1:-1] != batch:
            self._history = np.repeat(features[None], p.reaction_steps + 1, axis=0)
            self._steer = np.zeros(batch)
            self._noise = np.zeros(batch)
            self._line = np.full(batch, np.nan)
            self._passing = np.full(batch, np.nan)
            self._watched = np.full(batch, np.nan)
            self._watch_sum = np.zeros(batch)
            self._watch_n = np.zeros(batch)
            self._error = np.zeros(batch)
        elif is_init is not None and np.any(is_init):
            mask = np.asarray(is_init, dtype=bool).reshape(batch)
            self._history = np.where(mask[None, ..., None], features[None], self._history)
            self._steer = np.where(mask, 0.0, self._steer)
            self._noise = np.where(mask, 0.0, self._noise)
            self._line = np.where(mask, np.nan, self._line)
            self._passing = np.where(mask, np.nan, self._passing)
            self._watched = np.where(mask, np.nan, self._watched)
            self._watch_sum = np.where(mask, 0.0, self._watch_sum)
            self._watch_n = np.where(mask, 0.0, self._watch_n)
            self._error = np.where(mask, 0.0, self._error)
        # Shift in the newest observation; act on the oldest one.
        self._history = np.concatenate([self._history[1:], features[None]], axis=0)
        seen = self._history[0]
        if p.avoid_distance > 0:
            self._pick_lines(seen)
            near = np.where(self._watched <= p.avoid_distance, self._watched, np.nan)
            action = control(seen, p, self._line, near)
        else:
            action = control(seen, p)
        shock = (
            self._rng.standard_normal(batch) * p.steer_noise * math.sqrt(1 - p.noise_correlation**2)
        )
        self._noise = p.noise_correlation * self._noise + shock
        self._steer = p.steer_smoothing * self._steer + (1 - p.steer_smoothing) * action[..., 0]
        action[..., 0] = np.clip(self._steer + self._noise, -1.0, 1.0)
        return action

    def _pick_lines(self, seen: np.ndarray) -> None:
        """Updates each entry's passing line from what it sees (:func:`sight_obstacle`)."""
        p = self.params
        ahead, across, near = sight_obstacle(seen, p)
        # Watch the car ahead as it comes closer: where it seems to stand, averaged over the
        # looks from 1.5 avoid_distance on with weights 1 / distance^2 (a sector is 10 degrees
        # wide: 7 m across at 40 m, the whole road at 85 m). A jump in distance is another car.
        seen_ok = ~np.isnan(ahead) & ~np.isnan(across) & (ahead <= 1.5 * p.avoid_distance)
        same = seen_ok & (ahead <= self._watched + 10.0)
        start = seen_ok & ~same
        weight = np.where(seen_ok, 1.0 / np.maximum(np.nan_to_num(ahead, nan=1.0), 1.0) ** 2, 0.0)
        look = weight * np.nan_to_num(across)
        self._watch_sum = np.where(same, self._watch_sum + look, np.where(start, look, 0.0))
        self._watch_n = np.where(same, self._watch_n + weight, np.where(start, weight, 0.0))
        self._watched = np.where(seen_ok, ahead, np.nan)
        # The car being passed is the nearest one in front until it drops behind: the nearest
        # distance then jumps to the next car's (or there is none), and the line is given up.
        holding = ~np.isnan(self._line) & (near <= self._passing + 10.0)
        self._line = np.where(holding, self._line, np.nan)
        self._passing = np.where(holding, near, np.nan)
        close = (self._watch_n > 0) & (self._watched <= p.avoid_distance)
        # A car within reach, with no line held: pick a side, once, from a misjudged position.
        fresh = np.isnan(self._line) & close
        if np.any(fresh):
            error = p.avoid_noise * self._judge_rng.standard_normal(ahead.shape)
            self._error = np.where(fresh, error, self._error)
        mean = self._watch_sum / np.where(self._watch_n > 0, self._watch_n, 1.0)
        judged = np.clip(mean + self._error, 0.0, 1.0)
        # A held line that the car seen closer turns out to cross (centres within a fifth of
        # the road apart): a driver sees the collision coming and takes the other side.
        crossing = ~fresh & close & (np.abs((1.0 - self._line) / 2.0 - judged) < 0.2)
        pick = fresh | crossing
        self._line = np.where(pick, passing_line(judged), self._line)
        self._passing = np.where(pick, near, self._passing)

"""Wire formats of the ``hybridscr`` robot: its binary lock-step protocol and SCR text.

The binary protocol (used by :class:`~hybrid_torchrl.envs.torcs.TorcsEnv`) sends one
little-endian observation packet (:data:`OBS_HEADER` then :data:`NUM_VALUES` float64) per robot
tick and expects one :data:`ACT_STRUCT` packet back. A tick is 0.02 s of simulated time, or
0.022 s when TORCS's float sum of its 0.002 s steps falls just short. The field order of an
observation is :data:`OBSERVATION_FIELDS`, mirrored from ``robot/protocol.h``.

SCR is the text protocol of the Simulated Car Racing championship (gym_torcs and snakeoil speak
it); the helpers here are what a minimal SCR client needs.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Mapping, Sequence

import numpy as np

PROTOCOL_VERSION = 1
OBS_MAGIC = 0x314F5448  # "HTO1"
ACT_MAGIC = 0x31415448  # "HTA1"

FLAG_FIRST = 1 << 0
"""The first tick of an episode (a race)."""
FLAG_CAR_OUT = 1 << 1
"""The car is eliminated, broken or out of fuel: the robot ends the race by itself."""
FLAG_RACE_OVER = 1 << 2
"""The car finished the race's laps."""

CMD_DRIVE = 0
CMD_RESTART = 1
CMD_QUIT = 2
CMD_RESEND = 3

GEAR_AUTO = 100
"""Gear value asking the robot to shift by itself."""

TICK_SECONDS = 0.02
"""Nominal simulated time between two robot calls in TORCS 1.3.7 (``RCM_MAX_DT_ROBOTS``); the
real gap is 0.02 or 0.022 s (0.0211 s on average), so time limits use the simulated clock."""

OBSERVATION_FIELDS: tuple[tuple[str, int], ...] = (
    ("angle", 1),
    ("curLapTime", 1),
    ("damage", 1),
    ("distFromStart", 1),
    ("distRaced", 1),
    ("focus", 5),
    ("fuel", 1),
    ("gear", 1),
    ("lastLapTime", 1),
    ("opponents", 36),
    ("racePos", 1),
    ("rpm", 1),
    ("speedX", 1),
    ("speedY", 1),
    ("speedZ", 1),
    ("track", 19),
    ("trackPos", 1),
    ("wheelSpinVel", 4),
    ("z", 1),
    # beyond SCR
    ("time", 1),
    ("laps", 1),
    ("posX", 1),
    ("posY", 1),
    ("yaw", 1),
    ("trackLength", 1),
    ("segWidth", 1),
    ("carState", 1),
    ("steerApplied", 1),
    ("accelApplied", 1),
    ("brakeApplied", 1),
)
"""(name, size) of each observation field, in wire order; the first 19 are SCR's sensors."""

SCR_FIELDS = OBSERVATION_FIELDS[:19]


def _offsets() -> dict[str, slice]:
    out, start = {}, 0
    for name, size in OBSERVATION_FIELDS:
        out[name] = slice(start, start + size)
        start += size
    return out


FIELD_SLICES: dict[str, slice] = _offsets()
NUM_VALUES = sum(size for _, size in OBSERVATION_FIELDS)

OBS_HEADER = struct.Struct("<6I")  # magic, version, episode, tick, flags, pad
OBS_SIZE = OBS_HEADER.size + 8 * NUM_VALUES
ACT_STRUCT = struct.Struct("<4I5d2i")  # magic, episode, tick, cmd, 5 doubles, gear, meta

DEFAULT_RANGEFINDER_ANGLES: tuple[float, ...] = (
    -45, -19, -12, -7, -4, -2.5, -1.7, -1, -0.5, 0, 0.5, 1, 1.7, 2.5, 4, 7, 12, 19, 45,
)  # fmt: skip
"""gym_torcs's 19 rangefinder angles in degrees (positive = right of the car's heading)."""


class Observation:
    """One decoded observation packet: header fields and the raw value vector."""

    __slots__ = ("episode", "tick", "flags", "values")

    def __init__(self, episode: int, tick: int, flags: int, values: np.ndarray) -> None:
        self.episode = episode
        self.tick = tick
        self.flags = flags
        self.values = values

    def __getitem__(self, name: str) -> float | np.ndarray:
        """A field by its :data:`OBSERVATION_FIELDS` name: a float or an array."""
        part = self.values[FIELD_SLICES[name]]
        return float(part[0]) if part.size == 1 else part

    def as_dict(self) -> dict[str, float | list[float]]:
        return {
            name: (self[name] if size == 1 else self[name].tolist())
            for name, size in OBSERVATION_FIELDS
        }


def decode_observation(data: bytes) -> Observation | None:
    """The observation in ``data``, or None if ``data`` is not one (wrong size or magic)."""
    if len(data) != OBS_SIZE:
        return None
    magic, version, episode, tick, flags, _ = OBS_HEADER.unpack_from(data)
    if magic != OBS_MAGIC or version != PROTOCOL_VERSION:
        return None
    values = np.frombuffer(data, dtype="<f8", count=NUM_VALUES, offset=OBS_HEADER.size)
    return Observation(episode, tick, flags, values)


def encode_action(
    episode: int,
    tick: int,
    cmd: int = CMD_DRIVE,
    *,
    steer: float = 0.0,
    accel: float = 0.0,
    brake: float = 0.0,
    clutch: float = 0.0,
    focus: float = 360.0,
    gear: int = GEAR_AUTO,
) -> bytes:
    """One action packet answering observation ``tick`` of ``episode``."""
    return ACT_STRUCT.pack(
        ACT_MAGIC, episode, tick, cmd, steer, accel, brake, clutch, focus, gear, 0
    )


# ---- SCR text ----------------------------------------------------------------------------------

_SCR_GROUP = re.compile(r"\(([A-Za-z]+)((?:\s+[-+0-9.eE]+)*)\)")


def format_scr_init(
    angles: Sequence[float] = DEFAULT_RANGEFINDER_ANGLES, client_id: str = "SCR"
) -> str:
    """The SCR identification message: ``SCR(init a1 ... a19)``."""
    if len(angles) != 19:
        raise ValueError(f"SCR needs 19 rangefinder angles, got {len(angles)}")
    return f"{client_id}(init {' '.join(f'{a:g}' for a in angles)})"


def parse_scr(text: str) -> dict[str, list[float]]:
    """Parses ``(name v1 v2 ...)(name v)...`` into ``{name: [values]}``."""
    return {m.group(1): [float(v) for v in m.group(2).split()] for m in _SCR_GROUP.finditer(text)}


def format_scr_action(action: Mapping[str, float]) -> str:
    """``(accel a)(brake b)(gear g)(steer s)(clutch c)(focus f)(meta m)`` from a mapping."""
    defaults = {
        "accel": 0.0,
        "brake": 0.0,
        "gear": 1,
        "steer": 0.0,
        "clutch": 0.0,
        "focus": 0,
        "meta": 0,
    }
    unknown = set(action) - set(defaults)
    if unknown:
        raise ValueError(
            f"unknown SCR action fields {sorted(unknown)}; expected {sorted(defaults)}"
        )
    merged = {**defaults, **action}
    return "".join(f"({k} {merged[k]:g})" for k in defaults)

"""Race files for TORCS: the race XML, the robot XML and the private TORCS "local dir".

Each TORCS process gets a folder of its own (its ``-l`` local dir): ``config/raceengine.xml``,
``drivers/hybridscr/hybridscr.xml`` (which car each robot index drives) and ``race.xml``. TORCS
reads a robot's XML from the local dir before its data dir, so the car is chosen per process and
nothing is written to ``~/.torcs``.

Obstacles are extra instances of the ``hybridscr`` robot (indices 1-9) that hold the brake where
the starting grid puts them: they come first in the driver list, so they stand ahead of the
driven car, on the left and right third of the track. Each race of the file has a starting grid
of its own (TORCS reads the grid from the section of the race it starts), drawn by
:func:`obstacle_grid` from ``(seed, episode)``: which side the first car stands on and the gaps
between the cars, so that envs seeded apart (recording, validation, evaluation) meet different
placements, the same ones for every agent, and a TORCS process runs many placements without a
restart. The driven car starts at the same place of the track in every race, unless
``start_spread`` moves each race's whole grid back along the track by a distance of its own.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from string import Template

import numpy as np

from hybrid_torchrl.envs.torcs.paths import ROBOT_NAME, TEMPLATE_DIR, TorcsInstallation

DEFAULT_TRACK = "g-track-1"
DEFAULT_CAR = "car1-trb1"
MAX_OBSTACLES = 9
"""TORCS gives a robot module 10 interfaces: one drives, nine can park."""
MAX_GRID_LENGTH = 900.0
"""Metres the starting grid may reach back from the start line. TORCS loops forever placing a
car further back than the track is long; the shortest Debian track (mixed-1) is 1014 m."""
CAR_OUT_DAMAGE = 10000.0
"""The damage at which TORCS takes a car out of a race by default; the env ends an episode there
(``car_out``) and the race file sets TORCS's own limit far above it (see race_section.xml)."""
_TORCS_MAX_DAMAGE = 1_000_000_000
MIN_OBSTACLE_GAP_SHARE = 0.5
"""Consecutive cars of a drawn grid stand at least this share of ``obstacle_spacing`` apart along
the track, so two parked cars never block both sides of the road at once."""

_COLOURS = ((0.1, 0.4, 1.0), (1.0, 0.5, 0.0))  # driven car, parked cars


@dataclass(frozen=True)
class RaceSpec:
    """What to race: track, car and parked obstacles.

    Args:
        track: a TORCS track name (``hybrid-torchrl torcs tracks`` lists them).
        car: the driven car's model, e.g. ``car1-trb1``.
        obstacles: parked cars on the track, 0 to 9.
        obstacle_spacing: mean metres between consecutive cars on the grid.
        obstacle_jitter: in ``[0, 1)``: each race draws its grid's two gaps (see
            :func:`obstacle_grid`) uniformly within ``1 +- obstacle_jitter`` of their mean; 0
            keeps them fixed (the side of the first car is drawn either way).
        obstacle_car: the parked cars' model; defaults to ``car``.
        laps: race length; large so that a race only ends when the client ends it.
        races: races (episodes) per TORCS process before it is started anew.
        start_distance: the least metres from the start line to the first car of the grid.
        start_spread: metres: each race moves its whole grid (parked cars and driven car
            together, their gaps unchanged) further back from the start line by a distance
            drawn uniformly in ``[0, start_spread]`` from ``(seed, episode)``, so that the
            races start, and meet their parked cars, on different stretches of the track
            (needs obstacles: without them every race of a file is the same); 0: every race
            starts at the same place.
        seed: seed of the obstacle placements.
        first_episode: the episode (counted from the seed) that the file's first race is;
            race ``k`` (from 0) is episode ``first_episode + k``.
    """

    track: str = DEFAULT_TRACK
    car: str = DEFAULT_CAR
    obstacles: int = 0
    obstacle_spacing: float = 80.0
    obstacle_jitter: float = 0.5
    obstacle_car: str | None = None
    laps: int = 1000
    races: int = 500
    start_distance: float = 25.0
    start_spread: float = 0.0
    seed: int = 0
    first_episode: int = 0

    def validate(self, installation: TorcsInstallation) -> str:
        """Checks every field against the installation; returns the track's category.

        Raises:
            ValueError: naming the bad field, its value and what is allowed.
        """
        tracks = installation.tracks()
        if self.track not in tracks:
            raise ValueError(f"unknown TORCS track {self.track!r}; installed: {sorted(tracks)}")
        cars = installation.cars()
        for name, value in (("car", self.car), ("obstacle_car", self.obstacle_car or self.car)):
            if value not in cars:
                raise ValueError(f"unknown TORCS {name} {value!r}; installed: {cars}")
        if not isinstance(self.obstacles, int) or not 0 <= self.obstacles <= MAX_OBSTACLES:
            raise ValueError(
                f"obstacles must be an int in [0, {MAX_OBSTACLES}], got {self.obstacles!r}"
            )
        if not self.obstacle_spacing > 5.0:
            raise ValueError(
                f"obstacle_spacing must be > 5 m (a car length), got {self.obstacle_spacing!r}"
            )
        if not isinstance(self.obstacle_jitter, (int, float)) or not (
            0.0 <= self.obstacle_jitter < 1.0
        ):
            raise ValueError(
                f"obstacle_jitter must be a number in [0, 1), got {self.obstacle_jitter!r}"
            )
        for name in ("seed", "first_episode"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        if not isinstance(self.laps, int) or self.laps < 1:
            raise ValueError(f"laps must be an int >= 1, got {self.laps!r}")
        if not isinstance(self.races, int) or self.races < 1:
            raise ValueError(f"races must be an int >= 1, got {self.races!r}")
        if not self.start_distance >= 0.0:
            raise ValueError(f"start_distance must be >= 0 m, got {self.start_distance!r}")
        if not self.start_spread >= 0.0:
            raise ValueError(f"start_spread must be >= 0 m, got {self.start_spread!r}")
        if self.start_spread and not self.obstacles:
            raise ValueError("start_spread needs obstacles (without them every race is the same)")
        grid = self.driven_car_distance + self.start_spread
        if grid > MAX_GRID_LENGTH:
            raise ValueError(
                f"the grid would reach {grid:.0f} m behind the start line (start_distance + "
                "obstacles * obstacle_spacing * (1 + obstacle_jitter) + start_spread); at most "
                f"{MAX_GRID_LENGTH:.0f} m fits every track"
            )
        if self.obstacles and _track_fixes_grid(installation.track_xml(self.track)):
            raise ValueError(
                f"track {self.track!r} sets its own starting grid, which would move the obstacles; "
                "pick another track for obstacles (e.g. g-track-1, forza, e-track-3)"
            )
        return tracks[self.track]

    @property
    def driven_car_distance(self) -> float:
        """Metres from the driven car's starting place back to the start line (every race; with
        ``start_spread``, the nearest of the races' starting places)."""
        return self.start_distance + self.obstacles * self.obstacle_spacing * (
            1.0 + self.obstacle_jitter
        )


@dataclass(frozen=True)
class ObstacleGrid:
    """One race's starting grid in TORCS's terms (``Starting Grid`` of the race section).

    Car ``i`` of the driver list (the parked cars, then the driven car) stands
    ``to_start + (i // rows) * column_distance + (i % rows) * column_offset`` metres behind the
    start line, on the ``pole`` side's third of the track for even ``i`` and the other third for
    odd ``i`` (TORCS's ``initStartingGrid``).
    """

    pole: str
    rows: int
    to_start: float
    column_distance: float
    column_offset: float

    def distances(self, cars: int) -> list[float]:
        """Metres behind the start line of each of ``cars`` cars, in driver-list order."""
        return [
            self.to_start
            + (i // self.rows) * self.column_distance
            + (i % self.rows) * self.column_offset
            for i in range(cars)
        ]

    def sides(self, cars: int) -> list[str]:
        """``"left"``/``"right"``: the third of the track each car stands on (one row: centre)."""
        if self.rows == 1:
            return ["centre"] * cars
        other = "right" if self.pole == "left" else "left"
        return [self.pole if i % 2 == 0 else other for i in range(cars)]


def obstacle_grid(spec: RaceSpec, episode: int) -> ObstacleGrid:
    """The grid of episode ``episode`` of ``spec.seed``: the same for the same pair.

    Draws from a generator seeded by ``(spec.seed, episode)``: the pole side (so the first
    parked car stands on the left or right third) and the two gaps, ``column_offset`` (next car,
    other side) around ``obstacle_spacing`` and ``column_distance`` (next car, same side) around
    twice that, each within ``1 +- obstacle_jitter`` of its mean, redrawn until consecutive cars
    stand at least :data:`MIN_OBSTACLE_GAP_SHARE` ``* obstacle_spacing`` apart and the driven
    car is the last. The grid then moves so that the driven car starts
    :attr:`RaceSpec.driven_car_distance` behind the start line in every race: the parked cars'
    places on the track and around the car change, the car's own start does not. With
    ``spec.start_spread`` the whole grid then moves back by a distance in ``[0, start_spread]``
    from a generator of its own, so the grids of a spec without spread stay as they are.
    """
    if spec.obstacles == 0:
        return ObstacleGrid("right", 1, spec.start_distance, spec.obstacle_spacing, 0.0)
    rng = np.random.default_rng([spec.seed, episode])
    pole = "left" if rng.random() < 0.5 else "right"
    n, mean, jitter = spec.obstacles, spec.obstacle_spacing, spec.obstacle_jitter
    least = MIN_OBSTACLE_GAP_SHARE * mean
    for _ in range(1000):
        offset, column = rng.uniform(1.0 - jitter, 1.0 + jitter, size=2) * (mean, 2.0 * mean)
        offset, column = round(float(offset), 3), round(float(column), 3)
        grid = ObstacleGrid(pole, 2, 0.0, column, offset)
        places = grid.distances(n + 1)
        ahead = sorted(places[:-1])
        gaps = np.diff([*ahead, places[-1]])
        if places[-1] > ahead[-1] and gaps.min() >= least:
            break
    else:  # pragma: no cover - unreachable for jitter < 1 (the mean grid passes)
        offset, column = mean, 2.0 * mean
        grid = ObstacleGrid(pole, 2, 0.0, column, offset)
        places = grid.distances(n + 1)
    to_start = spec.driven_car_distance - places[-1]
    if spec.start_spread:
        to_start += float(np.random.default_rng([spec.seed, episode, 1]).uniform(0.0, 1.0)) * (
            spec.start_spread
        )
    return ObstacleGrid(pole, 2, round(to_start, 3), column, offset)


def _track_fixes_grid(track_xml: Path) -> bool:
    text = re.sub(r"<!--.*?-->", "", track_xml.read_text(errors="replace"), flags=re.S)
    return re.search(r'<section\s+name\s*=\s*"Starting Grid"', text) is not None


def _render(template: str, **values: object) -> str:
    return Template((TEMPLATE_DIR / template).read_text()).substitute(**values)


def robot_xml(installation: TorcsInstallation, car: str, obstacle_car: str) -> str:
    """The robot description: index 0 drives ``car``, indices 1-9 park ``obstacle_car``."""
    entries = []
    for index in range(MAX_OBSTACLES + 1):
        red, green, blue = _COLOURS[0 if index == 0 else 1]
        name = ROBOT_NAME if index == 0 else f"{ROBOT_NAME} parked {index}"
        desc = "UDP-driven car" if index == 0 else "parked car"
        entries.append(
            f'      <section name="{index}">\n'
            f'        <attstr name="name" val="{name}"/>\n'
            '        <attstr name="team" val="hybrid-torchrl"/>\n'
            f'        <attstr name="desc" val="{desc}"/>\n'
            '        <attstr name="author" val="hybrid-torchrl"/>\n'
            f'        <attstr name="car name" val="{car if index == 0 else obstacle_car}"/>\n'
            f'        <attnum name="race number" val="{index + 1}"/>\n'
            f'        <attnum name="red" val="{red}"/>\n'
            f'        <attnum name="green" val="{green}"/>\n'
            f'        <attnum name="blue" val="{blue}"/>\n'
            "      </section>"
        )
    return _render(
        "robot.xml",
        dtd=installation.data_dir / "config" / "params.dtd",
        robot=ROBOT_NAME,
        robots="\n".join(entries),
    )


def _race_section(name: str, spec: RaceSpec, grid: ObstacleGrid) -> str:
    return _render(
        "race_section.xml",
        name=name,
        laps=spec.laps,
        max_damage=_TORCS_MAX_DAMAGE,
        pole=grid.pole,
        rows=grid.rows,
        to_start=grid.to_start,
        column_distance=grid.column_distance,
        column_offset=grid.column_offset,
    )


def race_xml(installation: TorcsInstallation, spec: RaceSpec) -> str:
    """The race file for ``torcs -r``: ``spec.races`` races on one track, race ``k`` with the
    grid of episode ``spec.first_episode + k`` (:func:`obstacle_grid`); without obstacles one
    race section serves them all."""
    category = spec.validate(installation)
    if spec.obstacles:
        names = [f"Quick Race {k + 1}" for k in range(spec.races)]
        grids = [obstacle_grid(spec, spec.first_episode + k) for k in range(spec.races)]
    else:
        names, grids = ["Quick Race"], [obstacle_grid(spec, 0)]
    races = "\n".join(
        f'    <section name="{i}">\n'
        f'      <attstr name="name" val="{names[(i - 1) % len(names)]}"/>\n'
        "    </section>"
        for i in range(1, spec.races + 1)
    )
    sections = "\n\n".join(
        _race_section(name, spec, grid) for name, grid in zip(names, grids, strict=True)
    )
    # Obstacles first, the driven car last: car i stands (to_start + i * spacing) m back.
    order = [*range(1, spec.obstacles + 1), 0]
    drivers = "\n".join(
        f'    <section name="{pos}">\n'
        f'      <attnum name="idx" val="{idx}"/>\n'
        f'      <attstr name="module" val="{ROBOT_NAME}"/>\n'
        "    </section>"
        for pos, idx in enumerate(order, start=1)
    )
    return _render(
        "race.xml",
        dtd=installation.data_dir / "config" / "params.dtd",
        track=spec.track,
        category=category,
        obstacles=spec.obstacles,
        races=races,
        race_sections=sections,
        first_race=names[0],
        robot=ROBOT_NAME,
        drivers=drivers,
    )


def prepare_local_dir(
    directory: Path, installation: TorcsInstallation, spec: RaceSpec, *, gui: bool = False
) -> Path:
    """Fills ``directory`` as a TORCS local dir for ``spec``; returns the race file's path.

    With ``gui`` the folder also gets what TORCS's 3D interface reads (screen, sound and menu
    settings, via TORCS's own ``setup_linux.sh``) and the race becomes its Quick Race.
    """
    race = race_xml(installation, spec)  # validates first: nothing is written for a bad spec
    directory.mkdir(parents=True, exist_ok=True)
    if gui:
        setup = installation.lib_dir / "setup_linux.sh"
        subprocess.run(
            ["bash", str(setup), str(directory)],
            cwd=installation.data_dir,
            check=True,
            capture_output=True,
        )
    (directory / "config").mkdir(exist_ok=True)
    shutil.copyfile(
        installation.data_dir / "config" / "raceengine.xml", directory / "config" / "raceengine.xml"
    )
    robot_dir = directory / "drivers" / ROBOT_NAME
    robot_dir.mkdir(parents=True, exist_ok=True)
    (robot_dir / f"{ROBOT_NAME}.xml").write_text(
        robot_xml(installation, spec.car, spec.obstacle_car or spec.car)
    )
    race_path = directory / "race.xml"
    race_path.write_text(race)
    if gui:
        _watch_driven_car(directory / "config" / "graph.xml")
        raceman = directory / "config" / "raceman"
        raceman.mkdir(parents=True, exist_ok=True)
        (raceman / "quickrace.xml").write_text(race)
    return race_path


WATCH_CAMERA = (1, 0)
"""(camera list, camera) of TORCS's 3D view in a person's session: a chase camera behind the car
in TORCS 1.3.7's numbering. TORCS's default, list 9, is its TV director, which jumps between
trackside cameras: no view to drive by."""


def _watch_driven_car(graph_xml: Path) -> None:
    """Makes TORCS's 3D view follow the driven car from behind.

    Without it TORCS follows the race leader, which is the first parked car when there are
    obstacles, with its TV director's cameras.
    """
    text = graph_xml.read_text()
    cam_list, cam = WATCH_CAMERA
    screen = (
        '    <section name="0">\n'
        f'      <attstr name="current driver" val="{ROBOT_NAME}"/>\n'
        f'      <attnum name="camera head list" val="{cam_list}"/>\n'
        f'      <attnum name="camera" val="{cam}"/>\n'
        "    </section>\n"
    )
    marker = '<section name="Display Mode">\n'
    if marker not in text:
        raise ValueError(f"{graph_xml} has no Display Mode section to set TORCS's camera in")
    graph_xml.write_text(text.replace(marker, marker + screen, 1))

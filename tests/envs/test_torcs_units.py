"""TORCS bridge pieces that need no simulator: wire formats, features, drivers, race files,
the checks of an installation."""

from __future__ import annotations

import math
import os
import re
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from hybrid_torchrl.envs.torcs import protocol  # noqa: E402
from hybrid_torchrl.envs.torcs.drivers import (  # noqa: E402
    HUMAN_PROXY_PARAMS,
    CenterLineDriver,
    DriverParams,
    TorcsHumanProxy,
    control,
    passing_line,
    sight_obstacle,
)
from hybrid_torchrl.envs.torcs.env import (  # noqa: E402
    FEATURE_NAMES,
    FEATURE_SLICES,
    OBSERVATION_DIM,
    OBSTACLE_CONTACT_DISTANCE,
    is_obstacle_contact,
    paper_features,
)
from hybrid_torchrl.envs.torcs.paths import ROBOT_SOURCE_DIR, TorcsInstallation  # noqa: E402
from hybrid_torchrl.envs.torcs.process import HangWatch  # noqa: E402
from hybrid_torchrl.envs.torcs.race import (  # noqa: E402
    MIN_OBSTACLE_GAP_SHARE,
    RaceSpec,
    obstacle_grid,
    race_xml,
    robot_xml,
)

# ---- wire format ---------------------------------------------------------------------------------


def _camel_to_enum(name: str) -> str:
    return "F_" + re.sub(r"([A-Z])", r"_\1", name).upper()


def test_observation_fields_match_the_robot_header():
    header = (ROBOT_SOURCE_DIR / "protocol.h").read_text()
    enum = re.search(r"enum Field \{(.*?)\};", header, re.S).group(1)
    names = re.findall(r"^\s*(F_[A-Z_]+)", enum, re.M)
    assert names[-1] == "F_COUNT"
    assert names[:-1] == [_camel_to_enum(name) for name, _ in protocol.OBSERVATION_FIELDS]
    version = int(re.search(r"kProtocolVersion = (\d+);", header).group(1))
    assert version == protocol.PROTOCOL_VERSION
    assert protocol.NUM_VALUES == 90 and protocol.OBS_SIZE == 24 + 8 * 90


def test_observation_roundtrip_and_rejections():
    values = np.arange(protocol.NUM_VALUES, dtype="<f8")
    data = protocol.OBS_HEADER.pack(protocol.OBS_MAGIC, protocol.PROTOCOL_VERSION, 7, 42, 3, 0)
    data += values.tobytes()
    obs = protocol.decode_observation(data)
    assert (obs.episode, obs.tick, obs.flags) == (7, 42, 3)
    assert obs["angle"] == 0.0 and obs["curLapTime"] == 1.0
    np.testing.assert_array_equal(obs["track"], values[protocol.FIELD_SLICES["track"]])
    assert len(obs["opponents"]) == 36 and obs["brakeApplied"] == protocol.NUM_VALUES - 1
    assert protocol.decode_observation(data[:-8]) is None
    wrong_magic = (
        protocol.OBS_HEADER.pack(1, protocol.PROTOCOL_VERSION, 7, 42, 3, 0) + values.tobytes()
    )
    assert protocol.decode_observation(wrong_magic) is None
    action = protocol.encode_action(7, 42, protocol.CMD_DRIVE, steer=-0.5, accel=1.0)
    fields = protocol.ACT_STRUCT.unpack(action)
    assert fields[:4] == (protocol.ACT_MAGIC, 7, 42, 0) and fields[4] == -0.5 and fields[5] == 1.0
    assert fields[9] == protocol.GEAR_AUTO and len(action) == 4 * 4 + 5 * 8 + 2 * 4


def test_scr_text_helpers():
    assert protocol.format_scr_init().startswith("SCR(init -45 -19 -12")
    with pytest.raises(ValueError, match="19 rangefinder angles"):
        protocol.format_scr_init([0.0] * 5)
    parsed = protocol.parse_scr("(angle 0.5)(track 1 2 3.5e1)(gear -1)")
    assert parsed == {"angle": [0.5], "track": [1.0, 2.0, 35.0], "gear": [-1.0]}
    text = protocol.format_scr_action({"accel": 1, "steer": -0.25, "meta": 1})
    assert text == "(accel 1)(brake 0)(gear 1)(steer -0.25)(clutch 0)(focus 0)(meta 1)"
    with pytest.raises(ValueError, match="unknown SCR action fields"):
        protocol.format_scr_action({"throttle": 1})


def test_paper_features_scale_each_field():
    values = np.zeros(protocol.NUM_VALUES)
    s = protocol.FIELD_SLICES
    values[s["angle"]] = math.pi / 2
    values[s["track"]] = np.linspace(0, 180, 19)
    values[s["trackPos"]] = -0.4
    values[s["speedX"]], values[s["speedY"]], values[s["speedZ"]] = 150.0, -30.0, 3.0
    values[s["wheelSpinVel"]] = [10, 20, 30, 40]
    values[s["rpm"]] = 5000.0
    values[s["opponents"]] = 200.0
    values[s["distRaced"]] = 1234.0  # not a feature
    features = paper_features(values)
    assert features.shape == (OBSERVATION_DIM,) and features.dtype == np.float32
    assert len(FEATURE_NAMES) == 65 and FEATURE_NAMES[1] == "track_0"
    f = FEATURE_SLICES
    assert features[f["angle"]] == pytest.approx(0.5)
    np.testing.assert_allclose(features[f["track"]], np.linspace(0, 180, 19) / 200, rtol=1e-6)
    assert features[f["trackPos"]] == pytest.approx(-0.4)
    np.testing.assert_allclose(
        features[f["speedX"].start : f["speedZ"].stop], [0.5, -0.1, 0.01], rtol=1e-6
    )
    np.testing.assert_allclose(features[f["wheelSpinVel"]], [0.1, 0.2, 0.3, 0.4], rtol=1e-6)
    assert features[f["rpm"]] == pytest.approx(0.5)
    np.testing.assert_allclose(features[f["opponents"]], 1.0)


# ---- drivers ------------------------------------------------------------------------------------


def _features(angle=0.0, track_pos=0.0, speed=0.0, ahead=200.0):
    f = np.zeros(OBSERVATION_DIM)
    f[FEATURE_SLICES["angle"]] = angle / math.pi
    f[FEATURE_SLICES["trackPos"]] = track_pos
    f[FEATURE_SLICES["speedX"]] = speed / 300.0
    f[FEATURE_SLICES["track"]] = ahead / 200.0
    return f


def test_centre_line_control_law():
    p = DriverParams()
    # Road bends left (positive angle): steer left; car left of the centre: steer right.
    assert control(_features(angle=0.1), p)[0] == pytest.approx(0.1 / p.steer_lock)
    assert control(_features(track_pos=0.4), p)[0] == pytest.approx(-0.5 * 0.4 / p.steer_lock)
    assert control(_features(angle=1.0), p)[0] == 1.0  # clipped
    # Free road: full throttle; 150 km/h with 20 m ahead: brake.
    assert control(_features(speed=50.0), p)[1] == 1.0
    ahead, speed = 60.0, 100.0
    target = math.sqrt((p.corner_speed / 3.6) ** 2 + 2 * p.deceleration * (ahead - p.margin)) * 3.6
    expected = np.clip((target - speed) * p.speed_gain, -1, 1)
    assert control(_features(speed=speed, ahead=ahead), p)[1] == pytest.approx(expected)
    assert control(_features(speed=150.0, ahead=20.0), p)[1] == -1.0
    batch = np.stack([_features(angle=0.1), _features(speed=300.0, ahead=10.0)])
    assert control(batch, p).shape == (2, 2)


def test_driver_params_are_checked():
    with pytest.raises(ValueError, match="steer_smoothing"):
        DriverParams(steer_smoothing=1.0)
    with pytest.raises(ValueError, match="reaction_steps"):
        DriverParams(reaction_steps=-1)
    with pytest.raises(ValueError, match="max_speed"):
        DriverParams(max_speed=0)


def test_human_proxy_reacts_late_and_is_labelled():
    proxy = TorcsHumanProxy(DriverParams(reaction_steps=3, steer_noise=0.0))
    assert proxy.source == "human_proxy"
    straight, bend = _features(), _features(angle=0.2)
    steers = [proxy.act(straight)[0] for _ in range(5)]
    steers += [proxy.act(bend)[0] for _ in range(5)]
    # The bend is seen 3 steps late.
    assert steers[:8] == [0.0] * 8
    assert steers[8] == pytest.approx(0.2 / 0.366)
    # is_init restarts the memory: the bend is forgotten, the new straight acted on late.
    proxy.act(bend, is_init=np.array(True))
    assert proxy.act(straight)[0] == pytest.approx(0.2 / 0.366)


def test_human_proxy_defaults_are_slower_and_noisy():
    assert HUMAN_PROXY_PARAMS.corner_speed < DriverParams().corner_speed
    assert HUMAN_PROXY_PARAMS.reaction_steps > 0 and HUMAN_PROXY_PARAMS.steer_noise > 0
    a, b = TorcsHumanProxy(seed=1), TorcsHumanProxy(seed=2)
    steer_a = [a.act(_features())[0] for _ in range(50)]
    steer_b = [b.act(_features())[0] for _ in range(50)]
    assert steer_a != steer_b and max(map(abs, steer_a)) > 0


def test_drivers_are_torchrl_policies():
    td = TensorDict({"observation": torch.zeros(4, OBSERVATION_DIM)}, batch_size=[4])
    out = CenterLineDriver()(td)
    assert out["action"].shape == (4, 2) and out["action"].dtype == torch.float32
    td["is_init"] = torch.ones(4, 1, dtype=torch.bool)
    assert TorcsHumanProxy()(td)["action"].shape == (4, 2)
    with pytest.raises(ValueError, match="65 features"):
        CenterLineDriver()(TensorDict({"observation": torch.zeros(3)}, batch_size=[]))


# ---- race files ---------------------------------------------------------------------------------


@pytest.fixture
def fake_torcs(tmp_path: Path) -> TorcsInstallation:
    data = tmp_path / "data"
    for category, track, grid in (
        ("road", "plain", ""),
        ("road", "fixed", '<section name="Starting Grid"/>'),
    ):
        folder = data / "tracks" / category / track
        folder.mkdir(parents=True)
        (folder / f"{track}.xml").write_text(
            f'<params>{grid}<!-- <section name="Starting Grid"> --></params>'
        )
    for car in ("car1-trb1", "car2"):
        (data / "cars" / car).mkdir(parents=True)
        (data / "cars" / car / f"{car}.xml").write_text("<params/>")
    (data / "config").mkdir()
    (data / "config" / "raceengine.xml").write_text("<params/>")
    lib = tmp_path / "lib"
    lib.mkdir()
    return TorcsInstallation(lib_dir=lib, data_dir=data)


def _grids(text: str) -> list[tuple[str, ...]]:
    """(pole, rows, to start, column distance, column offset) of each race section."""
    return re.findall(
        r'<section name="Starting Grid">\s*<attstr name="pole position side" val="(\w+)"/>\s*'
        r'<attnum name="rows" val="([\d.]+)"/>\s*<attnum name="distance to start" val="([-\d.]+)"/>'
        r'\s*<attnum name="distance between columns" val="([\d.]+)"/>\s*'
        r'<attnum name="offset within a column" val="([\d.]+)"/>',
        text,
    )


def test_race_xml_orders_obstacles_ahead(fake_torcs):
    spec = RaceSpec(track="plain", obstacles=2, obstacle_spacing=50.0, races=3)
    text = race_xml(fake_torcs, spec)
    races = re.findall(r'<attstr name="name" val="(Quick Race[^"]*)"/>', text)
    assert races == ["Quick Race", "Quick Race 1", "Quick Race 2", "Quick Race 3"]  # header
    drivers = re.findall(r'<attnum name="idx" val="(\d+)"/>', text)
    assert drivers == ["1", "2", "0"]  # parked cars first, the driven car last
    grids = _grids(text)
    assert len(grids) == 3 and all(g[1] == "2" for g in grids)
    for k, (pole, _, to_start, column, offset) in enumerate(grids):
        grid = obstacle_grid(spec, k)
        assert (pole, float(to_start), float(column), float(offset)) == (
            grid.pole,
            grid.to_start,
            grid.column_distance,
            grid.column_offset,
        )
        places = grid.distances(3)
        # The driven car is last, always at the same place; the parked cars ahead of it.
        assert places[-1] == pytest.approx(spec.driven_car_distance, abs=1e-3) and max(
            places[:-1]
        ) < (places[-1] - 25.0)
        assert min(places) >= spec.start_distance - 1e-9
    solo = race_xml(fake_torcs, RaceSpec(track="plain", races=3))
    assert re.findall(r'<attstr name="name" val="(Quick Race[^"]*)"/>', solo) == ["Quick Race"] * 4
    assert [g[1:3] for g in _grids(solo)] == [("1", "25.0")]  # one section for every race
    assert re.findall(r'<attnum name="idx" val="(\d+)"/>', solo) == ["0"]


def test_obstacle_placement_is_reproducible_per_seed_and_differs_across_seeds(fake_torcs):
    spec = RaceSpec(track="plain", obstacles=3, races=20)
    text = race_xml(fake_torcs, spec)
    assert text == race_xml(fake_torcs, RaceSpec(track="plain", obstacles=3, races=20))
    grids = _grids(text)
    assert len(set(grids)) == 20  # every race of the file parks its cars elsewhere
    assert {g[0] for g in grids} == {"left", "right"}  # on both sides first
    # Another seed: other placements, none the same as any of seed 0's.
    other = _grids(race_xml(fake_torcs, RaceSpec(track="plain", obstacles=3, races=20, seed=1)))
    assert not set(other) & set(grids)
    # A file that starts at episode 5 holds episodes 5, 6, ... of the same seed.
    later = race_xml(fake_torcs, RaceSpec(track="plain", obstacles=3, races=3, first_episode=5))
    assert _grids(later) == grids[5:8]
    # Consecutive cars stand apart; the driven car always 25 + 3 * 80 * 1.5 m back.
    for k in range(200):
        places = sorted(obstacle_grid(RaceSpec(obstacles=3, seed=3), k).distances(4))
        assert places[-1] == pytest.approx(385.0, abs=1e-3)
        assert min(np.diff(places)) >= MIN_OBSTACLE_GAP_SHARE * 80.0 - 1e-6
    # No jitter: the gaps are fixed, the side still drawn.
    fixed = [obstacle_grid(RaceSpec(obstacles=2, obstacle_jitter=0.0), k) for k in range(20)]
    assert {(g.column_distance, g.column_offset, g.to_start) for g in fixed} == {
        (160.0, 80.0, 25.0)
    }
    assert {g.pole for g in fixed} == {"left", "right"}
    other_side = {"left": "right", "right": "left"}
    assert fixed[0].sides(3) == [fixed[0].pole, other_side[fixed[0].pole], fixed[0].pole]


def test_start_spread_moves_each_race_s_whole_grid_back(fake_torcs):
    fixed = RaceSpec(track="plain", obstacles=3, seed=3, races=50)
    spread = RaceSpec(track="plain", obstacles=3, seed=3, races=50, start_spread=400.0)
    shifts = []
    for k in range(50):
        base, moved = obstacle_grid(fixed, k), obstacle_grid(spread, k)
        # The same placement around the car (side, gaps), the whole grid further back.
        assert (moved.pole, moved.column_distance, moved.column_offset) == (
            base.pole,
            base.column_distance,
            base.column_offset,
        )
        shifts.append(moved.to_start - base.to_start)
        assert moved.distances(4)[-1] == pytest.approx(385.0 + shifts[-1], abs=2e-3)
    assert min(shifts) >= 0.0 and max(shifts) <= 400.0
    assert max(shifts) - min(shifts) > 300.0  # spread over the range, not one offset
    assert len({round(x, 3) for x in shifts}) == 50
    # The race file parks each race by the moved grid; the same spec writes the same file.
    text = race_xml(fake_torcs, spread)
    assert [float(g[2]) for g in _grids(text)] == [
        obstacle_grid(spread, k).to_start for k in range(50)
    ]
    assert text == race_xml(fake_torcs, replace(spread))


def test_robot_xml_sets_cars(fake_torcs):
    text = robot_xml(fake_torcs, "car1-trb1", "car2")
    cars = re.findall(r'<attstr name="car name" val="([^"]+)"/>', text)
    assert cars == ["car1-trb1"] + ["car2"] * 9


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("track", "nowhere", "unknown TORCS track 'nowhere'"),
        ("car", "tractor", "unknown TORCS car 'tractor'"),
        ("obstacles", 10, r"obstacles must be an int in \[0, 9\]"),
        ("obstacle_spacing", 1.0, "obstacle_spacing must be > 5 m"),
        ("obstacle_jitter", 1.0, r"obstacle_jitter must be a number in \[0, 1\)"),
        ("obstacle_jitter", -0.1, r"obstacle_jitter must be a number in \[0, 1\)"),
        ("seed", -1, "seed must be an int >= 0"),
        ("first_episode", 1.5, "first_episode must be an int >= 0"),
        ("races", 0, "races must be an int >= 1"),
        ("obstacles", 7, None),  # 25 + 7 * 80 * 1.5 m fits
        ("obstacle_spacing", 200.0, None),  # no obstacles: spacing unused
        ("start_distance", 901.0, "the grid would reach 901 m"),
        ("start_spread", -1.0, "start_spread must be >= 0 m"),
        ("start_spread", 10.0, "start_spread needs obstacles"),
    ],
)
def test_race_spec_rejects_bad_values(fake_torcs, field, value, match):
    spec = RaceSpec(**{"track": "plain", field: value})
    if match is None:
        assert spec.validate(fake_torcs) == "road"
        return
    with pytest.raises(ValueError, match=match):
        spec.validate(fake_torcs)
    with pytest.raises(ValueError, match="the grid would reach 985 m"):
        RaceSpec(track="plain", obstacles=8, obstacle_spacing=120.0, obstacle_jitter=0.0).validate(
            fake_torcs
        )
    with pytest.raises(ValueError, match="the grid would reach 1105 m"):
        RaceSpec(track="plain", obstacles=9).validate(fake_torcs)
    with pytest.raises(ValueError, match="the grid would reach 901 m"):
        RaceSpec(track="plain", obstacles=3, start_spread=516.0).validate(fake_torcs)


def test_obstacles_refused_where_the_track_fixes_the_grid(fake_torcs):
    assert RaceSpec(track="fixed").validate(fake_torcs) == "road"
    with pytest.raises(ValueError, match="sets its own starting grid"):
        RaceSpec(track="fixed", obstacles=1).validate(fake_torcs)


def test_missing_torcs_says_how_to_install(monkeypatch, tmp_path):
    from hybrid_torchrl.envs.torcs import TorcsEnv, TorcsNotInstalledError, paths

    monkeypatch.setattr(paths, "_LIB_DIR_CANDIDATES", (str(tmp_path),))
    monkeypatch.setenv("HYBRID_TORCS_LIBDIR", str(tmp_path / "none"))
    with pytest.raises(TorcsNotInstalledError, match="run `hybrid-torchrl torcs install`"):
        paths.require_torcs()
    with pytest.raises(TorcsNotInstalledError, match="run `hybrid-torchrl torcs install`"):
        TorcsEnv()


def test_stale_robot_build_is_refused(monkeypatch, tmp_path):
    from hybrid_torchrl.envs.torcs import TorcsNotInstalledError, paths

    lib, data = tmp_path / "lib", tmp_path / "data"
    (lib / "drivers" / "hybridscr").mkdir(parents=True)
    (lib / "torcs-bin").write_text("")
    (data / "tracks").mkdir(parents=True)
    monkeypatch.setenv("HYBRID_TORCS_LIBDIR", str(lib))
    monkeypatch.setenv("HYBRID_TORCS_DATADIR", str(data))
    with pytest.raises(TorcsNotInstalledError, match="robot is not built"):
        paths.require_torcs()
    (lib / "drivers" / "hybridscr" / "hybridscr.so").write_text("")
    (lib / "drivers" / "hybridscr" / "BUILD_STAMP").write_text("0" * 64 + "\n1.3.7\n")
    with pytest.raises(TorcsNotInstalledError, match="built from other sources"):
        paths.require_torcs()
    (lib / "drivers" / "hybridscr" / "BUILD_STAMP").write_text(
        paths.robot_source_hash() + "\n1.3.7\n"
    )
    assert paths.require_torcs().lib_dir == lib


# ---- parked cars: what the proxy sees, which side it takes, what counts as hitting one ---------


def _road(track_pos=0.0, width=15.0, car=None, speed=60.0):
    """A straight road ``width`` m wide, the car at ``track_pos`` heading along it; ``car``:
    ``(metres ahead, metres left of the road's centre)`` of a parked car."""
    f = _features(track_pos=track_pos, speed=speed)
    angles = np.radians(protocol.DEFAULT_RANGEFINDER_ANGLES)
    to_left, to_right = (1 - track_pos) * width / 2, (1 + track_pos) * width / 2
    rays = np.where(
        angles < 0, to_left / np.abs(np.sin(angles) + 1e-12), to_right / (np.sin(angles) + 1e-12)
    )
    f[FEATURE_SLICES["track"]] = np.minimum(np.where(angles == 0, 200.0, rays), 200.0) / 200.0
    opponents = np.full(36, 200.0)
    if car is not None:
        ahead, left = car
        dx, dy = ahead, track_pos * width / 2 - left  # dy: metres to the right of the car
        bearing = math.degrees(math.atan2(dy, dx))
        opponents[int((bearing + 180.0) // 10)] = math.hypot(dx, dy)
    f[FEATURE_SLICES["opponents"]] = opponents / 200.0
    return f


def test_proxy_sees_where_a_parked_car_stands_and_takes_the_wider_side():
    p = HUMAN_PROXY_PARAMS
    # A car 30 m ahead on the left third (2.5 m left of the centre): seen left of the middle.
    ahead, across, near = sight_obstacle(_road(car=(30.0, 2.5)), p)
    assert ahead == pytest.approx(math.hypot(30.0, 2.5)) and near == ahead
    assert 0.2 < across < 0.45  # 1/3 from the left edge, within a sector's width
    assert passing_line(np.array(across)) < -0.2  # passes on the right
    ahead, across, _ = sight_obstacle(_road(car=(30.0, -2.5)), p)
    assert 0.55 < across < 0.8 and passing_line(np.array(across)) > 0.2
    # Nothing in the cone, or a driver that does not avoid: nothing seen ahead.
    assert np.isnan(sight_obstacle(_road(), p)[0])
    assert np.isnan(sight_obstacle(_road(car=(30.0, 2.5)), DriverParams())[0])
    # Batched: one row per observation.
    batch = np.stack([_road(car=(30.0, 2.5)), _road()])
    assert sight_obstacle(batch, p)[0].shape == (2,)


def test_proxy_steers_around_a_parked_car_only_when_it_is_close():
    p = replace(HUMAN_PROXY_PARAMS, steer_noise=0.0, avoid_noise=0.0, reaction_steps=0)
    proxy = TorcsHumanProxy(p)
    # Far away: it drives the centre line as without obstacles.
    far = proxy.act(_road(car=(120.0, 2.5)))
    assert far[0] == pytest.approx(TorcsHumanProxy(p).act(_road())[0])
    # Within avoid_distance on the left: it steers right and plans its speed for the car.
    proxy.reset()
    near = [proxy.act(_road(car=(d, 2.5)))[0] for d in (38.0, 36.0, 34.0)]
    assert all(s < -0.05 for s in near) and proxy._line[()] < -0.2
    assert proxy.act(_road(car=(32.0, 2.5), speed=120.0))[1] < 0  # brakes for it
    # On the right: it steers left.
    proxy.reset()
    assert proxy.act(_road(car=(35.0, -2.5)))[0] > 0.05
    # A proxy that does not avoid drives on: steering the same with or without the car.
    plain = TorcsHumanProxy(replace(p, avoid_distance=0.0))
    assert plain.act(_road(car=(35.0, -2.5)))[0] == pytest.approx(0.0)


def test_avoidance_params_are_checked():
    with pytest.raises(ValueError, match="avoid_distance must be a number >= 0"):
        DriverParams(avoid_distance=-1.0)
    with pytest.raises(ValueError, match=r"avoid_distance must be <= 200 m"):
        DriverParams(avoid_distance=250.0)
    with pytest.raises(ValueError, match=r"avoid_cone must be a number in \(0, 90\]"):
        DriverParams(avoid_cone=0.0)
    with pytest.raises(ValueError, match="avoid_gain must be a number > 0"):
        DriverParams(avoid_gain=0.0)
    with pytest.raises(ValueError, match="avoid_noise must be a number >= 0"):
        DriverParams(avoid_noise=-0.1)
    assert DriverParams().avoid_distance == 0.0  # the centre-line driver drives through
    assert HUMAN_PROXY_PARAMS.avoid_distance > 0 and HUMAN_PROXY_PARAMS.avoid_noise > 0


def test_obstacle_collision_rule():
    far, close = np.full(36, 200.0), np.full(36, 200.0)
    close[18] = 4.6  # nose to tail with a parked car
    assert is_obstacle_contact(3.0, close)
    assert not is_obstacle_contact(0.0, close)  # touching without damage is no collision
    assert not is_obstacle_contact(3.0, far)  # damage with no car near: a wall or kerb
    edge = np.full(36, 200.0)
    edge[5] = OBSTACLE_CONTACT_DISTANCE
    assert not is_obstacle_contact(1.0, edge)
    edge[5] = OBSTACLE_CONTACT_DISTANCE - 0.01
    assert is_obstacle_contact(1.0, edge)


# ---- when a silent TORCS counts as hung ----------------------------------------------------------


class _FakeTorcs:
    """A clock and a TORCS CPU counter: ``run(seconds, share)`` lets wall time pass while TORCS
    gets ``share`` of a core."""

    def __init__(self) -> None:
        self.wall, self.cpu = 100.0, 7.0

    def run(self, seconds: float, share: float) -> None:
        self.wall += seconds
        self.cpu += seconds * share

    def watch(self, limit: float, *, readable: bool = True) -> HangWatch:
        return HangWatch(
            limit, (lambda: self.cpu) if readable else (lambda: None), now=lambda: self.wall
        )


def _wait(torcs: _FakeTorcs, watch: HangWatch, seconds: float, share: float) -> str | None:
    """Polls the watch every 0.25 s for ``seconds``; its first verdict, or None."""
    for _ in range(round(seconds / 0.25)):
        torcs.run(0.25, share)
        verdict = watch.verdict()
        if verdict is not None:
            return verdict
    return None


@pytest.mark.parametrize("share", [1.0, 1 / 3, 0.1])
def test_a_slow_step_is_waited_for_however_busy_the_machine(share):
    # 4 s of TORCS's CPU: 4 s alone, 12 s on a machine shared three ways, 40 s at a tenth.
    torcs = _FakeTorcs()
    watch = torcs.watch(10.0)
    assert _wait(torcs, watch, 4.0 / share - 0.25, share) is None


def test_torcs_computing_without_end_is_hung_after_limit_cpu_seconds():
    torcs = _FakeTorcs()
    watch = torcs.watch(10.0)
    assert _wait(torcs, watch, 39.5, 0.25) is None  # 9.9 s of CPU
    verdict = _wait(torcs, watch, 1.0, 0.25)
    assert verdict is not None and "used 10.0 s of CPU" in verdict


@pytest.mark.parametrize("share", [0.0, 0.001])  # stopped; the robot's once-a-second wake-ups
def test_idle_torcs_is_hung_after_limit_wall_seconds(share):
    torcs = _FakeTorcs()
    watch = torcs.watch(10.0)
    assert _wait(torcs, watch, 2.0, 1.0) is None  # it worked for 2 s, then stopped
    assert _wait(torcs, watch, 9.75, share) is None
    verdict = _wait(torcs, watch, 0.5, share)
    assert verdict is not None and "the last 10.0 s of them nearly idle" in verdict
    assert "sent nothing wanted for 12.0 s" in verdict


def test_unreadable_cpu_time_falls_back_to_the_wall_clock():
    torcs = _FakeTorcs()
    watch = torcs.watch(10.0, readable=False)
    assert _wait(torcs, watch, 9.75, 1.0) is None
    assert _wait(torcs, watch, 0.25, 1.0) == "sent nothing wanted for 10.0 s"

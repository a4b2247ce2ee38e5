"""The TORCS bridge against the real simulator (``hybrid-torchrl torcs install`` puts it there).

These tests fail, not skip, when TORCS is missing: CI installs it through scripts/test.sh.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from hybrid_torchrl.envs.torcs import (
    ENV_ID,
    FEATURE_SLICES,
    INFO_KEYS,
    CenterLineDriver,
    RaceSpec,
    TorcsBridgeError,
    TorcsEnv,
    TorcsHumanProxy,
    TorcsNotInstalledError,
    make_torcs_env,
    require_torcs,
)
from hybrid_torchrl.envs.torcs.drivers import HUMAN_PROXY_PARAMS
from hybrid_torchrl.envs.torcs.process import TorcsProcess
from hybrid_torchrl.envs.torcs.protocol import FIELD_SLICES, Observation
from hybrid_torchrl.envs.torcs.race import CAR_OUT_DAMAGE

pytestmark = pytest.mark.torcs


@pytest.fixture(scope="module")
def installation():
    try:
        return require_torcs()
    except TorcsNotInstalledError as error:
        pytest.fail(f"TORCS is needed here: {error}", pytrace=False)


def drive(env: TorcsEnv, driver, steps: int | None = None):
    """Runs one episode (or ``steps`` steps); returns (steps, total reward, last info, ended)."""
    obs, info = env.reset()
    total, n = 0.0, 0
    while steps is None or n < steps:
        obs, reward, terminated, truncated, info = env.step(driver.act(obs))
        total += reward
        n += 1
        if terminated or truncated:
            return n, total, info, True
    return n, total, info, False


def test_install_is_complete_and_rangefinders_match_torcs_geometry(installation):
    assert installation.robot_library.is_file()
    assert installation.robot_xml.is_file()
    # The robot's analytic rangefinders against a 5 cm march asking TORCS's own
    # RtTrackGlobal2Local whether each point is on the track.
    process = TorcsProcess(
        installation, RaceSpec(track="g-track-1"), {"HYBRID_TORCS_SELFTEST": "12"}
    )
    try:
        assert process.popen.wait(timeout=60) == 0
        line = next(
            x for x in process.log_tail(60).splitlines() if x.startswith("hybridscr selftest")
        )
    finally:
        process.close()
    fields = line.split()
    rays = int(fields[fields.index("rays") + 1])
    max_error = float(fields[fields.index("max_error") + 1])
    mean_error = float(fields[fields.index("mean_error") + 1])
    assert rays == 12 * 9 * 19
    assert max_error < 0.6 and mean_error < 0.05, line


def test_headless_episode_observation_reward_and_restart(installation):
    env = gym.make(ENV_ID, max_episode_seconds=3.0).unwrapped
    try:
        assert isinstance(env, TorcsEnv)
        obs, info = env.reset()
        assert obs.shape == (65,) and obs.dtype == np.float32 and np.all(np.isfinite(obs))
        assert set(INFO_KEYS) <= set(info) and info["distance_raced"] == 0.0
        assert abs(obs[FEATURE_SLICES["trackPos"]][0]) < 1.0
        pid = env.process.pid
        n, total, info, ended = drive(env, CenterLineDriver())
        assert ended and info["termination_reason"] == "" and n > 100
        # 3 s of simulated time, the reward is the distance raced.
        assert info["time"] == pytest.approx(3.0, abs=0.05)
        assert total == pytest.approx(info["distance_raced"], rel=1e-9) and total > 20.0
        assert info["speed"] > 30.0 and info["damage"] == 0.0
        raw = env.raw
        assert raw["gear"] >= 2  # the robot shifted up by itself
        # A reset is a new race in the same TORCS process, from the same grid position.
        obs2, info2 = env.reset()
        assert env.process.pid == pid and info2["distance_raced"] == 0.0
        np.testing.assert_allclose(obs2, obs, atol=1e-3)
    finally:
        env.close()


def test_gymnasium_env_checker_passes(installation):
    env = TorcsEnv(max_episode_seconds=1.0)
    try:
        with warnings.catch_warnings():
            # The 65 features are unbounded (trackPos, speeds): the checker warns about it.
            warnings.filterwarnings("ignore", message=".*Box observation space .*infinity")
            check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_termination_rules(installation):
    env = TorcsEnv(max_episode_seconds=30.0, stuck_seconds=1.0, offtrack_seconds=0.2)
    try:
        env.reset()
        # Standing still on the brake: no progress.
        for _ in range(200):
            _, _, terminated, truncated, info = env.step(np.array([0.0, -1.0]))
            if terminated or truncated:
                break
        assert terminated and info["termination_reason"] == "stuck" and 0.9 < info["time"] < 1.3
    finally:
        env.close()
    env = TorcsEnv(max_episode_seconds=30.0, offtrack_seconds=0.2)
    try:
        env.reset()
        # A bit of steering and full throttle: off the track.
        for _ in range(2000):
            _, _, terminated, truncated, info = env.step(np.array([0.3, 1.0]))
            if terminated or truncated:
                break
        assert terminated and info["termination_reason"] == "off_track"
        assert info["offtrack_events"] >= 1
        with pytest.raises(RuntimeError, match="call reset"):
            env.step(np.array([0.0, 0.0]))
        with pytest.raises(ValueError, match="2 finite numbers"):
            env.reset()
            env.step(np.array([0.0, np.nan]))
    finally:
        env.close()


def test_obstacles_are_parked_ahead_and_hit(installation):
    env = TorcsEnv(
        obstacles=2,
        obstacle_spacing=40.0,
        obstacle_jitter=0.0,
        max_episode_seconds=12.0,
        offtrack_seconds=None,
    )
    try:
        obs, _ = env.reset()
        opponents = obs[FEATURE_SLICES["opponents"]] * 200.0
        seen = np.flatnonzero(opponents < 199.0)
        # Two cars ahead (sectors 14-21 cover -40..+40 degrees), 40 and 80 m away.
        assert len(seen) == 2 and all(14 <= s <= 21 for s in seen), opponents
        # 40 and 80 m along the track; straight-line distances are shorter where it bends.
        near, far = np.sort(opponents[seen])
        assert 37.0 < near < 42.0 and 65.0 < far < 82.0
        # At full throttle toward the nearest parked car: into it, and it stays put.
        start = env.raw
        for _ in range(600):
            opponents = obs[FEATURE_SLICES["opponents"]] * 200.0
            bearing = math.radians(-175.0 + 10.0 * int(np.argmin(opponents)))  # right: > 0
            obs, _, terminated, truncated, info = env.step(np.array([-bearing / 0.366, 1.0]))
            if info["collisions"] > 0 or terminated or truncated:
                break
        assert info["collisions"] >= 1 and info["damage"] > 0
        assert info["obstacle_collisions"] == info["collisions"]  # a parked car, no wall
        assert start["distRaced"] == 0.0 and env.raw["distRaced"] < 45.0  # stopped by the car
    finally:
        env.close()


def test_start_spread_starts_each_race_further_back_with_its_cars(installation):
    env = TorcsEnv(obstacles=3, start_spread=300.0, max_episode_seconds=1.0, seed=5)
    try:
        length = None
        for _ in range(3):
            obs, _ = env.reset()
            grid = env.obstacle_grid
            behind = grid.distances(4)[-1]  # metres from the car back to the start line
            if length is None:
                length = env.raw["distFromStart"] + behind  # the track's length
            # TORCS put the car where the moved grid says, and its parked cars ahead of it.
            assert env.raw["distFromStart"] == pytest.approx(length - behind, abs=1.5)
            nearest = min(behind - d for d in grid.distances(4)[:-1])
            opponents = obs[FEATURE_SLICES["opponents"]] * 200.0
            assert opponents.min() == pytest.approx(nearest, rel=0.1)
        assert behind > env.spec_race.driven_car_distance
    finally:
        env.close()


def _passes_every_car(env: TorcsEnv, proxy: TorcsHumanProxy) -> tuple[bool, dict]:
    """One episode of ``proxy`` until it is 10 m past the farthest parked car (or ends);
    whether it got there without touching one."""
    obs, info = env.reset()
    places = env.obstacle_grid.distances(env.spec_race.obstacles + 1)
    goal = places[-1] - min(places) + 10.0
    while True:
        obs, _, terminated, truncated, info = env.step(proxy.act(obs))
        if info["distance_raced"] > goal or terminated or truncated:
            break
    return info["distance_raced"] > goal and info["obstacle_collisions"] == 0, info


@pytest.mark.slow
def test_human_proxy_drives_around_parked_cars(installation):
    # Six placements of 3 parked cars (the evaluation seed's first episodes): the proxy gets
    # past all of them untouched in most; the same proxy steering no line around them does not.
    env = TorcsEnv(obstacles=3, seed=1000, max_episode_seconds=25.0)
    try:
        results = {}
        for name, params in (
            ("avoids", HUMAN_PROXY_PARAMS),
            ("drives through", replace(HUMAN_PROXY_PARAMS, avoid_distance=0.0)),
        ):
            env.reset(seed=1000)
            results[name] = [
                _passes_every_car(env, TorcsHumanProxy(params, seed=k))[0] for k in range(6)
            ]
        assert sum(results["avoids"]) >= 5, results
        assert sum(results["drives through"]) <= 3, results
    finally:
        env.close()


def test_exhausted_damage_ends_the_episode_without_a_hang(installation):
    # TORCS stops calling a robot it takes out (damage over its limit) and the client would wait
    # for nothing; the race file lifts that limit and the env ends the episode itself.
    env = TorcsEnv(obstacles=3, seed=1000, max_episode_seconds=30.0, step_timeout=5.0)
    try:
        for _ in range(8):  # episode 7: this proxy pushes against a parked car until 10,000
            obs, info = env.reset()
            proxy = TorcsHumanProxy(seed=env.episode_index)
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(proxy.act(obs))
                done = terminated or truncated
        assert info["bridge_error"] == 0.0 and env.restarts == 0
        assert info["termination_reason"] == "car_out" and info["damage"] >= CAR_OUT_DAMAGE
    finally:
        env.close()


def test_two_envs_side_by_side(installation):
    envs = [TorcsEnv(max_episode_seconds=2.0), TorcsEnv(max_episode_seconds=2.0, track="forza")]
    try:
        observations = [env.reset()[0] for env in envs]
        assert envs[0].process.pid != envs[1].process.pid
        assert envs[0]._link.port != envs[1]._link.port
        driver = CenterLineDriver()
        done = [False, False]
        distances = [0.0, 0.0]
        while not all(done):
            for i, env in enumerate(envs):
                if done[i]:
                    continue
                observations[i], _, terminated, truncated, info = env.step(
                    driver.act(observations[i])
                )
                distances[i] = info["distance_raced"]
                done[i] = terminated or truncated
        assert all(d > 10.0 for d in distances)
        assert envs[0].raw["trackLength"] != envs[1].raw["trackLength"]  # two tracks really
    finally:
        for env in envs:
            env.close()


def test_killed_torcs_is_detected_and_replaced(installation):
    env = TorcsEnv(max_episode_seconds=5.0)
    try:
        obs, _ = env.reset()
        for _ in range(20):
            obs, *_ = env.step(np.array([0.0, 1.0]))
        old = env.process.pid
        os.kill(old, signal.SIGKILL)
        start = time.monotonic()
        _, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0]))
        assert truncated and not terminated and info["bridge_error"] == 1.0 and reward == 0.0
        assert time.monotonic() - start < 5.0
        obs, info = env.reset()
        assert env.process.pid != old and env.restarts == 1 and info["distance_raced"] == 0.0
        _, _, _, _, info = env.step(np.array([0.0, 1.0]))
        assert info["bridge_error"] == 0.0
    finally:
        env.close()


def _blow_up(env: TorcsEnv, monkeypatch) -> None:
    """From now on ``env`` receives observations with NaN in speedX and angle: a stand-in for
    TORCS's physics blowing up (NaN position, speed and angle after a crash into a parked car)."""
    receive = env._await

    def blown_up(accept, timeout):
        obs = receive(accept, timeout)
        values = obs.values.copy()
        values[FIELD_SLICES["speedX"]] = np.nan
        values[FIELD_SLICES["angle"]] = np.nan
        return Observation(obs.episode, obs.tick, obs.flags, values)

    monkeypatch.setattr(env, "_await", blown_up)


def test_a_simulation_that_sends_nan_ends_the_episode_as_a_fault(installation, monkeypatch):
    env = TorcsEnv(max_episode_seconds=5.0)
    raising = TorcsEnv(max_episode_seconds=5.0, on_bridge_error="raise")
    try:
        env.reset()
        for _ in range(5):
            last, *_ = env.step(np.array([0.0, 1.0]))
        old = env.process.pid
        _blow_up(env, monkeypatch)
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0]))
        assert truncated and not terminated and info["bridge_error"] == 1.0
        # the last finite observation, not the NaN one
        assert np.array_equal(obs, last) and reward == 0.0
        monkeypatch.undo()
        obs, info = env.reset()
        assert env.process.pid != old and info["bridge_error"] == 0.0
        obs, *_ = env.step(np.array([0.0, 1.0]))
        assert np.isfinite(obs).all()

        raising.reset()
        _blow_up(raising, monkeypatch)
        with pytest.raises(TorcsBridgeError, match="non-finite values .* in angle, speedX"):
            raising.step(np.array([0.0, 1.0]))
    finally:
        env.close()
        raising.close()


def test_a_race_that_starts_blown_up_is_started_again(installation, monkeypatch, caplog):
    env = TorcsEnv(max_episode_seconds=5.0)
    try:
        env.reset()
        old = env.process.pid
        receive, calls = env._await, []

        def first_blown_up(accept, timeout):  # the next race's first observation holds NaN
            obs = receive(accept, timeout)
            calls.append(obs.tick)
            if len(calls) > 1:
                return obs
            values = obs.values.copy()
            values[FIELD_SLICES["speedX"]] = np.nan
            return Observation(obs.episode, obs.tick, obs.flags, values)

        monkeypatch.setattr(env, "_await", first_blown_up)
        with caplog.at_level("WARNING"):
            obs, info = env.reset()
        assert len(calls) == 2 and np.isfinite(obs).all() and info["distance_raced"] == 0.0
        assert env.process.pid != old
        assert "non-finite values" in caplog.text and "starting it again" in caplog.text
        _, _, _, _, info = env.step(np.array([0.0, 1.0]))
        assert info["bridge_error"] == 0.0

        _blow_up(env, monkeypatch)  # every race blown up: three tries, then a clear error
        with pytest.raises(TorcsBridgeError, match="could not start an episode 3 times"):
            env.reset()
    finally:
        env.close()


def test_hung_torcs_times_out_and_raise_mode(installation):
    env = TorcsEnv(max_episode_seconds=5.0, step_timeout=1.0, on_bridge_error="raise")
    try:
        env.reset()
        env.step(np.array([0.0, 1.0]))
        hung = env.process.pid
        assert env.process.cpu_seconds() > 0  # what tells a hung TORCS from a slow one
        os.kill(hung, signal.SIGSTOP)  # alive but silent
        start = time.monotonic()
        with pytest.raises(TorcsBridgeError, match="the last 1.0 s of them nearly idle"):
            env.step(np.array([0.0, 1.0]))
        assert 0.9 < time.monotonic() - start < 3.0
        with pytest.raises(ProcessLookupError):
            os.kill(hung, 0)  # the hung TORCS was killed
        env.reset()
        assert env.process.pid != hung
        env.step(np.array([0.0, 1.0]))
    finally:
        env.close()


def test_torchrl_env_rollout_with_the_human_proxy(installation):
    env = make_torcs_env(max_episode_seconds=2.0)
    try:
        check_env_specs(env)
        td = env.rollout(500, TorcsHumanProxy(), break_when_any_done=True)
        assert td["observation"].shape[-1] == 65 and td["action"].shape[-1] == 2
        assert td["is_init"][0].item() and not td["is_init"][1:].any()
        assert td["next", "truncated"][-1].item() and td.shape[0] > 50
        distance = td["next", "distance_raced"]
        assert distance.dtype == torch.float64 and distance[-1].item() > 5.0
        assert td["next", "reward"].sum().item() == pytest.approx(distance[-1].item(), rel=1e-4)
    finally:
        env.close()


def test_proxy_drives_human_like_and_slower_than_the_strong_driver(installation, capsys):
    env = TorcsEnv(max_episode_seconds=20.0)
    try:
        results = {}
        for name, driver in (
            ("centre_line", CenterLineDriver()),
            ("human_proxy", TorcsHumanProxy()),
        ):
            steps, total, info, ended = drive(env, driver)
            assert ended and info["termination_reason"] == "", (name, info)
            assert info["damage"] == 0.0 and info["offtrack_events"] == 0
            results[name] = (info["distance_raced"], info["distance_raced"] / info["time"] * 3.6)
        with capsys.disabled():
            for name, (distance, speed) in results.items():
                print(
                    f"\n  {name}: {distance:.0f} m in 20 s, {speed:.1f} km/h average on g-track-1"
                )
        proxy, strong = results["human_proxy"][0], results["centre_line"][0]
        assert 200.0 < proxy < 0.9 * strong
    finally:
        env.close()


def test_exhausted_race_file_starts_a_new_torcs(installation):
    env = TorcsEnv(max_episode_seconds=0.5, races_per_process=2)
    try:
        pids = []
        for _ in range(3):
            env.reset()
            pids.append(env.process.pid)
            env.step(np.array([0.0, 1.0]))
        # Two races per process: the third episode runs in a fresh TORCS.
        assert pids[0] == pids[1] != pids[2] and env.restarts == 1
    finally:
        env.close()


def _gone(pid: int) -> bool:
    """Whether a process has exited (a zombie waiting for its reaper counts as exited)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def _wait_gone(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if _gone(pid):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow  # a fresh Python process imports torch
def test_torcs_leaves_when_its_client_process_is_killed(installation, tmp_path):
    script = tmp_path / "client.py"
    script.write_text(
        "import sys, time\n"
        "from hybrid_torchrl.envs.torcs import TorcsEnv\n"
        "env = TorcsEnv()\n"
        "env.reset()\n"
        "print(env.process.pid, env.process.workdir, flush=True)\n"
        "time.sleep(600)\n"
    )
    client = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        pid_text, workdir = client.stdout.readline().split()
        torcs_pid = int(pid_text)
        assert not _gone(torcs_pid)
        client.kill()  # no chance to clean up
        client.wait(timeout=10)
        # The robot notices its client's process is gone and leaves TORCS within a second.
        assert _wait_gone(torcs_pid, 5.0)
    finally:
        client.kill()
        if "workdir" in locals():
            shutil.rmtree(workdir, ignore_errors=True)  # the killed client could not


def test_car_is_selectable(installation):
    fuel = {}
    for car in ("car1-trb1", "p406"):
        env = TorcsEnv(car=car, max_episode_seconds=1.0)
        try:
            env.reset()
            fuel[car] = env.raw["fuel"]  # each car model starts with its own fuel load
        finally:
            env.close()
    assert fuel["car1-trb1"] == pytest.approx(94.0, abs=0.5)
    assert fuel["p406"] == pytest.approx(50.0, abs=0.5)
    with pytest.raises(ValueError, match="unknown TORCS car 'tractor'"):
        TorcsEnv(car="tractor")


def test_idle_env_keeps_its_torcs_unless_a_robot_timeout_is_set(installation):
    patient, strict = TorcsEnv(max_episode_seconds=5.0), TorcsEnv(robot_timeout=1.0)
    try:
        patient.reset()
        strict.reset()
        time.sleep(2.0)  # a learner busy between two steps
        _, _, _, truncated, info = patient.step(np.array([0.0, 1.0]))
        assert not truncated and info["bridge_error"] == 0.0
        _, _, _, truncated, info = strict.step(np.array([0.0, 1.0]))
        assert truncated and info["bridge_error"] == 1.0  # its robot gave up after 1 s
    finally:
        patient.close()
        strict.close()

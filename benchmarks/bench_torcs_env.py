"""TORCS through the hybridscr bridge against TORCS on its own, on this machine.

Figures (each the median of ``--repeats`` runs after one warm-up run, all in this process):

- ``env_steps_per_s`` (higher is better): ``TorcsEnv.step`` calls per second with the
  centre-line driver in the loop (one car on forza, one robot tick per step), against the robot
  steps per second TORCS reaches with stock robots in console mode: a race of 5 stock robots
  (berniw, olethros, lliaw, bt, tita; the DESIGN.md setup) and of 1 (bt). The baseline rate is
  marginal, (steps of a 3-lap race - steps of a 1-lap race) / (wall difference), so TORCS's start
  is not counted against it; its robot steps are recounted from the printed simulated time by
  replaying TORCS's clock (``RCM_MAX_DT_ROBOTS`` checks on a double sum of 0.002 s steps).
- ``sim_seconds_per_s`` (higher is better): simulated seconds per wall second of the same runs.
- ``torchrl_steps_per_s`` (higher is better): ``make_torcs_env(...).rollout`` (the native
  ``TorcsTorchRLEnv``) with the driver as policy, against the generic route, ``GymWrapper`` +
  ``InitTracker`` + an info dict reader for the same keys; and against the gymnasium loop.
- ``reset_s`` (lower is better): a reset that starts the next race in the running TORCS against
  one that starts a new TORCS process (``options={"relaunch": True}``).

Usage: ``python benchmarks/bench_torcs_env.py [--repeats 5] [--steps 2000]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torchrl.data import Unbounded
from torchrl.envs import GymWrapper, InitTracker, TransformedEnv
from torchrl.envs.gym_like import default_info_dict_reader

from hybrid_torchrl.envs.torcs import (
    INFO_KEYS,
    CenterLineDriver,
    TorcsEnv,
    make_torcs_env,
    require_torcs,
)
from hybrid_torchrl.envs.torcs.paths import TorcsInstallation

TRACK = "forza"
STOCK_ROBOTS = (("berniw", 4), ("olethros", 5), ("lliaw", 6), ("bt", 1), ("tita", 7))


def robot_calls(sim_seconds: float) -> int:
    """Robot ticks per car in ``sim_seconds`` of racing, replaying TORCS 1.3.7's clock."""
    dt_simu, dt_robots = 0.002, 0.02
    current = last = 0.0
    calls = 0
    while current < sim_seconds:
        current += dt_simu
        if current - last >= dt_robots:
            calls += 1
            last = current
    return calls


def stock_race(
    installation: TorcsInstallation, robots: tuple[tuple[str, int], ...], laps: int
) -> tuple[float, float]:
    """Runs a console race of stock robots; returns (wall seconds, simulated seconds)."""
    drivers = "\n".join(
        f'<section name="{i}"><attnum name="idx" val="{idx}"/><attstr name="module" val="{name}"/></section>'
        for i, (name, idx) in enumerate(robots, start=1)
    )
    race = f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "{installation.data_dir}/config/params.dtd">
<params name="stock" type="param" mode="mw">
  <section name="Header"><attstr name="name" val="stock"/></section>
  <section name="Tracks"><attnum name="maximum number" val="1"/>
    <section name="1"><attstr name="name" val="{TRACK}"/><attstr name="category" val="road"/></section>
  </section>
  <section name="Races"><section name="1"><attstr name="name" val="Quick Race"/></section></section>
  <section name="Quick Race">
    <attnum name="distance" val="0"/><attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/><attnum name="laps" val="{laps}"/>
  </section>
  <section name="Drivers"><attnum name="maximum number" val="40"/>{drivers}</section>
</params>
"""
    with tempfile.TemporaryDirectory() as local:
        (Path(local) / "config").mkdir()
        (Path(local) / "config" / "raceengine.xml").write_bytes(
            (installation.data_dir / "config" / "raceengine.xml").read_bytes()
        )
        race_path = Path(local) / "stock.xml"
        race_path.write_text(race)
        lib = installation.lib_dir
        env = {**os.environ, "LD_LIBRARY_PATH": str(lib / "lib")}
        command = [
            str(installation.binary),
            "-l",
            local,
            "-L",
            str(lib),
            "-D",
            str(installation.data_dir),
            "-r",
            str(race_path),
        ]
        start = time.perf_counter()
        out = subprocess.run(
            command, cwd=installation.data_dir, env=env, capture_output=True, text=True, check=True
        )
        wall = time.perf_counter() - start
    times = re.findall(r"Sim Time:\s+([0-9.]+)", out.stdout + out.stderr)  # one per lap
    match = times[-1] if times else None
    if match is None:
        raise RuntimeError(f"no 'Sim Time' in TORCS's output: {out.stdout[-500:]}")
    return wall, float(match)


def stock_rate(
    installation: TorcsInstallation, robots: tuple[tuple[str, int], ...]
) -> tuple[float, float]:
    """Marginal (robot steps/s, simulated s/s) of a stock race, without TORCS's start."""
    wall1, sim1 = stock_race(installation, robots, 1)
    wall3, sim3 = stock_race(installation, robots, 3)
    steps = len(robots) * (robot_calls(sim3) - robot_calls(sim1))
    return steps / (wall3 - wall1), (sim3 - sim1) / (wall3 - wall1)


def env_rate(env: TorcsEnv, steps: int) -> tuple[float, float]:
    """(steps/s, simulated s/s) of TorcsEnv.step with the centre-line driver, reset excluded."""
    driver = CenterLineDriver()
    obs, info = env.reset()
    t0 = info["time"]
    done_steps = 0
    start = time.perf_counter()
    while done_steps < steps:
        obs, _, terminated, truncated, info = env.step(driver.act(obs))
        done_steps += 1
        if terminated or truncated:
            raise RuntimeError(f"the driver's episode ended early: {info['termination_reason']!r}")
    wall = time.perf_counter() - start
    return done_steps / wall, (info["time"] - t0) / wall


def torchrl_rate(env, steps: int) -> float:
    driver = CenterLineDriver()
    first = env.reset()
    start = time.perf_counter()
    td = env.rollout(steps, driver, auto_reset=False, tensordict=first, break_when_any_done=True)
    wall = time.perf_counter() - start
    return td.shape[0] / wall


def median_of(repeats: int, run: Callable[[], float]) -> float:
    run()  # warm-up
    return statistics.median(run() for _ in range(repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    installation = require_torcs()
    print(f"# threads: torch {torch.get_num_threads()}, cpu_count {os.cpu_count()}; track {TRACK}")

    # Sanity check of the clock replay against the bridge's own tick count.
    seconds = args.steps * 0.021 + 5.0
    env = TorcsEnv(track=TRACK, max_episode_seconds=seconds)
    try:
        env_runs = [env_rate(env, args.steps) for _ in range(args.repeats + 1)][1:]
        ticks, sim = env.raw.tick, env.raw["time"]
        replay = robot_calls(sim)
        if abs(replay - ticks) > 2:
            raise RuntimeError(
                f"clock replay says {replay} ticks in {sim} s, the robot counted {ticks}"
            )
        env_steps = statistics.median(r[0] for r in env_runs)
        env_sim = statistics.median(r[1] for r in env_runs)

        def timed_reset(options: dict | None) -> float:
            start = time.perf_counter()
            env.reset(options=options)
            return time.perf_counter() - start

        restart = median_of(args.repeats, lambda: timed_reset(None))
        relaunch = median_of(args.repeats, lambda: timed_reset({"relaunch": True}))
    finally:
        env.close()

    torchrl_env = make_torcs_env(track=TRACK, max_episode_seconds=seconds)
    try:
        torchrl_steps = median_of(args.repeats, lambda: torchrl_rate(torchrl_env, args.steps))
    finally:
        torchrl_env.close()
    wrapped = TransformedEnv(
        GymWrapper(TorcsEnv(track=TRACK, max_episode_seconds=seconds)), InitTracker()
    )
    spec = {key: Unbounded(shape=(), dtype=torch.float64) for key in INFO_KEYS}
    wrapped.base_env.set_info_dict_reader(default_info_dict_reader(list(INFO_KEYS), spec=spec))
    try:
        wrapped_steps = median_of(args.repeats, lambda: torchrl_rate(wrapped, args.steps))
    finally:
        wrapped.close()

    rows = []
    for label, robots in (("5 stock robots", STOCK_ROBOTS), ("1 stock robot (bt)", (("bt", 1),))):
        runs = [stock_rate(installation, robots) for _ in range(args.repeats + 1)][1:]
        base_steps = statistics.median(r[0] for r in runs)
        base_sim = statistics.median(r[1] for r in runs)
        baseline = f"TORCS console race, {label}, robot steps/s"
        rows.append(("env_steps_per_s", env_steps, baseline, base_steps))
        rows.append(
            ("sim_seconds_per_s", env_sim, f"TORCS console race, {label}, simulated s/s", base_sim)
        )
    generic = "GymWrapper+InitTracker+info reader, steps/s"
    rows.append(("torchrl_steps_per_s", torchrl_steps, generic, wrapped_steps))
    rows.append(
        ("torchrl_steps_per_s", torchrl_steps, "gymnasium TorcsEnv loop, steps/s", env_steps)
    )
    rows.append(("reset_s", restart, "reset by starting a new TORCS process, s", relaunch))
    for metric, value, baseline, baseline_value in rows:
        print(
            json.dumps(
                {
                    "benchmark": "torcs_env",
                    "metric": metric,
                    "value": round(value, 4),
                    "baseline": baseline,
                    "baseline_value": round(baseline_value, 4),
                    "ratio": round(value / baseline_value, 4),
                }
            )
        )


if __name__ == "__main__":
    main()

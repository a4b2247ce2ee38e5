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

Usage: ``python benchmarks/bench_torcs_env.py [--quick] [--repeats 5] [--steps 2000] [--threads 1]``
(``--quick``: 2 repeats of 500 steps).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import torch
from common import emit, figure, note, setup_threads  # benchmarks/ is sys.path[0]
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


def timed_reset(env: TorcsEnv, options: dict | None) -> float:
    start = time.perf_counter()
    env.reset(options=options)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 repeats of 500 steps")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--steps", type=int, default=None, help="env steps per measured run")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    args.repeats = args.repeats or (2 if args.quick else 5)
    args.steps = args.steps or (500 if args.quick else 2000)
    setup_threads(args.threads)
    installation = require_torcs()
    note(
        f"track {TRACK}, {args.repeats} rounds of {args.steps} steps after 1 warm-up round; each "
        "round runs every candidate and baseline in turn, figures are medians over rounds"
    )

    seconds = args.steps * 0.021 + 5.0
    env = TorcsEnv(track=TRACK, max_episode_seconds=seconds)
    native = make_torcs_env(track=TRACK, max_episode_seconds=seconds)
    wrapped = TransformedEnv(
        GymWrapper(TorcsEnv(track=TRACK, max_episode_seconds=seconds)), InitTracker()
    )
    spec = {key: Unbounded(shape=(), dtype=torch.float64) for key in INFO_KEYS}
    wrapped.base_env.set_info_dict_reader(default_info_dict_reader(list(INFO_KEYS), spec=spec))
    stock = {"5 stock robots": STOCK_ROBOTS, "1 stock robot (bt)": (("bt", 1),)}
    samples: dict[str, list[float]] = {}

    def keep(name: str, value: float, measured: bool) -> None:
        if measured:
            samples.setdefault(name, []).append(value)

    try:
        for round_index in range(1 + args.repeats):
            measured = round_index > 0
            steps, sim = env_rate(env, args.steps)
            keep("env_steps", steps, measured)
            keep("env_sim", sim, measured)
            if round_index == 0:
                # The clock replay used for the baselines must agree with the robot's count.
                ticks, simulated = env.raw.tick, env.raw["time"]
                if abs(robot_calls(simulated) - ticks) > 2:
                    raise RuntimeError(
                        f"clock replay says {robot_calls(simulated)} ticks in {simulated} s, "
                        f"the robot counted {ticks}"
                    )
            for label, robots in stock.items():
                steps, sim = stock_rate(installation, robots)
                keep(f"{label} steps", steps, measured)
                keep(f"{label} sim", sim, measured)
            keep("native", torchrl_rate(native, args.steps), measured)
            keep("wrapped", torchrl_rate(wrapped, args.steps), measured)
            keep("restart", timed_reset(env, None), measured)
            keep("relaunch", timed_reset(env, {"relaunch": True}), measured)
    finally:
        env.close()
        native.close()
        wrapped.close()

    m = {name: statistics.median(values) for name, values in samples.items()}
    rows = []
    for label in stock:
        baseline = f"TORCS console race, {label}, robot steps/s"
        rows.append(("env_steps_per_s", m["env_steps"], baseline, m[f"{label} steps"]))
        baseline = f"TORCS console race, {label}, simulated s/s"
        rows.append(("sim_seconds_per_s", m["env_sim"], baseline, m[f"{label} sim"]))
    generic = "GymWrapper+InitTracker+info reader, steps/s"
    rows.append(("torchrl_steps_per_s", m["native"], generic, m["wrapped"]))
    rows.append(
        ("torchrl_steps_per_s", m["native"], "gymnasium TorcsEnv loop, steps/s", m["env_steps"])
    )
    rows.append(
        ("reset_s", m["restart"], "reset by starting a new TORCS process, s", m["relaunch"])
    )
    emit([figure("torcs_env", *row) for row in rows])


if __name__ == "__main__":
    main()

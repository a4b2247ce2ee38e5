"""The human proxy among parked cars: one line per episode, then the share that got past all.

    .venv/bin/python scripts/torcs_obstacle_smoke.py [--episodes 12] [--seconds 25] [--no-avoid]

Episodes of the evaluation seed (1000) with 3 parked cars: where they stand (metres ahead of the
car, side), the distance raced, the collisions (all, with a parked car) and whether the car got
10 m past the farthest one untouched. ``--no-avoid`` drives the same proxy with no passing line.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from hybrid_torchrl.envs.torcs import TorcsEnv, TorcsHumanProxy
from hybrid_torchrl.envs.torcs.drivers import HUMAN_PROXY_PARAMS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--seconds", type=float, default=25.0)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--obstacles", type=int, default=3)
    parser.add_argument("--no-avoid", action="store_true")
    args = parser.parse_args()
    params = replace(HUMAN_PROXY_PARAMS, avoid_distance=0.0) if args.no_avoid else None
    env = TorcsEnv(obstacles=args.obstacles, max_episode_seconds=args.seconds, seed=args.seed)
    passed = clean = 0
    try:
        for episode in range(args.episodes):
            proxy = TorcsHumanProxy(params, seed=episode)
            obs, info = env.reset()
            grid = env.obstacle_grid
            places = grid.distances(args.obstacles + 1)
            cars = [
                f"{places[-1] - d:.0f} m {side}"
                for d, side in zip(places[:-1], grid.sides(args.obstacles), strict=True)
            ]
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(proxy.act(obs))
                done = terminated or truncated
            past = info["distance_raced"] > places[-1] - min(places) + 10.0
            untouched = info["obstacle_collisions"] == 0
            passed += past and untouched
            clean += untouched
            print(
                f"{episode}: cars {', '.join(sorted(cars, key=lambda c: float(c.split()[0])))}; "
                f"{info['distance_raced']:.0f} m, collisions {info['collisions']:.0f} "
                f"(parked cars {info['obstacle_collisions']:.0f}), "
                f"{'past all' if past and untouched else 'not past all'} "
                f"{info['termination_reason']}"
            )
    finally:
        env.close()
    print(
        f"{passed}/{args.episodes} episodes past every parked car untouched, "
        f"{clean}/{args.episodes} without touching one"
    )


if __name__ == "__main__":
    main()

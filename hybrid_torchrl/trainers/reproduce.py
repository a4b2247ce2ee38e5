"""``hybrid-torchrl reproduce ENV``: from data to the paper's results table."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hybrid_torchrl.trainers.config import PROFILES, load_config
from hybrid_torchrl.trainers.pipeline import DiscreteTask, run_discrete


def apple_task(config) -> DiscreteTask:
    from hybrid_torchrl.envs.apple import NUM_ACTIONS, AppleGameConfig, make_apple_env
    from hybrid_torchrl.envs.apple.proxy import AppleHumanProxy

    try:
        game = AppleGameConfig(**config.env.game)
    except TypeError as error:
        raise ValueError(f"env.game: {error}") from error

    def make_env(num_envs: int, seed: int, device: str):
        return make_apple_env(
            num_envs,
            obs_type="pixels",
            frame_stack=config.env.frame_stack,
            frame_size=config.env.frame_size,
            config=game,
            device=device,
            seed=seed,
        )

    return DiscreteTask(
        name="apple",
        env_id="HybridTorchRL/AppleGame-v0",
        make_env=make_env,
        make_human_proxy=lambda seed: AppleHumanProxy(game, seed=seed),
        n_actions=NUM_ACTIONS,
        # Evaluation rollouts keep the compact state, not the frames: it is enough to render
        # and judge an episode, at a fraction of the size.
        eval_exclude_keys=("collector", "observation", ("next", "observation")),
        eval_metadata={"fps": game.ticks_per_second},
    )


def gopher_task(config) -> DiscreteTask:
    from hybrid_torchrl.envs.atari import GOPHER_ACTIONS, GOPHER_ENV_ID, make_gopher_env
    from hybrid_torchrl.envs.atari.proxy import GopherHumanProxy

    if config.env.frame_size != 84:
        raise ValueError(
            f"env.frame_size must be 84 for Gopher (ale-py's resize), got {config.env.frame_size}"
        )
    options = dict(config.env.game)

    def make_env(num_envs: int, seed: int, device: str):
        try:
            return make_gopher_env(
                num_envs, frame_stack=config.env.frame_stack, device=device, seed=seed, **options
            )
        except TypeError as error:
            raise ValueError(f"env.game: {error}") from error

    return DiscreteTask(
        name="gopher",
        env_id=GOPHER_ENV_ID,
        make_env=make_env,
        make_human_proxy=lambda seed: GopherHumanProxy(seed=seed),
        n_actions=len(GOPHER_ACTIONS),
        # Hundreds of full-length episodes of 4x84x84 frames would not fit on disk: evaluation
        # keeps scores and actions only.
        eval_exclude_keys=("collector", "observation", ("next", "observation")),
        # 60 Hz emulator frames / frame skip 4
        eval_metadata={"fps": 15},
    )


TASKS = {"apple": apple_task, "gopher": gopher_task}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproduce",
        help="run the paper's whole chain for one environment",
        description="Runs (or resumes) the whole chain into one run folder and writes report.md, "
        "results.csv and charts. Extra KEY=VALUE arguments override the config.",
    )
    parser.add_argument("env", choices=sorted(TASKS))
    parser.add_argument("--profile", default="cpu", choices=PROFILES)
    parser.add_argument(
        "--human", metavar="PATH", help="a dataset recorded by `play` (source human)"
    )
    parser.add_argument("--run-dir", metavar="DIR", help="default: runs/<env>-<timestamp>")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    config = load_config(args.env, args.profile, args.overrides)
    run_dir = Path(args.run_dir or f"runs/{args.env}-{time.strftime('%Y%m%d-%H%M%S')}")
    started = time.monotonic()
    path = run_discrete(
        TASKS[args.env](config),
        config,
        run_dir,
        human_dataset=args.human,
        progress=not args.no_progress,
    )
    print(f"[{args.env}] done in {time.monotonic() - started:.0f} s: {path / 'report.md'}")
    print((path / "report.md").read_text().split("## Settings")[0])
    return 0

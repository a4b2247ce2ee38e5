"""``hybrid-torchrl play ENV --record PATH``: a person plays, every finished episode is recorded.

Each environment provides ``play(args) -> int`` in its own package; this module only dispatches.
"""

from __future__ import annotations

import argparse
import importlib

# environment name -> module with ``play(args)`` and ``add_play_arguments(parser)``
PLAYABLE = {
    "apple": "hybrid_torchrl.envs.apple.play",
    "gopher": "hybrid_torchrl.envs.atari.play",
    "torcs": "hybrid_torchrl.envs.torcs.play",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("play", help="play an environment yourself and record it")
    games = parser.add_subparsers(dest="env", required=True, metavar="ENV")
    for name in sorted(PLAYABLE):
        module = importlib.import_module(PLAYABLE[name])
        game = games.add_parser(name, help=f"play {name} and record it")
        game.add_argument("--record", metavar="PATH", help="append each episode to this dataset")
        game.add_argument(
            "--episodes", type=int, default=0, help="stop after N episodes (0: until closed)"
        )
        game.add_argument("--seed", type=int, default=0)
        # Each game's own options (--player, --seconds, ...).
        module.add_play_arguments(game)
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    return importlib.import_module(PLAYABLE[args.env]).play(args)

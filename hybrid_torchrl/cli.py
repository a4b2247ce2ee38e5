"""The ``hybrid-torchrl`` command.

Each sub-command lives next to the code it drives and exposes ``register(subparsers)``, which adds
its parser and sets ``func``; this module only lists them.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# name -> "module" holding ``register(subparsers)``, or "module:function" doing that
COMMANDS: dict[str, str] = {
    "blindtest": "hybrid_torchrl.apps.blindtest.cli",
    "dataset": "hybrid_torchrl.apps.dataset",
    "reproduce": "hybrid_torchrl.experiments.commands:register_reproduce",
    "play": "hybrid_torchrl.apps.play.cli",
    "evaluate": "hybrid_torchrl.experiments.commands:register_evaluate",
    "bench": "hybrid_torchrl.apps.bench",
    "sweep": "hybrid_torchrl.experiments.commands:register_sweep",
    "deviations": "hybrid_torchrl.experiments.commands:register_deviations",
    "torcs": "hybrid_torchrl.apps.torcs.cli",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hybrid-torchrl",
        description="Human-like agents from a hybrid of reinforcement and imitation learning.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for target in COMMANDS.values():
        module_name, _, function = target.partition(":")
        getattr(importlib.import_module(module_name), function or "register")(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    # torchrl logs its own bookkeeping (storage sizes, ...) at INFO level, and sets that level
    # when it is imported (above); the console shows the project's progress bars and messages,
    # and torchrl's warnings and errors.
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    args, extra = parser.parse_known_args(argv)
    # `reproduce apple --profile cpu dqn.lr=1e-4`: KEY=VALUE overrides may follow the options,
    # where argparse no longer assigns them to the positional.
    overrides = [a for a in extra if "=" in a and not a.startswith("-")]
    if hasattr(args, "overrides") and len(overrides) == len(extra):
        args.overrides = [*args.overrides, *overrides]
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as error:
        # Bad input: a clear message, no traceback.
        print(f"hybrid-torchrl {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""Writes README.md's deviations tables from the shipped profiles (`--check`: only compare).

The README's section between the ``<!-- deviations:start -->`` and ``<!-- deviations:end -->``
markers is the output of ``hybrid-torchrl deviations ENV --profile P`` for the paper and cpu
profiles of every env; tests/experiments/test_deviations.py fails when it is out of date.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hybrid_torchrl.experiments.config import config_deviations, load_config
from hybrid_torchrl.experiments.deviations import deviations_table

README = Path(__file__).resolve().parents[1] / "README.md"
START, END = "<!-- deviations:start -->", "<!-- deviations:end -->"
PROFILES = ("paper", "cpu")
ENVS = ("apple", "gopher", "torcs")


def section() -> str:
    lines = [START, ""]
    for env in ENVS:
        for profile in PROFILES:
            config = load_config(env, profile)
            rows = config_deviations(env, config)
            lines += [
                "<details>",
                f"<summary><code>{env}</code>, profile <code>{profile}</code>: "
                f"{len(rows)} settings</summary>",
                "",
                *deviations_table(rows),
                "",
                "</details>",
                "",
            ]
    lines.append(END)
    return "\n".join(lines)


def updated(text: str) -> str:
    if START not in text or END not in text:
        raise ValueError(f"README.md has no {START} ... {END} section")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    return head + section() + tail


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="exit 1 if README.md is stale")
    args = parser.parse_args()
    text = README.read_text()
    new = updated(text)
    if args.check:
        if new != text:
            print(
                "README.md's deviations tables are stale: run python scripts/readme_deviations.py"
            )
            return 1
        return 0
    README.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())

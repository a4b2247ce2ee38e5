"""Why the Apple game's IL student rests: its decisions against the human proxy's, by situation.

    python scripts/apple_il_diagnosis.py RUN [--student il]

RUN is a finished ``reproduce apple`` run folder. On the human-proxy data the student learned
from, it splits the steps by what the student's frame stack shows (is the apple new within the
stack, has the player moved) and, for a still player under an apple seen in every frame, by the
apple's age, which the frames do not show. For each group it prints how often the proxy rests,
how often the student's most likely action is rest, and the student's mean probability of rest;
then, where the proxy moves, how often the student's argmax moves toward the apple, on the first
move after a rest (no motion in the frames to copy) and while moving; then the confusion matrix
of proxy actions against the student's argmax.
"""

from __future__ import annotations

import argparse

import torch

from hybrid_torchrl.algorithms.student import load_student
from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.apple import make_apple_env
from hybrid_torchrl.envs.apple.game import (
    ACTION_NAMES,
    APPLE_VALUE,
    PLAYER_VALUE,
    REST,
    AppleGameConfig,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run")
    parser.add_argument("--student", default="il")
    args = parser.parse_args()
    torch.set_num_threads(1)

    data = ExpertDataset.open(f"{args.run}/data/human_proxy").td[:]
    frames = data["observation"]  # [N, stack, S, S]
    stack, size = frames.shape[1], frames.shape[-1]
    player = (frames == PLAYER_VALUE).flatten(2).float().argmax(-1)
    apple = (frames == APPLE_VALUE).flatten(2)
    apple_seen, apple_at = apple.any(-1), apple.float().argmax(-1)
    # Blank frames (env.frame_padding=zeros, before an episode's first) show no player.
    player_seen = (frames == PLAYER_VALUE).flatten(2).any(-1)
    still = ((player == player[:, -1:]) | ~player_seen).all(-1)
    same_apple = apple_seen.all(-1) & (apple_at == apple_at[:, -1:]).all(-1)
    new_apple = apple_seen[:, -1] & ~same_apple
    actions = data["action"].reshape(-1)
    proxy_rests = actions == REST

    env = make_apple_env(1, obs_type="pixels", frame_size=size, frame_stack=stack, seed=0)
    student = load_student(env, f"{args.run}/students/{args.student}", rest_action=REST)
    with torch.no_grad():
        logits = torch.cat(
            [
                student(data[i : i + 2048].select("observation"))["logits"]
                for i in range(0, len(data), 2048)
            ]
        )
    p_rest, argmax = logits.softmax(-1)[:, REST], logits.argmax(-1)

    def line(name: str, mask: torch.Tensor) -> None:
        if mask.sum() == 0:
            return
        print(
            f"{name:44s} {mask.float().mean():6.3f} {mask.sum():6d} "
            f"{proxy_rests[mask].float().mean():10.3f} {(argmax[mask] == REST).float().mean():12.3f}"
            f" {p_rest[mask].mean():9.3f} {(argmax[mask] == actions[mask]).float().mean():6.3f}"
        )

    print(f"{len(data)} human-proxy steps, {stack} stacked {size}x{size} frames")
    print(
        f"{'situation':44s} {'share':>6s} {'steps':>6s} {'proxy rest':>10s} {'argmax rest':>12s} "
        f"{'p(rest)':>9s} {'top-1':>6s}"
    )
    line("no apple in the newest frame", ~apple_seen[:, -1])
    line("apple new within the stack, player still", new_apple & still)
    line("apple new within the stack, player moved", new_apple & ~still)
    line("same apple in every frame, player still", same_apple & still)
    line("same apple in every frame, player moved", same_apple & ~still)
    lifetime = AppleGameConfig().apple_lifetime
    age = (data["state"][:, 5] * lifetime).round().long()  # ticks since the apple appeared
    print("same apple in every frame, player still, by the apple's age (not in the frames):")
    for ticks in range(lifetime + 1):
        line(f"  age {ticks} ticks", same_apple & still & (age == ticks))

    # Direction: does the student's move go toward the apple when it has no motion to copy
    # (the first move after a rest) as well as when the player is already moving?
    px, py = player[:, -1] % size, player[:, -1] // size
    ax, ay = apple_at[:, -1] % size, apple_at[:, -1] // size

    def toward(action: torch.Tensor) -> torch.Tensor:
        mx, my = action % 3 - 1, action // 3 - 1
        before = (ax - px).abs() + (ay - py).abs()
        after = (ax - px - mx).abs() + (ay - py - my).abs()
        return (after < before) & (action != REST)

    moves = ~proxy_rests
    print("steps where the proxy moves: the student's argmax")
    print(f"{'situation':44s} {'steps':>6s} {'rest':>6s} {'toward apple':>13s} {'top-1':>6s}")
    for name, mask in (
        ("first move (player still in every frame)", moves & same_apple & still),
        ("player moving", moves & apple_seen[:, -1] & ~still),
    ):
        if mask.sum():
            print(
                f"{name:44s} {mask.sum():6d} {(argmax[mask] == REST).float().mean():6.3f} "
                f"{toward(argmax)[mask].float().mean():13.3f} "
                f"{(argmax[mask] == actions[mask]).float().mean():6.3f}"
            )

    confusion = torch.zeros(len(ACTION_NAMES), len(ACTION_NAMES), dtype=torch.long)
    confusion.index_put_((actions, argmax), torch.ones_like(actions), accumulate=True)
    print("confusion: rows = the proxy's action, columns = the student's argmax")
    print(" " * 11 + "".join(f"{name[:7]:>8s}" for name in ACTION_NAMES))
    for name, row in zip(ACTION_NAMES, confusion.tolist(), strict=True):
        print(f"{name:>11s}" + "".join(f"{v:8d}" for v in row))


if __name__ == "__main__":
    main()

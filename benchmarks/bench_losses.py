"""Update steps per second of the hybrid losses against plain PyTorch and torchrl's GAILLoss.

One update is forward, backward and an Adam step. Each contender trains its own copy of the
same initial network on the same fixed batch; rounds of ``--iters`` updates alternate between
contenders, and each figure is the median of ``--repeats`` rounds after one warm-up round.

- ``distill_mix_updates_per_s_{mlp,cnn}``: :class:`~hybrid_torchrl.objectives.DistillMixLoss`
  (alpha 0.93, T 0.1, stored teacher Q-values) against the same maths written out in plain
  PyTorch (softened teacher cross-entropy on the RL-expert states plus weighted hard
  cross-entropy on the human states). ``mlp``: the 7-feature Apple state, hidden 256x256;
  ``cnn``: 4x84x84 frames through the Nature CNN (the paper's student). Batches of 32 per source.
- ``mixed_gail_updates_per_s``: :class:`~hybrid_torchrl.objectives.MixedGAILLoss` (alpha 0.5) on
  a TORCS-sized discriminator (65 features + 2 actions, hidden 100x100) against the plain-PyTorch
  Eq. (1) on raw logits. Batches: 64 policy, 32 RL-expert, 32 human pairs.
- The figures without a suffix measure each loss as constructed by default (``functional=False``:
  the network a plain submodule, as torchrl's ``PPOLoss(functional=False)``).
- ``..._functional_true``: the same with ``functional=True``, which swaps the parameters into the
  network on each call, as torchrl's losses do by default.
- ``..._compiled``: ``torch.compile(loss)`` (inductor) in the same eager update loop (backward
  and Adam step uncompiled), against the same eager plain-PyTorch baseline;
  ``..._compiled_vs_compiled_plain``: the same against the plain-PyTorch maths compiled the
  same way (``torch.compile`` of the function computing the loss). Compilation happens before
  the timed rounds; ``--no-compile`` leaves these figures out, and ``--quick`` leaves out the
  CNN's (compiling it takes about a minute on a 2-core machine).
- ``mixed_gail_vs_torchrl_gail_updates_per_s``: the same MixedGAILLoss update against torchrl's
  ``GAILLoss`` on the same 128 pairs (its expert side is the 64 RL-expert and human pairs
  together; its network ends with a sigmoid, since GAILLoss applies ``BCELoss`` to
  probabilities).

Rates are per second of wall time, or with ``--clock cpu`` per second of this process's CPU time
(steadier while other processes load the machine). Higher is better for all. Goals: at most 10%
overhead against plain PyTorch (ratio >= 0.909); DistillMixLoss in its default mode at least as
fast as plain PyTorch (ratio >= 1: it runs the student once on both sources' states, the plain
maths once per source); and at least as fast as torchrl's GAILLoss (ratio >= 1). A loss that
misses a goal is profiled and its dominant functions printed (``--profile``: always).

Usage: ``python benchmarks/bench_losses.py [--quick] [--iters 20] [--cnn-iters 1] [--repeats 25]
[--threads 1] [--nets mlp cnn] [--profile] [--no-compile] [--clock wall|cpu]``
"""

from __future__ import annotations

import argparse
import copy
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F
from common import emit, figure, interleaved_times, note, profile, setup_threads
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.objectives import GAILLoss

from hybrid_torchrl.modules import DiscretePolicyNet, Discriminator
from hybrid_torchrl.objectives import DistillMixLoss, MixedGAILLoss

BENCHMARK = "losses"
PLAIN = "plain PyTorch, same maths, network and batch: updates/s"
N_ACTIONS = 9
ALPHA_DISTILL, TEMPERATURE, ALPHA_GAIL = 0.93, 0.1, 0.5
OBS_DIM, ACTION_DIM = 65, 2
LR = 1e-4
OVERHEAD_GOAL = 1 / 1.1  # at most 10% slower than plain PyTorch
# DistillMixLoss by default: at least as fast as plain PyTorch, since it runs the student once
# on both sources' states where the plain maths runs it once per source.
DISTILL_DEFAULT_GOAL = 1.0


def check_goal(name: str, ratio: float, goal: float) -> None:
    verdict = "met" if ratio >= goal else "MISSED"
    note(
        f"goal {name}: ratio >= {goal:.3f}, measured {ratio:.3f} ({1 / ratio - 1:+.1%} time): {verdict}"
    )


def repeat_updates(step: Callable[[], None], iters: int) -> Callable[[], None]:
    def run() -> None:
        for _ in range(iters):
            step()

    return run


def distill_batch(obs_shape: tuple[int, ...], batch: int, generator: torch.Generator) -> TensorDict:
    def observations() -> torch.Tensor:
        if len(obs_shape) == 3:
            return torch.randint(
                0, 256, (batch, *obs_shape), dtype=torch.uint8, generator=generator
            )
        return torch.rand((batch, *obs_shape), generator=generator)

    return TensorDict(
        {
            "rl_expert": TensorDict(
                {
                    "observation": observations(),
                    "teacher_action_value": torch.randn(batch, N_ACTIONS, generator=generator),
                },
                [batch],
            ),
            "human": TensorDict(
                {
                    "observation": observations(),
                    "action": torch.randint(0, N_ACTIONS, (batch,), generator=generator),
                },
                [batch],
            ),
        },
        [],
    )


def distill_contenders(
    net_kind: str, batch: int, *, compiled: bool
) -> dict[str, Callable[[], None]]:
    generator = torch.Generator().manual_seed(0)
    if net_kind == "cnn":
        obs_shape, hidden = (4, 84, 84), [512]
    else:
        obs_shape, hidden = (7,), [256, 256]
    data = distill_batch(obs_shape, batch, generator)
    torch.manual_seed(0)
    net = DiscretePolicyNet(obs_shape, N_ACTIONS, hidden=hidden, dropout=0.5)

    # The project's loss as constructed by default, with its network functionalised, or compiled.
    def loss_stepper(compile_loss: bool = False, **kwargs) -> Callable[[], None]:
        student = TensorDictModule(copy.deepcopy(net), in_keys=["observation"], out_keys=["logits"])
        module = DistillMixLoss(student, alpha=ALPHA_DISTILL, temperature=TEMPERATURE, **kwargs)
        loss_optim = torch.optim.Adam(module.parameters(), lr=LR)
        loss = torch.compile(module) if compile_loss else module

        def loss_step() -> None:
            out = loss(data)
            total = out["loss_distill"] + out["loss_imitation"]
            loss_optim.zero_grad()
            total.backward()
            loss_optim.step()

        return loss_step

    # The same maths by hand.
    rl_obs, q_values = data["rl_expert", "observation"], data["rl_expert", "teacher_action_value"]
    human_obs, human_action = data["human", "observation"], data["human", "action"]

    def plain_loss(net: torch.nn.Module) -> torch.Tensor:
        teacher = torch.softmax(q_values / TEMPERATURE, dim=-1)
        distill = -(teacher * torch.log_softmax(net(rl_obs), dim=-1)).sum(-1).mean()
        imitation = F.cross_entropy(net(human_obs), human_action)
        return ALPHA_DISTILL * distill + (1 - ALPHA_DISTILL) * imitation

    contenders = {
        "plain": plain_stepper(plain_loss, net),
        "loss": loss_stepper(),
        "loss_functional": loss_stepper(functional=True),
    }
    if compiled:
        contenders["plain_compiled"] = plain_stepper(torch.compile(plain_loss), net)
        contenders["loss_compiled"] = loss_stepper(compile_loss=True)
    return contenders


def plain_stepper(
    loss_of: Callable[[torch.nn.Module], torch.Tensor], net: torch.nn.Module
) -> Callable[[], None]:
    """An Adam update of a copy of ``net`` on ``loss_of(net)``, written out in plain PyTorch."""
    plain_net = copy.deepcopy(net)
    plain_optim = torch.optim.Adam(plain_net.parameters(), lr=LR)

    def plain_step() -> None:
        total = loss_of(plain_net)
        plain_optim.zero_grad()
        total.backward()
        plain_optim.step()

    return plain_step


def gail_contenders(*, compiled: bool) -> dict[str, Callable[[], None]]:
    generator = torch.Generator().manual_seed(0)
    sizes = {"policy": 64, "rl_expert": 32, "human": 32}
    groups = {
        name: TensorDict(
            {
                "observation": torch.randn(size, OBS_DIM, generator=generator),
                "action": torch.rand(size, ACTION_DIM, generator=generator) * 2 - 1,
            },
            [size],
        )
        for name, size in sizes.items()
    }
    data = TensorDict(groups, [])
    torch.manual_seed(0)
    net = Discriminator(OBS_DIM, ACTION_DIM, hidden=(100, 100))

    def mixed_stepper(compile_loss: bool = False, **kwargs) -> Callable[[], None]:
        module = MixedGAILLoss(
            TensorDictModule(
                copy.deepcopy(net), in_keys=["observation", "action"], out_keys=["d_logits"]
            ),
            alpha=ALPHA_GAIL,
            **kwargs,
        )
        mixed_optim = torch.optim.Adam(module.parameters(), lr=LR)
        mixed = torch.compile(module) if compile_loss else module

        def mixed_step() -> None:
            total = mixed(data)["loss_discriminator"]
            mixed_optim.zero_grad()
            total.backward()
            mixed_optim.step()

        return mixed_step

    observations = torch.cat([groups[name]["observation"] for name in sizes])
    actions = torch.cat([groups[name]["action"] for name in sizes])
    split = list(sizes.values())

    def plain_loss(net: torch.nn.Module) -> torch.Tensor:
        logits = net(observations, actions).squeeze(-1)
        policy, rl_expert, human = logits.split(split)
        # Eq. (1) on raw logits: -log(1 - D) = softplus(x), -log D = softplus(-x).
        return (
            F.softplus(policy).mean()
            + ALPHA_GAIL * F.softplus(-rl_expert).mean()
            + (1 - ALPHA_GAIL) * F.softplus(-human).mean()
        )

    gail_net = copy.deepcopy(net)
    gail = GAILLoss(
        TensorDictSequential(
            TensorDictModule(gail_net, in_keys=["observation", "action"], out_keys=["d_raw"]),
            TensorDictModule(torch.sigmoid, in_keys=["d_raw"], out_keys=["d_logits"]),
        )
    )
    gail_optim = torch.optim.Adam(gail.parameters(), lr=LR)
    expert = torch.cat([groups["rl_expert"], groups["human"]])
    gail_data = TensorDict(
        {
            "observation": expert["observation"],
            "action": expert["action"],
            "collector_observation": groups["policy"]["observation"],
            "collector_action": groups["policy"]["action"],
        },
        [sizes["policy"]],
    )

    def gail_step() -> None:
        total = gail(gail_data)["loss"]
        gail_optim.zero_grad()
        total.backward()
        gail_optim.step()

    contenders = {
        "plain": plain_stepper(plain_loss, net),
        "gail": gail_step,
        "loss": mixed_stepper(),
        "loss_functional": mixed_stepper(functional=True),
    }
    if compiled:
        contenders["plain_compiled"] = plain_stepper(torch.compile(plain_loss), net)
        contenders["loss_compiled"] = mixed_stepper(compile_loss=True)
    return contenders


# name in the contenders -> metric suffix, label in the goal lines
VARIANTS = {
    "loss": ("", " (default: functional=False)"),
    "loss_functional": ("_functional_true", ", functional=True"),
    "loss_compiled": ("_compiled", ", torch.compile"),
}


def compile_now(steps: dict[str, Callable[[], None]]) -> None:
    """Runs the compiled contenders twice, so that compilation is outside the timed rounds."""
    for name, step in steps.items():
        if name.endswith("_compiled"):
            start = time.perf_counter()
            step()
            step()
            note(f"{name}: compiled in {time.perf_counter() - start:.1f} s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer updates and repeats")
    parser.add_argument("--iters", type=int, default=None, help="updates per round (MLPs)")
    parser.add_argument("--cnn-iters", type=int, default=None, help="updates per round (CNN)")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--nets", nargs="+", default=["mlp", "cnn"], choices=["mlp", "cnn"])
    parser.add_argument("--profile", action="store_true", help="profile even if goals are met")
    parser.add_argument(
        "--no-compile",
        dest="compile",
        action="store_false",
        help="leave out the torch.compile figures (compiling takes tens of seconds)",
    )
    parser.add_argument(
        "--clock",
        choices=["wall", "cpu"],
        default="wall",
        help="wall time, or this process's CPU time (steadier on a busy shared machine)",
    )
    args = parser.parse_args(argv)
    # Short rounds, many of them: a burst of load from another process then hits one round of
    # each contender rather than a whole contender.
    iters = args.iters or (10 if args.quick else 20)
    cnn_iters = args.cnn_iters or 1
    repeats = args.repeats or (9 if args.quick else 25)
    for name, value in (("iters", iters), ("cnn-iters", cnn_iters), ("repeats", repeats)):
        if value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")

    setup_threads(args.threads)
    note(
        f"updates per round: {iters} (MLP), {cnn_iters} (CNN); median of {repeats} rounds; "
        f"{args.clock} clock"
    )
    figures = []
    for net_kind in args.nets:
        count = cnn_iters if net_kind == "cnn" else iters
        # Compiling the CNN takes about a minute here: a quick run leaves it out.
        compiled = args.compile and not (args.quick and net_kind == "cnn")
        steps = distill_contenders(net_kind, batch=32, compiled=compiled)
        compile_now(steps)
        times = interleaved_times(
            {name: repeat_updates(step, count) for name, step in steps.items()},
            repeats=repeats,
            clock=args.clock,
        )
        rates = {name: count / seconds for name, seconds in times.items()}
        plain = rates["plain"]
        for name, (suffix, label) in VARIANTS.items():
            if name not in rates:
                continue
            metric = f"distill_mix_updates_per_s_{net_kind}{suffix}"
            figures.append(figure(BENCHMARK, metric, rates[name], PLAIN, plain))
            check_goal(
                f"DistillMixLoss ({net_kind}{label}) vs plain PyTorch",
                rates[name] / plain,
                DISTILL_DEFAULT_GOAL if name == "loss" else OVERHEAD_GOAL,
            )
        if "loss_compiled" in rates:
            figures.append(compiled_figure(f"distill_mix_updates_per_s_{net_kind}", rates))
        if args.profile or rates["loss"] / plain < DISTILL_DEFAULT_GOAL:
            profile(
                f"{count} DistillMixLoss ({net_kind}) updates", repeat_updates(steps["loss"], count)
            )

    steps = gail_contenders(compiled=args.compile)
    compile_now(steps)
    times = interleaved_times(
        {name: repeat_updates(step, iters) for name, step in steps.items()},
        repeats=repeats,
        clock=args.clock,
    )
    rates = {name: iters / seconds for name, seconds in times.items()}
    plain, gail = rates["plain"], rates["gail"]
    for name, (suffix, label) in VARIANTS.items():
        if name not in rates:
            continue
        figures.append(
            figure(BENCHMARK, f"mixed_gail_updates_per_s{suffix}", rates[name], PLAIN, plain)
        )
        figures.append(
            figure(
                BENCHMARK,
                f"mixed_gail_vs_torchrl_gail_updates_per_s{suffix}",
                rates[name],
                "torchrl GAILLoss on the same 128 pairs: updates/s",
                gail,
            )
        )
        check_goal(f"MixedGAILLoss{label} vs plain PyTorch", rates[name] / plain, OVERHEAD_GOAL)
        check_goal(f"MixedGAILLoss{label} vs torchrl GAILLoss", rates[name] / gail, 1.0)
    if "loss_compiled" in rates:
        figures.append(compiled_figure("mixed_gail_updates_per_s", rates))
    mixed = rates["loss"]
    if args.profile or mixed / plain < OVERHEAD_GOAL or mixed < gail:
        profile(f"{iters} MixedGAILLoss updates", repeat_updates(steps["loss"], iters))
        profile(f"{iters} torchrl GAILLoss updates", repeat_updates(steps["gail"], iters))
    emit(figures)


def compiled_figure(metric: str, rates: dict[str, float]) -> dict[str, object]:
    """The compiled loss against the plain maths compiled the same way."""
    return figure(
        BENCHMARK,
        f"{metric}_compiled_vs_compiled_plain",
        rates["loss_compiled"],
        "plain PyTorch, same maths, its loss function compiled: updates/s",
        rates["plain_compiled"],
    )


if __name__ == "__main__":
    main()

"""DDPG teacher updates per second: ``TensorDDPGLoss`` with fused Adam against torchrl's
``DDPGLoss`` with torch's default Adam, at the TORCS cpu profile's sizes.

One measured unit is one of the trainer's cycles of updates: ``ddpg.train_steps`` minibatches of
``ddpg.batch_size`` from a replay buffer of random transitions (the TORCS observation's 65
numbers, a 2-number action), each followed by the actor's and the critic's Adam steps and
torchrl's ``SoftUpdate`` of both targets.

- baseline, torchrl ``DDPGLoss``: a ``buffer.sample()`` per update, the loss on the TensorDict,
  ``torch.optim.Adam``; the trainer's update before ``TensorDDPGLoss``.
- ours, ``train_ddpg``'s own ``update_cycle``: the cycle's minibatches in one draw,
  ``TensorDDPGLoss`` on their tensors, :func:`~hybrid_torchrl.algorithms.common.fused_adam`.

Figure: ``updates_per_s`` (higher is better), timed on the CPU clock (this process's CPU time),
interleaved, median of the rounds. Both contenders start from the same weights and the same
buffer.
"""

from __future__ import annotations

import argparse

import torch
from common import emit, figure, interleaved_times, note, setup_threads
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import DDPGLoss, SoftUpdate

from hybrid_torchrl.algorithms.common import fused_adam
from hybrid_torchrl.algorithms.ddpg import TensorDDPGLoss, update_cycle
from hybrid_torchrl.experiments.config import load_config
from hybrid_torchrl.modules import make_ddpg_actor, make_ddpg_critic

OBS_DIM, ACTION_DIM = 65, 2
"""The TORCS env's observation (the paper's 65 features) and action sizes."""


class Contender:
    """One way of running a cycle of DDPG updates, on its own copy of the networks."""

    def __init__(self, config, buffer: TensorDictReplayBuffer, *, tensor_loss: bool) -> None:
        torch.manual_seed(0)
        actor = make_ddpg_actor(OBS_DIM, ACTION_DIM, config.actor_hidden)
        critic = make_ddpg_critic(OBS_DIM, ACTION_DIM, config.critic_hidden)
        self.loss = DDPGLoss(actor, critic, loss_function="l2", delay_actor=True, delay_value=True)
        self.loss.make_value_estimator(gamma=config.gamma)
        self.updater = SoftUpdate(self.loss, tau=config.tau)
        actor_params = list(self.loss.actor_network_params.values(True, True))
        critic_params = list(self.loss.value_network_params.values(True, True))
        adam = fused_adam if tensor_loss else torch.optim.Adam
        self.optimizers = (
            adam(actor_params, lr=config.actor_lr),
            adam(critic_params, lr=config.critic_lr),
        )
        self.tensor_loss = (
            TensorDDPGLoss(self.loss, gamma=config.gamma, loss_function="l2")
            if tensor_loss
            else None
        )
        self.buffer, self.steps, self.size = buffer, config.train_steps, config.batch_size

    def _step(self, loss: torch.Tensor) -> None:
        for optimizer in self.optimizers:
            optimizer.zero_grad()
        loss.backward()
        for optimizer in self.optimizers:
            optimizer.step()
        self.updater.step()

    def cycle(self) -> None:
        if self.tensor_loss is None:
            for _ in range(self.steps):
                losses = self.loss(self.buffer.sample(batch_size=self.size))
                self._step(losses["loss_actor"] + losses["loss_value"])
            return
        draw = self.buffer.sample(batch_size=self.steps * self.size)
        update_cycle(
            self.tensor_loss, draw.reshape(self.steps, self.size), self.optimizers, self.updater
        )


def random_buffer(size: int, capacity: int) -> TensorDictReplayBuffer:
    torch.manual_seed(1)
    terminated = torch.rand(size, 1) < 0.01
    data = TensorDict(
        {
            "observation": torch.randn(size, OBS_DIM),
            "action": torch.rand(size, ACTION_DIM) * 2 - 1,
            "next": {
                "observation": torch.randn(size, OBS_DIM),
                "reward": torch.randn(size, 1),
                "done": terminated.clone(),
                "terminated": terminated,
                "truncated": torch.zeros_like(terminated),
            },
        },
        [size],
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity))
    buffer.extend(data)
    return buffer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="5 rounds instead of 15")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--profile", default="cpu", help="the TORCS profile whose sizes to use")
    args = parser.parse_args()
    setup_threads(args.threads)
    repeats = args.repeats or (5 if args.quick else 15)
    config = load_config("torcs", args.profile).ddpg
    note(
        f"profile: torcs/{args.profile}: actor {list(config.actor_hidden)}, critic "
        f"{list(config.critic_hidden)}, batch {config.batch_size}, {config.train_steps} updates "
        "per cycle; CPU clock"
    )
    buffer = random_buffer(50_000, config.buffer_size)
    contenders = {
        "torchrl": Contender(config, buffer, tensor_loss=False),
        "ours": Contender(config, buffer, tensor_loss=True),
    }
    seconds = interleaved_times(
        {name: contender.cycle for name, contender in contenders.items()},
        repeats=repeats,
        clock="cpu",
    )
    rates = {name: config.train_steps / value for name, value in seconds.items()}
    note(f"updates per second: torchrl {rates['torchrl']:.0f}, ours {rates['ours']:.0f}")
    emit(
        [
            figure(
                "ddpg_update",
                "updates_per_s",
                rates["ours"],
                "torchrl DDPGLoss + torch.optim.Adam, one buffer.sample() per update",
                rates["torchrl"],
            )
        ]
    )


if __name__ == "__main__":
    main()

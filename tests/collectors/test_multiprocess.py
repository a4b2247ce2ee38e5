"""The multiprocess backend: two worker processes stepping Apple games, and weight updates."""

from __future__ import annotations

import functools

import pytest
import torch
from torchrl.collectors import MultiAsyncCollector, MultiSyncCollector
from torchrl.modules import QValueActor

from hybrid_torchrl.collectors import make_collector
from hybrid_torchrl.envs.apple import NUM_ACTIONS, STATE_DIM, make_apple_env
from hybrid_torchrl.modules import ObservationNormalizer

NUM_ENVS = 4
WORKERS = 2

pytestmark = pytest.mark.slow  # each collector starts two fresh Python processes


def constant_action_policy(action: int) -> QValueActor:
    """A Q-network whose greedy action is ``action`` in every state (zero weights, one bias)."""
    net = torch.nn.Linear(STATE_DIM, NUM_ACTIONS)
    set_constant_action(net, action)
    spec = make_apple_env(1, obs_type="state").action_spec_unbatched
    return QValueActor(net, in_keys=["observation"], spec=spec)


def set_constant_action(net: torch.nn.Linear, action: int) -> None:
    with torch.no_grad():
        net.weight.zero_()
        net.bias.zero_()
        net.bias[action] = 1.0


def test_sync_collects_from_both_workers_and_takes_new_weights():
    make_env = functools.partial(make_apple_env, NUM_ENVS, obs_type="state", seed=0)
    policy = constant_action_policy(2)
    collector = make_collector(
        make_env, policy, backend="multiprocess", num_workers=WORKERS, frames_per_batch=64, seed=1
    )
    batches = collector.iterator()
    try:
        assert isinstance(collector, MultiSyncCollector)
        first = next(batches)
        # [workers, envs, steps]: 64 frames = 2 workers x 4 games x 8 steps.
        assert first.batch_size == torch.Size([WORKERS, NUM_ENVS, 8])
        assert first["observation"].shape == (WORKERS, NUM_ENVS, 8, STATE_DIM)
        assert first["next", "reward"].shape == (WORKERS, NUM_ENVS, 8, 1)
        assert torch.all(first["action"] == 2)
        # One maker with a fixed seed, but `seed` gives each worker its own: they play
        # different games.
        assert not torch.equal(first["state"][0], first["state"][1])

        # A change of the learner's weights reaches no worker until it is pushed.
        set_constant_action(policy.module[0].module, 6)
        stale = next(batches)
        assert torch.all(stale["action"] == 2)
        collector.update_policy_weights_()
        fresh = next(batches)
        assert torch.all(fresh["action"] == 6)
    finally:
        # Closed here, not left to the garbage collector after the workers are gone.
        batches.close()
        collector.shutdown()


def test_sync_workers_take_new_observation_filter_statistics():
    # GAIL's observation filters are buffers, not parameters, and move only in the learner
    # (ObservationNormalizer.update): the workers act with the learner's statistics only if the
    # weight push carries buffers too. The Q-network below prefers action 2 when every filtered
    # feature is at +1 and action 6 when every one is at -1, so the filter's mean alone picks
    # the action.
    norm = ObservationNormalizer(STATE_DIM, clip=1.0)
    net = torch.nn.Linear(STATE_DIM, NUM_ACTIONS)
    with torch.no_grad():
        net.weight.zero_()
        net.bias.zero_()
        net.weight[2] = 1.0
        net.weight[6] = -1.0
        norm.stats.mean.fill_(-1e3)  # every filtered feature at +1
    spec = make_apple_env(1, obs_type="state").action_spec_unbatched
    policy = QValueActor(torch.nn.Sequential(norm, net), in_keys=["observation"], spec=spec)
    make_env = functools.partial(make_apple_env, NUM_ENVS, obs_type="state", seed=0)
    collector = make_collector(
        make_env, policy, backend="multiprocess", num_workers=WORKERS, frames_per_batch=64, seed=1
    )
    batches = collector.iterator()
    try:
        assert torch.all(next(batches)["action"] == 2)
        with torch.no_grad():
            norm.stats.mean.fill_(1e3)  # every filtered feature at -1
        assert torch.all(next(batches)["action"] == 2)  # not pushed yet
        collector.update_policy_weights_()
        assert torch.all(next(batches)["action"] == 6)
    finally:
        batches.close()
        collector.shutdown()


def test_async_yields_per_worker_batches_until_total_frames():
    make_env = functools.partial(make_apple_env, NUM_ENVS, obs_type="state", seed=0)
    collector = make_collector(
        make_env,
        constant_action_policy(4),
        backend="multiprocess",
        num_workers=WORKERS,
        sync=False,
        frames_per_batch=32,
        total_frames=128,
        seed=0,
    )
    try:
        assert isinstance(collector, MultiAsyncCollector)
        batches = list(collector)
    finally:
        collector.shutdown()
    assert sum(batch.numel() for batch in batches) == 128
    workers = set()
    for batch in batches:
        assert batch.batch_size == torch.Size([NUM_ENVS, 8])
        assert batch["observation"].shape == (NUM_ENVS, 8, STATE_DIM)
        assert torch.all(batch["action"] == 4)
        workers.update(batch["collector", "traj_ids"].flatten().tolist())
    # Each worker's trajectories get their own ids, so two workers show at least two.
    assert len(workers) >= 2

"""Apple game: the greedy policy and the human proxy, and how they differ."""

from __future__ import annotations

import pytest
import torch

from hybrid_torchrl.envs.apple import (
    ACTIONS,
    REST,
    AppleGameConfig,
    AppleGameEnv,
    AppleHumanProxy,
    GreedyApplePolicy,
    HumanProxyParams,
    decode_state,
    greedy_actions,
)
from hybrid_torchrl.envs.apple.proxy import SOURCE


def rollout(policy, n=16, seed=0, config=None):
    config = AppleGameConfig() if config is None else config
    env = AppleGameEnv((n,), obs_type="state", config=config, seed=seed)
    return env.rollout(config.episode_steps, policy)


def histogram(actions):
    counts = torch.bincount(actions.flatten(), minlength=9).to(torch.float64)
    return counts / counts.sum()


def jensen_shannon(p, q):
    m = (p + q) / 2

    def kl(a, b):
        keep = a > 0
        return float((a[keep] * (a[keep] / b[keep]).log2()).sum())

    return (kl(p, m) + kl(q, m)) / 2


def change_rate(actions):
    return float((actions[:, 1:] != actions[:, :-1]).to(torch.float64).mean())


def test_source_label_is_human_proxy():
    assert SOURCE == "human_proxy" and AppleHumanProxy.source == "human_proxy"


def test_greedy_steps_straight_or_diagonally_toward_the_apple():
    config = AppleGameConfig()
    data = rollout(GreedyApplePolicy(config), n=8, seed=1)
    now = decode_state(data["state"].reshape(-1, 7), config)
    after = decode_state(data["next", "state"].reshape(-1, 7), config)
    taken = data["next", "reward"].reshape(-1) > 0
    before_distance = (now.apple - now.player).abs().max(-1).values
    after_distance = (after.apple - after.player).abs().max(-1).values
    # Each tick the Chebyshev distance to the same apple shrinks by exactly one.
    assert torch.equal(after_distance[~taken], before_distance[~taken] - 1)
    assert bool((before_distance[taken] == 1).all())
    assert greedy_actions(torch.tensor([0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0])).item() == 8
    assert greedy_actions(torch.tensor([0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 1.0])).item() == REST


def test_proxy_rests_for_its_reaction_delay_after_each_new_apple():
    config = AppleGameConfig()
    params = HumanProxyParams(reaction_delay=(3, 5), hesitation=0.0)
    data = rollout(AppleHumanProxy(config, params, seed=0), n=8, seed=2)
    actions, rewards = data["action"], data["next", "reward"].squeeze(-1)
    waits = []
    for game in range(8):
        taken = rewards[game].nonzero().flatten().tolist()
        for t in taken[:-1]:
            run = 0
            while t + 1 + run < 150 and actions[game, t + 1 + run] == REST:
                run += 1
            waits.append(run)
    assert len(waits) > 50
    assert min(waits) >= 3 and max(waits) <= 5 and len(set(waits)) == 3


def test_proxy_differs_from_greedy_in_actions_and_score():
    config = AppleGameConfig()
    greedy = rollout(GreedyApplePolicy(config), n=16, seed=3)
    proxy = rollout(AppleHumanProxy(config, seed=3), n=16, seed=3)
    greedy_hist, proxy_hist = histogram(greedy["action"]), histogram(proxy["action"])
    assert jensen_shannon(greedy_hist, proxy_hist) > 0.2
    diagonals = [i for i, (dx, dy) in enumerate(ACTIONS) if dx != 0 and dy != 0]
    straight = [i for i, (dx, dy) in enumerate(ACTIONS) if (dx == 0) != (dy == 0)]
    # The proxy prefers straight moves, and rests (reaction delays, pauses); greedy never rests.
    assert proxy_hist[diagonals].sum() < 0.5 * proxy_hist[straight].sum()
    assert proxy_hist[REST] > 0.2 and greedy_hist[REST] == 0
    assert change_rate(proxy["action"]) > change_rate(greedy["action"]) + 0.08
    greedy_score = greedy["next", "reward"].sum(1).mean().item()
    proxy_score = proxy["next", "reward"].sum(1).mean().item()
    assert 30 <= greedy_score <= 45
    assert 0.35 * greedy_score <= proxy_score <= 0.65 * greedy_score


def test_proxy_works_for_any_batch_shape_and_detects_new_episodes():
    config = AppleGameConfig(episode_seconds=1.0)
    proxy = AppleHumanProxy(config, seed=0)
    env = AppleGameEnv((2, 3), obs_type="state", config=config, seed=0)
    data = env.rollout(10, proxy)
    assert data["action"].shape == (2, 3, 10)
    single = AppleGameEnv((), obs_type="state", config=config, seed=0)
    td = single.reset()
    assert proxy(td)["action"].shape == ()  # batch shape changed: memory starts afresh
    # A new episode restarts the reaction delay: the first actions after a reset are rests.
    params = HumanProxyParams(reaction_delay=(2, 2), hesitation=0.0)
    proxy = AppleHumanProxy(config, params, seed=0)
    env = AppleGameEnv((4,), obs_type="state", config=config, seed=1)
    first = env.rollout(10, proxy)
    second = env.rollout(10, proxy)
    for data in (first, second):
        assert bool((data["action"][:, :2] == REST).all())


def test_same_seed_same_proxy_actions():
    a = rollout(AppleHumanProxy(seed=5), n=4, seed=0)["action"]
    b = rollout(AppleHumanProxy(seed=5), n=4, seed=0)["action"]
    c = rollout(AppleHumanProxy(seed=6), n=4, seed=0)["action"]
    assert torch.equal(a, b) and not torch.equal(a, c)


@pytest.mark.parametrize(
    "field, value",
    [
        ("reaction_delay", (4, 2)),
        ("reaction_delay", (-1, 2)),
        ("heading_noise", -0.1),
        ("straight_preference", 1.5),
        ("hesitation", 1.0),
    ],
)
def test_proxy_params_reject_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        HumanProxyParams(**{field: value})

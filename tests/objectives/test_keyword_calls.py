"""Keyword calls (tensordict's ``dispatch``) with the nested source keys, and state dicts that
load across the ``functional`` layouts."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from hybrid_torchrl.objectives import DistillMixLoss, MixedGAILLoss

N_ACTIONS = 9


def discriminator(obs: int, act: int) -> TensorDictModule:
    class Pair(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = torch.nn.Linear(obs + act, 1)

        def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            return self.net(torch.cat([observation, action], -1))

    torch.manual_seed(0)
    return TensorDictModule(Pair(), ["observation", "action"], ["d_logits"])


def gail_kwargs(obs: int, act: int, sources=("policy", "rl_expert", "human")) -> dict:
    sizes = {"policy": 10, "rl_expert": 6, "human": 4}
    kwargs = {}
    for source in sources:
        kwargs[f"{source}_observation"] = torch.randn(sizes[source], obs)
        kwargs[f"{source}_action"] = torch.randn(sizes[source], act)
    return kwargs


def as_tensordict(kwargs: dict, sources) -> TensorDict:
    groups = {}
    for source in sources:
        obs, act = kwargs[f"{source}_observation"], kwargs[f"{source}_action"]
        groups[source] = TensorDict({"observation": obs, "action": act}, [obs.shape[0]])
    return TensorDict(groups, [])


@pytest.mark.parametrize("obs, act", [(5, 2), (2, 2)])
def test_mixed_gail_keyword_call_matches_tensordict_call(obs, act):
    # (2, 2): dispatch gives each group the batch size [B, 2] that its tensors share.
    loss = MixedGAILLoss(discriminator(obs, act), alpha=0.5)
    assert [("_".join(key)) for key in loss.in_keys] == [
        "policy_observation",
        "policy_action",
        "rl_expert_observation",
        "rl_expert_action",
        "human_observation",
        "human_action",
    ]
    kwargs = gail_kwargs(obs, act)
    values = loss(**kwargs)
    expected = loss(as_tensordict(kwargs, ("policy", "rl_expert", "human")))
    assert len(values) == len(loss.out_keys)
    for key, value in zip(loss.out_keys, values, strict=True):
        torch.testing.assert_close(value, expected[key], msg=key)


def test_mixed_gail_keyword_call_without_a_zero_weight_source():
    loss = MixedGAILLoss(discriminator(5, 2), alpha=1.0, use_grad_penalty=True)
    values = dict(
        zip(loss.out_keys, loss(**gail_kwargs(5, 2, ("policy", "rl_expert"))), strict=True)
    )
    assert "disc_acc_human" not in values and values["loss_gp"] >= 0


def distill_kwargs(obs: int) -> dict:
    return {
        "rl_expert_observation": torch.randn(8, obs),
        "rl_expert_teacher_action_value": torch.randn(8, N_ACTIONS),
        "human_observation": torch.randn(5, obs),
        "human_action": torch.randint(N_ACTIONS, (5,)),
    }


@pytest.mark.parametrize("obs", [6, N_ACTIONS])
def test_distill_mix_keyword_call_matches_tensordict_call(obs):
    torch.manual_seed(0)
    student = TensorDictModule(torch.nn.Linear(obs, N_ACTIONS), ["observation"], ["logits"])
    loss = DistillMixLoss(student, alpha=0.8)
    assert ["_".join(key) for key in loss.in_keys] == list(distill_kwargs(obs))
    kwargs = distill_kwargs(obs)
    values = loss(**kwargs)
    rl = {"observation": kwargs["rl_expert_observation"]}
    rl["teacher_action_value"] = kwargs["rl_expert_teacher_action_value"]
    human = {"observation": kwargs["human_observation"], "action": kwargs["human_action"]}
    expected = loss(
        TensorDict({"rl_expert": TensorDict(rl, [8]), "human": TensorDict(human, [5])}, [])
    )
    for key, value in zip(loss.out_keys, values, strict=True):
        torch.testing.assert_close(value, expected[key], msg=key)


def test_distill_mix_keyword_call_behaviour_cloning_only():
    student = TensorDictModule(torch.nn.Linear(6, N_ACTIONS), ["observation"], ["logits"])
    loss = DistillMixLoss(student, alpha=0.0)
    kwargs = {k: v for k, v in distill_kwargs(6).items() if k.startswith("human")}
    values = dict(zip(loss.out_keys, loss(**kwargs), strict=True))
    assert values["loss_distill"] == 0 and "ce_distill" not in values


@pytest.mark.parametrize("saved_functional", [True, False])
def test_state_dicts_load_across_functional_layouts(saved_functional):
    saved = MixedGAILLoss(discriminator(5, 2), functional=saved_functional)
    with torch.no_grad():
        for p in saved.parameters():
            p.add_(1.0)
    loaded = MixedGAILLoss(discriminator(5, 2), functional=not saved_functional)
    loaded.load_state_dict(saved.state_dict())
    for got, expected in zip(loaded.parameters(), saved.parameters(), strict=True):
        torch.testing.assert_close(got, expected)
    data = as_tensordict(gail_kwargs(5, 2), ("policy", "rl_expert", "human"))
    torch.testing.assert_close(
        loaded(data)["loss_discriminator"], saved(data)["loss_discriminator"]
    )

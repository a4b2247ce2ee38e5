from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import GAILLoss

from hybrid_torchrl.objectives import MixedGAILLoss
from hybrid_torchrl.trainers.hooks import DiscriminatorAccuracyHook
from tests.objectives.network_calls import check_direct_call_matches_tensordict_call

OBS, ACT = 5, 2


class PairNet(torch.nn.Module):
    def __init__(self, zero: bool = False, sigmoid: bool = False) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(OBS + ACT, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1)
        )
        if zero:
            torch.nn.init.zeros_(self.net[2].weight)
            torch.nn.init.zeros_(self.net[2].bias)
        self.sigmoid = sigmoid

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out = self.net(torch.cat([observation, action], -1))
        return torch.sigmoid(out) if self.sigmoid else out


def disc(zero: bool = False) -> TensorDictModule:
    return TensorDictModule(PairNet(zero), ["observation", "action"], ["d_logits"])


def pairs(n: int, shift: float = 0.0) -> TensorDict:
    return TensorDict(
        {"observation": torch.randn(n, OBS) + shift, "action": torch.randn(n, ACT) + shift}, [n]
    )


def batch(b_p: int = 12, b_rl: int = 7, b_h: int = 5) -> TensorDict:
    return TensorDict(
        {"policy": pairs(b_p), "rl_expert": pairs(b_rl, 2.0), "human": pairs(b_h, -2.0)}, []
    )


def test_zero_logits_give_ln2_per_term():
    loss = MixedGAILLoss(disc(zero=True), alpha=0.3)
    out = loss(batch())
    # ln2 (policy) + 0.3 ln2 + 0.7 ln2
    assert out["loss_discriminator"].item() == pytest.approx(2 * math.log(2), abs=1e-6)
    assert out["disc_entropy"].item() == pytest.approx(math.log(2), abs=1e-6)
    for source in ("policy", "rl_expert", "human"):
        assert out[f"disc_mean_d_{source}"].item() == pytest.approx(0.5)
    # a zero logit counts as "policy" (logit <= 0 is policy-like)
    assert out["disc_acc_policy"].item() == 1.0 and out["disc_acc_human"].item() == 0.0
    assert out["disc_acc"].item() == pytest.approx(0.5)


@pytest.mark.parametrize("functional", [True, False])
def test_matches_direct_formula_with_entropy(functional):
    torch.manual_seed(0)
    d = disc()
    loss = MixedGAILLoss(d, alpha=0.25, entropy_coef=1e-3, functional=functional)
    data = batch()
    out = loss(data)
    logit = {
        k: d.module(data[k]["observation"], data[k]["action"]).squeeze(-1)
        for k in ("policy", "rl_expert", "human")
    }
    sig = {k: torch.sigmoid(v) for k, v in logit.items()}
    expected = (
        -torch.log(1 - sig["policy"]).mean()
        - 0.25 * torch.log(sig["rl_expert"]).mean()
        - 0.75 * torch.log(sig["human"]).mean()
    )
    p = torch.cat(list(sig.values()))
    entropy = -(p * p.log() + (1 - p) * (1 - p).log()).mean()
    torch.testing.assert_close(out["loss_discriminator"], expected - 1e-3 * entropy)
    torch.testing.assert_close(out["disc_entropy"], entropy.detach())
    acc_p = (logit["policy"] <= 0).float().mean()
    acc_rl = (logit["rl_expert"] > 0).float().mean()
    acc_h = (logit["human"] > 0).float().mean()
    torch.testing.assert_close(out["disc_acc"], 0.5 * (acc_p + 0.25 * acc_rl + 0.75 * acc_h))


def test_alpha_zero_equals_torchrl_gail_loss():
    torch.manual_seed(1)
    logits_net = PairNet()
    prob_net = PairNet(sigmoid=True)
    prob_net.load_state_dict(logits_net.state_dict())
    ours = MixedGAILLoss(
        TensorDictModule(logits_net, ["observation", "action"], ["d_logits"]), alpha=0.0
    )
    theirs = GAILLoss(TensorDictModule(prob_net, ["observation", "action"], ["d_logits"]))
    policy, human = pairs(16), pairs(16, -1.0)
    out = ours(TensorDict({"policy": policy, "human": human}, []))
    ref = theirs(
        TensorDict(
            {
                "observation": human["observation"],
                "action": human["action"],
                "collector_observation": policy["observation"],
                "collector_action": policy["action"],
            },
            [16],
        )
    )
    torch.testing.assert_close(out["loss_discriminator"], ref["loss"], rtol=1e-5, atol=1e-6)


def test_alpha_one_needs_no_human_and_alpha_zero_no_rl_expert():
    data = batch()
    assert "disc_acc_human" not in MixedGAILLoss(disc(), alpha=1.0)(data.exclude("human")).keys()
    assert (
        "disc_acc_rl_expert"
        not in MixedGAILLoss(disc(), alpha=0.0)(data.exclude("rl_expert")).keys()
    )
    with pytest.raises(ValueError, match="'policy'"):
        MixedGAILLoss(disc(), alpha=0.5)(data.exclude("policy"))
    with pytest.raises(ValueError, match="'human'"):
        MixedGAILLoss(disc(), alpha=0.5)(data.exclude("human"))


@pytest.mark.parametrize("functional", [True, False])
def test_gradients_reach_only_the_discriminator(functional):
    d = disc()
    data = batch()
    for group in ("policy", "rl_expert", "human"):
        data[group, "observation"].requires_grad_(True)
    out = MixedGAILLoss(d, alpha=0.5, use_grad_penalty=True, functional=functional)(data)
    for key in out.keys():
        if not key.startswith("loss"):
            assert not out[key].requires_grad, key
    (out["loss_discriminator"] + out["loss_gp"]).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in d.parameters())
    assert len(list(MixedGAILLoss(d, functional=functional).parameters())) == len(
        list(d.parameters())
    )


def test_gradient_penalty_matches_formula_for_a_linear_discriminator():
    """For f(x) = w.x + b the gradient is w everywhere: the penalty is lambda (|w| - 1)^2."""
    lin = torch.nn.Linear(OBS + ACT, 1)
    d = TensorDictModule(
        lambda o, a: lin(torch.cat([o, a], -1)), ["observation", "action"], ["d_logits"]
    )
    loss = MixedGAILLoss(d, alpha=0.5, use_grad_penalty=True, gp_lambda=10.0)
    out = loss(batch(b_p=9, b_rl=3, b_h=20))  # different batch sizes on purpose
    expected = 10.0 * (lin.weight.norm() - 1) ** 2
    torch.testing.assert_close(out["loss_gp"], expected)


def test_reductions_and_sum_consistency():
    torch.manual_seed(2)
    d = disc()
    data = batch(6, 4, 3)
    none = MixedGAILLoss(d, alpha=0.4, reduction="none")(data)["loss_discriminator"]
    summed = MixedGAILLoss(d, alpha=0.4, reduction="sum")(data)["loss_discriminator"]
    assert none.shape == (13,)
    torch.testing.assert_close(none.sum(), summed)
    with pytest.raises(ValueError, match="reduction"):
        MixedGAILLoss(d, reduction="avg")


def test_set_keys():
    net = TensorDictModule(PairNet(), ["obs", "act"], ["logit"])
    loss = MixedGAILLoss(net, alpha=0.5)
    loss.set_keys(
        policy="student",
        rl_expert="ddpg",
        human="people",
        observation="obs",
        action="act",
        d_logits="logit",
    )

    def make(n: int) -> TensorDict:
        return TensorDict({"obs": torch.randn(n, OBS), "act": torch.randn(n, ACT)}, [n])

    out = loss(TensorDict({"student": make(4), "ddpg": make(3), "people": make(2)}, []))
    assert torch.isfinite(out["loss_discriminator"])
    assert ("ddpg", "obs") in loss.in_keys
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(expert="x")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"alpha": 2.0}, "alpha"),
        ({"entropy_coef": -1.0}, "entropy_coef"),
        ({"gp_lambda": -1.0}, "gp_lambda"),
    ],
)
def test_bad_hyperparameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MixedGAILLoss(disc(), **kwargs)


def test_bad_logit_shape_and_missing_action():
    wide = TensorDictModule(torch.nn.Linear(OBS, 3), ["observation"], ["d_logits"])
    with pytest.raises(ValueError, match=r"d_logits.*\[B\]"):
        MixedGAILLoss(wide, alpha=1.0)(batch().exclude("human"))
    data = batch()
    del data["human", "action"]
    with pytest.raises(ValueError, match="'action'"):
        MixedGAILLoss(disc(), alpha=0.5)(data)


def test_discriminator_learns_to_separate():
    torch.manual_seed(3)
    d = disc()
    loss = MixedGAILLoss(d, alpha=0.5)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2)
    data = TensorDict(
        {"policy": pairs(64, 0.0), "rl_expert": pairs(64, 3.0), "human": pairs(64, 3.0)}, []
    )
    for _ in range(200):
        out = loss(data)
        optim.zero_grad()
        out["loss_discriminator"].backward()
        optim.step()
    assert out["disc_acc"] > 0.95


def test_diagnostics_are_named_by_role_after_set_keys():
    """set_keys renames where the pairs are read, not the outputs: ``disc_acc_human`` stays
    ``disc_acc_human`` when the human pairs sit at ``"human_proxy"`` (as torchrl's ``loss_*``
    keys do not follow set_keys), so hooks and dashboards keep their names; out_keys agree."""
    data = batch()
    renamed = TensorDict({"policy": data["policy"], "rl_expert": data["rl_expert"]}, [])
    renamed["human_proxy"] = data["human"]
    loss = MixedGAILLoss(disc(), alpha=0.5)
    expected = loss(data)
    loss.set_keys(human="human_proxy")
    out = loss(renamed)
    assert set(out.keys()) == set(loss.out_keys) == set(expected.keys())
    assert not any("proxy" in key for key in out.keys())
    assert ("human_proxy", "observation") in loss.in_keys
    for key in expected.keys():
        torch.testing.assert_close(out[key], expected[key], msg=key)
    hook = DiscriminatorAccuracyHook()
    assert {"disc/acc_human", "disc/mean_d_human"} <= set(hook(out))
    with pytest.raises(ValueError, match="'human_proxy'"):
        loss(data)  # no "human_proxy" group


def test_settings_changed_between_calls_take_effect():
    torch.manual_seed(4)
    d = disc()
    data = batch()
    loss = MixedGAILLoss(d, alpha=0.5)
    loss(data)
    loss.alpha = 0.2
    torch.testing.assert_close(
        loss(data)["loss_discriminator"], MixedGAILLoss(d, alpha=0.2)(data)["loss_discriminator"]
    )
    loss.tensor_keys.rl_expert = "ddpg"  # set by hand, not through set_keys
    moved = data.clone()
    moved["ddpg"] = moved.pop("rl_expert")
    torch.testing.assert_close(
        loss(moved)["disc_acc_rl_expert"], MixedGAILLoss(d, alpha=0.2)(data)["disc_acc_rl_expert"]
    )


@pytest.mark.parametrize("functional", [False, True])
def test_tensor_call_of_the_network_matches_its_tensordict_call(functional):
    """The loss calls a plain TensorDictModule's module on the tensors itself; a subclass with its
    own forward, or a module with hooks, goes through the TensorDictModule: same values,
    gradients, and the hooks run."""
    torch.manual_seed(5)
    check_direct_call_matches_tensordict_call(
        PairNet(),
        (["observation", "action"], ["d_logits"]),
        lambda module: MixedGAILLoss(module, alpha=0.3, entropy_coef=1e-2, functional=functional),
        batch(),
        lambda out: out["loss_discriminator"],
    )


@pytest.mark.parametrize("functional", [False, True])
def test_no_target_network_check_runs_on_every_call(functional):
    """torchrl's per-call warning about target networks without an updater cannot fire here (no
    target network), so its pre-hook is gone; hooks a user registers still run."""
    loss = MixedGAILLoss(disc(), functional=functional)
    assert all(loss._has_update_associated.values())
    assert not loss._forward_pre_hooks
    seen = []
    loss.register_forward_pre_hook(lambda module, args: seen.append(module))
    loss(batch())
    assert seen == [loss]

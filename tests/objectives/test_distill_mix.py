from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from hybrid_torchrl.objectives import DistillMixLoss
from tests.objectives.network_calls import check_direct_call_matches_tensordict_call

N_ACTIONS = 9
OBS = 6


def student(zero: bool = False) -> TensorDictModule:
    net = torch.nn.Linear(OBS, N_ACTIONS)
    if zero:
        torch.nn.init.zeros_(net.weight)
        torch.nn.init.zeros_(net.bias)
    return TensorDictModule(net, ["observation"], ["logits"])


def teacher() -> TensorDictModule:
    return TensorDictModule(
        torch.nn.Linear(OBS, N_ACTIONS), ["observation"], ["teacher_action_value"]
    )


def batch(b_rl: int = 8, b_h: int = 5, *, with_q: bool = True, one_hot: bool = False) -> TensorDict:
    rl = TensorDict({"observation": torch.randn(b_rl, OBS)}, [b_rl])
    if with_q:
        rl["teacher_action_value"] = torch.randn(b_rl, N_ACTIONS)
    actions = torch.randint(N_ACTIONS, (b_h,))
    human_action = torch.nn.functional.one_hot(actions, N_ACTIONS) if one_hot else actions
    human = TensorDict({"observation": torch.randn(b_h, OBS), "action": human_action}, [b_h])
    return TensorDict({"rl_expert": rl, "human": human}, [])


def test_uniform_student_gives_log_n_actions():
    torch.manual_seed(0)
    loss = DistillMixLoss(student(zero=True), alpha=0.3, temperature=0.1)
    out = loss(batch())
    assert out["ce_distill"].item() == pytest.approx(math.log(N_ACTIONS), abs=1e-6)
    assert out["ce_imitation"].item() == pytest.approx(math.log(N_ACTIONS), abs=1e-6)
    assert out["loss_distill"].item() == pytest.approx(0.3 * math.log(N_ACTIONS), abs=1e-6)
    assert out["loss_imitation"].item() == pytest.approx(0.7 * math.log(N_ACTIONS), abs=1e-6)
    assert out["entropy"].item() == pytest.approx(math.log(N_ACTIONS), abs=1e-6)


@pytest.mark.parametrize("functional", [True, False])
def test_matches_direct_formula(functional):
    torch.manual_seed(1)
    net = student()
    loss = DistillMixLoss(net, alpha=0.93, temperature=0.1, functional=functional)
    data = batch()
    out = loss(data)
    rl, human = data["rl_expert"], data["human"]
    log_pi_rl = torch.log_softmax(net.module(rl["observation"]), -1)
    target = torch.softmax(rl["teacher_action_value"] / 0.1, -1)
    expected_distill = 0.93 * (-(target * log_pi_rl).sum(-1)).mean()
    log_pi_h = torch.log_softmax(net.module(human["observation"]), -1)
    expected_il = 0.07 * -log_pi_h.gather(-1, human["action"][:, None]).mean()
    torch.testing.assert_close(out["loss_distill"], expected_distill)
    torch.testing.assert_close(out["loss_imitation"], expected_il)
    teacher_argmax = rl["teacher_action_value"].argmax(-1)
    assert out["teacher_agreement"].item() == pytest.approx(
        (log_pi_rl.argmax(-1) == teacher_argmax).float().mean().item()
    )
    assert out["human_accuracy"].item() == pytest.approx(
        (log_pi_h.argmax(-1) == human["action"]).float().mean().item()
    )


@pytest.mark.parametrize("shape", ["index", "column", "one_hot"])
def test_human_action_formats_agree(shape):
    torch.manual_seed(2)
    net = student()
    loss = DistillMixLoss(net, alpha=0.5)
    data = batch()
    reference = loss(data)["loss_imitation"]
    actions = data["human", "action"]
    if shape == "column":
        data["human", "action"] = actions[:, None]
    elif shape == "one_hot":
        data["human", "action"] = torch.nn.functional.one_hot(actions, N_ACTIONS)
    torch.testing.assert_close(loss(data)["loss_imitation"], reference)


def test_alpha_edges_allow_missing_source():
    torch.manual_seed(3)
    data = batch()
    bc = DistillMixLoss(student(), alpha=0.0)(data.exclude("rl_expert"))
    assert bc["loss_distill"].item() == 0.0 and bc["loss_imitation"].item() > 0
    distill = DistillMixLoss(student(), alpha=1.0)(data.exclude("human"))
    assert distill["loss_imitation"].item() == 0.0 and distill["loss_distill"].item() > 0
    with pytest.raises(ValueError, match="'human'"):
        DistillMixLoss(student(), alpha=0.5)(data.exclude("human"))


def test_teacher_network_runs_without_gradients_and_is_not_a_parameter():
    torch.manual_seed(4)
    net, teach = student(), teacher()
    loss = DistillMixLoss(net, teach, alpha=0.9)
    # Storage identity, not shapes: the teacher is the same Linear layer as the student, so
    # its weight and bias would pass any check by shape.
    params = {p.data_ptr() for p in loss.parameters()}
    assert params == {p.data_ptr() for p in net.parameters()}  # the student's weight and bias
    assert params.isdisjoint(p.data_ptr() for p in teach.parameters())
    before = [p.detach().clone() for p in teach.parameters()]
    optim = torch.optim.SGD(loss.parameters(), lr=1.0)
    out = loss(batch(with_q=False))
    (out["loss_distill"] + out["loss_imitation"]).backward()
    optim.step()
    assert all(p.grad is None for p in teach.parameters())
    for p, q in zip(before, teach.parameters(), strict=True):
        torch.testing.assert_close(p, q)
    # the teacher's Q-values define the target exactly as if they had been stored
    data = batch(with_q=False)
    with torch.no_grad():
        data["rl_expert", "teacher_action_value"] = teach.module(data["rl_expert", "observation"])
    stored = DistillMixLoss(net, alpha=0.9)(data)
    torch.testing.assert_close(
        loss(data.exclude(("rl_expert", "teacher_action_value")))["loss_distill"],
        stored["loss_distill"],
    )


@pytest.mark.parametrize("functional", [True, False])
def test_gradients_reach_student_and_diagnostics_are_detached(functional):
    net = student()
    loss = DistillMixLoss(net, alpha=0.5, functional=functional)
    assert len(list(loss.parameters())) == len(list(net.parameters()))
    if not functional:  # the network is kept as it is, so an optimiser of either trains both
        assert {id(p) for p in loss.parameters()} == {id(p) for p in net.parameters()}
    out = loss(batch())
    for key in ("ce_distill", "ce_imitation", "human_accuracy", "teacher_agreement", "entropy"):
        assert not out[key].requires_grad, key
    (out["loss_distill"] + out["loss_imitation"]).backward()
    assert net.module.weight.grad is not None and net.module.weight.grad.abs().sum() > 0


def test_reductions():
    torch.manual_seed(5)
    net = student()
    data = batch(7, 3)
    none = DistillMixLoss(net, alpha=0.4, reduction="none")(data)
    summed = DistillMixLoss(net, alpha=0.4, reduction="sum")(data)
    mean = DistillMixLoss(net, alpha=0.4, reduction="mean")(data)
    assert none["loss_distill"].shape == (7,) and none["loss_imitation"].shape == (3,)
    torch.testing.assert_close(none["loss_distill"].sum(), summed["loss_distill"])
    torch.testing.assert_close(none["loss_imitation"].mean(), mean["loss_imitation"])
    with pytest.raises(ValueError, match="reduction"):
        DistillMixLoss(net, reduction="max")


def test_set_keys_renames_groups_and_entries():
    torch.manual_seed(6)
    net = TensorDictModule(torch.nn.Linear(OBS, N_ACTIONS), ["obs"], ["pi_logits"])
    loss = DistillMixLoss(net, alpha=0.5)
    loss.set_keys(
        rl_expert="teacher_data",
        human="people",
        action="act",
        logits="pi_logits",
        teacher_action_value="q",
    )
    data = TensorDict(
        {
            "teacher_data": TensorDict(
                {"obs": torch.randn(4, OBS), "q": torch.randn(4, N_ACTIONS)}, [4]
            ),
            "people": TensorDict({"obs": torch.randn(4, OBS), "act": torch.randint(9, (4,))}, [4]),
        },
        [],
    )
    out = loss(data)
    assert out["loss_distill"] > 0 and out["loss_imitation"] > 0
    assert ("teacher_data", "q") in loss.in_keys
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(nonsense="x")


@pytest.mark.parametrize(
    "kwargs, match",
    [({"alpha": 1.5}, "alpha"), ({"alpha": -0.1}, "alpha"), ({"temperature": 0.0}, "temperature")],
)
def test_bad_hyperparameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DistillMixLoss(student(), **kwargs)


def test_bad_inputs_name_the_key():
    loss = DistillMixLoss(student(), alpha=0.5)
    data = batch()
    with pytest.raises(ValueError, match="teacher_action_value"):
        loss(data.exclude(("rl_expert", "teacher_action_value")))
    bad = batch()
    bad["rl_expert", "teacher_action_value"] = torch.randn(8, 4)
    with pytest.raises(ValueError, match=r"teacher_action_value.*\[8, 9\]"):
        loss(bad)
    bad = batch()
    bad["human", "action"] = torch.randn(5, 2)
    with pytest.raises(ValueError, match="'action'"):
        loss(bad)
    bad = batch()
    bad["human", "action"] = torch.full((5,), 12)
    with pytest.raises(ValueError, match=r"\[0, 9\)"):
        loss(bad)


def test_training_fits_the_mixture():
    """A few hundred Adam steps move the student towards both targets."""
    torch.manual_seed(7)
    net = TensorDictModule(
        torch.nn.Sequential(
            torch.nn.Linear(OBS, 32), torch.nn.ReLU(), torch.nn.Linear(32, N_ACTIONS)
        ),
        ["observation"],
        ["logits"],
    )
    loss = DistillMixLoss(net, alpha=0.5, temperature=0.1)
    data = batch(64, 64)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2)
    first = None
    for _ in range(300):
        out = loss(data)
        total = out["loss_distill"] + out["loss_imitation"]
        first = total.item() if first is None else first
        optim.zero_grad()
        total.backward()
        optim.step()
    assert total.item() < 0.5 * first
    assert out["human_accuracy"] > 0.9 and out["teacher_agreement"] > 0.9


@pytest.mark.parametrize("functional", [False, True])
def test_tensor_call_of_the_student_matches_its_tensordict_call(functional):
    """The loss calls a plain TensorDictModule's module on the tensors itself; a subclass with its
    own forward, or a module with hooks, goes through the TensorDictModule: same values and
    gradients, and the hooks run."""
    torch.manual_seed(3)
    check_direct_call_matches_tensordict_call(
        torch.nn.Sequential(torch.nn.Linear(OBS, 16), torch.nn.Tanh(), torch.nn.Linear(16, 9)),
        (["observation"], ["logits"]),
        lambda module: DistillMixLoss(module, alpha=0.6, functional=functional),
        batch(),
        lambda out: out["loss_distill"] + out["loss_imitation"],
    )


def test_no_target_network_check_runs_on_every_call():
    """torchrl's per-call warning about target networks without an updater cannot fire here (no
    target network: the teacher is frozen and held apart), so its pre-hook is gone; hooks a user
    registers still run."""
    loss = DistillMixLoss(student(), teacher())
    assert all(loss._has_update_associated.values())
    assert not loss._forward_pre_hooks
    seen = []
    loss.register_forward_pre_hook(lambda module, args: seen.append(module))
    loss(batch(with_q=False))
    assert seen == [loss]


def test_keys_follow_set_keys_and_alpha_after_first_call():
    """in_keys are derived once and kept, but a change of keys or alpha takes effect at once."""
    loss = DistillMixLoss(student(), alpha=0.5)
    assert ("human", "action") in loss.in_keys
    loss.set_keys(action="label")
    assert ("human", "label") in loss.in_keys and ("human", "action") not in loss.in_keys
    loss.alpha = 1.0
    assert not any(key[0] == "human" for key in loss.in_keys)
    assert "ce_imitation" not in loss.out_keys

"""The losses under torch.compile: one graph for ``forward``, the same values and gradients.

The compiled tests use the default inductor backend (it builds C++ kernels with the system's
``g++`` on the CPU); each compiles in about 5-25 s here, hence the ``slow`` marks.
"""

from __future__ import annotations

import copy
import shutil

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from hybrid_torchrl.modules import DiscretePolicyNet, Discriminator
from hybrid_torchrl.objectives import DistillMixLoss, MixedGAILLoss

OBS, ACT, N_ACTIONS = 5, 2, 9

needs_compiler = pytest.mark.skipif(
    shutil.which("g++") is None and shutil.which("c++") is None,
    reason="inductor needs a C++ compiler on the CPU",
)


@pytest.fixture(autouse=True)
def fresh_dynamo():
    torch._dynamo.reset()
    yield
    torch._dynamo.reset()


def gail_case(**kwargs) -> tuple[MixedGAILLoss, TensorDict]:
    torch.manual_seed(0)
    net = Discriminator(OBS, ACT, hidden=(16,))
    loss = MixedGAILLoss(TensorDictModule(net, ["observation", "action"], ["d_logits"]), **kwargs)
    data = TensorDict(
        {
            name: TensorDict(
                {"observation": torch.randn(n, OBS) + shift, "action": torch.rand(n, ACT)}, [n]
            )
            for name, n, shift in (("policy", 12, 0.0), ("rl_expert", 7, 1.0), ("human", 5, -1.0))
        },
        [],
    )
    return loss, data


def distill_case(*, teacher: bool = False, **kwargs) -> tuple[DistillMixLoss, TensorDict]:
    torch.manual_seed(0)
    student = TensorDictModule(
        DiscretePolicyNet((OBS,), N_ACTIONS, hidden=[16], dropout=0.0), ["observation"], ["logits"]
    )
    teacher_net = None
    if teacher:
        teacher_net = TensorDictModule(
            torch.nn.Linear(OBS, N_ACTIONS), ["observation"], ["teacher_action_value"]
        )
    loss = DistillMixLoss(student, teacher_net, alpha=0.7, **kwargs)
    rl = {"observation": torch.randn(8, OBS)}
    if not teacher:
        rl["teacher_action_value"] = torch.randn(8, N_ACTIONS)
    data = TensorDict(
        {
            "rl_expert": TensorDict(rl, [8]),
            "human": TensorDict(
                {"observation": torch.randn(5, OBS), "action": torch.randint(N_ACTIONS, (5,))}, [5]
            ),
        },
        [],
    )
    return loss, data


CASES = {
    "mixed_gail": gail_case,
    "mixed_gail_functional": lambda: gail_case(functional=True),
    "mixed_gail_entropy_sum": lambda: gail_case(entropy_coef=1e-2, reduction="sum"),
    "distill_mix": distill_case,
    "distill_mix_teacher_network": lambda: distill_case(teacher=True),
    "distill_mix_functional": lambda: distill_case(functional=True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_forward_is_one_graph(case):
    loss, data = CASES[case]()
    explanation = torch._dynamo.explain(loss)(data)
    assert explanation.graph_break_count == 0, explanation.break_reasons
    assert explanation.graph_count == 1


def loss_terms(out: TensorDict) -> torch.Tensor:
    return sum(value for key, value in out.items() if key.startswith("loss"))


def grads(loss: torch.nn.Module) -> list[torch.Tensor]:
    return [p.grad.clone() for p in loss.parameters()]


@needs_compiler
@pytest.mark.slow
@pytest.mark.parametrize("case", ["mixed_gail", "distill_mix"])
def test_compiled_loss_and_gradients_match_eager(case):
    loss, data = CASES[case]()
    compiled_loss = copy.deepcopy(loss)
    compiled = torch.compile(compiled_loss, fullgraph=True)

    eager_out = loss(data)
    loss_terms(eager_out).backward()
    compiled_out = compiled(data)
    loss_terms(compiled_out).backward()

    assert set(compiled_out.keys()) == set(eager_out.keys())
    for key in eager_out.keys():
        torch.testing.assert_close(compiled_out[key], eager_out[key], msg=key)
    for got, expected in zip(grads(compiled_loss), grads(loss), strict=True):
        torch.testing.assert_close(got, expected)


@needs_compiler
@pytest.mark.slow
def test_compiled_update_step_matches_eager():
    """forward, backward and an optimiser step compiled as one function, as a trainer does."""
    loss, data = gail_case()
    compiled_loss = copy.deepcopy(loss)

    def make_step(module):
        optimizer = torch.optim.SGD(module.parameters(), lr=0.1)

        def step(batch):
            optimizer.zero_grad()
            out = module(batch)
            out["loss_discriminator"].backward()
            optimizer.step()
            return out["loss_discriminator"].detach()

        return step

    eager_step, compiled_step = make_step(loss), torch.compile(make_step(compiled_loss))
    for _ in range(3):
        torch.testing.assert_close(compiled_step(data), eager_step(data))
    for got, expected in zip(compiled_loss.parameters(), loss.parameters(), strict=True):
        torch.testing.assert_close(got, expected)


def test_validation_is_a_switch(monkeypatch):
    loss, data = distill_case()
    bad = data.clone()
    bad["human", "action"][0] = N_ACTIONS
    with pytest.raises(ValueError, match="indices must lie"):
        loss(bad)

    # Switched off, nothing reads the actions' values (no device sync).
    def no_sync(*args, **kwargs):
        raise AssertionError("the index range was read")

    monkeypatch.setattr(torch.Tensor, "min", no_sync)
    loss.validate = False
    loss(data)

"""Shared checks that a loss calling a plain TensorDictModule's module on tensors (see
``hybrid_torchrl.objectives.common.run_network``) gives what calling the TensorDictModule gives."""

from __future__ import annotations

import copy
from collections.abc import Callable
from unittest import mock

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.objectives import LossModule


class OwnForward(TensorDictModule):
    """A TensorDictModule subclass with a forward of its own: the loss must call it as it is."""

    def forward(self, tensordict, *args, **kwargs):
        return super().forward(tensordict, *args, **kwargs)


class TupleOut(torch.nn.Module):
    """``net`` returning its output in a 1-tuple, which a TensorDictModule unpacks."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, *args):
        return (self.net(*args),)


def check_direct_call_matches_tensordict_call(
    net: torch.nn.Module,
    keys: tuple[list[str], list[str]],
    make_loss: Callable[[TensorDictModule], LossModule],
    data: TensorDictBase,
    total: Callable[[TensorDictBase], torch.Tensor],
) -> None:
    """The loss built by ``make_loss`` on a plain TensorDictModule of ``net``, on a tuple-returning
    module, on a subclass with its own forward and on a module with a forward hook: the same
    outputs and gradients of ``total(out)``, the hook runs, and the plain module's TensorDict
    path never runs."""
    variants = {
        "direct": TensorDictModule(copy.deepcopy(net), *keys),
        "tuple": TensorDictModule(TupleOut(copy.deepcopy(net)), *keys),
        "own_forward": OwnForward(copy.deepcopy(net), *keys),
        "hooked": TensorDictModule(copy.deepcopy(net), *keys),
    }
    calls = []
    variants["hooked"].register_forward_hook(lambda module, args, out: calls.append(out))
    results = {}
    for name, module in variants.items():
        loss = make_loss(module)
        out = loss(data)
        total(out).backward()
        results[name] = (out, [p.grad for p in loss.parameters()])
    assert len(calls) == 1 and keys[1][0] in calls[0].keys()
    direct = make_loss(TensorDictModule(copy.deepcopy(net), *keys))
    with mock.patch.object(TensorDictModule, "_write_to_tensordict", side_effect=AssertionError):
        direct(data)
    reference, reference_grads = results["direct"]
    for name, (out, grads) in results.items():
        assert set(out.keys()) == set(reference.keys()), name
        for key in reference.keys():
            torch.testing.assert_close(out[key], reference[key], msg=f"{name}: {key}")
        for got, expected in zip(grads, reference_grads, strict=True):
            torch.testing.assert_close(got, expected, msg=name)

"""Input checks and reductions shared by the hybrid losses."""

from __future__ import annotations

import contextlib
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch.compiler import is_compiling
from torchrl.objectives import LossModule

REDUCTIONS = ("mean", "sum", "none")


def check_reduction(reduction: str | None) -> str:
    reduction = "mean" if reduction is None else reduction
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
    return reduction


def check_alpha(alpha: float) -> float:
    if not 0.0 <= float(alpha) <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1], got {alpha}")
    return float(alpha)


def validating(loss: LossModule) -> bool:
    """Whether ``loss`` checks its input on this call: its ``validate`` flag, off under compile.

    The checks are Python branches on keys and shapes, and on index ranges, which read tensor
    values (a device sync, and a graph break under :func:`torch.compile`). A compiled loss skips
    them all, as torchrl's losses skip their warnings and finiteness checks while compiling.
    """
    return loss.validate and not is_compiling()


def source_group(
    tensordict: TensorDictBase,
    key: NestedKey,
    *,
    weight: float,
    loss_name: str,
    validate: bool = True,
) -> TensorDictBase | None:
    """The per-source sub-TensorDict ``tensordict[key]``; ``None`` when absent and weighted 0.

    Its leading batch dimension ``[B]`` is the source's batch. More batch dimensions are
    accepted, since a keyword call (see :func:`tensordict.nn.dispatch`) gives a group the
    largest leading shape its tensors share (``[B, 2]`` for a 2-feature observation beside a
    2-dimensional action); the network's output shape check then catches a real ``[B, T]``.
    """
    group = tensordict.get(key, None)
    if group is None:
        if weight == 0:
            return None
        raise ValueError(
            f"{loss_name}: the input has no {key!r} group, which is needed while its weight is "
            f"{weight}; got groups {list(tensordict.keys())}"
        )
    if not validate:
        return group
    if not isinstance(group, TensorDictBase):
        raise ValueError(
            f"{loss_name}: {key!r} must be a sub-TensorDict, got {type(group).__name__}"
        )
    if group.batch_dims < 1 or group.batch_size[0] == 0:
        raise ValueError(
            f"{loss_name}: the {key!r} group must have a non-empty batch dimension [B], "
            f"got batch size {tuple(group.batch_size)}"
        )
    return group


def require(group: TensorDictBase, key: NestedKey, *, group_name: NestedKey, loss_name: str):
    value = group.get(key, None)
    if value is None:
        raise ValueError(
            f"{loss_name}: the {group_name!r} group has no {key!r} entry; "
            f"it holds {sorted(map(str, group.keys(True, True)))}"
        )
    return value


def reduce(per_sample: torch.Tensor, reduction: str) -> torch.Tensor:
    """Mean or sum over one source's batch; ``"none"`` keeps the ``[B]`` terms."""
    if reduction == "mean":
        return per_sample.mean()
    if reduction == "sum":
        return per_sample.sum()
    return per_sample


def join_keys(group: NestedKey, key: NestedKey) -> tuple[str, ...]:
    """``("group", "key")`` from a group key and an entry key, either possibly nested."""
    group = (group,) if isinstance(group, str) else tuple(group)
    key = (key,) if isinstance(key, str) else tuple(key)
    return group + key


def register_network(
    loss: LossModule, network: TensorDictModule, name: str, *, functional: bool
) -> None:
    """Registers a trained network the way torchrl's losses do.

    ``functional=True`` moves its parameters into ``loss.<name>_params`` (what ``vmap`` and
    meta-RL need). ``functional=False`` keeps it as a plain submodule, as torchrl's
    ``PPOLoss(functional=False)`` does: it works with DDP and FSDP, and skips swapping the
    parameters into the module on every call, which is a large part of an update of a small
    network on the CPU.

    The two layouts name the same tensors ``<name>_params.<path>`` and ``<name>.<path>`` in a
    state dict; either loads into the other, so checkpoints survive a change of the flag.
    """
    if functional:
        loss.convert_to_functional(network, name)
    else:
        setattr(loss, name, network)
        setattr(loss, f"{name}_params", None)
        setattr(loss, f"target_{name}_params", None)
    params, module = f"{name}_params.", f"{name}."
    loss.register_load_state_dict_pre_hook(
        _RenamePrefix(params, module) if functional else _RenamePrefix(module, params)
    )


class _RenamePrefix:
    """A load-state-dict pre-hook renaming ``other...`` keys to ``ours...`` (picklable)."""

    def __init__(self, ours: str, other: str) -> None:
        self.ours, self.other = ours, other

    def __call__(self, module: torch.nn.Module, state_dict: dict, prefix: str, *args) -> None:
        other, ours = prefix + self.other, prefix + self.ours
        for key in [k for k in state_dict if k.startswith(other)]:
            state_dict[ours + key[len(other) :]] = state_dict.pop(key)


def network_parameters(loss: LossModule, name: str) -> Any:
    """The context that runs ``loss.<name>`` with its parameters (see :func:`register_network`)."""
    params = getattr(loss, f"{name}_params")
    return contextlib.nullcontext() if params is None else params.to_module(getattr(loss, name))

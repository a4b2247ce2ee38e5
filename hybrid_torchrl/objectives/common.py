"""Input checks and reductions shared by the hybrid losses."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torch.compiler import is_compiling
from torch.nn.modules import module as _torch_module
from torchrl.objectives import LossModule
from torchrl.objectives import common as _torchrl_loss_common

REDUCTIONS = ("mean", "sum", "none")
_Layout = TypeVar("_Layout")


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


def cached_layout(loss: LossModule, state: Hashable, build: Callable[[], _Layout]) -> _Layout:
    """What ``loss`` reads and writes (its keys), built by ``build()`` once per ``state``.

    ``state`` holds everything the layout is derived from (the configurable keys, the networks'
    keys, ``alpha``): the layout is rebuilt whenever it changes, so :meth:`set_keys`, or setting
    a key or ``alpha`` by hand, takes effect on the next call, while an unchanged loss compares
    one tuple per call instead of deriving its keys again. That matters because
    :func:`~tensordict.nn.dispatch` reads ``in_keys`` on every call, a TensorDict one included.
    Under :func:`torch.compile` the layout is traced as constants and not stored, since storing
    it would be a side effect.
    """
    cache = loss.__dict__.get("_layout_cache")
    if cache is not None and cache[0] == state:
        return cache[1]
    layout = build()
    if not is_compiling():
        loss.__dict__["_layout_cache"] = (state, layout)
    return layout


def calls_module_directly(network: TensorDictModule, out_key: NestedKey) -> bool:
    """Whether calling ``network.module(*tensors)`` is all that ``network(tensordict)`` does.

    True for a :class:`~tensordict.nn.TensorDictModule` (or a subclass that keeps its
    ``forward``, such as torchrl's ``ValueOperator``) that passes its inputs positionally to
    ``module`` and writes one output, at ``out_key``. Module hooks are checked on every call
    (:func:`has_hooks`), since they can be added at any time.
    """
    cls = type(network)
    return (
        isinstance(network, TensorDictModule)
        and cls.forward is TensorDictModule.forward
        and cls._call_module is TensorDictModule._call_module
        and cls.__call__ is torch.nn.Module.__call__
        and getattr(network, "_kwargs", None) is None
        and getattr(network, "method", None) is None
        and not getattr(network, "method_kwargs", None)
        and list(network.out_keys_source) == [unravel_key(out_key)]
    )


# torch's registries of global module hooks (torch.nn.modules.module.register_module_*_hook),
# dicts filled in place; an empty stand-in where a torch version names them differently.
_GLOBAL_HOOKS = tuple(
    getattr(_torch_module, name, {})
    for name in (
        "_global_forward_hooks",
        "_global_forward_pre_hooks",
        "_global_backward_hooks",
        "_global_backward_pre_hooks",
    )
)


def has_hooks(network: torch.nn.Module) -> bool:
    """Whether calling ``network`` would run hooks (its own or global ones) beside ``forward``."""
    return bool(
        network._forward_hooks
        or network._forward_pre_hooks
        or network._backward_hooks
        or network._backward_pre_hooks
        or any(_GLOBAL_HOOKS)
    )


def run_network(
    network: TensorDictModule,
    entries: tuple[NestedKey, ...],
    tensors: list[torch.Tensor],
    batch: int,
    out_key: NestedKey,
    *,
    direct: bool,
    validate: bool,
    output_name: str,
    loss_name: str,
) -> torch.Tensor:
    """``network``'s output at ``out_key`` on ``tensors`` (its inputs ``entries``, batch ``[B]``).

    A plain TensorDictModule (``direct``, from :func:`calls_module_directly`) would read these
    tensors back from a TensorDict built for it, call its module on them and write the output
    into a new TensorDict. With no hooks to run around it, the loss calls the module on the
    tensors itself: the same call of the same module, without the two TensorDicts and the key
    handling, which on the CPU cost a few percent of a small network's update. Any other network
    (a TensorDictSequential, a subclass with its own ``forward``, a module with hooks) is called
    on a TensorDict of the tensors.
    """
    if direct and not has_hooks(network):
        out = network.module(*tensors)
        if not isinstance(out, torch.Tensor):
            # What the TensorDictModule would write at its one output key.
            if isinstance(out, tuple) and len(out) == 1:
                out = out[0]
            elif isinstance(out, dict | TensorDictBase):
                out = out.get(network.out_keys_source[0], out)
        return out
    inputs = TensorDict(batch_size=[batch])
    for entry, tensor in zip(entries, tensors, strict=True):
        inputs.set(entry, tensor)
    out = network(inputs)
    if validate:
        return require(out, out_key, group_name=output_name, loss_name=loss_name)
    return out.get(out_key)


def drop_target_updater_check(loss: LossModule) -> None:
    """Removes the forward pre-hook by which every torchrl loss warns, on each call, about target
    networks that no target-network updater was attached to.

    The hybrid losses have no target network (neither layout of :func:`register_network`
    creates one: every network is marked as needing no updater), so the check can never warn;
    as any pre-hook, though, it sends every call through the slow path of
    :meth:`torch.nn.Module.__call__`. A loss with a network that awaits an updater keeps it.
    """
    check = getattr(_torchrl_loss_common, "_updater_check_forward_prehook", None)
    if check is None or not all(loss._has_update_associated.values()):
        return
    for handle, hook in list(loss._forward_pre_hooks.items()):
        if hook is check:
            del loss._forward_pre_hooks[handle]

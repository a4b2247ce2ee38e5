"""The hybrid loss for discrete actions: policy distillation from an RL teacher mixed with
behaviour cloning of a human (Dossa et al., section III)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from hybrid_torchrl.objectives import functional as fn
from hybrid_torchrl.objectives.common import (
    cached_layout,
    calls_module_directly,
    check_alpha,
    check_reduction,
    drop_target_updater_check,
    join_keys,
    network_parameters,
    reduce,
    register_network,
    require,
    run_network,
    source_group,
    validating,
)

_NAME = "DistillMixLoss"


@dataclass(frozen=True)
class _Layout:
    """The keys the loss reads and writes, for its current settings (see :func:`cached_layout`)."""

    in_keys: tuple[tuple[str, ...], ...]
    out_keys: tuple[str, ...]
    observation_keys: tuple[NestedKey, ...]  # the student's inputs, read from every group
    direct: bool  # the student is called on tensors (see common.run_network)


class DistillMixLoss(LossModule):
    r"""The paper's :math:`\mathcal{L}_{mix}` for discrete actions.

    .. math::
        \mathcal{L}_{mix}(\pi) =
            \alpha\, \mathbb{E}_{s \sim \pi_{RL}}
                \Big[-\sum_a \pi^{(T)}_{RL}(a|s) \log \pi(a|s)\Big]
            + (1 - \alpha)\, \mathbb{E}_{(s, a_h) \sim \pi_{HE}} \big[-\log \pi(a_h|s)\big],
        \qquad \pi^{(T)}_{RL}(\cdot|s) = \mathrm{softmax}(Q(s, \cdot) / T)

    Each expectation is the mean over its own source's batch. ``alpha = 0`` is plain behaviour
    cloning and ``alpha = 1`` plain policy distillation; a source whose weight is 0 may be
    absent from the input.

    Args:
        student_network: reads ``"observation"`` and writes action logits at ``"logits"``
            (shape ``[B, n_actions]``).
        teacher_network: optional; writes Q-values at ``"teacher_action_value"``
            (``[B, n_actions]``). It runs without gradients and this loss never updates it: its
            weights are held as buffers, not parameters. Without it, the ``"rl_expert"`` batch
            must carry ``"teacher_action_value"`` itself (stored when the teacher's rollouts
            were recorded).

    Keyword Args:
        alpha: trade-off between the RL teacher and the human, in ``[0, 1]``. Default 0.93, the
            paper's Apple-game value.
        temperature: ``T > 0`` softening the teacher's Q-values. Default 0.1.
        reduction: ``"mean"`` (default), ``"sum"`` (per source, before weighting) or ``"none"``
            (the weighted per-state terms, ``[B_rl]`` and ``[B_human]``).
        functional: functionalise the student (its parameters then live in
            ``student_network_params`` and are swapped into the network on each call), as
            torchrl's losses do by default. Default ``False``: the student stays a plain
            submodule, like ``PPOLoss(functional=False)``. This loss has no target network
            (the teacher is frozen and held apart), so functionalising buys only ``vmap`` over
            parameter sets, while the swap costs several percent of an update of a small
            student on the CPU (see ``benchmarks/bench_losses.py``); a plain submodule also
            suits DDP and FSDP. A state dict saved in either layout loads into the other.
        validate: check the input's groups, keys and shapes, and that human action indices
            lie in ``[0, n_actions)`` (which reads them: a device sync), on each call. Always
            skipped while :func:`torch.compile` traces the loss, so a compiled ``forward`` is
            one graph. Default ``True``.

    Input: a TensorDict of batch size ``[]`` with sub-TensorDicts ``"rl_expert"``
    (``"observation"``, optionally ``"teacher_action_value"``; batch ``[B_rl]``) and ``"human"``
    (``"observation"``, ``"action"``; batch ``[B_human]``). The human action is an index
    (``[B]`` or ``[B, 1]``) or one-hot (``[B, n_actions]``).

    Output: ``"loss_distill"`` (the alpha term) and ``"loss_imitation"`` (the 1 - alpha term),
    whose sum is :math:`\mathcal{L}_{mix}`, and detached diagnostics: ``"ce_distill"`` and
    ``"ce_imitation"`` (unweighted cross-entropies), ``"human_accuracy"`` (the student's argmax
    equals the human action), ``"teacher_agreement"`` (the student's argmax equals the teacher's)
    and ``"entropy"`` (the student's mean policy entropy over all states in the input).

    As for any torchrl loss (:func:`~tensordict.nn.dispatch`), the input can also be given as
    keyword tensors named by the nested keys joined with ``"_"``: ``rl_expert_observation``,
    ``rl_expert_teacher_action_value`` (without a teacher network), ``human_observation`` and
    ``human_action`` (those of :attr:`in_keys`); the call then returns the tensors of
    :attr:`out_keys` as a tuple, in that order.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> student = TensorDictModule(torch.nn.Linear(4, 9), ["observation"], ["logits"])
        >>> loss = DistillMixLoss(student, alpha=0.93, temperature=0.1)
        >>> batch = TensorDict({
        ...     "rl_expert": TensorDict({"observation": torch.randn(32, 4),
        ...                              "teacher_action_value": torch.randn(32, 9)}, [32]),
        ...     "human": TensorDict({"observation": torch.randn(16, 4),
        ...                          "action": torch.randint(9, (16,))}, [16]),
        ... }, [])
        >>> out = loss(batch)
        >>> total = out["loss_distill"] + out["loss_imitation"]
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (see :meth:`set_keys`).

        Attributes:
            rl_expert: the group holding RL-expert states. Default ``"rl_expert"``.
            human: the group holding human states and actions. Default ``"human"``.
            action: the human action inside the human group. Default ``"action"``.
            logits: where the student writes its action logits. Default ``"logits"``.
            teacher_action_value: the teacher's Q-values. Default ``"teacher_action_value"``.
        """

        rl_expert: NestedKey = "rl_expert"
        human: NestedKey = "human"
        action: NestedKey = "action"
        logits: NestedKey = "logits"
        teacher_action_value: NestedKey = "teacher_action_value"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    student_network: TensorDictModule
    student_network_params: TensorDictParams
    target_student_network_params: TensorDictParams

    def __init__(
        self,
        student_network: TensorDictModule,
        teacher_network: TensorDictModule | None = None,
        *,
        alpha: float = 0.93,
        temperature: float = 0.1,
        reduction: str = "mean",
        functional: bool = False,
        validate: bool = True,
    ) -> None:
        super().__init__()
        self.alpha = check_alpha(alpha)
        self.validate = bool(validate)
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.temperature = float(temperature)
        self.reduction = check_reduction(reduction)
        register_network(self, student_network, "student_network", functional=functional)
        if teacher_network is None:
            self.teacher_network_params = None
        else:
            # Buffers, not parameters: an optimiser built on loss.parameters() never sees them.
            params = TensorDict.from_module(teacher_network, as_module=True).data
            self.teacher_network_params = TensorDictParams(params, no_convert=True)
        self.__dict__["teacher_network"] = teacher_network
        drop_target_updater_check(self)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _layout(self) -> _Layout:
        keys = self.tensor_keys
        state = (
            keys.rl_expert,
            keys.human,
            keys.action,
            keys.teacher_action_value,
            keys.logits,
            tuple(self.student_network.in_keys),
            tuple(self.student_network.out_keys_source),
            self.teacher_network is None,
            self.alpha,
        )
        return cached_layout(self, state, self._build_layout)

    def _build_layout(self) -> _Layout:
        keys = self.tensor_keys
        observation_keys = list(self.student_network.in_keys)
        rl_keys = list(observation_keys)
        if self.teacher_network is None:
            rl_keys.append(keys.teacher_action_value)
        in_keys = [
            *((join_keys(keys.rl_expert, k) for k in rl_keys) if self.alpha > 0 else ()),
            *(
                (join_keys(keys.human, k) for k in [*observation_keys, keys.action])
                if self.alpha < 1
                else ()
            ),
        ]
        out_keys = [
            "loss_distill",
            "loss_imitation",
            *(("ce_distill",) if self.alpha > 0 else ()),
            *(("ce_imitation",) if self.alpha < 1 else ()),
            *(("human_accuracy",) if self.alpha < 1 else ()),
            *(("teacher_agreement",) if self.alpha > 0 else ()),
            "entropy",
        ]
        return _Layout(
            in_keys=tuple(in_keys),
            out_keys=tuple(out_keys),
            observation_keys=tuple(observation_keys),
            direct=calls_module_directly(self.student_network, keys.logits),
        )

    @property
    def in_keys(self) -> list[NestedKey]:
        return list(self._layout().in_keys)

    @property
    def out_keys(self) -> list[str]:
        """The output keys for an input holding the groups of :attr:`in_keys`."""
        return list(self._layout().out_keys)

    def _student_logits(
        self, groups: dict[NestedKey, TensorDictBase], validate: bool
    ) -> tuple[torch.Tensor, list[int]]:
        """The student's logits on all states, ``[sum(sizes), n_actions]``, from one forward
        pass, and the groups' batch sizes ``sizes``, in the order of ``groups``."""
        layout = self._layout()
        if validate:
            columns = [
                [
                    require(group, key, group_name=name, loss_name=_NAME)
                    for name, group in groups.items()
                ]
                for key in layout.observation_keys
            ]
        else:
            columns = [
                [group.get(key) for group in groups.values()] for key in layout.observation_keys
            ]
        sizes = [group.batch_size[0] for group in groups.values()]
        batch = sum(sizes)
        key = self.tensor_keys.logits
        with network_parameters(self, "student_network"):
            logits = run_network(
                self.student_network,
                layout.observation_keys,
                [torch.cat(column) for column in columns],
                batch,
                key,
                direct=layout.direct,
                validate=validate,
                output_name="student output",
                loss_name=_NAME,
            )
        if validate and (
            not isinstance(logits, torch.Tensor) or logits.ndim != 2 or logits.shape[0] != batch
        ):
            shape = (
                tuple(logits.shape) if isinstance(logits, torch.Tensor) else type(logits).__name__
            )
            raise ValueError(
                f"{_NAME}: the student's {key!r} must have shape "
                f"[B, n_actions] with B={batch}, got {shape}"
            )
        return logits, sizes

    def _teacher_values(
        self, group: TensorDictBase, n_actions: int, validate: bool
    ) -> torch.Tensor:
        key = self.tensor_keys.teacher_action_value
        if self.teacher_network is not None:
            with torch.no_grad(), self.teacher_network_params.to_module(self.teacher_network):
                out = self.teacher_network(
                    group.select(*self.teacher_network.in_keys, strict=False)
                )
            source, source_name = out, "teacher output"
        else:
            source, source_name = group, self.tensor_keys.rl_expert
        if not validate:
            values = source.get(key)
        else:
            values = require(source, key, group_name=source_name, loss_name=_NAME)
            if values.shape != (group.batch_size[0], n_actions):
                raise ValueError(
                    f"{_NAME}: {key!r} must have shape [B, n_actions] = "
                    f"[{group.batch_size[0]}, {n_actions}], got {tuple(values.shape)}"
                )
        return values.detach().to(torch.get_default_dtype())

    def _human_actions(self, group: TensorDictBase, n_actions: int, validate: bool) -> torch.Tensor:
        key = self.tensor_keys.action
        if validate:
            action = require(group, key, group_name=self.tensor_keys.human, loss_name=_NAME)
        else:
            action = group.get(key)
        batch = group.batch_size[0]
        if action.shape == (batch, n_actions) and n_actions > 1:
            return action.argmax(-1)  # one-hot
        if action.shape in ((batch,), (batch, 1)) and not action.is_floating_point():
            action = action.reshape(batch).long()
            if validate:
                # Reading the indices syncs with the device: a validation step only.
                low, high = (int(v) for v in torch.aminmax(action))
                if low < 0 or high >= n_actions:
                    raise ValueError(
                        f"{_NAME}: human {key!r} indices must lie in [0, {n_actions}), got "
                        f"values in [{low}, {high}]"
                    )
            return action
        raise ValueError(
            f"{_NAME}: human {key!r} must be integer indices of shape [B] or [B, 1] or one-hot "
            f"[B, n_actions] with B={batch}, n_actions={n_actions}; got {tuple(action.shape)} "
            f"of dtype {action.dtype}"
        )

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        validate = validating(self)
        rl_group = source_group(
            tensordict, keys.rl_expert, weight=self.alpha, loss_name=_NAME, validate=validate
        )
        human_group = source_group(
            tensordict, keys.human, weight=1 - self.alpha, loss_name=_NAME, validate=validate
        )
        if rl_group is None and human_group is None:
            raise ValueError(
                f"{_NAME}: the input holds neither {keys.rl_expert!r} nor {keys.human!r}"
            )
        out: dict[str, torch.Tensor] = {}
        groups = {
            k: g
            for k, g in ((keys.rl_expert, rl_group), (keys.human, human_group))
            if g is not None
        }
        all_logits, sizes = self._student_logits(groups, validate)
        n_actions = all_logits.shape[-1]
        # log pi(a|s) of every state at once, [B_rl + B_human, n_actions]; both cross-entropies
        # and the diagnostics read it, so the softmax runs once per update.
        log_pi = torch.log_softmax(all_logits, dim=-1)
        log_pi_by_group = dict(zip(groups, log_pi.split(sizes), strict=True))
        greedy_by_group = dict(zip(groups, log_pi.detach().argmax(-1).split(sizes), strict=True))

        if rl_group is not None:
            values = self._teacher_values(rl_group, n_actions, validate)
            teacher = fn.temperature_softmax(values, self.temperature)
            ce = -(teacher * log_pi_by_group[keys.rl_expert]).sum(-1)  # [B_rl]
            ce_mean = ce.mean()
            loss = ce_mean if self.reduction == "mean" else reduce(ce, self.reduction)
            out["loss_distill"] = self.alpha * loss
            out["ce_distill"] = ce_mean.detach()
            # softmax keeps the order of the values: their argmax is the softened policy's
            agree = greedy_by_group[keys.rl_expert] == values.argmax(-1)
            out["teacher_agreement"] = torch.mean(agree, dtype=log_pi.dtype)

        if human_group is not None:
            actions = self._human_actions(human_group, n_actions, validate)
            log_pi_human = log_pi_by_group[keys.human]
            ce = F.nll_loss(log_pi_human, actions, reduction="none")  # -log pi(a_h|s), [B_human]
            ce_mean = ce.mean()
            loss = ce_mean if self.reduction == "mean" else reduce(ce, self.reduction)
            out["loss_imitation"] = (1 - self.alpha) * loss
            out["ce_imitation"] = ce_mean.detach()
            hit = greedy_by_group[keys.human] == actions
            out["human_accuracy"] = torch.mean(hit, dtype=log_pi.dtype)

        # A source with weight 0 that is absent contributes an exact zero, so that both loss
        # keys always exist for loggers and for torchrl's sum over "loss*" entries.
        for key in ("loss_distill", "loss_imitation"):
            if key not in out:
                out[key] = all_logits.new_zeros(())

        # the mean over states of -sum_a pi log pi, as one dot product over states and actions
        log_pi = log_pi.detach().reshape(-1)
        out["entropy"] = torch.dot(log_pi.exp(), log_pi) * (-1.0 / all_logits.shape[0])
        return TensorDict(out, batch_size=[])

"""The discriminator as the policy's reward on a collected batch."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey

from hybrid_torchrl.objectives.functional import REWARD_KINDS, RewardKind, discriminator_reward


class DiscriminatorReward(TensorDictModuleBase):
    r"""Writes the discriminator's reward into a collected batch, in place.

    .. math::
        r(s, a) = -\log(1 - D(s, a)) = \mathrm{softplus}(x) \quad (\texttt{kind="gail"})

    with :math:`x` the discriminator logit. ``kind="log_d"`` gives :math:`\log D` and
    ``kind="logit"`` the raw logit :math:`\log D - \log(1 - D)` (AIRL style). The
    environment's own reward is kept under ``env_reward_key`` so that scores stay the game's.

    It is a TensorDict module, so it plugs into a torchrl pipeline wherever a batch passes:
    ``Collector(env, policy, postproc=DiscriminatorReward(disc))``, or a Trainer op,
    ``trainer.register_op("batch_process", DiscriminatorReward(disc))``. The discriminator
    runs without gradients. Apply it once per batch: a second pass would take the
    discriminator's reward for the environment's.

    Args:
        discriminator_network: reads ``"observation"`` and ``"action"`` and writes raw logits at
            ``logits_key``; any batch shape ``[*B]`` works when the network broadcasts.

    Keyword Args:
        kind: ``"gail"`` (default), ``"log_d"`` or ``"logit"``.
        logits_key: the discriminator's output key. Default ``"d_logits"``.
        reward_key: where the reward goes. Default ``("next", "reward")``, shape ``[*B, 1]``.
        env_reward_key: where the environment's reward is kept, or ``None`` to drop it.
            Default ``("next", "env_reward")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> class Disc(torch.nn.Module):  # logit = observation * action
        ...     def forward(self, observation, action):
        ...         return observation * action
        >>> disc = TensorDictModule(Disc(), ["observation", "action"], ["d_logits"])
        >>> batch = TensorDict({
        ...     "observation": torch.tensor([[1.0], [0.0]]),
        ...     "action": torch.tensor([[2.0], [5.0]]),
        ...     "next": {"reward": torch.tensor([[1.0], [1.0]])},
        ... }, batch_size=[2])
        >>> batch = DiscriminatorReward(disc)(batch)
        >>> batch["next", "reward"].squeeze(-1)  # softplus of the logits 2 and 0
        tensor([2.1269, 0.6931])
        >>> batch["next", "env_reward"].squeeze(-1)
        tensor([1., 1.])
    """

    def __init__(
        self,
        discriminator_network: TensorDictModule,
        *,
        kind: RewardKind = "gail",
        logits_key: NestedKey = "d_logits",
        reward_key: NestedKey = ("next", "reward"),
        env_reward_key: NestedKey | None = ("next", "env_reward"),
    ) -> None:
        super().__init__()
        if kind not in REWARD_KINDS:
            raise ValueError(f"reward kind must be one of {REWARD_KINDS}, got {kind!r}")
        self.discriminator_network = discriminator_network
        self.kind = kind
        self.logits_key = logits_key
        self.reward_key = reward_key
        self.env_reward_key = env_reward_key
        self.in_keys = list(discriminator_network.in_keys)
        self.out_keys = [reward_key] + ([env_reward_key] if env_reward_key is not None else [])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        missing = [key for key in self.in_keys if tensordict.get(key, None) is None]
        if missing:
            raise ValueError(
                f"DiscriminatorReward: the batch lacks {missing}; it holds "
                f"{sorted(map(str, tensordict.keys(True, True)))}"
            )
        with torch.no_grad():
            logits = self.discriminator_network(tensordict.select(*self.in_keys)).get(
                self.logits_key
            )
        reward = discriminator_reward(logits, self.kind)
        if reward.shape == tensordict.batch_size:
            reward = reward.unsqueeze(-1)
        # Always taken afresh: collectors hand the same buffer back batch after batch, so an
        # env reward kept from an earlier batch would be stale. Apply this once per batch.
        env_reward = tensordict.get(self.reward_key, None)
        if self.env_reward_key is not None and env_reward is not None:
            tensordict.set(self.env_reward_key, env_reward.clone())
        tensordict.set(self.reward_key, reward.to(torch.get_default_dtype()))
        return tensordict

"""The network builders: keys, shapes, the weights' names and the initial draws of each network."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.modules import MLP

from hybrid_torchrl.modules import (
    DiscretePolicyNet,
    Discriminator,
    make_ddpg_actor,
    make_ddpg_critic,
    make_discriminator,
    make_gail_policy,
    make_gail_value,
    make_q_network,
    make_student,
)


class SpecOnlyEnv(EnvBase):
    """An env of ``num_envs`` copies that only has specs: the builders read nothing else."""

    def __init__(self, num_envs: int, observation: dict, action) -> None:
        super().__init__(batch_size=torch.Size([num_envs]))
        self.observation_spec = Composite(
            {key: spec.expand(num_envs, *spec.shape) for key, spec in observation.items()},
            shape=(num_envs,),
        )
        self.action_spec = action.expand(num_envs, *action.shape)
        self.reward_spec = Unbounded(shape=(num_envs, 1))

    def _reset(self, tensordict):  # pragma: no cover - never stepped
        raise NotImplementedError

    def _step(self, tensordict):  # pragma: no cover - never stepped
        raise NotImplementedError

    def _set_seed(self, seed):  # pragma: no cover - never stepped
        return seed


def discrete_env(num_envs: int = 3) -> SpecOnlyEnv:
    return SpecOnlyEnv(
        num_envs,
        {
            "observation": Unbounded(shape=(4, 36, 36), dtype=torch.uint8),
            "state": Unbounded(shape=(7,), dtype=torch.int64),
        },
        Categorical(5, shape=()),
    )


def continuous_env(num_envs: int = 2) -> SpecOnlyEnv:
    return SpecOnlyEnv(
        num_envs,
        {"observation": Unbounded(shape=(3,))},
        Bounded(low=-1.0, high=1.0, shape=(2,)),
    )


def linear_draws(seed: int, sizes: list[int]) -> list[nn.Linear]:
    """The layers a chain of ``nn.Linear`` draws under ``seed``, one after the other."""
    torch.manual_seed(seed)
    return [nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]


def test_vector_networks_draw_their_layers_as_a_plain_chain_of_linears():
    # Runs with a seed keep their initial weights: the layers are drawn in order, nothing else.
    expected = linear_draws(0, [7, 32, 16, 5])
    torch.manual_seed(0)
    net = DiscretePolicyNet((7,), 5, hidden=[32, 16], dropout=0.5)
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    assert len(linears) == 3
    for got, want in zip(linears, expected, strict=True):
        assert torch.equal(got.weight, want.weight) and torch.equal(got.bias, want.bias)
    # torchrl's MLP underneath, its weights under the names saved runs hold.
    assert isinstance(net.net.net, MLP)
    assert set(net.state_dict()) == {
        f"net.net.{i}.{p}" for i in (0, 3, 6) for p in ("weight", "bias")
    }


def test_no_dropout_builds_no_dropout_layer():
    net = DiscretePolicyNet((7,), 5, hidden=[32, 16], dropout=0.0)
    assert not any(isinstance(m, nn.Dropout) for m in net.modules())
    assert set(net.state_dict()) == {
        f"net.net.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")
    }


def test_training_dropout_is_dropout_after_relu_with_the_same_mask():
    torch.manual_seed(1)
    net = DiscretePolicyNet((7,), 5, hidden=[32], dropout=0.5).train()
    x = torch.randint(0, 10, (64, 7))  # an integer state: cast to float inside
    torch.manual_seed(2)
    out = net(x)
    first, last = net.net.net[0], net.net.net[3]
    torch.manual_seed(2)
    by_hand = F.linear(
        F.dropout(F.relu(first(x.float())), 0.5, training=True), last.weight, last.bias
    )
    torch.testing.assert_close(out, by_hand, rtol=0, atol=0)
    net.eval()
    torch.testing.assert_close(net(x), last(F.relu(first(x.float()))), rtol=0, atol=0)


def test_q_network_reads_the_obs_key_and_acts_greedily():
    env = discrete_env()
    actor = make_q_network(env, obs_key="state", hidden=[16])
    assert actor.in_keys == ["state"]
    out = actor(TensorDict({"state": torch.randint(0, 5, (3, 7))}, [3]))
    assert out["action_value"].shape == (3, 5)
    assert torch.equal(out["action"], out["action_value"].argmax(-1))
    frames = make_q_network(env, hidden=[32], cnn="nips")
    out = frames(TensorDict({"observation": torch.zeros(3, 4, 36, 36, dtype=torch.uint8)}, [3]))
    assert out["action_value"].shape == (3, 5)


def test_dueling_q_network_is_value_plus_centred_advantage():
    env = discrete_env()
    actor = make_q_network(env, obs_key="state", hidden=[16, 8], dueling=True)
    head = actor.module[0].module.net.net
    x = torch.randint(0, 5, (3, 7))
    out = actor(TensorDict({"state": x}, [3]))
    features = head.features(x.float())
    advantage, value = head.advantage(features), head.value(features)
    by_hand = value + advantage - advantage.mean(-1, keepdim=True)
    torch.testing.assert_close(out["action_value"], by_hand)
    assert features.shape == (3, 8) and advantage.shape == (3, 5) and value.shape == (3, 1)
    frames = make_q_network(env, hidden=[32], cnn="nips", dueling=True)
    out = frames(TensorDict({"observation": torch.zeros(3, 4, 36, 36, dtype=torch.uint8)}, [3]))
    assert out["action_value"].shape == (3, 5)


def test_dueling_head_takes_no_dropout():
    with pytest.raises(ValueError, match="dueling is a Q-network head: it takes no dropout"):
        DiscretePolicyNet((7,), 5, hidden=[8], dropout=0.5, dueling=True)


def test_student_writes_logits_with_dropout_only_in_training():
    student = make_student((7,), 5, obs_key="state", hidden=[32], dropout=0.5)
    td = TensorDict({"state": torch.ones(200, 7)}, [200])
    student.train()
    assert not torch.equal(student(td.clone())["logits"], student(td.clone())["logits"])
    student.eval()
    logits = student(td.clone())["logits"]
    assert logits.shape == (200, 5)
    assert torch.equal(logits, student(td.clone())["logits"])


def test_ddpg_actor_and_critic():
    torch.manual_seed(3)
    actor = make_ddpg_actor(3, 2, [16, 16])
    critic = make_ddpg_critic(3, 2, [16])
    td = TensorDict({"observation": 100 * torch.randn(50, 3)}, [50])
    action = actor(td)["action"]
    assert action.shape == (50, 2) and action.abs().max() <= 1  # the tanh output
    value = critic(td)["state_action_value"]
    mlp = critic.module
    torch.testing.assert_close(value, mlp(torch.cat([td["observation"], action], -1)))
    assert value.shape == (50, 1)


def test_gail_policy_value_and_discriminator():
    env = continuous_env()
    policy = make_gail_policy(env, [16], init_log_std=-1.0)
    td = TensorDict({"observation": torch.randn(8, 3)}, [8])
    out = policy(td.clone())
    assert {"loc", "scale", "action", "action_log_prob"} <= set(out.keys())
    torch.testing.assert_close(out["scale"], torch.full((8, 2), torch.tensor(-1.0).exp().item()))
    assert out["action"].abs().max() <= 1
    assert make_gail_value(env, [16])(td.clone())["state_value"].shape == (8, 1)

    disc = make_discriminator(3, 2, 16)
    assert isinstance(disc.module, Discriminator)
    pairs = TensorDict({"observation": torch.randn(8, 3), "action": torch.rand(8, 2)}, [8])
    logits = disc(pairs)["d_logits"]
    assert logits.shape == (8, 1)
    net = disc.module.net.net
    by_hand = net[4](
        F.relu(net[2](F.relu(net[0](torch.cat([pairs["observation"], pairs["action"]], -1)))))
    )
    torch.testing.assert_close(logits, by_hand)


def test_a_tanh_discriminator_levels_off_far_from_the_data_and_a_relu_one_does_not():
    # Baselines' tanh hidden layers bound the logit by sum |w_out| + |b_out|, however far an
    # input lies from the data (a speed no one drove); ReLU's logit is piecewise linear there.
    torch.manual_seed(0)
    pairs = TensorDict({"observation": torch.randn(4, 3), "action": torch.rand(4, 2)}, [4])
    far = pairs.clone()
    far["observation"] = pairs["observation"] * 1e4
    for activation, bounded in (("tanh", True), ("relu", False)):
        disc = make_discriminator(3, 2, 16, activation=activation)
        hidden = disc.module.net.net
        assert [type(m) for m in hidden if not isinstance(m, nn.Linear)] == [
            nn.Tanh if bounded else nn.ReLU
        ] * 2
        last = hidden[-1]
        bound = last.weight.abs().sum() + last.bias.abs().sum()
        near, away = disc(pairs.clone())["d_logits"], disc(far.clone())["d_logits"]
        assert bool((away.abs() <= bound + 1e-5).all()) is bounded
        if not bounded:  # grows with the distance: a thousand times as far, about as much more
            assert away.abs().max() > 100 * near.abs().max()
    with pytest.raises(
        ValueError, match=r"activation must be one of \['relu', 'tanh'\], got 'gelu'"
    ):
        make_discriminator(3, 2, 16, activation="gelu")


def test_baselines_weight_init_is_normc_for_policy_and_value_and_glorot_for_the_discriminator():
    env = continuous_env()
    policy = make_gail_policy(env, [16, 16], weight_init="baselines")
    value = make_gail_value(env, [16, 16], weight_init="baselines")
    disc = make_discriminator(3, 2, 16, weight_init="baselines")

    def linears(module):
        return [m for m in module.modules() if isinstance(m, nn.Linear)]

    def row_norms(layer):
        return layer.weight.norm(dim=1)

    *hidden, mean = linears(policy)
    for layer in hidden + linears(value):
        torch.testing.assert_close(row_norms(layer), torch.ones(layer.out_features))
    torch.testing.assert_close(row_norms(mean), torch.full((2,), 0.01))
    for layer in linears(disc):  # Glorot-uniform: within +-sqrt(6 / (fan_in + fan_out))
        limit = (6 / (layer.in_features + layer.out_features)) ** 0.5
        assert layer.weight.abs().max() <= limit
        assert layer.weight.abs().max() > 0.8 * limit
    for layer in linears(policy) + linears(value) + linears(disc):
        assert torch.equal(layer.bias, torch.zeros_like(layer.bias))
    # the first actions sit near the middle of the action's range
    out = policy(TensorDict({"observation": torch.randn(64, 3)}, [64]))
    assert out["loc"].abs().max() < 0.05
    # PyTorch's own start is another: rows of other norms, biases not zero
    torch_mean = linears(make_gail_policy(env, [16, 16], weight_init="pytorch"))[-1]
    assert not torch.allclose(row_norms(torch_mean), torch.full((2,), 0.01))
    assert torch_mean.bias.abs().sum() > 0
    for build in (
        lambda: make_gail_policy(env, [16], weight_init="xavier"),
        lambda: make_gail_value(env, [16], weight_init="xavier"),
        lambda: make_discriminator(3, 2, 16, weight_init="xavier"),
    ):
        with pytest.raises(
            ValueError, match=r"weight_init must be one of \('baselines', 'pytorch'\), got 'xavier'"
        ):
            build()


@pytest.mark.parametrize("shape", [(4, 36, 30), (2, 3)])
def test_bad_observation_shapes_are_refused(shape):
    with pytest.raises(ValueError, match="obs_shape|square"):
        make_student(shape, 5)


def test_nips_layout_is_the_2013_dqn_torso():

    net = DiscretePolicyNet((4, 84, 84), 8, hidden=[256], cnn="nips")
    convs = [m for m in net.modules() if isinstance(m, nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (16, (8, 8), (4, 4)),
        (32, (4, 4), (2, 2)),
    ]
    assert net(torch.zeros(3, 4, 84, 84, dtype=torch.uint8)).shape == (3, 8)
    with pytest.raises(ValueError, match="layout must be one of"):
        DiscretePolicyNet((4, 84, 84), 8, cnn="vgg")

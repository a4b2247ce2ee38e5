"""TRPOLoss against hand computations: the natural step from an explicit Fisher matrix, the KL
constraint after the line search, rejected steps, keys and arguments."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torch.distributions import Categorical, Normal, kl_divergence
from torch.func import functional_call
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives.value import GAE

from hybrid_torchrl.objectives import TRPOLoss
from hybrid_torchrl.objectives.trpo import conjugate_gradient

OBS, N_ACTIONS = 2, 3


def categorical_actor(dtype: torch.dtype = torch.float64) -> ProbabilisticActor:
    net = nn.Linear(OBS, N_ACTIONS).to(dtype)
    module = TensorDictModule(net, ["observation"], ["logits"])
    return ProbabilisticActor(module, ["logits"], distribution_class=Categorical)


def critic(obs: int = OBS, dtype: torch.dtype = torch.float64) -> ValueOperator:
    return ValueOperator(nn.Linear(obs, 1).to(dtype), in_keys=["observation"])


def flat_params(module: nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def test_conjugate_gradient_solves_a_spd_system():
    torch.manual_seed(0)
    m = torch.randn(6, 6, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(6, dtype=torch.float64)
    b = torch.randn(6, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iterations=6)
    torch.testing.assert_close(x, torch.linalg.solve(a, b))


@pytest.mark.parametrize("damping", [0.1, 1e-3])
def test_step_is_the_hand_computed_natural_gradient_step(damping):
    torch.manual_seed(1)
    actor = categorical_actor()
    net = actor.module[0].module
    n = 40
    obs = torch.randn(n, OBS, dtype=torch.float64)
    with torch.no_grad():
        action = Categorical(logits=net(obs)).sample()
    advantage = torch.randn(n, 1, dtype=torch.float64)
    batch = TensorDict(
        {"observation": obs, "action": action, "advantage": advantage}, batch_size=[n]
    )
    max_kl = 1e-4
    loss = TRPOLoss(
        actor,
        critic(),
        max_kl=max_kl,
        cg_iters=OBS * N_ACTIONS + N_ACTIONS,  # CG is exact after as many steps as parameters
        cg_damping=damping,
        kl_tolerance=1.5,
        normalize_advantage=False,
    )

    # By hand: theta as one vector, the surrogate and the mean KL as functions of it.
    names = [name for name, _ in net.named_parameters()]
    shapes = [p.shape for p in net.parameters()]
    theta_old = flat_params(net)

    def unflatten(theta: torch.Tensor) -> dict[str, torch.Tensor]:
        out, start = {}, 0
        for name, shape in zip(names, shapes, strict=True):
            size = shape.numel()
            out[name] = theta[start : start + size].view(shape)
            start += size
        return out

    def logits(theta: torch.Tensor) -> torch.Tensor:
        return functional_call(net, unflatten(theta), (obs,))

    old = Categorical(logits=logits(theta_old).detach())
    old_log_prob = old.log_prob(action)

    def surrogate(theta: torch.Tensor) -> torch.Tensor:
        ratio = torch.exp(Categorical(logits=logits(theta)).log_prob(action) - old_log_prob)
        return (ratio * advantage.squeeze(-1)).mean()

    def mean_kl(theta: torch.Tensor) -> torch.Tensor:
        return kl_divergence(old, Categorical(logits=logits(theta))).mean()

    g = torch.autograd.functional.jacobian(surrogate, theta_old)
    fisher = torch.autograd.functional.hessian(mean_kl, theta_old)
    fisher = fisher + damping * torch.eye(len(theta_old), dtype=torch.float64)
    s = torch.linalg.solve(fisher, g)
    expected_step = s * torch.sqrt(2 * max_kl / (s @ fisher @ s))

    info = loss.policy_step(batch)
    assert bool(info["accepted"])
    assert info["step_fraction"].item() == 1.0
    assert info["line_search_steps"].item() == 1
    torch.testing.assert_close(flat_params(net) - theta_old, expected_step, rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(info["expected_improvement"], g @ expected_step)
    torch.testing.assert_close(info["kl"], mean_kl(flat_params(net)))
    torch.testing.assert_close(
        info["surrogate_improvement"], surrogate(flat_params(net)) - surrogate(theta_old)
    )
    torch.testing.assert_close(info["grad_norm"], g.norm())
    torch.testing.assert_close(info["entropy"], old.entropy().mean())


def tanh_gaussian_actor(obs: int, act: int) -> ProbabilisticActor:
    net = nn.Sequential(
        MLP(in_features=obs, out_features=2 * act, num_cells=[16]), NormalParamExtractor()
    )
    module = TensorDictModule(net, ["observation"], ["loc", "scale"])
    return ProbabilisticActor(
        module,
        ["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -torch.ones(act), "high": torch.ones(act)},
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("fisher_subsample", [1, 5])
def test_kl_constraint_holds_after_the_line_search(seed, fisher_subsample):
    torch.manual_seed(seed)
    obs_dim, act_dim, n = 4, 2, 256
    actor = tanh_gaussian_actor(obs_dim, act_dim)
    old_actor = copy.deepcopy(actor)
    obs = torch.randn(n, obs_dim)
    with torch.no_grad():
        action = actor(TensorDict({"observation": obs}, [n]))["action"]
    # Advantages tied to the actions, so that the step has somewhere to go.
    advantage = (action[:, :1] - 0.5 * action[:, 1:]) * 3 + 0.1 * torch.randn(n, 1)
    batch = TensorDict({"observation": obs, "action": action, "advantage": advantage}, [n])
    max_kl = 0.01
    loss = TRPOLoss(
        actor, critic(obs_dim, torch.float32), max_kl=max_kl, fisher_subsample=fisher_subsample
    )
    before = flat_params(actor)
    info = loss.policy_step(batch)
    assert bool(info["accepted"])
    assert not torch.equal(flat_params(actor), before)
    observations = TensorDict({"observation": obs}, [n])
    with torch.no_grad():
        kl = kl_divergence(old_actor.get_dist(observations.copy()), actor.get_dist(observations))
    assert kl.mean().item() <= max_kl
    torch.testing.assert_close(info["kl"], kl.mean())
    assert info["surrogate_improvement"].item() > 0
    assert "entropy" not in info.keys()  # TanhNormal has no analytic entropy


class _Mean(nn.Module):
    """A 1-d Gaussian policy whose only parameter is its mean (unit scale)."""

    def __init__(self) -> None:
        super().__init__()
        self.mu = nn.Parameter(torch.zeros((), dtype=torch.float64))

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mu.expand(observation.shape[0], 1)
        return loc, torch.ones_like(loc)


def mean_problem() -> tuple[ProbabilisticActor, _Mean, TensorDict]:
    """Samples whose surrogate falls for large steps of the mean, rises for small ones.

    With unit scale, ``ratio_i = exp(mu * a_i - mu**2 / 2)`` and the KL is ``mu**2 / 2``. The
    gradient sum(A_i a_i) / 3 = 0.5 moves the mean up; far up, the sample a = 3 (A < 0) dominates.
    """
    mean = _Mean()
    module = TensorDictModule(mean, ["observation"], ["loc", "scale"])
    actor = ProbabilisticActor(module, ["loc", "scale"], distribution_class=Normal)
    batch = TensorDict(
        {
            "observation": torch.zeros(3, 1, dtype=torch.float64),
            "action": torch.tensor([[0.0], [2.0], [3.0]], dtype=torch.float64),
            "advantage": torch.tensor([[-2.0], [3.0], [-1.5]], dtype=torch.float64),
        },
        [3],
    )
    return actor, mean, batch


def hand_surrogate(mu: float) -> float:
    a = torch.tensor([0.0, 2.0, 3.0], dtype=torch.float64)
    adv = torch.tensor([-2.0, 3.0, -1.5], dtype=torch.float64)
    return (torch.exp(mu * a - mu**2 / 2) * adv).mean().item()


def test_rejected_step_leaves_the_parameters_unchanged_bit_for_bit():
    actor, mean, batch = mean_problem()
    with torch.no_grad():
        mean.mu.fill_(1e-3)  # not 0: a nonzero bit pattern to compare
    before = mean.mu.detach().clone()
    # Full step: mu moves by sqrt(2 * max_kl) = 2; halved once: 1. Both lower the surrogate.
    loss = TRPOLoss(
        actor,
        critic(1),
        max_kl=2.0,
        cg_damping=0.0,
        line_search_steps=2,
        normalize_advantage=False,
    )
    assert hand_surrogate(2.0) < hand_surrogate(0.0) and hand_surrogate(1.0) < hand_surrogate(0.0)
    info = loss.policy_step(batch)
    assert not bool(info["accepted"])
    assert info["line_search_steps"].item() == 2
    assert info["step_fraction"].item() == 0.0 and info["kl"].item() == 0.0
    assert torch.equal(mean.mu.detach(), before)
    assert mean.mu.detach().view(torch.int64) == before.view(torch.int64)


def test_line_search_keeps_the_first_improving_fraction():
    actor, mean, batch = mean_problem()
    loss = TRPOLoss(
        actor, critic(1), max_kl=2.0, cg_damping=0.0, line_search_steps=6, normalize_advantage=False
    )
    fractions = [0.5**k for k in range(6)]
    first = next(f for f in fractions if hand_surrogate(2.0 * f) > hand_surrogate(0.0))
    info = loss.policy_step(batch)
    assert bool(info["accepted"])
    assert info["step_fraction"].item() == first
    assert info["line_search_steps"].item() == fractions.index(first) + 1
    torch.testing.assert_close(mean.mu.detach(), torch.tensor(2.0 * first, dtype=torch.float64))
    torch.testing.assert_close(
        info["kl"], torch.tensor((2.0 * first) ** 2 / 2, dtype=torch.float64)
    )


def test_zero_advantage_takes_no_step():
    actor, mean, batch = mean_problem()
    batch["advantage"] = torch.zeros(3, 1, dtype=torch.float64)
    before = mean.mu.detach().clone()
    info = TRPOLoss(actor, critic(1)).policy_step(batch)
    assert not bool(info["accepted"]) and info["line_search_steps"].item() == 0
    assert torch.equal(mean.mu.detach(), before)


def test_critic_loss_is_the_mean_squared_error_and_trains():
    torch.manual_seed(0)
    value = critic()
    loss = TRPOLoss(categorical_actor(), value)
    obs = torch.randn(8, OBS, dtype=torch.float64)
    target = torch.randn(8, 1, dtype=torch.float64)
    out = loss(TensorDict({"observation": obs, "value_target": target}, [8]))
    with torch.no_grad():
        expected = (value.module(obs) - target).pow(2).mean()
    torch.testing.assert_close(out["loss_critic"], expected)
    assert list(out.keys()) == loss.out_keys == ["loss_critic"]
    out["loss_critic"].backward()
    assert all(p.grad is not None for p in value.parameters())
    assert all(p.grad is None for p in loss.actor_network.parameters())
    # Keyword call through tensordict's dispatch, as for torchrl's losses (one output: a tensor).
    keyword = loss(observation=obs, value_target=target)
    torch.testing.assert_close(keyword, expected)


def test_the_value_estimator_writes_missing_advantages():
    torch.manual_seed(0)
    n = 16
    actor, value = categorical_actor(), critic()
    loss = TRPOLoss(actor, value)
    loss.make_value_estimator(gamma=0.9, lmbda=0.8)
    assert isinstance(loss.value_estimator, GAE)
    obs = torch.randn(n, OBS, dtype=torch.float64)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[-1] = True
    batch = TensorDict(
        {
            "observation": obs,
            "action": torch.randint(N_ACTIONS, (n,)),
            "next": {
                "observation": torch.randn(n, OBS, dtype=torch.float64),
                "reward": torch.randn(n, 1, dtype=torch.float64),
                "done": done,
                "terminated": done.clone(),
            },
        },
        [n],
    )
    info = loss.policy_step(batch)
    assert bool(info["accepted"])
    assert "advantage" not in batch.keys()  # the input is left as it was
    assert torch.isfinite(loss(batch)["loss_critic"])


def test_set_keys_renames_and_rejects_unknown_names():
    actor = categorical_actor()
    loss = TRPOLoss(actor, critic())
    loss.set_keys(advantage="adv", value_target="ret")
    assert loss.tensor_keys.advantage == "adv"
    assert "ret" in loss.in_keys
    with pytest.raises(ValueError, match="'?bogus'? is not an accepted"):
        loss.set_keys(bogus="x")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_kl": 0.0}, r"max_kl must be > 0, got 0\.0"),
        ({"max_kl": -0.01}, r"max_kl must be > 0, got -0\.01"),
        ({"cg_iters": 0}, r"cg_iters must be an int >= 1, got 0"),
        ({"cg_iters": 2.5}, r"cg_iters must be an int >= 1, got 2\.5"),
        ({"line_search_steps": 0}, "line_search_steps"),
        ({"fisher_subsample": 0}, "fisher_subsample"),
        ({"cg_damping": -1.0}, r"cg_damping must be >= 0, got -1\.0"),
        ({"backtrack_ratio": 1.0}, "backtrack_ratio"),
        ({"kl_tolerance": 0.0}, "kl_tolerance"),
        ({"entropy_coeff": -0.1}, "entropy_coeff"),
        ({"reduction": "avg"}, "reduction"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TRPOLoss(categorical_actor(), critic(), **kwargs)


def test_shared_parameters_are_refused():
    actor = categorical_actor()
    shared = ValueOperator(actor.module[0].module, in_keys=["observation"])
    with pytest.raises(ValueError, match="share"):
        TRPOLoss(actor, shared)


def test_entropy_bonus_needs_an_analytic_entropy():
    torch.manual_seed(0)
    actor = tanh_gaussian_actor(3, 1)
    batch = TensorDict(
        {"observation": torch.randn(8, 3), "action": torch.rand(8, 1) * 1.8 - 0.9},
        [8],
    ).set("advantage", torch.randn(8, 1))
    with pytest.raises(ValueError, match="analytic entropy; TanhNormal"):
        TRPOLoss(actor, critic(3, torch.float32), entropy_coeff=0.01).policy_step(batch)
    # A categorical policy has one: the bonus enters the surrogate.
    cat_actor = categorical_actor()
    obs = torch.randn(32, OBS, dtype=torch.float64)
    cat_batch = TensorDict(
        {
            "observation": obs,
            "action": torch.randint(N_ACTIONS, (32,)),
            "advantage": torch.randn(32, 1, dtype=torch.float64),
        },
        [32],
    )
    info = TRPOLoss(cat_actor, critic(), entropy_coeff=0.1).policy_step(cat_batch)
    assert bool(info["accepted"])

"""How a trained network acts when it plays: greedy, deterministic, or sampled (seeded)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Categorical
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.modules import (
    EGreedyModule,
    ProbabilisticActor,
    QValueActor,
    TanhNormal,
)

from hybrid_torchrl.modules import (
    STUDENT_ACTIONS,
    GaussianSampler,
    deterministic_policy,
    make_gail_policy,
    sampling_policy,
    student_policy,
)
from hybrid_torchrl.modules.sampler import (
    PREIMAGE_KEY,
    calls_directly,
    check_gaussian_actor,
    gaussian_draw_log_prob,
    gaussian_log_prob,
    gaussian_params,
    normal_log_prob,
    tanh_normal_draw_log_prob,
    tanh_normal_log_prob,
)
from tests.modules.test_builders import continuous_env

PROBABILITIES = torch.tensor([0.6, 0.3, 0.1, 0.0])


def _student() -> TensorDictModule:
    logits = PROBABILITIES.clamp_min(1e-12).log()

    def forward(observation):
        return logits.expand(*observation.shape[:-1], len(logits))

    return TensorDictModule(forward, in_keys=["observation"], out_keys=["logits"])


def _actions(policy, steps=200, games=50) -> torch.Tensor:
    return torch.stack(
        [
            policy(TensorDict({"observation": torch.zeros(games, 3)}, [games]))["action"]
            for _ in range(steps)
        ]
    )


def test_greedy_student_takes_the_argmax():
    actions = _actions(student_policy(_student(), "greedy", seed=0), steps=3)
    assert torch.all(actions == 0)


def test_sampling_student_draws_from_the_softmax_and_repeats_with_its_seed():
    actions = _actions(student_policy(_student(), "sample", seed=0))
    frequencies = torch.bincount(actions.reshape(-1), minlength=4) / actions.numel()
    # 10,000 draws: each frequency within 0.02 of its probability (> 4 standard errors).
    torch.testing.assert_close(frequencies, PROBABILITIES, atol=0.02, rtol=0)
    assert actions.shape == (200, 50) and actions.dtype == torch.int64
    assert torch.equal(actions, _actions(student_policy(_student(), "sample", seed=0)))
    assert not torch.equal(actions, _actions(student_policy(_student(), "sample", seed=1)))


def test_sampling_student_ignores_the_global_generator():
    torch.manual_seed(0)
    first = _actions(student_policy(_student(), "sample", seed=3), steps=20)
    torch.manual_seed(1)
    assert torch.equal(first, _actions(student_policy(_student(), "sample", seed=3), steps=20))


def test_students_play_with_dropout_off():
    student = TensorDictModule(
        torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Dropout(0.5)),
        in_keys=["observation"],
        out_keys=["logits"],
    ).train()
    for actions in STUDENT_ACTIONS:
        student.train()
        student_policy(student, actions, seed=0)
        assert not student.training


def test_unknown_student_actions_are_refused():
    with pytest.raises(ValueError, match=r"one of \('greedy', 'sample'\), got 'softmax'"):
        student_policy(_student(), "softmax", seed=0)


def _epsilon_greedy_actor() -> TensorDictSequential:
    spec = Categorical(4)
    net = torch.nn.Linear(3, 4)
    with torch.no_grad():
        net.weight.zero_()
        net.bias.copy_(torch.tensor([0.0, 0.0, 1.0, 0.0]))  # greedy action 2 everywhere
    actor = QValueActor(net, in_keys=["observation"], spec=spec)
    return TensorDictSequential(actor, EGreedyModule(spec, eps_init=1.0, eps_end=1.0))


def test_deterministic_policy_switches_exploration_off():
    explorer = _epsilon_greedy_actor()
    greedy = _actions(deterministic_policy(explorer), steps=20)
    assert torch.all(greedy == 2)
    sampled = _actions(sampling_policy(explorer), steps=20)
    # eps = 1: uniform actions, so all four appear among 1,000 draws.
    assert set(sampled.unique().tolist()) == {0, 1, 2, 3}


def test_probabilistic_actor_deterministic_is_tanh_loc_and_random_samples():
    env = continuous_env()
    torch.manual_seed(0)
    policy = make_gail_policy(env, [8], init_log_std=0.0)
    td = TensorDict({"observation": torch.randn(500, 3)}, [500])
    out = deterministic_policy(policy)(td.clone())
    torch.testing.assert_close(out["action"], torch.tanh(out["loc"]))
    assert not out["action"].requires_grad

    torch.manual_seed(1)
    first = sampling_policy(policy)(td.clone())
    torch.manual_seed(1)
    again = sampling_policy(policy)(td.clone())
    assert torch.equal(first["action"], again["action"])  # torch's global generator
    assert not first["action"].requires_grad
    # scale 1: the pre-tanh noise is a standard normal, so the samples spread around tanh(loc).
    pre_tanh = torch.atanh(first["action"].clamp(-1 + 1e-6, 1 - 1e-6)) - first["loc"]
    assert 0.9 < float(pre_tanh.std()) < 1.1


@pytest.mark.parametrize("batch", [[], [7]])
def test_gaussian_sampler_draws_what_the_actor_draws(batch):
    env = continuous_env()
    torch.manual_seed(0)
    actor = make_gail_policy(env, [8], init_log_std=1.5)
    sampler = GaussianSampler(actor)
    assert sampler.out_keys == list(actor.out_keys)
    theirs = actor.state_dict()
    ours = sampler.state_dict()
    assert list(ours) == [f"actor.{k}" for k in theirs]
    assert all(
        ours[f"actor.{k}"] is v or torch.equal(ours[f"actor.{k}"], v) for k, v in theirs.items()
    )
    # large pre-tanh values: the safe tanh's clamp and the stable log-Jacobian matter
    td = TensorDict({"observation": 5 * torch.randn(*batch, 3)}, batch)
    with set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(3)
        slow = actor(td.clone())
        state = torch.get_rng_state()
        torch.manual_seed(3)
        fast = sampler(td.clone())
        assert torch.equal(torch.get_rng_state(), state)  # the same draws, no more
    for key in actor.out_keys:
        assert torch.equal(fast[key], slow[key]), key
    assert not fast["action_log_prob"].requires_grad
    # the log-probability by hand: Gaussian density of atanh(a) minus log(1 - a^2)
    u = torch.atanh(fast["action"].double())
    gauss = torch.distributions.Normal(fast["loc"].double(), fast["scale"].double())
    by_hand = (gauss.log_prob(u) - torch.log1p(-(fast["action"].double() ** 2))).sum(-1)
    inside = fast["action"].abs().amax(-1) < 0.999
    assert inside.any()
    torch.testing.assert_close(
        fast["action_log_prob"].double()[inside], by_hand[inside], rtol=1e-4, atol=1e-4
    )


def test_gaussian_sampler_without_log_prob_leaves_the_draws_to_be_scored_later():
    env = continuous_env()
    torch.manual_seed(0)
    actor = make_gail_policy(env, [8], init_log_std=1.5)
    per_step, later = GaussianSampler(actor), GaussianSampler(actor, log_prob=False)
    assert later.out_keys == ["loc", "scale", "action", PREIMAGE_KEY]
    # large pre-tanh values: some actions saturate, where atanh(action) is no longer u
    td = TensorDict({"observation": 5 * torch.randn(64, 3)}, [64])
    with set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(3)
        scored = per_step(td.clone())
        torch.manual_seed(3)
        drawn = later(td.clone())
    assert "action_log_prob" not in drawn.keys()
    for key in ("loc", "scale", "action"):
        assert torch.equal(drawn[key], scored[key]), key
    limit = 1.0 - torch.finfo(torch.float32).resolution
    assert torch.equal(drawn[PREIMAGE_KEY].tanh().clamp(-limit, limit), drawn["action"])
    assert (drawn[PREIMAGE_KEY].abs() > 9).any()  # saturated: tanh(u) rounds to the clamp
    # the batch scored at once: the per-step values, to float rounding, saturated ones included
    batch = tanh_normal_draw_log_prob(drawn[PREIMAGE_KEY], drawn["loc"], drawn["scale"])
    torch.testing.assert_close(batch, scored["action_log_prob"], rtol=1e-6, atol=1e-5)
    # outside RANDOM the actor acts, and the keys stay those a collector allocated for
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        mode = later(td.clone())
    torch.testing.assert_close(mode[PREIMAGE_KEY].tanh().clamp(-limit, limit), mode["action"])
    with pytest.raises(ValueError, match="log_prob must be True or False, got 1"):
        GaussianSampler(actor, log_prob=1)


def test_gaussian_sampler_leaves_other_exploration_types_to_the_actor():
    env = continuous_env()
    actor = make_gail_policy(env, [8])
    sampler = GaussianSampler(actor)
    td = TensorDict({"observation": torch.randn(4, 3)}, [4])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = sampler(td.clone())
    torch.testing.assert_close(out["action"], torch.tanh(out["loc"]))
    # no exploration type set: the actor's default (deterministic) as the actor itself
    torch.testing.assert_close(sampler(td.clone())["action"], actor(td.clone())["action"])


def test_gaussian_sampler_refuses_other_actors():
    env = continuous_env()
    actor = make_gail_policy(env, [8])
    actor.module[-1].distribution_kwargs = {"low": -2.0, "high": 1.0}
    with pytest.raises(ValueError, match="low=-2.0"):
        GaussianSampler(actor)
    normal = ProbabilisticActor(
        actor.module[0], in_keys=["loc", "scale"], distribution_class=TanhNormal
    )
    with pytest.raises(ValueError, match="return_log_prob=False"):
        GaussianSampler(normal)
    with pytest.raises(ValueError, match="one parameter TensorDictModule"):
        GaussianSampler(TensorDictSequential(actor.module[0]))


@pytest.mark.parametrize("distribution", ["tanh_normal", "normal"])
@pytest.mark.parametrize("batch", [[], [7]])
def test_gaussian_log_prob_is_the_actors_bit_for_bit_with_its_gradients(batch, distribution):
    env = continuous_env()
    torch.manual_seed(0)
    actor = make_gail_policy(env, [8], init_log_std=0.5, distribution=distribution)
    squash = distribution == "tanh_normal"
    td = TensorDict({"observation": 5 * torch.randn(*batch, 3)}, batch)
    if squash:
        with set_exploration_type(ExplorationType.RANDOM):
            action = actor(td.clone())["action"].detach()
        # an action at the bound, where the safe inverse tanh's clamp matters
        action[..., 0] = 1.0
    else:
        action = 3 * torch.randn(*batch, 2)  # raw draws, outside the bounds too

    def scored(fast: bool) -> tuple[torch.Tensor, list[torch.Tensor]]:
        actor.zero_grad()
        data = td.clone()
        if fast:
            params = actor.module[0](data)
            log_prob = gaussian_log_prob(params["loc"], params["scale"], action, squash=squash)
        else:
            log_prob = actor.get_dist(data).log_prob(action)
        (log_prob * torch.linspace(-1, 2, log_prob.numel()).view(log_prob.shape)).sum().backward()
        return log_prob.detach(), [p.grad.clone() for p in actor.parameters()]

    slow, slow_grads = scored(False)
    fast, fast_grads = scored(True)
    assert fast.shape == slow.shape == torch.Size(batch)
    assert torch.equal(fast, slow)
    assert all(torch.equal(f, s) for f, s in zip(fast_grads, slow_grads, strict=True))
    # the dispatch picks the named function of this form, not the other form's
    loc, scale = td["observation"][..., :2], torch.tensor([0.5, 2.0])
    inside = action.clamp(-0.9, 0.9)
    named, other = (
        (tanh_normal_log_prob, normal_log_prob)
        if squash
        else (normal_log_prob, tanh_normal_log_prob)
    )
    dispatched = gaussian_log_prob(loc, scale, inside, squash=squash)
    assert torch.equal(named(loc, scale, inside), dispatched)
    assert not torch.allclose(other(loc, scale, inside), dispatched)


def test_gaussian_params_are_the_parameter_modules_outputs_bit_for_bit():
    env = continuous_env()
    torch.manual_seed(0)
    actor = make_gail_policy(env, [8], init_log_std=0.5)
    params = actor.module[0]
    assert calls_directly(params, 2)
    td = TensorDict({"observation": torch.randn(7, 3)}, [7])
    loc, scale = gaussian_params(actor, td)
    assert "loc" not in td.keys()  # the input is left as it is
    slow = params(td.clone())
    assert torch.equal(loc, slow["loc"]) and torch.equal(scale, slow["scale"])
    # gradients flow to the actor's parameters as through the module
    (loc.sum() + scale.sum()).backward()
    fast_grads = [p.grad.clone() for p in actor.parameters()]
    actor.zero_grad()
    (slow["loc"].sum() + slow["scale"].sum()).backward()
    assert all(torch.equal(a, p.grad) for a, p in zip(fast_grads, actor.parameters(), strict=True))


def test_a_parameter_module_with_a_hook_is_called_as_it_is():
    env = continuous_env()
    actor = make_gail_policy(env, [8])
    params = actor.module[0]
    seen = []
    params.register_forward_hook(lambda module, args, out: seen.append(1))
    assert not calls_directly(params, 2)
    assert not calls_directly(params, 1)  # two outputs, not one
    td = TensorDict({"observation": torch.randn(4, 3)}, [4])
    loc, _ = gaussian_params(actor, td)
    assert seen == [1]
    torch.testing.assert_close(loc, td["loc"])
    with set_exploration_type(ExplorationType.RANDOM):
        GaussianSampler(actor)(td.clone())
    assert seen == [1, 1]


# -- Baselines' plain Gaussian ----------------------------------------------------------------


def test_a_plain_gaussian_policy_acts_by_its_mean_clipped_and_samples_clipped():
    env = continuous_env()
    torch.manual_seed(0)
    policy = make_gail_policy(env, [8], init_log_std=0.0, distribution="normal")
    assert not check_gaussian_actor(policy, "test")
    # large inputs: some means fall outside the bounds, which the actor's projection clips
    td = TensorDict({"observation": 50 * torch.randn(500, 3)}, [500])
    out = deterministic_policy(policy)(td.clone())
    assert (out["loc"].abs() > 1).any()
    torch.testing.assert_close(out["action"], out["loc"].clamp(-1, 1))
    sampled = sampling_policy(policy)(td.clone())["action"]
    assert sampled.abs().max() <= 1 and (sampled.abs() == 1).any()
    with pytest.raises(ValueError, match="distribution must be one of .* got 'beta'"):
        make_gail_policy(env, [8], distribution="beta")


@pytest.mark.parametrize("batch", [[], [7]])
def test_gaussian_sampler_draws_a_plain_gaussians_raw_actions(batch):
    env = continuous_env()
    torch.manual_seed(0)
    actor = make_gail_policy(env, [8], init_log_std=0.5, distribution="normal")
    sampler = GaussianSampler(actor)
    assert not sampler.squash
    td = TensorDict({"observation": 5 * torch.randn(*batch, 3)}, batch)
    with set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(3)
        slow = actor(td.clone())  # its draw clipped by the projection, its log-prob the raw one's
        state = torch.get_rng_state()
        torch.manual_seed(3)
        fast = sampler(td.clone())
        assert torch.equal(torch.get_rng_state(), state)
        torch.manual_seed(3)
        later = GaussianSampler(actor, log_prob=False)(td.clone())
    for key in ("loc", "scale", "action_log_prob"):
        assert torch.equal(fast[key], slow[key]), key
    assert torch.equal(fast["action"].clamp(-1, 1), slow["action"])
    if batch:
        assert (fast["action"].abs() > 1).any()  # raw: the env clips, as in Baselines
    by_hand = torch.distributions.Normal(fast["loc"], fast["scale"]).log_prob(fast["action"])
    torch.testing.assert_close(fast["action_log_prob"], by_hand.sum(-1))
    # scored later: the draw itself is the Gaussian value
    assert torch.equal(later[PREIMAGE_KEY], fast["action"])
    scored = gaussian_draw_log_prob(later[PREIMAGE_KEY], later["loc"], later["scale"], squash=False)
    torch.testing.assert_close(scored, fast["action_log_prob"])


def test_gaussian_sampler_refuses_a_normal_with_a_tanh_loc():
    env = continuous_env()
    actor = make_gail_policy(env, [8], distribution="normal")
    actor.module[-1].distribution_kwargs = {"tanh_loc": True}
    with pytest.raises(ValueError, match="tanh_loc=True"):
        GaussianSampler(actor)
    actor.module[-1].distribution_kwargs = {"event_dim": 2}
    with pytest.raises(ValueError, match=r"distribution kwargs \['event_dim'\]"):
        GaussianSampler(actor)

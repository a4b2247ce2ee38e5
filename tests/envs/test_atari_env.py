"""Gopher envs: specs, DQN preprocessing, seeding, reset semantics under a torchrl Collector."""

from __future__ import annotations

# The `atari` extra is part of `dev`: without ale-py these tests fail here, not skip.
import ale_py  # noqa: F401
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from hybrid_torchrl.envs.atari import GOPHER_ACTIONS, make_gopher_env
from hybrid_torchrl.envs.atari.proxy import GopherHumanProxy
from hybrid_torchrl.envs.atari.single import AreaResize, area_resize_weights


@pytest.fixture(autouse=True)
def _one_thread():
    # Tiny tensors: extra intra-op threads only wait on each other on a busy machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _random_actions(steps: int, shape: tuple[int, ...], seed: int = 0) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return [torch.randint(0, len(GOPHER_ACTIONS), shape, generator=generator) for _ in range(steps)]


def _play(env, actions: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Steps ``env`` through ``actions``; returns next observations, rewards and dones."""
    state = env.reset()
    observations, rewards, dones = [], [], []
    for action in actions:
        state.set("action", action)
        state = env.step(state)
        observations.append(state["next", "observation"])
        rewards.append(state["next", "reward"])
        dones.append(state["next", "done"])
        state = env.step_mdp(state)
    return torch.stack(observations), torch.stack(rewards), torch.stack(dones)


@pytest.fixture(scope="module")
def envs() -> dict:
    # Every env loads the ROM (twice when seeding a vector env): share these.
    return {
        "vector": make_gopher_env(2, backend="vector", seed=0),
        "single": make_gopher_env(backend="single", seed=0),
    }


@pytest.mark.parametrize("backend", ["vector", "single"])
def test_specs_and_shapes(backend: str, envs: dict) -> None:
    env = envs[backend]
    check_env_specs(env)
    batch = (2,) if backend == "vector" else ()
    assert env.batch_size == torch.Size(batch)
    assert env.action_spec.space.n == len(GOPHER_ACTIONS) == 8
    assert env.action_spec.shape == torch.Size(batch)
    rollout = env.rollout(5)
    assert rollout["observation"].dtype == torch.uint8
    assert rollout["observation"].shape == (*batch, 5, 4, 84, 84)
    assert rollout["next", "reward"].dtype == torch.float32
    assert rollout["next", "reward"].shape == (*batch, 5, 1)
    for key in ("done", "terminated", "truncated"):
        assert rollout["next", key].dtype == torch.bool
        assert rollout["next", key].shape == (*batch, 5, 1)
    # torchrl must not add its own frame skip on top of the env's (it wraps envs that have a
    # ``frame_skip`` attribute unless they declare they handle it).
    assert not isinstance(env, TransformedEnv)


def test_first_observation_is_one_frame_then_zeros(envs: dict) -> None:
    env = envs["vector"]
    stack = env.reset()["observation"]
    assert (stack[:, :-1] == 0).all()
    assert (stack[:, -1] > 0).any(dim=(-1, -2)).all()
    state = env.rand_step(env.reset())
    new_stack = state["next", "observation"]
    # Oldest first: the newest frame moved one slot towards the front.
    assert torch.equal(new_stack[:, -2], stack[:, -1])


def test_single_and_vector_produce_the_same_frames_and_scores() -> None:
    # With no-ops off both start from the same emulator state; from there the single env's
    # torch preprocessing must reproduce ale-py's C++ one (area resize, max-pool, stacking).
    single = make_gopher_env(backend="single", seed=5, noop_max=0)
    vector = make_gopher_env(1, backend="vector", seed=5, noop_max=0)
    # The human proxy plays, so that holes get filled and the rewards are not all zero.
    proxy = GopherHumanProxy(seed=0)
    state_s, state_v = single.reset(), vector.reset()
    assert torch.equal(state_s["observation"], state_v["observation"][0])
    score = 0.0
    for _ in range(300):
        action = proxy(state_s)["action"]
        state_s = single.step(state_s)
        state_v = vector.step(state_v.set("action", action.reshape(1)))
        for key in ("observation", "reward", "done", "terminated", "truncated"):
            assert torch.equal(state_s["next", key], state_v["next", key][0]), key
        score += state_s["next", "reward"].item()
        state_s, state_v = single.step_mdp(state_s), vector.step_mdp(state_v)
    assert score > 0, "the proxy should have filled a hole"


@pytest.mark.parametrize("backend", ["vector", "single"])
def test_same_seed_same_actions_same_outcome(backend: str) -> None:
    num_envs = 2 if backend == "vector" else 1
    shape = (2,) if backend == "vector" else ()
    actions = _random_actions(100, shape, seed=3)
    env = make_gopher_env(num_envs, backend=backend, seed=11)
    first = _play(env, actions)
    env.set_seed(11)
    second = _play(env, actions)
    for a, b in zip(first, second, strict=True):
        assert torch.equal(a, b)


def test_thread_affinity_offset_reaches_ale_py(monkeypatch) -> None:
    from ale_py import vector_env

    seen = []
    init = vector_env.AtariVectorEnv.__init__

    def recording_init(self, *args, **kwargs):
        seen.append(kwargs.get("thread_affinity_offset"))
        init(self, *args, **kwargs)

    monkeypatch.setattr(vector_env.AtariVectorEnv, "__init__", recording_init)
    make_gopher_env(2, seed=0, thread_affinity_offset=1).close()
    make_gopher_env(2, seed=0).close()
    assert seen == [1, -1]


def test_pinned_threads_play_the_same_games() -> None:
    # Pinning ale-py's workers to cores changes where they run, never what they compute.
    actions = _random_actions(100, (2,), seed=5)
    pinned = _play(make_gopher_env(2, seed=4, thread_affinity_offset=0), actions)
    free = _play(make_gopher_env(2, seed=4), actions)
    for a, b in zip(pinned, free, strict=True):
        assert torch.equal(a, b)


def test_games_of_a_batch_get_different_seeds() -> None:
    # Games of a batch get seeds s, s + 1, ...; their no-op starts (0-29 frames) differ, and so
    # does the gopher's play once the first, static, screens are over.
    noops = [torch.zeros(2, dtype=torch.int64)] * 120
    late = _play(make_gopher_env(2, seed=0), noops)[0][-1, :, -1]
    assert not torch.equal(late[0], late[1])


@pytest.mark.parametrize("backend", ["vector", "single"])
def test_truncation_counts_agent_steps(backend: str) -> None:
    num_envs = 2 if backend == "vector" else 1
    env = make_gopher_env(num_envs, backend=backend, seed=0, max_episode_steps=7)
    rollout = env.rollout(7, break_when_any_done=False)
    truncated = rollout["next", "truncated"].reshape(num_envs, 7)
    # Exactly the 7th step truncates: a doubled frame skip would end the episode at step 4.
    assert not truncated[:, :-1].any()
    assert truncated[:, -1].all()
    assert not rollout["next", "terminated"].any()


def test_collector_resets_finished_games_to_a_new_episode() -> None:
    env = make_gopher_env(2, seed=0, max_episode_steps=10, noop_max=0)
    collector = Collector(env, None, frames_per_batch=2 * 25, total_frames=2 * 25)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == torch.Size([2, 25])
    done = batch["next", "done"].squeeze(-1)
    # Episodes of 10 steps: done at steps 9 and 19 of every game.
    assert done.nonzero()[:, 1].tolist() == [9, 19, 9, 19]
    for step in (9, 19):
        final = batch["next", "observation"][:, step]
        first = batch["observation"][:, step + 1]
        # The final observation is the real last stack (4 frames); the next step starts a new
        # episode: one frame and zeros.
        assert (final.flatten(-2).amax(-1) > 0).all()
        assert (first[:, :-1] == 0).all()
        # With no no-ops every episode starts from the same frame.
        assert torch.equal(first, batch["observation"][:, 0])
    traj = batch["collector", "traj_ids"]
    assert (traj[:, 10] != traj[:, 9]).all()


@pytest.mark.parametrize("backend", ["vector", "single"])
def test_terminal_on_life_loss_continues_the_game(backend: str) -> None:
    env = make_gopher_env(
        1, backend=backend, seed=0, terminal_on_life_loss=True, max_episode_steps=3000
    )
    generator = torch.Generator().manual_seed(0)
    state = env.reset()
    for _ in range(3000):
        action = torch.randint(0, 8, env.action_spec.shape, generator=generator)
        state = env.step(state.set("action", action))
        if state["next", "done"].any():
            break
    assert state["next", "terminated"].all(), "random play should lose a carrot in 3000 steps"
    final = state["next", "observation"].clone()
    reset = env.reset(env.step_mdp(state).set("_reset", state["next", "done"].clone()))
    # The carrot is gone but the game goes on: the stack carries on instead of restarting.
    assert torch.equal(reset["observation"], final)
    assert not reset["done"].any()
    state = env.rand_step(reset)
    assert (state["next", "observation"][..., :-1, :, :].flatten(-2).amax(-1) > 0).all()


def test_area_resize_weights_match_a_direct_area_average() -> None:
    weights = area_resize_weights(210, 84)
    assert torch.allclose(weights.sum(1), torch.ones(84, dtype=torch.float64))
    # 210 -> 84 is a factor 2.5: output row 0 covers input rows 0, 1 and half of row 2.
    assert torch.allclose(weights[0, :3], torch.tensor([0.4, 0.4, 0.2], dtype=torch.float64))
    assert torch.allclose(weights[1, 2:5], torch.tensor([0.2, 0.4, 0.4], dtype=torch.float64))
    resize = AreaResize((210, 160), (84, 84))
    import numpy as np

    constant = np.full((210, 160), 77, dtype=np.uint8)
    assert (resize(constant) == 77).all()
    ramp = np.tile(np.arange(160, dtype=np.uint8), (210, 1))
    expected = area_resize_weights(160, 84).numpy() @ np.arange(160)
    assert np.abs(resize(ramp)[0].astype(float) - expected).max() <= 0.5 + 1e-6
    with pytest.raises(ValueError, match="shape"):
        resize(np.zeros((84, 84), dtype=np.uint8))
    with pytest.raises(ValueError, match="target"):
        area_resize_weights(10, 20)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"backend": "gym"}, "backend"),
        ({"reward_clipping": True}, "reward_clipping"),
        ({"num_envs": 2, "backend": "single"}, "num_envs"),
        ({"num_envs": 0}, "num_envs"),
        ({"frame_skip": 0}, "frame_skip"),
        ({"frame_stack": 2.5}, "frame_stack"),
        ({"noop_max": -1}, "noop_max"),
        ({"sticky_actions": 1.5}, "sticky_actions"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"seed": -3}, "seed"),
        ({"thread_affinity_offset": -2}, "thread_affinity_offset"),
        ({"thread_affinity_offset": True}, "thread_affinity_offset"),
    ],
)
def test_bad_arguments_are_named(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_gopher_env(**kwargs)


@pytest.mark.parametrize("backend", ["vector", "single"])
def test_out_of_range_action_raises(backend: str, envs: dict) -> None:
    # ale-py's C++ vector env would hang on it; the wrapper checks first.
    env = envs[backend]
    state = env.reset()
    bad = torch.full(env.action_spec.shape, 8, dtype=torch.int64)
    with pytest.raises(ValueError, match="action"):
        env.step(state.set("action", bad))

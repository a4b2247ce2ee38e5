"""Apple game: dynamics, rendering and the batched torchrl env."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from hybrid_torchrl.envs.apple import (
    ACTION_NAMES,
    ACTIONS,
    REST,
    STATE_DIM,
    AppleGameConfig,
    AppleGameEnv,
    GameState,
    action_index,
    decode_state,
    encode_state,
    make_apple_env,
    render_frames,
    render_gray,
    reset_games,
    step_games,
)
from hybrid_torchrl.envs.apple.game import (
    APPLE_VALUE,
    FLOOR_VALUE,
    PLAYER_VALUE,
    TIME_BAR_VALUE,
    WALL_VALUE,
)


def make_state(player, apple, *, present=True, age=0, t=0, score=0) -> GameState:
    n = len(player)
    as_vec = lambda v: torch.as_tensor(v, dtype=torch.int64).expand(n).clone()  # noqa: E731
    return GameState(
        player=torch.tensor(player, dtype=torch.int64),
        apple=torch.tensor(apple, dtype=torch.int64),
        apple_present=torch.as_tensor(present).expand(n).clone(),
        apple_age=as_vec(age),
        t=as_vec(t),
        score=as_vec(score),
    )


def test_action_order_is_the_papers_row_major_order():
    assert len(ACTIONS) == 9 and len(set(ACTIONS)) == 9
    assert ACTIONS[0] == (-1, -1) and ACTIONS[1] == (0, -1) and ACTIONS[-1] == (1, 1)
    assert ACTIONS[REST] == (0, 0) and ACTION_NAMES[REST] == "rest"
    for index, (dx, dy) in enumerate(ACTIONS):
        assert action_index(dx, dy) == index
        assert (dx, dy) == (index % 3 - 1, index // 3 - 1)
    assert ACTION_NAMES[action_index(1, 0)] == "right"
    assert ACTION_NAMES[action_index(0, 1)] == "down"
    with pytest.raises(ValueError, match="dx, dy"):
        action_index(2, 0)


@pytest.mark.parametrize(
    "field, value",
    [
        ("width", 1),
        ("height", 0),
        ("ticks_per_second", 0),
        ("episode_seconds", -1.0),
        ("episode_seconds", 0.15),
        ("apple_lifetime", 0),
        ("respawn_delay", -1),
    ],
)
def test_config_rejects_bad_values_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        AppleGameConfig(**{field: value})


def test_default_config_is_15_seconds_at_10_ticks():
    config = AppleGameConfig()
    assert config.episode_steps == 150 == round(config.episode_seconds * config.ticks_per_second)


def test_moves_clip_at_the_walls():
    config = AppleGameConfig(width=5, height=4)
    corners = [[0, 0], [4, 3], [0, 3], [4, 0], [2, 1]]
    state = make_state(corners, [[2, 2]] * 5)
    action = torch.tensor(
        [action_index(-1, -1), action_index(1, 1), action_index(-1, 1), action_index(0, -1), 5]
    )
    nxt, reward, _ = step_games(state, action, config, torch.zeros(5, dtype=torch.float64))
    assert nxt.player.tolist() == [[0, 0], [4, 3], [0, 3], [4, 0], [3, 1]]
    assert reward.tolist() == [0.0] * 5


def test_taking_the_apple_scores_and_respawns_on_a_free_cell():
    config = AppleGameConfig(width=4, height=3)
    n = 200
    state = make_state([[1, 1]] * n, [[2, 1]] * n, age=7, score=3)
    noise = torch.linspace(0, 1 - 1e-9, n, dtype=torch.float64)
    nxt, reward, terminated = step_games(state, torch.full((n,), action_index(1, 0)), config, noise)
    assert torch.equal(reward, torch.ones(n))
    assert nxt.score.tolist() == [4] * n
    assert bool(nxt.apple_present.all()) and nxt.apple_age.tolist() == [0] * n
    assert not bool((nxt.apple == nxt.player).all(-1).any()), "apple respawned under the player"
    cells = {tuple(c) for c in nxt.apple.tolist()}
    assert len(cells) == config.num_cells - 1  # every other cell can be chosen
    assert not bool(terminated.any())


def test_apple_expires_after_its_lifetime():
    config = AppleGameConfig(apple_lifetime=5)
    state = make_state([[0, 0]], [[8, 7]])
    rest = torch.tensor([REST])
    half = torch.full((1,), 0.5, dtype=torch.float64)
    for step in range(1, 5):
        state, reward, _ = step_games(state, rest, config, half)
        assert state.apple.tolist() == [[8, 7]] and state.apple_age.tolist() == [step]
        assert reward.item() == 0.0
    state, reward, _ = step_games(state, rest, config, half)
    assert reward.item() == 0.0 and state.apple_age.tolist() == [0]
    assert state.apple.tolist() != [[8, 7]] and bool(state.apple_present.all())


def test_respawn_delay_leaves_the_arena_empty_for_that_many_ticks():
    config = AppleGameConfig(respawn_delay=2)
    state = make_state([[1, 1]], [[2, 1]])
    noise = torch.full((1,), 0.3, dtype=torch.float64)
    state, reward, _ = step_games(state, torch.tensor([action_index(1, 0)]), config, noise)
    assert reward.item() == 1.0 and not bool(state.apple_present.any())
    assert encode_state(state, config)[0, 2:6].tolist() == [0.0, 0.0, 0.0, 0.0]
    state, _, _ = step_games(state, torch.tensor([REST]), config, noise)
    assert not bool(state.apple_present.any())
    state, _, _ = step_games(state, torch.tensor([REST]), config, noise)
    assert bool(state.apple_present.all()) and state.apple_age.tolist() == [0]


def test_batch_step_equals_single_game_steps():
    config = AppleGameConfig()
    generator = torch.Generator().manual_seed(3)
    n = 64
    state = reset_games(None, config, torch.rand(n, 2, generator=generator, dtype=torch.float64))
    for _ in range(40):
        action = torch.randint(0, 9, (n,), generator=generator)
        noise = torch.rand(n, generator=generator, dtype=torch.float64)
        batched, reward, term = step_games(state, action, config, noise)
        for i in (0, 17, 63):
            row = GameState(*(field[i : i + 1] for field in state))
            single, r, d = step_games(row, action[i : i + 1], config, noise[i : i + 1])
            for a, b in zip(single, batched, strict=True):
                assert torch.equal(a[0], b[i])
            assert r.item() == reward[i].item() and d.item() == term[i].item()
        state = batched


def test_state_vector_round_trips():
    config = AppleGameConfig()
    generator = torch.Generator().manual_seed(0)
    state = reset_games(None, config, torch.rand(32, 2, generator=generator, dtype=torch.float64))
    for _ in range(10):
        noise = torch.rand(32, generator=generator, dtype=torch.float64)
        state, _, _ = step_games(
            state, torch.randint(0, 9, (32,), generator=generator), config, noise
        )
    vector = encode_state(state, config)
    assert vector.shape == (32, STATE_DIM) and vector.dtype == torch.float32
    assert float(vector.min()) >= 0.0 and float(vector.max()) <= 1.0
    decoded = decode_state(vector, config)
    for name in ("player", "apple", "apple_present", "apple_age", "t"):
        assert torch.equal(getattr(decoded, name), getattr(state, name)), name
    with pytest.raises(ValueError, match="shape"):
        decode_state(vector[:, :5], config)


def test_gray_frame_draws_walls_floor_player_apple_and_time_bar():
    config = AppleGameConfig()
    state = make_state([[0, 0]], [[8, 7]], t=75)
    frame = render_gray(state, config, 84)
    assert frame.shape == (1, 1, 84, 84) and frame.dtype == torch.uint8
    image = frame[0, 0]
    # 9x8 cells of 9 px: arena x in [1, 82), y in [6, 78); bottom wall rows 78..83 hold the bar.
    assert image[0, 0] == WALL_VALUE and image[3, 40] == WALL_VALUE
    assert image[6 + 4, 1 + 4] == PLAYER_VALUE and image[6, 1] == PLAYER_VALUE
    assert image[6 + 7 * 9 + 4, 1 + 8 * 9 + 4] == APPLE_VALUE
    assert image[6 + 3 * 9 + 4, 1 + 3 * 9 + 4] == FLOOR_VALUE
    bar = image[80]
    assert (
        (bar == TIME_BAR_VALUE).sum() == 42 and bar[0] == TIME_BAR_VALUE and bar[83] == WALL_VALUE
    )
    absent = render_gray(make_state([[0, 0]], [[8, 7]], present=False), config, 84)[0, 0]
    assert not bool((absent == APPLE_VALUE).any())
    assert render_gray(state, config, 11).shape == (1, 1, 11, 11)
    with pytest.raises(ValueError, match="frame_size"):
        render_gray(state, config, 10)


@pytest.mark.parametrize("obs_type", ["pixels", "state"])
@pytest.mark.parametrize("batch_size", [(), (3,), (2, 2)])
def test_env_passes_check_env_specs(obs_type, batch_size):
    env = AppleGameEnv(batch_size, obs_type=obs_type, frame_size=24, seed=0)
    check_env_specs(env, seed=None)


def test_env_keys_shapes_and_episode_end():
    env = AppleGameEnv((3,), obs_type="pixels", seed=1)
    rollout = env.rollout(400)  # stops at the first done
    assert rollout.batch_size == (3, 150)
    assert rollout["observation"].shape == (3, 150, 1, 84, 84)
    assert rollout["observation"].dtype == torch.uint8
    assert rollout["state"].shape == (3, 150, STATE_DIM) and rollout["state"].dtype == torch.float32
    assert rollout["action"].dtype == torch.int64 and rollout["action"].shape == (3, 150)
    nxt = rollout["next"]
    assert nxt["reward"].shape == (3, 150, 1) and nxt["reward"].dtype == torch.float32
    assert nxt["score"].dtype == torch.int64
    assert torch.equal(nxt["score"][:, -1], nxt["reward"].sum(1).to(torch.int64))
    assert not bool(nxt["done"][:, :-1].any()) and bool(nxt["done"][:, -1].all())
    assert torch.equal(nxt["terminated"], nxt["done"]) and not bool(nxt["truncated"].any())
    assert torch.allclose(nxt["state"][:, -1, 6], torch.zeros(3))


def test_env_state_observation_is_the_state_vector():
    env = AppleGameEnv((2,), obs_type="state", seed=0)
    rollout = env.rollout(20)
    assert torch.equal(rollout["observation"], rollout["state"])


def test_same_seed_same_trajectory_and_different_seed_differs():
    def run(seed):
        env = AppleGameEnv((8,), obs_type="state", seed=seed)
        actions = torch.randint(0, 9, (8, 150), generator=torch.Generator().manual_seed(5))
        td = env.reset()
        states = []
        for t in range(150):
            td["action"] = actions[:, t]
            td = env.step(td)["next"].clone()
            states.append(td["state"])
        return torch.stack(states)

    assert torch.equal(run(7), run(7))
    assert not torch.equal(run(7), run(8))
    env = AppleGameEnv((2,), obs_type="state")
    env.set_seed(7)
    first = env.reset()["state"]
    env.set_seed(7)
    assert torch.equal(env.reset()["state"], first)


def test_partial_reset_restarts_only_the_masked_games():
    env = AppleGameEnv((4,), obs_type="state", seed=0)
    td = env.reset()
    for _ in range(30):
        td = env.step(env.rand_action(td))["next"].clone()
    before = td["state"].clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    # As torchrl's collectors do: the input holds the current data and the "_reset" mask.
    out = env.reset(td.set("_reset", mask))
    after = out["state"]
    assert torch.equal(after[1], before[1]) and torch.equal(after[3], before[3])
    assert after[0, 6] == 1.0 and after[2, 6] == 1.0  # full time left
    assert out["score"][0].item() == 0 and out["score"][2].item() == 0
    assert env.game_state.t.tolist() == [0, 30, 0, 30]
    # The games that were not reset go on from where they were.
    out = env.step(env.rand_action(out))["next"]
    assert env.game_state.t.tolist() == [1, 31, 1, 31]


def test_make_apple_env_stacks_frames_and_sums_rewards():
    env = make_apple_env(2, frame_stack=4, frame_size=32, seed=0)
    check_env_specs(env, seed=None)
    rollout = env.rollout(150)
    assert rollout["observation"].shape == (2, 150, 4, 32, 32)
    assert rollout["observation"].dtype == torch.uint8
    # The newest frame is last: the stack at t holds frames t-3..t.
    assert torch.equal(rollout["observation"][:, 5, -2], rollout["observation"][:, 4, -1])
    assert torch.equal(rollout["next", "episode_reward"][:, -1], rollout["next", "reward"].sum(1))
    assert rollout["next", "step_count"][0, -1].item() == 150
    state_env = make_apple_env(3, obs_type="state", step_counter=False)
    assert state_env.reset()["observation"].shape == (3, STATE_DIM)
    with pytest.raises(ValueError, match="num_envs"):
        make_apple_env(0)
    with pytest.raises(ValueError, match="frame_stack"):
        make_apple_env(1, frame_stack=0)


def test_frame_padding_fills_an_episode_start_with_copies_or_blank_frames():
    same = make_apple_env(2, frame_stack=4, frame_size=20, seed=0).reset()["observation"]
    zeros = make_apple_env(2, frame_stack=4, frame_size=20, seed=0, frame_padding="zeros")
    first = zeros.reset()["observation"]
    # The newest frame is the game's; the older ones are copies of it, or blank.
    assert torch.equal(first[:, -1], same[:, -1])
    assert all(torch.equal(same[:, k], same[:, -1]) for k in range(3))
    assert first[:, :3].eq(0).all() and first[:, -1].ne(0).any()
    # Later steps are the same frames whichever the padding.
    rollouts = [
        make_apple_env(2, frame_stack=4, frame_size=20, seed=1, frame_padding=padding).rollout(
            6, lambda td: td.set("action", torch.tensor([5, 7]))
        )
        for padding in ("same", "zeros")
    ]
    newest = [rollout["next", "observation"][:, :, -1] for rollout in rollouts]
    assert torch.equal(newest[0], newest[1])
    assert torch.equal(rollouts[0]["observation"][:, 5], rollouts[1]["observation"][:, 5])
    with pytest.raises(ValueError, match=r"frame_padding must be one of .*got 'edge'"):
        make_apple_env(1, frame_padding="edge")


def test_env_rejects_bad_arguments():
    with pytest.raises(ValueError, match="obs_type"):
        AppleGameEnv((2,), obs_type="rgb")
    with pytest.raises(ValueError, match="frame_size"):
        AppleGameEnv((2,), frame_size=5)
    with pytest.raises(ValueError, match="config"):
        AppleGameEnv((2,), config={"width": 3})
    env = AppleGameEnv((2,), obs_type="state", seed=0)
    td = env.reset()
    td["action"] = torch.tensor([0, 9])
    with pytest.raises(ValueError, match="actions must be in"):
        env.step(td)


def test_render_frames_from_a_recorded_rollout():
    env = AppleGameEnv((), obs_type="state", seed=2)
    rollout = env.rollout(12)
    frames = render_frames(rollout["state"])
    config = AppleGameConfig()
    assert frames.shape == (12, (config.height + 2) * 40, (config.width + 2) * 40, 3)
    assert frames.dtype == torch.uint8
    moved = (rollout["next", "state"][:-1, :2] != rollout["state"][:-1, :2]).any(-1)
    assert bool(moved.any())
    step = int(moved.nonzero()[0])
    assert not torch.equal(frames[step], frames[step + 1])
    assert torch.equal(
        render_frames(rollout, cell_pixels=8), render_frames(rollout["state"], None, 8)
    )
    with pytest.raises(ValueError, match="state"):
        render_frames(TensorDict({"obs": rollout["state"]}, batch_size=[12]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_env_runs_on_cuda():
    env = AppleGameEnv((16,), obs_type="pixels", device="cuda", seed=0)
    rollout = env.rollout(20)
    assert rollout["observation"].device.type == "cuda"
    assert rollout["state"].device.type == "cuda"
    check_env_specs(env, seed=None)


def test_collector_resets_finished_games_and_keeps_going():
    from torchrl.collectors import Collector

    from hybrid_torchrl.envs.apple import GreedyApplePolicy

    config = AppleGameConfig(episode_seconds=2.0)  # 20 ticks
    env = make_apple_env(3, obs_type="state", config=config, seed=0)
    collector = Collector(
        env,
        GreedyApplePolicy(config),
        frames_per_batch=3 * 50,
        total_frames=150,
        auto_register_policy_transforms=False,
    )
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (3, 50)
    done = batch["next", "done"].squeeze(-1)
    assert done.sum(1).tolist() == [2, 2, 2]  # episodes end at ticks 20 and 40
    after_done = batch["state"][:, 20]
    assert torch.allclose(after_done[:, 6], torch.ones(3))  # a fresh episode: full time left
    assert batch["next", "step_count"][:, 25].squeeze(-1).tolist() == [6, 6, 6]

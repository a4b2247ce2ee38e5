"""The compact Gopher state read off the frames: its fields against the detectors it is built on."""

from __future__ import annotations

# The `atari` extra is part of `dev`: without ale-py these tests fail here, not skip.
import ale_py  # noqa: F401
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from hybrid_torchrl.envs.atari import make_gopher_env
from hybrid_torchrl.envs.atari.frames import (
    NEAR_COLUMNS,
    STATE_FIELDS,
    STATE_SIZE,
    gopher_state,
    hole_depths,
    locate_sprites,
)
from hybrid_torchrl.envs.atari.proxy import GopherHumanProxy


@pytest.fixture(scope="module")
def played() -> torch.Tensor:
    """Observation stacks ``[T, 4, 84, 84]`` of one game the human proxy plays for 400 steps."""
    env = make_gopher_env(1, seed=5, compact_state=True)
    rollout = env.rollout(400, GopherHumanProxy(seed=0), break_when_any_done=False)
    env.close()
    return rollout[0]


def test_state_is_in_every_reset_and_step(played) -> None:
    env = make_gopher_env(2, seed=0, compact_state=True)
    check_env_specs(env)
    assert env.observation_spec["state"].shape == (2, STATE_SIZE)
    reset = env.reset()
    assert torch.equal(reset["state"], gopher_state(reset["observation"]))
    assert played["state"].shape == (400, STATE_SIZE) and played["state"].dtype == torch.float32
    expected = gopher_state(played["next", "observation"], played["action"])
    assert torch.equal(played["next", "state"], expected)
    # The next step starts from that state: frames and the action just taken.
    assert torch.equal(played["state"][1:], played["next", "state"][:-1])
    env.close()


def test_last_action_is_one_hot_and_a_reset_clears_only_the_games_it_restarts() -> None:
    env = make_gopher_env(2, seed=0, compact_state=True)
    first = STATE_FIELDS.index("last_action_NOOP")
    last_action = slice(first, first + 8)
    state = env.reset()
    assert torch.all(state["state"][:, last_action] == 0)
    state = env.step(state.set("action", torch.tensor([1, 4])))
    one_hot = state["next", "state"][:, last_action]
    assert torch.equal(one_hot, torch.eye(8)[[1, 4]])
    state = env.reset(env.step_mdp(state).set("_reset", torch.tensor([[True], [False]])))
    assert torch.all(state["state"][0, last_action] == 0)
    assert torch.equal(state["state"][1, last_action], torch.eye(8)[4])
    env.close()


def test_fields_follow_the_sprite_and_hole_detectors(played) -> None:
    stacks = played["next", "observation"]
    state = gopher_state(stacks)
    field = {name: state[:, i] for i, name in enumerate(STATE_FIELDS)}
    farmer_x, gopher_x = locate_sprites(stacks[:, -1])
    seen = ~torch.isnan(farmer_x)
    assert seen.float().mean() > 0.9, "the farmer is on screen in nearly every frame"
    torch.testing.assert_close(field["farmer_x"][seen], farmer_x[seen] / 160)
    assert torch.all(field["farmer_missing"][seen] == 0)
    assert torch.all(field["farmer_x"][~seen] == 0.5) and torch.all(
        field["farmer_missing"][~seen] == 1
    )
    gopher_seen = ~torch.isnan(gopher_x)
    assert gopher_seen.any() and torch.all(field["gopher_missing"] == (~gopher_seen).float())
    both = seen & gopher_seen
    torch.testing.assert_close(
        field["gopher_minus_farmer_x"][both], (gopher_x[both] - farmer_x[both]) / 160
    )
    depths = hole_depths(stacks[:, -1]) / 8
    torch.testing.assert_close(state[:, -84:], depths.float())
    # The proxy fills holes it sees: over 400 steps some hole was dug and some was filled.
    assert (depths > 0).any()
    assert torch.isfinite(state).all() and state.abs().max() <= 10
    assert len(STATE_FIELDS) == STATE_SIZE == 121
    # The egocentric columns are the absolute ones seen from the farmer's column.
    near = [i for i, name in enumerate(STATE_FIELDS) if name.startswith("hole_depth_near_")]
    column = torch.floor(farmer_x * 84 / 160)
    for row in torch.nonzero(seen).flatten()[:50].tolist():
        for index, offset in zip(near, range(-NEAR_COLUMNS, NEAR_COLUMNS + 1), strict=True):
            target = int(column[row]) + offset
            expected = depths[row, target] if 0 <= target < 84 else 0.0
            assert state[row, index] == expected
    assert torch.all(state[~seen][:, near] == 0)


def test_black_frames_read_as_nothing_seen() -> None:
    state = gopher_state(np.zeros((3, 4, 84, 84), dtype=np.uint8))
    field = dict(zip(STATE_FIELDS, state.T, strict=True))
    assert torch.all(field["farmer_missing"] == 1) and torch.all(field["gopher_missing"] == 1)
    assert torch.all(field["gopher_dx"] == 0) and torch.all(field["gopher_surfaced"] == 0)
    last_action = [i for i, name in enumerate(STATE_FIELDS) if name.startswith("last_action_")]
    assert torch.all(state[:, -84:] == 0) and torch.all(state[:, last_action] == 0)


@pytest.mark.parametrize("shape", [(4, 84, 80), (1, 84, 84), (84, 84)])
def test_bad_stacks_are_refused_with_their_shape(shape) -> None:
    with pytest.raises(ValueError, match="84"):
        gopher_state(np.zeros(shape, dtype=np.uint8))


def test_last_action_must_match_the_stacks() -> None:
    with pytest.raises(ValueError, match="3 entries for 2 stacks"):
        gopher_state(np.zeros((2, 4, 84, 84), dtype=np.uint8), np.zeros(3, dtype=np.int64))

"""The factored student head: a distribution over the actions, its direction blind to the past,
its refusals, and a toy rule it learns that needs both the history and the last frame; the
observation filter of the GAIL networks."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.algorithms.student import StudentConfig
from hybrid_torchrl.envs.apple.game import NUM_ACTIONS, REST
from hybrid_torchrl.envs.atari import GOPHER_ACTIONS
from hybrid_torchrl.envs.atari.constants import NOOP
from hybrid_torchrl.modules import (
    STUDENT_HEADS,
    Discriminator,
    FactoredPolicyNet,
    ObservationNormalizer,
    make_student,
)
from hybrid_torchrl.modules.networks import KeypointTorso
from hybrid_torchrl.objectives import DistillMixLoss

# (n_actions, rest action): the Apple game's 9 actions with rest in the middle, Gopher's 8 with
# NOOP first.
ACTION_SETS = [(NUM_ACTIONS, REST), (len(GOPHER_ACTIONS), NOOP)]


def _frames(batch: int, stack: int = 4, size: int = 12, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (batch, stack, size, size), dtype=torch.uint8, generator=generator)


@pytest.mark.parametrize(("n_actions", "rest"), ACTION_SETS)
def test_the_factored_distribution_sums_to_one_and_rest_is_the_timing_head(n_actions, rest):
    torch.manual_seed(0)
    net = FactoredPolicyNet((4, 12, 12), n_actions, rest_action=rest, hidden=[32]).eval()
    frames = _frames(16)
    with torch.no_grad():
        log_probs = net(frames)
        p_rest = torch.sigmoid(net.timing(frames)).squeeze(-1)
        direction = net.direction(frames[:, -1:]).softmax(-1)
    assert log_probs.shape == (16, n_actions)
    probs = log_probs.exp()
    torch.testing.assert_close(probs.sum(-1), torch.ones(16))
    # By hand: p(rest) = p_rest, p(move m) = (1 - p_rest) * softmax(direction)[m].
    torch.testing.assert_close(probs[:, rest], p_rest)
    moves = [a for a in range(n_actions) if a != rest]
    torch.testing.assert_close(probs[:, moves], (1 - p_rest)[:, None] * direction)
    # They are normalised logits: the softmax the losses and the policies take gives them back.
    torch.testing.assert_close(log_probs.softmax(-1), probs)


def test_the_direction_head_does_not_see_earlier_frames():
    torch.manual_seed(0)
    net = FactoredPolicyNet((5, 12, 12), NUM_ACTIONS, rest_action=REST, hidden=[32]).eval()
    frames = _frames(8, stack=5)
    changed = frames.clone()
    changed[:, :-1] = _frames(8, stack=4, seed=1)  # every frame but the last
    with torch.no_grad():
        before, after = net(frames).exp(), net(changed).exp()
    moves = [a for a in range(NUM_ACTIONS) if a != REST]

    def direction(probs: torch.Tensor) -> torch.Tensor:
        return probs[:, moves] / probs[:, moves].sum(-1, keepdim=True)

    torch.testing.assert_close(direction(after), direction(before))
    # The timing head does see them: the test would notice a head that ignored the stack.
    assert not torch.allclose(after[:, REST], before[:, REST])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(obs_shape=(7,)), r"stacked frames \[C, S, S\].*\(7,\)"),
        (dict(obs_shape=(4, 12, 10)), r"\(4, 12, 10\)"),
        (dict(rest_action=9), r"rest_action must be an action index in \[0, 9\), got 9"),
        (dict(rest_action=-1), r"got -1"),
        (dict(n_actions=1, rest_action=0), r"n_actions >= 2, got 1"),
    ],
)
def test_bad_factored_shapes_and_rest_actions_are_refused(kwargs, message):
    arguments = dict(obs_shape=(4, 12, 12), n_actions=NUM_ACTIONS, rest_action=REST)
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=message):
        FactoredPolicyNet(
            arguments.pop("obs_shape"), arguments.pop("n_actions"), hidden=[8], **arguments
        )


def test_bad_head_options_are_refused_by_name():
    assert STUDENT_HEADS == ("joint", "factored")
    with pytest.raises(ValueError, match=r"student.head must be one of .*got 'fatored'"):
        StudentConfig(head="fatored")
    with pytest.raises(ValueError, match=r"student.head must be one of .*got 'fatored'"):
        make_student((4, 12, 12), 9, head="fatored")
    with pytest.raises(ValueError, match=r"student.head='factored' needs the game's rest action"):
        make_student((4, 12, 12), 9, head="factored")
    with pytest.raises(ValueError, match=r"stacked frames"):
        make_student((7,), 9, head="factored", rest_action=REST)  # a vector state has no frames


def _toy_rule(batch: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Stacks of 3 frames of 10x10: a player (200) at the centre and a goal (255) at a random
    cell within two cells of it in the last frame; in the earlier frames the goal is there too, except in a "new
    goal" half of the samples, where it appears in the last frame only. The rule: rest while the
    goal is new, else the move (of the Apple game's 8) that points toward it. Timing needs the
    history, direction the last frame."""
    size, stack, centre = 10, 3, 5
    frames = torch.zeros(batch, stack, size, size, dtype=torch.uint8)
    frames[:, :, centre, centre] = 200
    # the 24 cells within 2 of the player, each direction among them
    near = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if (dy, dx) != (0, 0)]
    offsets = torch.tensor(near)[torch.randint(0, len(near), (batch,), generator=generator)]
    goal = (centre + offsets[:, 0]) * size + centre + offsets[:, 1]
    new = torch.rand(batch, generator=generator) < 0.5
    rows = torch.arange(batch)
    for t in range(stack):
        shown = ~new if t < stack - 1 else torch.ones(batch, dtype=torch.bool)
        frames[:, t].view(batch, -1)[rows[shown], goal[shown]] = 255
    dx = (goal % size - centre).sign()
    dy = (goal // size - centre).sign()
    move = 3 * (dy + 1) + (dx + 1)
    return frames, torch.where(new, REST, move)


def test_a_short_training_learns_a_toy_timing_and_direction_rule():
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    student = make_student(
        (3, 10, 10), NUM_ACTIONS, hidden=[32], dropout=0.0, head="factored", rest_action=REST
    )
    loss = DistillMixLoss(student, alpha=0.0, temperature=0.1)
    optimizer = torch.optim.Adam(loss.parameters(), lr=2e-3)
    for _ in range(150):
        frames, actions = _toy_rule(64, generator)
        batch = TensorDict({"human": TensorDict({"observation": frames, "action": actions}, [64])})
        out = loss(batch)
        optimizer.zero_grad()
        (out["loss_distill"] + out["loss_imitation"]).backward()
        optimizer.step()
    frames, actions = _toy_rule(1000, generator)
    with torch.no_grad():
        greedy = student.eval()(TensorDict({"observation": frames}, [1000]))["logits"].argmax(-1)
    rest = actions == REST
    assert (greedy[rest] == REST).float().mean() > 0.95  # the timing, from the history
    assert (greedy[~rest] == actions[~rest]).float().mean() > 0.9  # the direction


def test_keypoints_read_where_a_bright_cell_is():
    # Convolutions set by hand so that both feature maps are 50 x the frame: their soft-argmax is
    # the bright cell, at the cell's place on a [-1, 1] grid.
    torso = KeypointTorso(1, 3, hidden=[8], keypoints=2)
    with torch.no_grad():
        for conv in (torso.convs[0], torso.convs[2]):
            conv.weight.zero_()
            conv.bias.zero_()
        for k in range(2):
            torso.convs[0].weight[k, 0, 1, 1] = 1.0
            torso.convs[2].weight[k, k, 1, 1] = 50.0
        torso.log_scale.fill_(math.log(4.0))
    frames = torch.zeros(2, 1, 9, 9, dtype=torch.uint8)
    frames[0, 0, 2, 6] = 255  # row (y) 2, column (x) 6
    frames[1, 0, 8, 0] = 255
    grid = torch.linspace(-1, 1, 9)
    expected = torch.tensor([[grid[6]] * 2 + [grid[2]] * 2, [grid[0]] * 2 + [grid[8]] * 2])
    torch.testing.assert_close(torso.positions(frames), expected, atol=1e-4, rtol=0)
    assert torso(frames).shape == (2, 3)
    with pytest.raises(ValueError, match="keypoints must be >= 2"):
        KeypointTorso(1, 8, keypoints=1)


def test_the_observation_filter_standardises_by_what_it_was_given_and_nothing_else():
    generator = torch.Generator().manual_seed(0)
    mean, std = torch.tensor([3.0, -2.0, 0.5]), torch.tensor([2.0, 0.5, 0.0])
    data = mean + std * torch.randn(4000, 3, generator=generator)
    norm = ObservationNormalizer(3)
    for part in data.split(1000):  # in batches, as a trainer adds them
        norm.update(part)
    out = norm(data)
    torch.testing.assert_close(out[:, :2].mean(0), torch.zeros(2), rtol=0, atol=1e-4)
    torch.testing.assert_close(out[:, :2].std(0, unbiased=False), torch.ones(2), rtol=0, atol=1e-3)
    # a feature that never varies is divided by the floor (0.1), not by its zero spread
    torch.testing.assert_close(out[:, 2], torch.zeros(4000), rtol=0, atol=1e-5)
    shifted = norm(mean + torch.tensor([0.0, 0.0, 0.3]))
    assert shifted[2].item() == pytest.approx(3.0, abs=1e-4)
    # the forward pass leaves the statistics alone, and they travel in the state dict
    before = {k: v.clone() for k, v in norm.state_dict().items()}
    norm(torch.randn(50, 3))
    assert all(torch.equal(before[k], v) for k, v in norm.state_dict().items())
    assert {"stats.mean", "stats.var", "stats.count"} <= set(before)
    copy = ObservationNormalizer(3)
    copy.load_state_dict(norm.state_dict())
    assert torch.equal(copy(data[:10]), norm(data[:10]))


def test_the_policy_filter_clips_and_bad_bounds_are_refused():
    norm = ObservationNormalizer(2, clip=5.0)
    norm.update(torch.tensor([[0.0, 0.0], [2.0, 2.0]]))  # mean 1, std 1
    assert norm(torch.tensor([100.0, -100.0])).tolist() == [5.0, -5.0]
    with pytest.raises(ValueError, match=r"clip must be > 0 or None, got 0"):
        ObservationNormalizer(2, clip=0)
    with pytest.raises(ValueError, match=r"min_std must be > 0, got -1"):
        ObservationNormalizer(2, min_std=-1)


def test_the_discriminator_filters_observations_only_when_asked():
    plain = Discriminator(3, 1, hidden=(4,))
    filtered = Discriminator(3, 1, hidden=(4,), normalize_observations=True)
    # without the filter the weights keep the names saved runs hold
    assert set(plain.state_dict()) == {k for k in filtered.state_dict() if k.startswith("net.")}
    filtered.load_state_dict({**filtered.state_dict(), **plain.state_dict()})
    obs, action = torch.randn(5, 3), torch.randn(5, 1)
    assert torch.equal(filtered(obs, action), plain(obs, action))  # fresh statistics: identity
    filtered.obs_norm.update(10 + 3 * torch.randn(100, 3))
    moved = obs * filtered.obs_norm.stats.var.sqrt() + filtered.obs_norm.stats.mean
    torch.testing.assert_close(filtered(moved, action), plain(obs, action))

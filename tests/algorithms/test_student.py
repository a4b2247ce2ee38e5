"""The discrete student: a short training on synthetic datasets, its files, resume and loading."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Unbounded

from hybrid_torchrl.algorithms.student import (
    StudentConfig,
    evaluate_student,
    load_student,
    train_student,
)
from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.trainers.checkpoint import load_checkpoint
from tests.modules.test_builders import SpecOnlyEnv

OBS_DIM, N_ACTIONS = 7, 5


def _dataset(path: Path, source: str, transitions: int, seed: int) -> ExpertDataset:
    generator = torch.Generator().manual_seed(seed)
    observation = torch.randn(transitions, OBS_DIM, generator=generator)
    # A learnable rule: the action is the argmax of the first five features.
    values = observation[:, :N_ACTIONS] * 3
    episode = TensorDict(
        {
            "observation": observation,
            "action": values.argmax(-1),
            "next": {
                "observation": observation,
                "reward": torch.zeros(transitions, 1),
                "done": torch.zeros(transitions, 1, dtype=torch.bool),
                "terminated": torch.zeros(transitions, 1, dtype=torch.bool),
                "truncated": torch.zeros(transitions, 1, dtype=torch.bool),
            },
        },
        [transitions],
    )
    episode["next", "done"][-1] = True
    episode["next", "truncated"][-1] = True
    if source == "rl_expert":
        episode["teacher_action_value"] = values
    with ExpertDataset.writer(path, source=source, env_id="Synthetic-v0") as writer:
        writer.add_episode(episode)
    return ExpertDataset.open(path)


def _env(obs_dim: int = OBS_DIM) -> SpecOnlyEnv:
    return SpecOnlyEnv(
        2, {"observation": Unbounded(shape=(obs_dim,))}, Categorical(N_ACTIONS, shape=())
    )


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict[str, ExpertDataset]:
    root = tmp_path_factory.mktemp("student_data")
    return {
        "rl_expert": _dataset(root / "rl_expert", "rl_expert", 400, 0),
        "human": _dataset(root / "human", "human_proxy", 400, 1),
    }


def _config(**overrides) -> StudentConfig:
    values = dict(
        alpha=0.5, epochs=2, train_size=320, test_size=80, hidden=[32], dropout=0.1, lr=3e-3
    )
    values.update(overrides)
    return StudentConfig(**values)


def test_student_trains_writes_its_files_and_loads_back(datasets, tmp_path: Path) -> None:
    student = train_student(
        datasets["rl_expert"],
        datasets["human"],
        _config(),
        tmp_path,
        n_actions=N_ACTIONS,
        progress=False,
    )
    assert not student.training
    rows = (tmp_path / "curve.csv").read_text().splitlines()
    assert rows[0] == "epoch,source,test_cross_entropy,test_accuracy,train_loss"
    assert [row.split(",")[:2] for row in rows[1:]] == [
        ["1", "rl_expert"],
        ["1", "human"],
        ["2", "rl_expert"],
        ["2", "human"],
    ]
    assert json.loads((tmp_path / "config.json").read_text())["hidden"] == [32]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["epoch"] == 2

    loaded = load_student(_env(), tmp_path)  # config from config.json, shapes from the env
    assert not loaded.training
    for name, value in student.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], value)
    # The last curve row is what evaluate_student gives on the same test split.
    _, test = datasets["human"].split(test_size=80, train_size=320, seed=0)
    (ce, accuracy) = evaluate_student(loaded, {"human": test[:]}, temperature=0.1)["human"]
    last = rows[-1].split(",")
    assert float(last[2]) == pytest.approx(ce, abs=1e-6)
    assert float(last[3]) == pytest.approx(accuracy, abs=1e-6)
    assert accuracy > 0.5  # well above chance (0.2): the rule was learned


def test_a_finished_student_resumes_without_training(datasets, tmp_path: Path) -> None:
    config = _config(alpha=1.0, epochs=1)
    kwargs = dict(n_actions=N_ACTIONS, progress=False)
    first = train_student(datasets["rl_expert"], None, config, tmp_path, **kwargs)
    weights = {k: v.clone() for k, v in first.state_dict().items()}
    again = train_student(datasets["rl_expert"], None, config, tmp_path, **kwargs)
    for name, value in again.state_dict().items():
        assert torch.equal(value, weights[name])
    assert len((tmp_path / "curve.csv").read_text().splitlines()) == 1 + 1


def test_load_student_reports_missing_and_mismatched_weights(datasets, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="student.pt"):
        load_student(_env(), tmp_path, _config())
    config = _config(alpha=0.0, epochs=1)
    train_student(None, datasets["human"], config, tmp_path, n_actions=N_ACTIONS, progress=False)
    with pytest.raises(ValueError, match=r"'observation' of shape \(9,\)"):
        load_student(_env(obs_dim=9), tmp_path)


def test_a_factored_student_trains_on_frames_and_loads_back_with_its_saved_rest_action(
    tmp_path: Path,
) -> None:
    from tests.modules.test_networks import REST, _toy_rule

    frames, actions = _toy_rule(200, torch.Generator().manual_seed(0))
    episode = TensorDict(
        {
            "observation": frames,
            "action": actions,
            "next": {
                "observation": frames,
                "reward": torch.zeros(200, 1),
                "done": torch.zeros(200, 1, dtype=torch.bool),
                "terminated": torch.zeros(200, 1, dtype=torch.bool),
                "truncated": torch.zeros(200, 1, dtype=torch.bool),
            },
        },
        [200],
    )
    episode["next", "done"][-1] = True
    episode["next", "truncated"][-1] = True
    with ExpertDataset.writer(tmp_path / "human", source="human_proxy", env_id="Toy-v0") as w:
        w.add_episode(episode)
    config = _config(alpha=0.0, epochs=1, train_size=160, test_size=40, head="factored")
    human = ExpertDataset.open(tmp_path / "human")
    out = tmp_path / "student"
    with pytest.raises(ValueError, match="needs the game's rest action"):
        train_student(None, human, config, out, n_actions=9, progress=False)
    student = train_student(None, human, config, out, n_actions=9, rest_action=REST, progress=False)
    env = SpecOnlyEnv(
        2,
        {"observation": Unbounded(shape=(3, 10, 10), dtype=torch.uint8)},
        Categorical(9, shape=()),
    )
    # the rest action is saved with the weights: given or not, the same student comes back
    for loaded in (load_student(env, out, rest_action=REST), load_student(env, out)):
        assert loaded.module.rest_action == REST
        for name, value in student.state_dict().items():
            assert torch.equal(loaded.state_dict()[name], value)
    other = (REST + 1) % 9
    with pytest.raises(
        ValueError, match=f"trained with rest_action={REST}.*built with rest_action={other}"
    ):
        load_student(env, out, rest_action=other)
    # weights saved before the index was kept with them load with the one given, and not without
    weights = torch.load(out / "student.pt", weights_only=True)
    torch.save(
        {k: v for k, v in weights.items() if not k.endswith("rest_index")}, out / "student.pt"
    )
    assert load_student(env, out, rest_action=REST).module.rest_action == REST
    with pytest.raises(ValueError, match="saved without its rest action; pass rest_action="):
        load_student(env, out)

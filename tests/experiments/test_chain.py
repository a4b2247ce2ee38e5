"""The chain's stages on the Apple game's task: the human(-proxy) demonstrations, the stage list
of every env, and a run folder that refuses another config or another human source."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.experiments.chain import (
    human_demonstrations,
    open_run,
    stage_inputs,
    stage_names,
)
from hybrid_torchrl.experiments.config import load_config
from hybrid_torchrl.experiments.layout import RunLayout
from hybrid_torchrl.experiments.tasks import apple_task


@pytest.fixture(scope="module")
def config():
    torch.set_num_threads(1)
    return load_config("apple", "smoke", ["data.record_envs=2", "data.human_frames=1600"])


@pytest.fixture(scope="module")
def task(config):
    return apple_task(config)


def test_the_stage_list_names_the_method_s_students():
    from hybrid_torchrl.experiments.methods import ContinuousMethod, DiscreteMethod

    common = ("human", "teacher", "rl_expert")
    tail = ("evaluate", "footage", "report")
    apple = load_config("apple", "smoke")
    assert stage_names(apple_task(apple), apple) == (*common, "il", "hybrid", *tail)
    assert list(DiscreteMethod(n_actions=9).students(apple)) == ["il", "hybrid"]
    torcs = load_config("torcs", "smoke")
    assert list(ContinuousMethod().students(torcs)) == ["gail", "hybrid"]
    assert ContinuousMethod().students(torcs)["hybrid"] == torcs.hybrid_alpha


@pytest.mark.parametrize("env", ["apple", "torcs"])
def test_every_stage_reads_only_stages_before_it(env):
    from types import SimpleNamespace

    from hybrid_torchrl.experiments.methods import ContinuousMethod, DiscreteMethod

    config = load_config(env, "smoke")
    method = DiscreteMethod(n_actions=9) if env == "apple" else ContinuousMethod()
    task = SimpleNamespace(method=method)  # stage_inputs asks only the method
    names = stage_names(task, config)
    inputs = stage_inputs(task, config)
    assert set(inputs) == set(names)
    for position, name in enumerate(names):
        assert set(inputs[name]) <= set(names[:position]), name
    students = list(method.students(config))
    assert inputs["rl_expert"] == ("teacher",) and inputs["teacher"] == ()
    assert set(inputs["report"]) == set(names[:-1])
    if env == "torcs":  # GAIL on the proxy's data alone can train beside the teacher
        assert inputs["gail"] == ("human",)
        assert inputs["hybrid"] == ("human", "rl_expert")
    else:  # DistillMixLoss's batches hold both sources, alpha 0 too
        assert all(inputs[student] == ("human", "rl_expert") for student in students)


def test_without_a_recording_the_proxy_is_recorded_and_labelled_as_a_proxy(config, task, tmp_path):
    run = open_run(task, config, tmp_path / "run", progress=False)
    facts = human_demonstrations(run)
    dataset = ExpertDataset.open(run.layout.human_data)
    assert run.layout.human_data.name == "human_proxy"
    assert facts["source"] == "human_proxy" and dataset.source == "human_proxy"
    assert len(dataset) >= 1600 and facts["frames"] == len(dataset)
    assert dataset.env_id == task.env_id and dataset.policy_id == "apple-human-proxy"


def test_a_person_s_recording_is_checked_then_copied(config, task, tmp_path):
    proxy_run = open_run(task, config, tmp_path / "proxy_run", progress=False)
    human_demonstrations(proxy_run)
    proxy = proxy_run.layout.human_data
    # A proxy recording may not pass for a person's.
    with pytest.raises(ValueError, match="expected 'human'"):
        human_demonstrations(open_run(task, config, tmp_path / "a", human_dataset=proxy))

    person = tmp_path / "person"
    source = ExpertDataset.open(proxy)
    with ExpertDataset.writer(person, source="human", env_id=task.env_id) as writer:
        start, end = source.episodes[0]
        writer.add_episode(source.td[start:end].clone())
    checked = []
    checking = replace(task, check_human=checked.append)
    run = open_run(checking, config, tmp_path / "b", human_dataset=person, progress=False)
    facts = human_demonstrations(run)
    assert facts == {"source": "human", "copied_from": str(person)}
    assert len(checked) == 1 and checked[0].source == "human"
    assert ExpertDataset.open(run.layout.dataset("human")).num_episodes == 1


def test_a_run_folder_refuses_another_config_and_another_human_source(config, task, tmp_path):
    path = tmp_path / "r"
    open_run(task, config, path)
    open_run(task, config, path)  # the same config resumes
    with pytest.raises(ValueError, match="another config"):
        open_run(task, load_config("apple", "smoke", ["seed=3"]), path)
    RunLayout(path).mark("human", source="human_proxy")
    with pytest.raises(ValueError, match="started with 'human_proxy' demonstrations"):
        open_run(task, config, path, human_dataset=tmp_path / "person")


def test_the_layout_names_every_agent_and_folder(tmp_path):
    layout = RunLayout(tmp_path / "run", teacher="ddpg", students=("gail", "hybrid"))
    assert not layout.path.exists()  # nothing is written until a stage writes
    assert layout.agents == ("human_proxy", "ddpg", "gail", "hybrid")
    assert layout.model_dir("ddpg") == layout.path / "teacher"
    assert layout.model_dir("gail") == layout.path / "students" / "gail"
    assert layout.rollouts("hybrid") == layout.path / "rollouts" / "hybrid"
    assert layout.sweep_student_dir(0.5) == layout.path / "sweep" / "alpha_0.5" / "student"
    with pytest.raises(ValueError, match="'human_proxy' is not a trained agent"):
        layout.model_dir("human_proxy")
    with pytest.raises(ValueError, match="human_label must be one of"):
        RunLayout(tmp_path, human_label="person")


@pytest.mark.parametrize("actions", ["softmax", "argmax", ""])
def test_evaluation_student_actions_are_checked(actions):
    from hybrid_torchrl.experiments.config import EvaluationConfig

    with pytest.raises(ValueError, match="evaluation.student_actions must be one of"):
        EvaluationConfig(student_actions=actions)
    assert EvaluationConfig(student_actions="sample").student_actions == "sample"

"""Tests for make_logger: CSV and TensorBoard files read back, W&B offline runs, no network."""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path

import pytest
from torchrl.record.loggers import CSVLogger, TensorboardLogger, WandbLogger

from hybrid_torchrl.trainers.logging import (
    BACKENDS,
    make_logger,
    run_dir,
    wandb_credentials_configured,
)


def _read_csv(path: Path) -> list[tuple[int, float]]:
    with open(path, newline="") as handle:
        return [(int(step), float(value)) for step, value in csv.reader(handle)]


def test_make_logger_rejects_unknown_backend(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"'mlflow'.*\['csv', 'tensorboard', 'wandb'\]"):
        make_logger("mlflow", exp_name="run", log_dir=tmp_path)
    assert BACKENDS == ("csv", "tensorboard", "wandb")
    with pytest.raises(ValueError, match="exp_name"):
        make_logger("csv", exp_name="", log_dir=tmp_path)
    with pytest.raises(ValueError, match="log_dir"):
        make_logger("csv", exp_name="run", log_dir="")
    with pytest.raises(ValueError, match="config"):
        make_logger("csv", exp_name="run", log_dir=tmp_path, config=[("lr", 1)])


def test_csv_logger_writes_scalars(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    logger = make_logger(
        "csv", exp_name="apple", log_dir=tmp_path / "logs", config={"lr": 0.001, "alpha": 0.5}
    )
    assert isinstance(logger, CSVLogger)
    folder = run_dir(logger)
    assert folder == tmp_path / "logs" / "apple"
    assert str(folder) in capsys.readouterr().err
    logger.log_scalar("train/score/mean", 12.5, step=100)
    logger.log_scalar("train/score/mean", 14.0, step=200)
    logger.log_scalar("disc/acc_policy", 0.75, step=200)
    assert _read_csv(folder / "scalars" / "train" / "score" / "mean.csv") == [
        (100, 12.5),
        (200, 14.0),
    ]
    assert _read_csv(folder / "scalars" / "disc" / "acc_policy.csv") == [(200, 0.75)]
    hparams = (folder / "texts" / "hparams0.txt").read_text()
    assert "alpha: 0.5" in hparams
    assert "lr: 0.001" in hparams


def test_tensorboard_logger_writes_event_file(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logger = make_logger(
        "tensorboard",
        exp_name="gopher",
        log_dir=tmp_path,
        config={"loss": {"alpha": 0.5, "weights": [1, 2]}, "seed": 3},
    )
    assert isinstance(logger, TensorboardLogger)
    folder = run_dir(logger)
    assert folder == tmp_path / "gopher"
    for step, value in [(10, 1.5), (20, 2.5), (30, -0.5)]:
        logger.log_scalar("train/score/mean", value, step=step)
    logger.shutdown()
    assert list(folder.glob("events.out.tfevents.*"))
    accumulator = EventAccumulator(str(folder))
    accumulator.Reload()
    assert "train/score/mean" in accumulator.Tags()["scalars"]
    events = accumulator.Scalars("train/score/mean")
    assert [(e.step, e.value) for e in events] == [(10, 1.5), (20, 2.5), (30, -0.5)]


@pytest.fixture
def wandb_sandbox(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An environment in which W&B has no key and no settings of the user's."""
    home = tmp_path / "home"
    home.mkdir()
    for name in ("WANDB_API_KEY", "WANDB_MODE", "WANDB_BASE_URL", "NETRC", "WANDB_DISABLED"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "wandb_dir"))
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(home / ".config" / "wandb"))
    monkeypatch.setenv("WANDB_CACHE_DIR", str(home / ".cache" / "wandb"))
    monkeypatch.setenv("WANDB_SILENT", "true")
    return tmp_path


def test_wandb_credentials_detection(wandb_sandbox: Path) -> None:
    home = wandb_sandbox / "home"
    assert not wandb_credentials_configured()
    assert wandb_credentials_configured({"WANDB_API_KEY": "x" * 40, "HOME": str(home)})
    (home / ".netrc").write_text("machine api.wandb.ai\n  login user\n  password secret\n")
    assert wandb_credentials_configured({"HOME": str(home)})
    # A netrc entry for another host is not a W&B key, unless WANDB_BASE_URL points there.
    other = wandb_sandbox / "other_netrc"
    other.write_text("machine wandb.example.org\n  login user\n  password secret\n")
    assert not wandb_credentials_configured({"NETRC": str(other), "HOME": str(home)})
    assert wandb_credentials_configured(
        {"NETRC": str(other), "WANDB_BASE_URL": "https://wandb.example.org"}
    )
    broken = wandb_sandbox / "broken_netrc"
    broken.write_text("machine\n")
    assert not wandb_credentials_configured({"NETRC": str(broken)})


def _check_offline_run(logger: WandbLogger, log_dir: Path) -> Path:
    logger.log_scalar("train/score/mean", 12.5, step=100)
    logger.log_scalar("disc/acc_policy", 0.8125, step=100)
    folder = run_dir(logger)
    logger.shutdown()
    assert folder is not None
    assert folder.parent == log_dir / "wandb"
    assert folder.name.startswith("offline-run-")
    run_files = list(folder.glob("run-*.wandb"))
    assert len(run_files) == 1
    # run.finish() can return before wandb's writer process has flushed the run file, so wait
    # (bounded) for the logged rows to land. History rows are protobuf records holding metric
    # names and JSON-encoded values in clear.
    needles = (b"train/score/mean", b"12.5", b"disc/acc_policy", b"0.8125")
    deadline = time.monotonic() + 60
    data = run_files[0].read_bytes()
    while not all(n in data for n in needles) and time.monotonic() < deadline:
        time.sleep(0.2)
        data = run_files[0].read_bytes()
    assert data, "empty .wandb file"
    for needle in needles:
        assert needle in data, needle
    return folder


@pytest.mark.slow
def test_wandb_defaults_to_offline_without_a_key(
    wandb_sandbox: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log_dir = wandb_sandbox / "logs"
    logger = make_logger(
        "wandb",
        exp_name="torcs-gail",
        log_dir=log_dir,
        config={"alpha": 0.5},
        log_env_packages=False,
        settings={"init_timeout": 20},
    )
    try:
        assert isinstance(logger, WandbLogger)
        assert logger.experiment.settings.mode == "offline"
        assert logger.experiment.project == "hybrid-torchrl"
        assert logger.experiment.config["alpha"] == 0.5
    finally:
        folder = _check_offline_run(logger, log_dir)
    err = capsys.readouterr().err
    assert f"wandb sync {folder}" in err
    # make_logger chose offline through wandb.init, leaving the process environment alone.
    assert "WANDB_MODE" not in os.environ


@pytest.mark.slow
def test_wandb_respects_explicit_wandb_mode(
    wandb_sandbox: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A key is configured, which alone would mean online; the user's WANDB_MODE must win.
    monkeypatch.setenv("WANDB_API_KEY", "0" * 40)
    monkeypatch.setenv("WANDB_MODE", "offline")
    log_dir = wandb_sandbox / "logs"
    # A regression would try the network; fail in seconds rather than wandb's 90 s default.
    logger = make_logger(
        "wandb",
        exp_name="explicit",
        log_dir=log_dir,
        log_env_packages=False,
        settings={"init_timeout": 20},
    )
    try:
        assert logger.experiment.settings.mode == "offline"
    finally:
        _check_offline_run(logger, log_dir)


def test_wandb_respects_disabled_mode(wandb_sandbox: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "disabled")
    log_dir = wandb_sandbox / "logs"
    logger = make_logger("wandb", exp_name="off", log_dir=log_dir, log_env_packages=False)
    try:
        logger.log_scalar("train/score/mean", 1.0, step=1)
        assert run_dir(logger) is None
    finally:
        logger.shutdown()
    assert not list(log_dir.rglob("*.wandb"))


def test_run_dir_rejects_unknown_logger() -> None:
    with pytest.raises(ValueError, match="CSVLogger"):
        run_dir(object())  # type: ignore[arg-type]


def test_wandb_mode_decision(wandb_sandbox: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hybrid_torchrl.trainers.logging import _wandb_mode

    assert _wandb_mode({}) == "offline"
    monkeypatch.setenv("WANDB_API_KEY", "0" * 40)
    assert _wandb_mode({}) is None  # wandb's own default: online
    monkeypatch.setenv("WANDB_MODE", "disabled")
    assert _wandb_mode({}) == "disabled"
    assert _wandb_mode({"mode": "online"}) is None  # the caller's keyword reaches wandb.init
    assert _wandb_mode({"offline": True}) is None

"""Shared by the tests of several folders: one Apple and one Gopher smoke run, a Ray instance
bound to the loopback interface, and how the suite splits across pytest-xdist workers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from hybrid_torchrl.cli import main

CLI = [sys.executable, "-m", "hybrid_torchrl.cli"]

SHARED_FIXTURES = ("apple_smoke_run", "gopher_smoke_run", "loopback_ray")
"""Under pytest-xdist (``scripts/test.sh`` runs the suite with a worker per core), the tests that
use one of these go to one worker, as one ``xdist_group``: a session fixture is built once per
worker and each smoke run takes minutes, and two Ray instances would contend for the machine's
CPUs, which each one claims whole."""


def pytest_configure(config: pytest.Config) -> None:
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        # A worker per core already fills the machine: torch's intra-op threads, one per core
        # by default, would only contend with the other workers.
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(workers)))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        shared = next((name for name in SHARED_FIXTURES if name in item.fixturenames), None)
        if shared is not None:
            item.add_marker(pytest.mark.xdist_group(shared))


@pytest.fixture(scope="session")
def apple_smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``hybrid-torchrl reproduce apple --profile smoke`` once per session (about a minute)."""
    # Small networks on a busy 2-core machine: one thread is many times faster than two.
    torch.set_num_threads(1)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    run = tmp_path_factory.mktemp("apple_smoke") / "run"
    code = main(
        ["reproduce", "apple", "--profile", "smoke", "--run-dir", str(run), "--no-progress"]
    )
    assert code == 0, "the smoke run failed"
    return run


def gopher_smoke_command(run: Path) -> list[str]:
    return [*CLI, "reproduce", "gopher", "--profile", "smoke", "--run-dir", str(run)]


@pytest.fixture(scope="session")
def gopher_smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``hybrid-torchrl reproduce gopher --profile smoke`` once per session, as a user runs it
    (a separate process, about a minute)."""
    run = tmp_path_factory.mktemp("gopher_smoke") / "run"
    result = subprocess.run(
        [*gopher_smoke_command(run), "--no-progress"], capture_output=True, text=True, timeout=800
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return run


@pytest.fixture
def loopback_ray(monkeypatch: pytest.MonkeyPatch):
    """The ``ray.init`` keywords of a two-CPU Ray instance whose servers all listen on
    127.0.0.1; the instance is shut down after the test."""
    import ray  # only the Ray tests pay for importing it
    from ray._private import ray_constants

    # Ray's single-machine mode (its default on macOS): the node address is the loopback one.
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    monkeypatch.setattr(ray_constants, "ENABLE_RAY_CLUSTER", False)
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    assert not ray.is_initialized(), "a Ray session was left running by an earlier test"
    yield {
        "num_cpus": 2,
        "include_dashboard": False,
        "object_store_memory": 200 * 1024**2,
        "log_to_driver": False,
    }
    if ray.is_initialized():
        ray.shutdown()

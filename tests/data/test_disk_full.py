"""A write that hits the file-size limit (as a full disk would) fails cleanly, keeping every
committed episode."""

from __future__ import annotations

import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import hybrid_torchrl
from hybrid_torchrl.data import ExpertDataset

from .test_crash import RECORDER_SCRIPT

LIMITED_SCRIPT = """
import resource
import sys

from hybrid_torchrl.data import DatasetError, ExpertDataset
from recorder import make_episode

if len(sys.argv) > 3:
    # Large chunks are written in pieces of this many bytes (each piece's writeback started).
    import hybrid_torchrl.data.writer

    hybrid_torchrl.data.writer._WRITEBACK_PIECE = int(sys.argv[3])
limit = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
with ExpertDataset.writer(sys.argv[1], source="human_proxy", env_id="Crash-v0") as writer:
    try:
        while True:
            writer.add_episode(make_episode(writer.num_episodes))
    except DatasetError as error:
        print(f"COMMITTED {writer.num_episodes}")
        print(f"ERROR {error}")
        # The writer stays usable after the failure: a smaller episode still fits nowhere
        # (every file is at its limit), a retry fails the same way.
        try:
            writer.add_episode(make_episode(writer.num_episodes))
        except DatasetError as again:
            print(f"AGAIN {again}")
"""


@pytest.mark.parametrize(("limit_kb", "piece"), [(300, None), (1000, None), (300, 4099)])
def test_file_size_limit_raises_dataset_error_and_keeps_earlier_episodes(
    tmp_path: Path, limit_kb: int, piece: int | None
) -> None:
    (tmp_path / "recorder.py").write_text(RECORDER_SCRIPT)
    (tmp_path / "limited.py").write_text(LIMITED_SCRIPT)
    make_episode = runpy.run_path(str(tmp_path / "recorder.py"))["make_episode"]
    root = Path(hybrid_torchrl.__file__).parent.parent
    env = {**os.environ, "PYTHONPATH": f"{root}:{tmp_path}", "OMP_NUM_THREADS": "1"}
    dataset_path = tmp_path / "dataset"
    command = [sys.executable, str(tmp_path / "limited.py"), str(dataset_path)]
    command += [str(limit_kb * 1024)] + ([] if piece is None else [str(piece)])
    done = subprocess.run(
        command,
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in done.stdout.splitlines())
    committed = int(lines["COMMITTED"])
    assert committed >= 1
    # The largest file reaches the limit first: the error names it and the cause.
    assert "data/pixels.memmap" in lines["ERROR"] and "file-size limit" in lines["ERROR"]
    assert str(dataset_path) in lines["ERROR"] and "file-size limit" in lines["AGAIN"]

    dataset = ExpertDataset.open(dataset_path, verify=True)
    assert dataset.num_episodes == committed
    for index in range(committed):
        expected = make_episode(index)
        stored = dataset.episode(index)
        for key in expected.keys(True, True):
            assert torch.equal(stored[key], expected[key]), (index, key)
    # The failed episode's bytes were cut off again.
    assert (dataset_path / "data" / "pixels.memmap").stat().st_size == len(dataset) * 48 * 48
    # With room again, the next session appends after the committed episodes.
    with ExpertDataset.writer(dataset_path, source="human_proxy", env_id="Crash-v0") as writer:
        writer.add_episode(make_episode(committed))
    assert ExpertDataset.open(dataset_path).num_episodes == committed + 1

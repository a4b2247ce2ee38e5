"""The bench command: runs a benchmark script in a subprocess and tabulates its figures."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pytest

from hybrid_torchrl.apps import bench
from hybrid_torchrl.cli import main

TINY_DATASET = "--episodes 300 --frame-episodes 1 --frame-length 8 --draws 2 --repeats 1"


def test_available_benchmarks_are_the_bench_scripts():
    available = bench.available_benchmarks()
    assert {"apple_env", "losses", "dataset"} <= set(available)
    for name, script in available.items():
        assert script.name == f"bench_{name}.py" and script.is_file()


@pytest.mark.slow  # a fresh Python process importing torch and torchrl
def test_bench_cli_runs_a_quick_benchmark_and_writes_csv_and_markdown(tmp_path, capsys):
    out = tmp_path / "results"
    code = main(["bench", "dataset", "--quick", "--out", str(out), f"--script-args={TINY_DATASET}"])
    assert code == 0, capsys.readouterr().err

    with open(out / "bench.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows, "no figures in bench.csv"
    assert list(rows[0]) == ["benchmark", "metric", "value", "baseline", "ratio"]
    metrics = {row["metric"] for row in rows}
    assert metrics == {
        "commit_ms_at_300_episodes",
        "open_ms_at_300_episodes",
        "write_mb_per_s",
        "write_mb_per_s_on_disk",
        "disk_bytes_per_transition",
        "sample_b32_per_s_warm",
        "sample_b32_per_s_cold",
        "verify_mb_per_s_cold",
    }
    for row in rows:
        assert row["benchmark"] == "dataset" and row["baseline"]
        assert float(row["value"]) > 0 and float(row["ratio"]) > 0

    markdown = (out / "bench.md").read_text()
    assert "| benchmark | metric | value | baseline | baseline value | ratio |" in markdown
    table = [line for line in markdown.splitlines() if line.startswith("| dataset |")]
    assert len(table) == len(rows)
    # The script's notes follow the table, with its thread count.
    assert "## dataset (ok," in markdown
    assert "torch threads: 1" in markdown


def test_bench_cli_unknown_name_lists_the_available_ones(tmp_path, capsys):
    code = main(["bench", "apple_env", "nonsense", "--out", str(tmp_path)])
    assert code == 2
    error = capsys.readouterr().err
    assert "unknown benchmark(s) 'nonsense'" in error
    assert "available: " in error and "apple_env" in error and "losses" in error
    assert not (tmp_path / "bench.csv").exists()


def test_select_accepts_script_names():
    available = bench.available_benchmarks()
    chosen = bench.select_benchmarks(["bench_losses.py", "dataset"], available)
    assert list(chosen) == ["losses", "dataset"]
    assert bench.select_benchmarks([], available) == available


def test_parse_output_splits_figures_and_notes_and_rejects_bad_figures():
    figures, notes = bench.parse_output(
        "# torch threads: 1\n"
        '{"benchmark": "b", "metric": "m", "value": 2.0, "baseline": "x", '
        '"baseline_value": 1.0, "ratio": 2.0}\n'
        "other line\n"
    )
    assert notes == ["torch threads: 1"]
    assert figures == [
        {
            "benchmark": "b",
            "metric": "m",
            "value": 2.0,
            "baseline": "x",
            "baseline_value": 1.0,
            "ratio": 2.0,
        }
    ]
    with pytest.raises(
        ValueError, match="lacks the keys \\['baseline', 'baseline_value', 'ratio'\\]"
    ):
        bench.parse_output('{"benchmark": "b", "metric": "m", "value": 1}')


def test_failing_script_is_reported_and_still_tabulated(tmp_path, monkeypatch, capsys):
    scripts = tmp_path / "benchmarks"
    scripts.mkdir()
    (scripts / "bench_broken.py").write_text(
        "import json, sys\n"
        "print('# about to fail')\n"
        "print(json.dumps({'benchmark': 'broken', 'metric': 'm', 'value': 1.0, "
        "'baseline': 'b', 'baseline_value': 2.0, 'ratio': 0.5}))\n"
        "sys.exit('boom: bad thing')\n"
    )
    monkeypatch.setattr(bench, "BENCHMARKS_DIR", scripts)
    out = tmp_path / "out"
    code = main(["bench", "--out", str(out)])
    assert code == 1
    assert "broken failed (exit 1)" in capsys.readouterr().err
    markdown = (out / "bench.md").read_text()
    assert "## broken (FAILED (exit 1)" in markdown and "boom: bad thing" in markdown
    assert "| broken | m | 1 | b | 2 | 0.5 |" in markdown


def test_script_without_quick_flag_gets_a_clear_message(tmp_path, monkeypatch, capsys):
    scripts = tmp_path / "benchmarks"
    scripts.mkdir()
    (scripts / "bench_slow.py").write_text(
        "import argparse\nargparse.ArgumentParser().parse_args()\n"
    )
    monkeypatch.setattr(bench, "BENCHMARKS_DIR", scripts)
    code = main(["bench", "slow", "--quick", "--out", str(tmp_path / "out")])
    assert code == 1
    assert "bench_slow.py has no --quick flag" in capsys.readouterr().err


def test_without_a_source_checkout_the_error_names_the_folder(tmp_path, monkeypatch, capsys):
    # As from an installed wheel: site-packages/benchmarks does not exist.
    missing = tmp_path / "site-packages" / "benchmarks"
    monkeypatch.setattr(bench, "BENCHMARKS_DIR", missing)
    with pytest.raises(FileNotFoundError, match="source checkout") as error:
        bench.available_benchmarks()
    assert f"no benchmarks folder at {missing}" in str(error.value)
    assert "--benchmarks DIR" in str(error.value)
    assert main(["bench", "--out", str(tmp_path / "out")]) == 2
    assert f"no benchmarks folder at {missing}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_benchmarks_option_runs_the_scripts_of_that_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "BENCHMARKS_DIR", tmp_path / "nowhere")
    scripts = tmp_path / "mine"
    scripts.mkdir()
    (scripts / "bench_tiny.py").write_text(
        "import json\n"
        "print(json.dumps({'benchmark': 'tiny', 'metric': 'm', 'value': 3.0, "
        "'baseline': 'b', 'baseline_value': 1.5, 'ratio': 2.0}))\n"
    )
    out = tmp_path / "out"
    assert main(["bench", "--benchmarks", str(scripts), "--out", str(out)]) == 0
    assert "| tiny | m | 3 | b | 1.5 | 2 |" in (out / "bench.md").read_text()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["bench", "--benchmarks", str(empty), "--out", str(out)]) == 2
    assert f"no bench_*.py script in {empty}" in capsys.readouterr().err


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_a_child_the_script_leaves_running_neither_holds_bench_nor_survives(tmp_path):
    # The child inherits the script's stdout and stderr and sleeps for a minute: bench used to
    # wait on those pipes until it exited.
    scripts = tmp_path / "benchmarks"
    scripts.mkdir()
    pid_file = tmp_path / "child.pid"
    (scripts / "bench_orphan.py").write_text(
        "import json, subprocess, sys\n"
        "child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        f"open({str(pid_file)!r}, 'w').write(str(child.pid))\n"
        "print(json.dumps({'benchmark': 'orphan', 'metric': 'm', 'value': 1.0, "
        "'baseline': 'b', 'baseline_value': 1.0, 'ratio': 1.0}))\n"
    )
    # The timeout is shorter than the child's sleep: waiting for the child would time out.
    result = bench.run_script(
        "orphan", scripts / "bench_orphan.py", quick=False, extra_args=[], timeout=30
    )
    assert (
        result.returncode == 0
        and not result.stderr_tail
        and [f["metric"] for f in result.figures] == ["m"]
    )
    child = int(pid_file.read_text())
    assert any(str(child) in note and "left running" in note for note in result.notes)
    deadline = time.monotonic() + 5
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child)


def test_a_script_past_its_timeout_is_stopped_with_its_stack_in_the_report(tmp_path):
    scripts = tmp_path / "benchmarks"
    scripts.mkdir()
    (scripts / "bench_stuck.py").write_text(
        "import time\n\ndef wait_forever():\n    time.sleep(60)\n\nwait_forever()\n"
    )
    result = bench.run_script(
        "stuck", scripts / "bench_stuck.py", quick=False, extra_args=[], timeout=2
    )
    assert result.returncode == -1
    assert result.stderr_tail.startswith("timed out after 2 s")
    # faulthandler's dump names the function the script was stuck in
    assert "wait_forever" in result.stderr_tail


def test_the_ddpg_update_bench_times_both_contenders(tmp_path):
    out = tmp_path / "out"
    assert main(["bench", "ddpg_update", "--out", str(out), "--script-args=--repeats 1"]) == 0
    with open(out / "bench.csv", newline="") as handle:
        (row,) = list(csv.DictReader(handle))
    assert row["metric"] == "updates_per_s" and row["baseline"].startswith("torchrl DDPGLoss")
    assert float(row["value"]) > 0 and float(row["ratio"]) > 0
    assert "profile: torcs/cpu" in (out / "bench.md").read_text()

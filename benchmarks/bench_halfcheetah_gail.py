"""GAIL on MuJoCo HalfCheetah: hybrid-torchrl's MixedGAILLoss + PPO against `imitation` 1.0.1.

Stages (``halfcheetah/pipeline.py``): a torchrl DDPG expert on gymnasium ``HalfCheetah-v5``, its
rollouts recorded as an ExpertDataset (source ``rl_expert``), a weaker scripted controller's
rollouts (source ``human_proxy``: the expert deciding late, holding its actions, pushing weaker,
with noise), then GAIL for every alpha with the same environment-step budget, and imitation's
GAIL (``halfcheetah/imitation_gail.py``, run in ``.venv-imitation``, made by
``scripts/setup-imitation.sh``) on the same exported transitions and budget: on the rl_expert
data (the same data as alpha = 1, which is plain GAIL on the RL expert) and on the human_proxy data
(the same data as alpha = 0, plain GAIL on the proxy). All policies are evaluated in the same run
on ``HalfCheetah-v5`` (imitation's exported PPO actor included) on the same episode seeds, and
returns are expert-normalised: ``(R - R_random) / (R_expert - R_random)``.

Figures (``ratio = value / baseline_value``):

* ``normalised_return_alpha<a>``: higher is better. Baseline ``imitation_gail_<source>`` (the
  same demonstrations: ``human_proxy`` for alpha 0, ``rl_expert`` otherwise); without the
  imitation venv (quick mode only) the baseline is the ``human_proxy`` demonstrator itself.
  If the expert does not beat the random policy (tiny quick budgets), raw ``return_alpha<a>``
  figures replace them.
* ``gail_seconds_alpha<a>``: wall-clock seconds of the training, LOWER is better (ratio < 1:
  hybrid-torchrl is faster); ``gail_cpu_seconds_alpha<a>`` the same in CPU seconds of the
  training process (steadier on a shared machine); ``gail_env_steps_per_s_alpha<a>`` higher is
  better.
* ``normalised_return_human_proxy`` against ``rl_expert`` (1 by definition): how much weaker the
  proxy is.

``--quick`` runs every stage on tiny budgets in a temporary folder (imitation's too, when its
venv exists); the full mode keeps its stages in ``--work-dir`` (a finished expert and its
datasets are reused; GAIL runs go to a new dated folder each time).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from common import emit, figure, note, setup_threads
from halfcheetah.pipeline import (
    ENV_ID,
    Budget,
    HumanProxyPolicy,
    budget_dict,
    compare_replays,
    evaluate,
    expert_config,
    export_transitions,
    imitation_policy,
    make_env,
    normalised_return,
    parse_alphas,
    record_human_proxy,
    record_rl_expert,
    replay_check,
    run_gail,
    train_expert,
)

from hybrid_torchrl.algorithms.gail import load_gail
from hybrid_torchrl.data import ExpertDataset

BENCHMARK = "halfcheetah_gail"
ROOT = Path(__file__).resolve().parents[1]
IMITATION_SCRIPT = Path(__file__).resolve().parent / "halfcheetah" / "imitation_gail.py"
PUBLISHED = 0.963
"""imitation's published GAIL normalised score on seals/HalfCheetah-v1 (its benchmark table)."""
SOURCES = ("rl_expert", "human_proxy")
PARTNER = {0.0: "human_proxy", 1.0: "rl_expert"}
"""The imitation run on the same demonstrations as ours at that alpha."""
QUICK = {
    "expert_steps": 400,
    "expert_warmup": 300,
    "expert_hidden": [32, 32],
    "demo_episodes": 2,
    # two discriminator rounds: after one, every alpha's policy is still the same (the
    # discriminator that scored its batches had not been trained yet)
    "gail_steps": 384,
    "frames_per_batch": 64,
    "eval_episodes": 1,
    "episode_steps": 100,
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    defaults = Budget()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny budgets, temporary folder")
    parser.add_argument("--work-dir", type=Path, default=ROOT / "runs" / "halfcheetah-gail")
    parser.add_argument("--expert-steps", type=int, default=defaults.expert_steps)
    parser.add_argument("--expert-warmup", type=int, default=defaults.expert_warmup)
    parser.add_argument(
        "--expert-hidden", default=",".join(map(str, defaults.expert_hidden)), help="e.g. 128,128"
    )
    parser.add_argument("--demo-episodes", type=int, default=defaults.demo_episodes)
    parser.add_argument("--gail-steps", type=int, default=defaults.gail_steps)
    parser.add_argument("--frames-per-batch", type=int, default=defaults.frames_per_batch)
    parser.add_argument("--episodes", type=int, default=defaults.eval_episodes, help="eval")
    parser.add_argument("--episode-steps", type=int, default=defaults.episode_steps)
    parser.add_argument("--alphas", default="0,0.5,1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of every process")
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="GAIL trainings run at once (>1: each in its own process, ours beside imitation's "
        "on the same data, so both see the same load)",
    )
    parser.add_argument("--imitation-venv", type=Path, default=ROOT / ".venv-imitation")
    parser.add_argument(
        "--imitation-sources",
        default=",".join(SOURCES),
        help="demonstrations imitation trains on (rl_expert, human_proxy, or both)",
    )
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def budget_from_args(args: argparse.Namespace) -> Budget:
    """The budget the options ask for (``--quick`` replaces the budgets by tiny ones).

    Raises:
        ValueError: naming the bad option value.
    """
    values: dict[str, Any] = {
        "expert_steps": args.expert_steps,
        "expert_warmup": args.expert_warmup,
        "expert_hidden": _int_list(args.expert_hidden, "--expert-hidden"),
        "demo_episodes": args.demo_episodes,
        "gail_steps": args.gail_steps,
        "frames_per_batch": args.frames_per_batch,
        "eval_episodes": args.episodes,
        "episode_steps": args.episode_steps,
        "alphas": parse_alphas(args.alphas),
        "seed": args.seed,
    }
    if args.quick:
        values.update(QUICK)
    if args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    return Budget(**values)


def parse_sources(text: str) -> list[str]:
    """Demonstration sources for imitation, from ``"rl_expert,human_proxy"``.

    Raises:
        ValueError: for an unknown or repeated source.
    """
    sources = [part.strip() for part in text.split(",") if part.strip()]
    bad = [source for source in sources if source not in SOURCES]
    if not sources or bad or len(set(sources)) != len(sources):
        raise ValueError(
            f"--imitation-sources must list some of {list(SOURCES)} once each, got {text!r}"
        )
    return sources


def _int_list(text: str, option: str) -> list[int]:
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"{option} must be comma-separated ints, got {text!r}") from None


def imitation_python(venv: Path) -> Path | None:
    """The imitation venv's Python, or ``None`` when the venv is not set up."""
    python = venv / "bin" / "python"
    return python if python.is_file() else None


def _thread_env(threads: int) -> dict[str, str]:
    env = dict(os.environ)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[name] = str(threads)
    return env


def expert_stage(budget: Budget, work: Path) -> tuple[Any, float | None]:
    """Trains the expert (or reuses a finished one trained with the same config)."""
    folder = work / "expert"
    saved = folder / "config.json"
    wanted = asdict(expert_config(budget))
    if saved.is_file() and json.loads(saved.read_text()) != wanted:
        raise ValueError(
            f"{folder} holds an expert trained with another config ({saved}); pass another "
            "--work-dir (the existing expert is left untouched)"
        )
    started = time.perf_counter()
    actor = train_expert(budget, folder)
    return actor, time.perf_counter() - started


def dataset_stage(actor: Any, budget: Budget, work: Path) -> dict[str, ExpertDataset]:
    """Records (or reuses complete) rl_expert and human_proxy datasets and exports them."""
    datasets = {}
    for source, record in (("rl_expert", record_rl_expert), ("human_proxy", record_human_proxy)):
        path = work / "data" / source
        if (path / "meta.json").is_file():
            dataset = ExpertDataset.open(path)
            if dataset.num_episodes != budget.demo_episodes:
                raise ValueError(
                    f"{path} holds {dataset.num_episodes} episodes, this run wants "
                    f"{budget.demo_episodes}; pass another --work-dir (the data is left as is)"
                )
        else:
            dataset = record(actor, budget, path, policy_id=f"ddpg-{budget.expert_steps}")
        datasets[source] = dataset
        export_transitions(dataset, work / "export" / f"{source}.npz")
    return datasets


def _gail_worker(spec_file: Path) -> int:
    """Runs one hybrid-torchrl GAIL training described by ``spec_file`` (for ``--jobs > 1``)."""
    spec = json.loads(spec_file.read_text())
    torch.set_num_threads(spec["threads"])
    values = dict(spec["budget"])
    values.pop("gail_frames")
    budget = Budget(**values)
    datasets = {source: ExpertDataset.open(path) for source, path in spec["datasets"].items()}
    result = _train_ours(budget, spec["alpha"], Path(spec["out"]), datasets)
    Path(spec["result"]).write_text(json.dumps(result))
    return 0


def _train_ours(
    budget: Budget, alpha: float, out: Path, datasets: dict[str, ExpertDataset]
) -> dict[str, Any]:
    # The training loop's own wall and CPU time, as imitation's side times trainer.train alone
    # (building the SB3 PPO and trainer costs more CPU than a --quick training).
    timings: dict[str, float] = {}
    run_gail(
        budget,
        alpha,
        out,
        rl_expert=datasets["rl_expert"],
        human_proxy=datasets["human_proxy"],
        timings=timings,
    )
    return {
        "seconds": budget.gail_frames / timings["train/fps"],
        "cpu_seconds": timings["train/cpu_seconds"],
        "steps": budget.gail_frames,
        "sources": json.loads((out / "imitation.json").read_text())["sources"],
    }


def task_order(alphas: list[float], sources: list[str]) -> list[tuple[str, Any]]:
    """The GAIL trainings in the order they run: each pair on the same demonstrations first
    (ours at alpha 0 with imitation on ``human_proxy``, ours at alpha 1 with imitation on
    ``rl_expert``), then the runs without a partner.

    Returns:
        ``("ours", alpha)`` and ``("imitation", source)`` items.
    """
    pairs: list[tuple[str, Any]] = []
    alone: list[tuple[str, Any]] = []
    for alpha in alphas:
        source = PARTNER.get(alpha)
        if source in sources:
            pairs += [("ours", alpha), ("imitation", source)]
        else:
            alone.append(("ours", alpha))
    paired = {key for kind, key in pairs if kind == "imitation"}
    alone += [("imitation", source) for source in sources if source not in paired]
    return pairs + alone


def gail_stage(
    budget: Budget,
    work: Path,
    datasets: dict[str, ExpertDataset],
    *,
    python: Path | None,
    sources: list[str],
    threads: int,
    jobs: int,
) -> tuple[Path, dict[float, dict[str, Any]], dict[str, dict[str, Any]]]:
    """Runs every GAIL training; ours and imitation's on the same data are paired in the order.

    Returns:
        ``(folder of this run's trainings, ours by alpha, imitation's by source)``.
    """
    runs = work / "gail" / time.strftime("%Y%m%d-%H%M%S")
    runs.mkdir(parents=True)
    ours: dict[float, dict[str, Any]] = {}
    theirs: dict[str, dict[str, Any]] = {}
    tasks = task_order(budget.alphas, sources if python is not None else [])

    def command(kind: str, key: Any) -> tuple[list[str], Path]:
        if kind == "imitation":
            out = runs / f"imitation_{key}"
            return [
                str(python),
                str(IMITATION_SCRIPT),
                "--demos",
                str(work / "export" / f"{key}.npz"),
                "--out",
                str(out),
                "--steps",
                str(budget.gail_frames),
                "--frames-per-batch",
                str(budget.frames_per_batch),
                "--g-step",
                str(budget.g_step),
                "--episode-steps",
                str(budget.episode_steps),
                "--eval-episodes",
                str(budget.eval_episodes),
                "--seed",
                str(budget.seed),
                "--threads",
                str(threads),
            ], out / "result.json"
        out = runs / f"alpha_{key:g}"
        spec = {
            "budget": budget_dict(budget),
            "alpha": key,
            "out": str(out),
            "result": str(runs / f"alpha_{key:g}.json"),
            "threads": threads,
            "datasets": {source: str(data.path) for source, data in datasets.items()},
        }
        spec_file = runs / f"alpha_{key:g}.spec.json"
        spec_file.write_text(json.dumps(spec))
        return [sys.executable, str(Path(__file__).resolve()), "--worker", str(spec_file)], Path(
            spec["result"]
        )

    logs: dict[tuple[str, Any], Path] = {}

    def start(args: list[str], kind: str, key: Any) -> subprocess.Popen:
        # stderr to a file, not a pipe: a full pipe would stall a run while another is awaited.
        log = logs[(kind, key)] = runs / f"{kind}_{key}.log"
        with open(log, "w") as handle:
            return subprocess.Popen(
                args,
                stdout=subprocess.DEVNULL,
                stderr=handle,
                env=_thread_env(threads),
                cwd=Path(__file__).resolve().parent,
            )

    def collect(kind: str, key: Any, result_file: Path, process: subprocess.Popen) -> None:
        process.wait()
        if process.returncode != 0 or not result_file.is_file():
            tail = "\n".join(logs[(kind, key)].read_text().strip().splitlines()[-20:])
            raise RuntimeError(f"the {kind} GAIL run ({key}) failed:\n{tail}")
        result = json.loads(result_file.read_text())
        (ours if kind == "ours" else theirs)[key] = result
        note(f"{kind} GAIL ({key}) finished: {result['seconds']:.1f} s for {result['steps']} steps")

    if jobs == 1:
        for kind, key in tasks:
            if kind == "ours":
                ours[key] = _train_ours(budget, key, runs / f"alpha_{key:g}", datasets)
                note(f"ours GAIL (alpha {key:g}) finished: {ours[key]['seconds']:.1f} s")
            else:
                args, result_file = command(kind, key)
                collect(kind, key, result_file, start(args, kind, key))
        return runs, ours, theirs

    # In waves of `jobs` runs, each wave awaited whole: with the pairs first in the order, ours
    # and imitation's on the same data start together and share the machine's load throughout.
    for first in range(0, len(tasks), jobs):
        wave = []
        for kind, key in tasks[first : first + jobs]:
            args, result_file = command(kind, key)
            wave.append((kind, key, result_file, start(args, kind, key)))
        for kind, key, result_file, process in wave:
            collect(kind, key, result_file, process)
    return runs, ours, theirs


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker is not None:
        return _gail_worker(args.worker)
    budget = budget_from_args(args)
    sources = parse_sources(args.imitation_sources)
    if args.quick:
        # One imitation process (its imports alone take seconds) keeps --quick short.
        sources = sources[:1]
    threads = setup_threads(args.threads)
    python = imitation_python(args.imitation_venv)
    if python is None and not args.quick:
        raise FileNotFoundError(
            f"the imitation venv is missing ({args.imitation_venv}/bin/python): run "
            "scripts/setup-imitation.sh first (it installs imitation 1.0.1 into .venv-imitation)"
        )
    temporary = tempfile.mkdtemp(prefix="halfcheetah-gail-") if args.quick else None
    work = Path(temporary) if temporary else args.work_dir
    work.mkdir(parents=True, exist_ok=True)
    try:
        return _run(args, budget, sources, threads, python, work)
    finally:
        if temporary:
            shutil.rmtree(temporary, ignore_errors=True)


def _run(
    args: argparse.Namespace,
    budget: Budget,
    sources: list[str],
    threads: int,
    python: Path | None,
    work: Path,
) -> int:
    note(
        f"budget: {json.dumps(budget_dict(budget))}; env {ENV_ID}; jobs {args.jobs}; "
        f"work dir {work}{' (quick, temporary)' if args.quick else ''}"
    )
    if python is None:
        note(
            f"the imitation venv is not set up ({args.imitation_venv}): only hybrid-torchrl's "
            "side runs; scripts/setup-imitation.sh sets it up"
        )
    actor, expert_seconds = expert_stage(budget, work)
    note(f"expert (torchrl DDPG, {budget.expert_steps} steps) stage: {expert_seconds:.1f} s")
    datasets = dataset_stage(actor, budget, work)
    for source, data in datasets.items():
        note(
            f"{source} dataset: {len(data)} transitions, {data.num_episodes} episodes, "
            f"mean return {statistics.fmean(data.episode_returns):.1f} (source label "
            f"{data.source!r})"
        )
    # v5 (ours) and v4 (imitation's) from the same rebuilt state, with the same actions.
    steps = min(50, budget.episode_steps)
    demos, replays = work / "export" / "rl_expert.npz", work / "export"
    ours_check = replay_check(demos, steps, replays / "replay_v5.npz")
    note(f"replay of the rl_expert actions on {ENV_ID} against the recording: {ours_check}")
    if python is not None:
        check = subprocess.run(
            [
                str(python),
                str(IMITATION_SCRIPT),
                "--demos",
                str(demos),
                "--replay-check",
                str(steps),
                "--replay-out",
                str(replays / "replay_v4.npz"),
            ],
            capture_output=True,
            text=True,
            check=True,
            env=_thread_env(threads),
        )
        note(f"the same on HalfCheetah-v4 (gymnasium 0.29, mujoco 2.3.7): {check.stdout.strip()}")
        v5, v4 = replays / "replay_v5.npz", replays / "replay_v4.npz"
        note(
            f"HalfCheetah-v5 against HalfCheetah-v4, same start and actions: "
            f"{compare_replays(v5, v4, 5)}; {compare_replays(v5, v4)} (the same model and "
            "equations: differences at rounding level that the chaotic gait amplifies; the drift "
            "from the recording is the float32 rounding of the rebuilt start state)"
        )

    latest, ours, theirs = gail_stage(
        budget, work, datasets, python=python, sources=sources, threads=threads, jobs=args.jobs
    )
    for alpha, result in ours.items():
        note(f"alpha {alpha:g} trained on sources {result['sources']}")

    # evaluation, all on HalfCheetah-v5 with the same episode seeds
    seed = budget.seed + 10_000
    env = make_env(1, 0, episode_steps=budget.episode_steps)
    returns: dict[str, list[float]] = {
        "random": evaluate(None, budget, seed=seed),
        "rl_expert": evaluate(actor, budget, seed=seed),
        "human_proxy": evaluate(HumanProxyPolicy(actor, seed=seed), budget, seed=seed),
    }
    for alpha in ours:
        policy = load_gail(env, latest / f"alpha_{alpha:g}")
        returns[f"alpha{alpha:g}"] = evaluate(policy, budget, seed=seed)
    for source in theirs:
        policy = imitation_policy(latest / f"imitation_{source}" / "policy.npz")
        returns[f"imitation_{source}"] = evaluate(policy, budget, seed=seed)
    env.close()
    means = {name: statistics.fmean(values) for name, values in returns.items()}
    for name, values in returns.items():
        note(f"return of {name} over {len(values)} episodes: mean {means[name]:.1f}, {values}")
    for source, result in theirs.items():
        note(
            f"imitation_{source} on its own HalfCheetah-v4: returns {result['v4_returns']}; "
            f"versions {result['versions']}"
        )
    note(
        f"imitation's published GAIL score on seals/HalfCheetah-v1 is {PUBLISHED} (its own "
        "tuned hyperparameters, a far larger budget and an SB3 expert); figures here are at the "
        "budget above"
    )

    figures = []
    scaled = means["rl_expert"] > means["random"]
    if scaled:

        def score(name: str) -> float:
            return normalised_return(means[name], means["random"], means["rl_expert"])

        prefix = "normalised_return"
    else:
        note(
            f"the expert ({means['rl_expert']:.1f}) does not beat the random policy "
            f"({means['random']:.1f}) at this budget: raw returns are reported instead"
        )

        def score(name: str) -> float:
            return means[name]

        prefix = "return"
    for alpha, result in ours.items():
        source = "human_proxy" if alpha == 0 else "rl_expert"
        if source in theirs:
            base, base_run = f"imitation_gail_{source}", theirs[source]
            figures.append(
                figure(
                    BENCHMARK,
                    f"{prefix}_alpha{alpha:g}",
                    score(f"alpha{alpha:g}"),
                    base,
                    score(f"imitation_{source}"),
                )
            )
            if "cpu_seconds" in base_run:
                ours_ms = 1000 * result["cpu_seconds"] / result["steps"]
                theirs_ms = 1000 * base_run["cpu_seconds"] / base_run["steps"]
                note(
                    f"alpha {alpha:g} against {base}: {ours_ms:.3f} ms of CPU per env step, "
                    f"imitation {theirs_ms:.3f} (ratio {ours_ms / theirs_ms:.3f}, lower is better)"
                )
            for metric, key in (("gail_seconds", "seconds"), ("gail_cpu_seconds", "cpu_seconds")):
                if key in base_run:
                    figures.append(
                        figure(
                            BENCHMARK,
                            f"{metric}_alpha{alpha:g}",
                            result[key],
                            f"{base}_{key}",
                            base_run[key],
                        )
                    )
            figures.append(
                figure(
                    BENCHMARK,
                    f"gail_env_steps_per_s_alpha{alpha:g}",
                    result["steps"] / result["seconds"],
                    base,
                    base_run["steps"] / base_run["seconds"],
                )
            )
        else:
            figures.append(
                figure(
                    BENCHMARK,
                    f"{prefix}_alpha{alpha:g}",
                    score(f"alpha{alpha:g}"),
                    "human_proxy",
                    score("human_proxy"),
                )
            )
            if python is None and PARTNER.get(alpha) in sources:
                # The CPU-time ratio against imitation is the benchmark's headline: its row stays
                # in the table, with no baseline, saying why.
                missing = f"imitation_gail_{PARTNER[alpha]}_cpu_seconds (imitation venv missing)"
                note(
                    f"gail_cpu_seconds_alpha{alpha:g}: NO RATIO against imitation, whose venv "
                    f"{args.imitation_venv} is missing; scripts/setup-imitation.sh sets it up"
                )
                figures.append(
                    {
                        **figure(
                            BENCHMARK,
                            f"gail_cpu_seconds_alpha{alpha:g}",
                            result["cpu_seconds"],
                            missing,
                            1.0,
                        ),
                        "baseline_value": None,
                        "ratio": None,
                    }
                )
    figures.append(
        figure(
            BENCHMARK,
            f"{prefix}_human_proxy",
            score("human_proxy"),
            "rl_expert",
            score("rl_expert"),
        )
    )
    note(f"torch threads per process: {threads}; load average at the end: {_load()}")
    emit(figures)
    return 0


def _load() -> str:
    try:
        return " ".join(f"{value:.2f}" for value in os.getloadavg())
    except OSError:
        return "unknown"


if __name__ == "__main__":
    sys.exit(main())

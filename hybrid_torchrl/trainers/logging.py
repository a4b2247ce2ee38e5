"""One entry point to torchrl's loggers: CSV, TensorBoard and Weights & Biases.

:func:`make_logger` builds a :mod:`torchrl.record.loggers` logger that can be handed to a
:class:`~torchrl.trainers.Trainer` (``Trainer(logger=...)``) or to the project's hooks, and
:func:`run_dir` tells where a logger keeps its files on disk::

    logger = make_logger("csv", exp_name="apple-distill", log_dir="runs")
    logger.log_scalar("train/score/mean", 12.0, step=1000)
    run_dir(logger)  # runs/apple-distill; the value is in scalars/train/score/mean.csv
"""

from __future__ import annotations

import netrc
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger, WandbLogger

__all__ = ["BACKENDS", "make_logger", "run_dir", "wandb_credentials_configured"]

BACKENDS = ("csv", "tensorboard", "wandb")

_DEFAULT_WANDB_HOST = "api.wandb.ai"


def wandb_credentials_configured(environ: Mapping[str, str] | None = None) -> bool:
    """Tells whether the user has given W&B an API key.

    A key counts as configured when ``WANDB_API_KEY`` is set and non-empty, or when the netrc file
    (``$NETRC`` or ``~/.netrc``, where ``wandb login`` writes) has an entry for the W&B host
    (``api.wandb.ai``, or the host of ``WANDB_BASE_URL``). An unreadable netrc counts as no key.

    Args:
        environ: environment to read; defaults to ``os.environ``.

    Returns:
        ``True`` if a run could authenticate without asking for a key.
    """
    env = os.environ if environ is None else environ
    if env.get("WANDB_API_KEY"):
        return True
    base_url = env.get("WANDB_BASE_URL")
    host = (urlparse(base_url).hostname if base_url else None) or _DEFAULT_WANDB_HOST
    netrc_path = env.get("NETRC") or str(Path(env.get("HOME", str(Path.home()))) / ".netrc")
    if not Path(netrc_path).is_file():
        return False
    try:
        return netrc.netrc(netrc_path).authenticators(host) is not None
    except (netrc.NetrcParseError, OSError):
        return False


def _flat_hparams(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    # TensorBoard's hparams plugin takes flat scalar/str values only.
    flat: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flat_hparams(value, prefix=f"{name}."))
        elif isinstance(value, bool | int | float | str):
            flat[name] = value
        else:
            flat[name] = str(value)
    return flat


def make_logger(
    backend: str = "csv",
    *,
    exp_name: str,
    log_dir: str | os.PathLike[str],
    project: str = "hybrid-torchrl",
    config: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> Logger:
    """Builds a torchrl logger and prints where its files go.

    Backends:

    * ``"csv"``: :class:`~torchrl.record.loggers.CSVLogger`; one CSV per metric in
      ``<log_dir>/<exp_name>/scalars/<metric name>.csv`` (rows ``step,value``; a ``/`` in a name
      makes sub-folders). ``config`` goes to ``texts/hparams0.txt``.
    * ``"tensorboard"``: :class:`~torchrl.record.loggers.TensorboardLogger`; event files in
      ``<log_dir>/<exp_name>`` (``tensorboard --logdir <log_dir>``). ``config`` is logged as
      hparams, nested keys joined with dots.
    * ``"wandb"``: :class:`~torchrl.record.loggers.WandbLogger` with ``project`` and
      ``config`` passed to ``wandb.init``; the run folder is under ``<log_dir>/wandb``.
      **The run is offline unless the user has set W&B up**: it goes online only if an API key is
      configured (``WANDB_API_KEY`` set, or a netrc entry for ``api.wandb.ai`` as written by
      ``wandb login``), and an explicit ``WANDB_MODE`` in the environment (``online``,
      ``offline``, ``disabled``) or a ``mode=`` keyword is always obeyed. Nothing is sent over the
      network by an offline run; upload it later with ``wandb sync <run folder>``, the folder
      printed here and returned by :func:`run_dir` (``<log_dir>/wandb/offline-run-...``). Call
      ``logger.shutdown()`` (``wandb.finish()``) when done so the run file is complete.

    ``project`` is used by W&B only; the file backends keep runs apart by ``exp_name``.

    Args:
        backend: one of ``"csv"``, ``"tensorboard"``, ``"wandb"``.
        exp_name: experiment (run) name.
        log_dir: folder for the logs; created if missing.
        project: W&B project.
        config: run configuration (hyper-parameters) to record with the run.
        **kwargs: passed on to the torchrl logger's constructor (for W&B, also to ``wandb.init``).

    Returns:
        The torchrl logger. Its local folder is :func:`run_dir` of it.

    Raises:
        ValueError: ``backend`` is not one of :data:`BACKENDS`, or ``exp_name``/``log_dir`` is
            empty.

    Examples:
        >>> import tempfile
        >>> folder = tempfile.TemporaryDirectory()
        >>> logger = make_logger("csv", exp_name="dqn", log_dir=folder.name)
        >>> logger.log_scalar("train/score/mean", 3.0, step=0)
        >>> close_logger(logger)
        >>> (run_dir(logger) / "scalars" / "train" / "score" / "mean.csv").read_text().split()
        ['0,3.0']
        >>> folder.cleanup()
    """
    if backend not in BACKENDS:
        raise ValueError(f"Unknown logger backend {backend!r}; expected one of {list(BACKENDS)}.")
    if not isinstance(exp_name, str) or not exp_name:
        raise ValueError(f"exp_name must be a non-empty string, got {exp_name!r}.")
    if log_dir is None or not os.fspath(log_dir):
        raise ValueError(f"log_dir must be a folder path, got {log_dir!r}.")
    if config is not None and not isinstance(config, Mapping):
        raise ValueError(f"config must be a mapping or None, got {type(config).__name__}.")
    log_path = Path(log_dir).expanduser()
    log_path.mkdir(parents=True, exist_ok=True)

    logger: Logger
    if backend == "csv":
        logger = CSVLogger(exp_name=exp_name, log_dir=str(log_path), **kwargs)
        if config:
            logger.log_hparams(dict(config))
        print(f"hybrid-torchrl: CSV logs in {run_dir(logger)}", file=sys.stderr)
    elif backend == "tensorboard":
        logger = TensorboardLogger(exp_name=exp_name, log_dir=str(log_path), **kwargs)
        if config:
            logger.log_hparams(_flat_hparams(config))
        print(f"hybrid-torchrl: TensorBoard logs in {run_dir(logger)}", file=sys.stderr)
    else:
        mode = _wandb_mode(kwargs)
        if mode is not None:
            # Given to wandb.init rather than as WandbLogger(offline=True), which would set
            # WANDB_MODE for the rest of the process; and read from the environment here because
            # wandb reads WANDB_MODE only once per process, at its first run.
            kwargs["mode"] = mode
        if config is not None:
            kwargs["config"] = dict(config)
        logger = WandbLogger(exp_name=exp_name, save_dir=str(log_path), project=project, **kwargs)
        folder = run_dir(logger)
        run_mode = getattr(logger.experiment.settings, "mode", "unknown")
        message = f"hybrid-torchrl: W&B run ({run_mode}) in {folder}"
        if run_mode in ("offline", "dryrun"):
            message += f"; upload it later with: wandb sync {folder}"
        print(message, file=sys.stderr)
    return logger


def _wandb_mode(kwargs: Mapping[str, Any]) -> str | None:
    """The ``mode`` make_logger passes to ``wandb.init``; ``None`` leaves it to wandb."""
    if "mode" in kwargs or kwargs.get("offline"):
        return None
    explicit = os.environ.get("WANDB_MODE")
    if explicit:
        return explicit
    return None if wandb_credentials_configured() else "offline"


def run_dir(logger: Logger) -> Path | None:
    """Returns the local folder where ``logger`` writes.

    For CSV and TensorBoard it is ``<log_dir>/<exp_name>``; for W&B it is the run's sync folder
    (``<log_dir>/wandb/offline-run-<time>-<id>`` offline, ``run-...`` online), the argument of
    ``wandb sync``. A disabled W&B run has no folder (``None``).

    Args:
        logger: a logger built by :func:`make_logger` or directly with torchrl.

    Returns:
        The folder, or ``None`` when the run keeps nothing on disk.
    """
    if isinstance(logger, CSVLogger):
        return Path(logger.experiment.log_dir)
    if isinstance(logger, TensorboardLogger):
        return Path(logger.experiment.log_dir)
    if isinstance(logger, WandbLogger):
        settings = logger.experiment.settings
        if getattr(settings, "mode", None) == "disabled":
            return None
        sync_dir = getattr(settings, "sync_dir", None)
        return Path(sync_dir) if sync_dir else None
    raise ValueError(
        f"run_dir knows CSVLogger, TensorboardLogger and WandbLogger, got {type(logger).__name__}."
    )


def close_logger(logger: Logger | None) -> None:
    """Finishes ``logger``'s run: W&B's ``finish`` (its run file is complete only then), the
    file writers' ``shutdown`` where the logger has one; nothing for ``None``."""
    if logger is None:
        return
    close = getattr(logger, "shutdown", None) or getattr(
        getattr(logger, "experiment", None), "finish", None
    )
    if callable(close):
        close()

"""Trainer hooks, loggers and the reference trainers."""

from __future__ import annotations

from hybrid_torchrl.trainers.hooks import DiscriminatorAccuracyHook, ScoreHook
from hybrid_torchrl.trainers.logging import (
    BACKENDS,
    make_logger,
    run_dir,
    wandb_credentials_configured,
)

__all__ = [
    "BACKENDS",
    "DiscriminatorAccuracyHook",
    "ScoreHook",
    "make_logger",
    "run_dir",
    "wandb_credentials_configured",
]

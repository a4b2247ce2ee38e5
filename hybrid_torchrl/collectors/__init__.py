"""Collector factories next to ``torchrl.collectors`` (single process, multiprocess and Ray) and
what a trainer does to each collected batch."""

from __future__ import annotations

from hybrid_torchrl.collectors.factory import (
    BACKENDS,
    CollectorConfig,
    make_collector,
    resolve_device,
)
from hybrid_torchrl.collectors.postprocs import EpisodeRewardSum

__all__ = ["BACKENDS", "CollectorConfig", "EpisodeRewardSum", "make_collector", "resolve_device"]

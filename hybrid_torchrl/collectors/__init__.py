"""Collector factories next to ``torchrl.collectors``: single process, multiprocess and Ray."""

from __future__ import annotations

from hybrid_torchrl.collectors.factory import (
    BACKENDS,
    CollectorConfig,
    make_collector,
    resolve_device,
)

__all__ = ["BACKENDS", "CollectorConfig", "make_collector", "resolve_device"]

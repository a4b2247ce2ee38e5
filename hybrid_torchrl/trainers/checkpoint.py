"""Atomic checkpoints that load without unpickling arbitrary objects."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Writes ``state`` (tensors, state dicts, numbers, strings) to ``path`` atomically.

    The previous checkpoint stays intact until the new one is fully on disk, so a process
    killed while saving never loses the last good checkpoint.

    Examples:
        >>> import tempfile, torch
        >>> folder = tempfile.TemporaryDirectory()
        >>> path = f"{folder.name}/checkpoint.pt"
        >>> save_checkpoint(path, {"frames": 1000, "model": torch.nn.Linear(2, 1).state_dict()})
        >>> load_checkpoint(path)["frames"]
        1000
        >>> load_checkpoint(f"{folder.name}/missing.pt") is None
        True
        >>> folder.cleanup()
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as file:
        torch.save(state, file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict[str, Any] | None:
    """The checkpoint at ``path``, or ``None`` if there is none. Never unpickles objects."""
    path = Path(path)
    if not path.exists():
        return None
    return torch.load(path, map_location="cpu", weights_only=True)

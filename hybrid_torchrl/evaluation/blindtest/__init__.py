"""The paper's double-blind sensitivity test: clips, a local web page, SQLite answers, a tally.

See :mod:`hybrid_torchrl.evaluation.blindtest.cli` for the ``hybrid-torchrl blindtest`` steps.
"""

from __future__ import annotations

from hybrid_torchrl.evaluation.blindtest.render import (
    get_renderer,
    register_renderer,
    registered_renderers,
    to_rgb_frames,
)

__all__ = ["get_renderer", "register_renderer", "registered_renderers", "to_rgb_frames"]

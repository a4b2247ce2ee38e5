"""Expert datasets: recorded episodes as memory-mapped TensorDicts, an append-only episode
index and a JSON ``meta.json``.

``ExpertDataset.writer(path, source=..., env_id=...)`` appends finished episodes durably,
``ExpertDataset.open(path)`` checks and maps them read-only, ``EpisodeRecorder`` cuts torchrl
collector batches into episodes, ``IndexSampler`` restricts a replay buffer to a split and
``FrameStackTransform`` rebuilds frame stacks stored one frame at a time, ``upgrade`` converts
schema 1 folders, and ``export_minari``/``import_minari`` exchange datasets with Minari;
``PatchedMinariExperienceReplay`` is torchrl's ``MinariExperienceReplay`` with the values of the
converted episodes kept (torchrl 0.15.0 returns zeros, see ``hybrid_torchrl.data.minari_replay``).
"""

from __future__ import annotations

from hybrid_torchrl.data.dataset import DatasetView, ExpertDataset
from hybrid_torchrl.data.frames import FrameStackTransform
from hybrid_torchrl.data.meta import SCHEMA_VERSION, SOURCES, DatasetError, DatasetNotFoundError
from hybrid_torchrl.data.minari_format import export_minari, import_minari
from hybrid_torchrl.data.minari_replay import PatchedMinariExperienceReplay
from hybrid_torchrl.data.recording import EpisodeRecorder, record_episodes, split_episodes
from hybrid_torchrl.data.sampler import IndexSampler, IndexSamplerWithoutReplacement
from hybrid_torchrl.data.upgrade import upgrade
from hybrid_torchrl.data.writer import REQUIRED_KEYS, ROLLOUT_KEYS, DatasetWriter

__all__ = [
    "REQUIRED_KEYS",
    "ROLLOUT_KEYS",
    "SCHEMA_VERSION",
    "SOURCES",
    "DatasetError",
    "DatasetNotFoundError",
    "DatasetView",
    "DatasetWriter",
    "EpisodeRecorder",
    "FrameStackTransform",
    "ExpertDataset",
    "IndexSampler",
    "IndexSamplerWithoutReplacement",
    "PatchedMinariExperienceReplay",
    "export_minari",
    "import_minari",
    "record_episodes",
    "split_episodes",
    "upgrade",
]

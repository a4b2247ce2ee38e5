"""Minari interop: exporting an expert dataset as a Minari dataset, and importing one.

`Minari <https://minari.farama.org>`_ is the offline-RL dataset format that torchrl reads with
:class:`~torchrl.data.datasets.MinariExperienceReplay`. A Minari episode of ``T`` steps holds
``T + 1`` observations, ``T`` actions, rewards, terminations and truncations, and ``infos``.

Export (:func:`export_minari`) maps an :class:`~hybrid_torchrl.data.ExpertDataset` this way:

- ``observations``: ``"observation"`` of each step, then the episode's last
  ``("next", "observation")`` (the dataset's next observations must chain: a step's next
  observation is the following step's observation);
- ``actions``: ``"action"``; an integer action without per-step shape becomes ``Discrete(n)``
  with ``n`` one more than the largest action recorded;
- ``rewards``, ``terminations``, ``truncations``: ``("next", "reward" | "terminated" |
  "truncated")``, one value per step;
- ``infos``: every other leaf, ``T`` rows each, named by its dotted key (``"state"``,
  ``"next.state"``, ``"teacher_action_value"``); ``("next", "done")`` is left out when it is
  ``terminated | truncated``;
- the dataset's own facts (source, env, policy, ``user_metadata``, dtypes and shapes) in the
  Minari metadata field ``"hybrid_torchrl"``, so that :func:`import_minari` rebuilds the same
  tensors.

Frames are stored raw (``jpeg_encoding=False``): Minari's default JPEG encoding of image spaces
is lossy. Minari has no frame de-duplication, so a frame-stacked dataset is stored with whole
stacks there.

Import (:func:`import_minari`) writes a new dataset whose ``source`` the caller must give: a
Minari dataset does not say who played, and nothing is guessed ``human``. A dataset exported from
here keeps its recorded source, and importing it under another source is refused.

torchrl 0.15.0's ``MinariExperienceReplay`` reads an export (offline, with
``load_from_local_minari=True``) but returns zeros for every value, for any Minari dataset:
:class:`~hybrid_torchrl.data.minari_replay.PatchedMinariExperienceReplay` is the same class with
that bug fixed.

``minari`` is an optional dependency (``pip install 'hybrid-torchrl[minari]'``), imported when
one of these functions runs.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from hybrid_torchrl.data.dataset import ExpertDataset
from hybrid_torchrl.data.meta import (
    FORMAT_NAME,
    SCHEMA_VERSION,
    check_source,
    dtype_from_name,
    dtype_name,
    key_name,
)
from hybrid_torchrl.data.writer import DatasetWriter

METADATA_FIELD = "hybrid_torchrl"
"""The Minari metadata field holding the exported dataset's facts."""

_SIGNALS = {
    "rewards": ("next", "reward"),
    "terminations": ("next", "terminated"),
    "truncations": ("next", "truncated"),
}
_EXPORT_CHUNK_BYTES = 256 << 20
_IMPORT_CHUNK_EPISODES = 64


def _minari() -> Any:
    # Lazy: minari (and h5py) is an optional extra that only these functions need.
    try:
        import minari
    except ImportError as error:  # pragma: no cover - the dev extra installs it
        raise ImportError(
            "Minari interop needs the minari extra: pip install 'hybrid-torchrl[minari]'"
        ) from error
    return minari


@contextlib.contextmanager
def _datasets_root(root: str | os.PathLike[str] | None) -> Iterator[Path]:
    """Points Minari at ``root`` (default: its own, ``MINARI_DATASETS_PATH`` or
    ``~/.minari/datasets``) for the duration of the block."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    if root is not None:
        Path(root).mkdir(parents=True, exist_ok=True)
        os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield Path(os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")).expanduser()
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _space(dtype: torch.dtype, shape: tuple[int, ...], what: str, data: torch.Tensor | None) -> Any:
    spaces = gymnasium.spaces
    numpy_dtype = torch.empty((), dtype=dtype).numpy().dtype
    if dtype == torch.bool:
        raise ValueError(f"{what} of dtype bool cannot be a Minari Box space")
    if not dtype.is_floating_point and shape == () and data is not None:
        if data.numel() and int(data.min()) < 0:
            raise ValueError(f"{what} holds negative integers: not a Discrete space")
        return spaces.Discrete(int(data.max()) + 1 if data.numel() else 1)
    if dtype.is_floating_point:
        low, high = -np.inf, np.inf
    else:
        info = np.iinfo(numpy_dtype)
        low, high = info.min, info.max
    return spaces.Box(low=low, high=high, shape=shape, dtype=numpy_dtype)


def export_minari(
    dataset: ExpertDataset | str | os.PathLike[str],
    name: str,
    *,
    root: str | os.PathLike[str] | None = None,
    description: str | None = None,
) -> Path:
    """Writes ``dataset`` as the Minari dataset ``name`` into a local Minari root.

    Args:
        dataset: an opened dataset or its folder.
        name: the Minari dataset id, ``(namespace/)name-v<version>``, e.g. ``"hybrid/gopher-v0"``.
        root: the Minari datasets root (default: ``MINARI_DATASETS_PATH`` or
            ``~/.minari/datasets``). Nothing is fetched over the network.
        description: Minari's ``description`` field.

    Returns:
        The folder of the new Minari dataset.

    Raises:
        ValueError: ``name`` is malformed or taken, or the dataset cannot be expressed in Minari
            (no observations, next observations that do not chain, a reward of several values).
            A failed export leaves nothing behind.
    """
    minari = _minari()
    if not isinstance(dataset, ExpertDataset):
        dataset = ExpertDataset.open(dataset)
    from minari.data_collector import EpisodeBuffer  # lazy with minari, see _minari

    minari.dataset.minari_dataset.parse_dataset_id(name)
    specs = dataset.specs
    for needed in ("observation", "next.observation", "action", "next.reward"):
        if needed not in specs:
            raise ValueError(f"dataset {str(dataset.path)!r} has no {needed}: Minari needs it")
    for field, key in _SIGNALS.items():
        dtype, shape = specs[key_name(key)]
        if int(np.prod(shape)) != 1:
            raise ValueError(
                f"{key_name(key)} has step shape {list(shape)}: Minari {field} hold one value per step"
            )
    leaves = [tuple(name.split(".")) for name in specs]
    mapped = {("observation",), ("next", "observation"), ("action",), *_SIGNALS.values()}
    done_in_infos = False
    for start, end in dataset.episodes:
        rows = dataset.storage_td[start:end]
        done = rows.get(("next", "done")).reshape(end - start)
        either = rows.get(("next", "terminated")).reshape(-1) | rows.get(
            ("next", "truncated")
        ).reshape(-1)
        if not torch.equal(done.bool(), either.bool()) or specs["next.done"][0] != torch.bool:
            done_in_infos = True
            break
    if not done_in_infos:
        mapped.add(("next", "done"))
    info_keys = [key for key in leaves if key not in mapped]
    action = dataset.storage_td.get("action")
    observation_space = _space(*specs["observation"], "observation", None)
    action_space = _space(*specs["action"], "action", action.as_subclass(torch.Tensor))
    facts = {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "source": dataset.source,
        "env_id": dataset.env_id,
        "env_version": dataset.env_version,
        "policy_id": dataset.policy_id,
        "user_metadata": dataset.user_metadata,
        "frame_keys": [list(key) for key in dataset.frames],
        "leaves": [
            {
                "key": list(key),
                "dtype": dtype_name(specs[key_name(key)][0]),
                "shape": list(specs[key_name(key)][1]),
            }
            for key in leaves
        ],
        "infos": [key_name(key) for key in info_keys],
    }

    def buffers(first: int, last: int) -> list[Any]:
        out = []
        for number in range(first, last):
            episode = dataset.episode(number)
            length = episode.batch_size[0]
            observation, following = (
                episode.get("observation"),
                episode.get(("next", "observation")),
            )
            if not torch.equal(observation[1:], following[:-1]):
                raise ValueError(
                    f"episode {number} of {str(dataset.path)!r}: a next observation differs from "
                    "the following step's observation, which Minari's T + 1 observations cannot hold"
                )
            out.append(
                EpisodeBuffer(
                    id=number,
                    observations=_numpy(torch.cat([observation, following[-1:]], 0)),
                    actions=_numpy(episode.get("action")),
                    rewards=_numpy(episode.get(("next", "reward")).reshape(length)),
                    terminations=_numpy(episode.get(("next", "terminated")).reshape(length).bool()),
                    truncations=_numpy(episode.get(("next", "truncated")).reshape(length).bool()),
                    infos={key_name(key): _numpy(episode.get(key)) for key in info_keys},
                )
            )
        return out

    row_bytes = max(1, sum(int(np.prod(shape)) * dtype.itemsize for dtype, shape in specs.values()))
    per_chunk = max(
        1, _EXPORT_CHUNK_BYTES // max(1, row_bytes * max(dataset.episode_lengths, default=1))
    )
    with _datasets_root(root):
        folder = Path(minari.storage.get_dataset_path(name))
        if folder.exists():
            raise ValueError(f"a Minari dataset {name!r} already exists at {str(folder)!r}")
        try:
            with warnings.catch_warnings():
                # Minari warns about every optional field left empty (author, permalink, ...).
                warnings.simplefilter("ignore", UserWarning)
                exported = minari.create_dataset_from_buffers(
                    name,
                    buffers(0, min(per_chunk, dataset.num_episodes)),
                    observation_space=observation_space,
                    action_space=action_space,
                    algorithm_name=dataset.policy_id or dataset.source,
                    description=description
                    or f"hybrid-torchrl {dataset.source} dataset of {dataset.env_id}",
                    jpeg_encoding=False,
                )
                for first in range(per_chunk, dataset.num_episodes, per_chunk):
                    exported.storage.update_episodes(
                        buffers(first, min(first + per_chunk, dataset.num_episodes))
                    )
                exported.storage.update_metadata({METADATA_FIELD: facts})
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
    return folder


def import_minari(
    name: str,
    path: str | os.PathLike[str],
    *,
    source: str,
    root: str | os.PathLike[str] | None = None,
    env_id: str | None = None,
    policy_id: str | None = None,
) -> ExpertDataset:
    """Reads the local Minari dataset ``name`` into a new expert dataset at ``path``.

    Args:
        name: the Minari dataset id.
        path: the new dataset folder (must not hold a dataset).
        source: who acted (one of :data:`~hybrid_torchrl.data.SOURCES`): required, never
            guessed. For a dataset exported by :func:`export_minari` it must be the recorded one.
        root: the Minari datasets root (default: ``MINARI_DATASETS_PATH`` or
            ``~/.minari/datasets``). Nothing is fetched over the network.
        env_id: the environment id; default: the recorded one, else Minari's env spec.
        policy_id: who or what acted; default: the recorded one.

    Returns:
        The new dataset, opened.

    Raises:
        ValueError: bad ``source``, a source that contradicts the recorded one, no env id, a
            folder that already holds a dataset, or a Minari dataset this cannot express.
    """
    check_source(source)
    minari = _minari()
    if (Path(path) / "meta.json").exists():
        raise ValueError(f"{str(path)!r} already holds a dataset: import into a new folder")
    with _datasets_root(root):
        loaded = minari.load_dataset(name)
        facts = loaded.storage.metadata.get(METADATA_FIELD)
        if facts is not None and facts.get("source") != source:
            raise ValueError(
                f"Minari dataset {name!r} was exported with source {facts.get('source')!r}; "
                f"refusing to import it as {source!r}"
            )
        if env_id is None:
            env_id = (facts or {}).get("env_id")
        if env_id is None and loaded.spec.env_spec is not None:
            env_id = loaded.spec.env_spec.id
        if not env_id:
            raise ValueError(f"Minari dataset {name!r} names no environment: pass env_id")
        metadata = dict((facts or {}).get("user_metadata", {}))
        if facts is None:
            metadata["imported_from_minari"] = name
        with DatasetWriter(
            path,
            source=source,
            env_id=env_id,
            env_version=(facts or {}).get("env_version"),
            policy_id=policy_id if policy_id is not None else (facts or {}).get("policy_id"),
            metadata=metadata,
            frame_keys=None if facts is None else [tuple(k) for k in facts["frame_keys"]],
        ) as writer:
            chunk = []
            for episode in loaded.iterate_episodes():
                chunk.append(_episode(episode, facts))
                if len(chunk) == _IMPORT_CHUNK_EPISODES:
                    writer.add_episodes(chunk)
                    chunk = []
            writer.add_episodes(chunk)
    return ExpertDataset.open(path)


def _episode(episode: Any, facts: dict[str, Any] | None) -> TensorDictBase:
    """Returns one Minari episode as an episode TensorDict."""
    observations = episode.observations
    if not isinstance(observations, np.ndarray):
        raise ValueError("only Minari datasets with Box (array) observations can be imported")
    length = len(episode.rewards)
    data: dict[tuple[str, ...], torch.Tensor] = {
        ("observation",): torch.from_numpy(np.ascontiguousarray(observations[:-1])),
        ("next", "observation"): torch.from_numpy(np.ascontiguousarray(observations[1:])),
        ("action",): torch.from_numpy(np.ascontiguousarray(episode.actions)),
    }
    for field, key in _SIGNALS.items():
        data[key] = torch.from_numpy(np.ascontiguousarray(getattr(episode, field))).reshape(
            length, 1
        )
    infos = episode.infos or {}
    if facts is None:
        data[("next", "terminated")] = data[("next", "terminated")].bool()
        data[("next", "truncated")] = data[("next", "truncated")].bool()
        for info_name, value in infos.items():
            value = np.asarray(value)
            if value.dtype.kind not in "biuf" or value.ndim == 0:
                continue
            if len(value) == length + 1:
                # Minari's collector records the reset's info first: step t's is entry t + 1.
                value = value[1:]
            if len(value) == length:
                data[("info", info_name)] = torch.from_numpy(np.ascontiguousarray(value))
    else:
        for info_name in facts["infos"]:
            data[tuple(info_name.split("."))] = torch.from_numpy(
                np.ascontiguousarray(infos[info_name])
            )
    if ("next", "done") not in data:
        data[("next", "done")] = (
            data[("next", "terminated")].bool() | data[("next", "truncated")].bool()
        )
    if facts is not None:
        for leaf in facts["leaves"]:
            key = tuple(leaf["key"])
            data[key] = data[key].to(dtype_from_name(leaf["dtype"])).reshape(length, *leaf["shape"])
    td = TensorDict({}, batch_size=[length])
    for key, value in data.items():
        td.set(key, value)
    return td


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().as_subclass(torch.Tensor).numpy()

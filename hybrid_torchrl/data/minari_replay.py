"""A compatibility subclass of torchrl's :class:`~torchrl.data.datasets.MinariExperienceReplay`
that keeps the values of the episodes it converts.

**The bug it works around** (torchrl 0.15.0, and pytorch/rl's main branch as of August 2026):
``MinariExperienceReplay._download_and_preproc`` builds the whole dataset in an in-RAM
TensorDict, fills it episode by episode from the Minari HDF5 file, and then stores it with
``td_data = td_data.memmap_like(self.data_path_root)``. ``TensorDict.memmap_like`` makes a
*contentless* memory map of the same keys, shapes and dtypes (new files are filled with zeros; see
its docstring), so the values just filled are dropped and every tensor the buffer returns is 0.
It happens for every Minari dataset, whatever its dtypes, keys or infos, with
``load_from_local_minari=True`` and with a download (``download=True`` or ``"force"``) alike:
before pytorch/rl#3106 ("Wrong minari download first element", January 2026) ``memmap_like`` ran
*before* the filling loop, as a preallocation that the loop then wrote into; that change moved
it after the loop. No argument or environment variable of the class avoids that call.

**The fix, and only it:** :class:`PatchedMinariExperienceReplay` runs torchrl's own
``_download_and_preproc`` unchanged, except that this one call, ``memmap_like`` of an in-RAM
TensorDict into exactly ``self.data_path_root``, is answered by ``memmap`` into the same folder,
which writes the values. Any other ``memmap_like`` call (another folder, an already memory-mapped
TensorDict, another thread's) goes to tensordict's own method. Loading a converted dataset again
(``_load``, no conversion) is torchrl's code as it is. The replacement is installed on
``TensorDict`` only while the conversion runs, one conversion at a time, and removed after it
even when the conversion fails.

``tests/data/test_minari.py`` checks both that this class returns the exported values and that
torchrl's own class still returns zeros: when that second test fails, torchrl has fixed the bug
and this module can be dropped.

Another torchrl 0.15.0 limitation, *not* worked around here: a Minari dataset of exactly one
episode fails in the same method with ``TypeError: 'int' object is not iterable`` (it logs
``max(*episode_dict)``, which needs two or more episodes).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from tensordict import TensorDict
from torchrl.data.datasets.minari_data import MinariExperienceReplay

__all__ = ["PatchedMinariExperienceReplay"]

_CONVERSION_LOCK = threading.Lock()


class PatchedMinariExperienceReplay(MinariExperienceReplay):
    """torchrl's :class:`~torchrl.data.datasets.MinariExperienceReplay`, with the values kept.

    Same arguments, same behaviour and the same on-disk layout under ``root`` as torchrl's
    class; only the bug described in :mod:`hybrid_torchrl.data.minari_replay` is fixed.

    Examples:
        >>> import os, shutil, tempfile
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from hybrid_torchrl.data import ExpertDataset, export_minari
        >>> from hybrid_torchrl.data.minari_replay import PatchedMinariExperienceReplay
        >>> folder = tempfile.mkdtemp()
        >>> last = torch.tensor([[False], [False], [True]])
        >>> with ExpertDataset.writer(f"{folder}/ds", source="agent", env_id="Toy-v0") as writer:
        ...     for number in range(2):
        ...         steps = torch.arange(3.0).unsqueeze(-1) + 10 * number
        ...         _ = writer.add_episode(TensorDict({
        ...             "observation": steps, "action": torch.tensor([0, 1, 1]),
        ...             "next": {
        ...                 "observation": steps + 1, "reward": torch.ones(3, 1), "done": last,
        ...                 "terminated": last, "truncated": torch.zeros(3, 1, dtype=torch.bool),
        ...             },
        ...         }, batch_size=[3]))
        >>> _ = export_minari(f"{folder}/ds", "toy/agent-v0", root=f"{folder}/minari")
        >>> os.environ["MINARI_DATASETS_PATH"] = f"{folder}/minari"
        >>> buffer = PatchedMinariExperienceReplay(
        ...     "toy/agent-v0", batch_size=2, root=f"{folder}/torchrl", download=False,
        ...     load_from_local_minari=True,
        ... )
        >>> del os.environ["MINARI_DATASETS_PATH"]
        >>> buffer[:]["observation"].flatten().tolist()
        [0.0, 1.0, 2.0, 10.0, 11.0, 12.0]
        >>> shutil.rmtree(folder)
    """

    def _download_and_preproc(self) -> Any:
        target = Path(self.data_path_root).resolve()
        had_own = "memmap_like" in TensorDict.__dict__
        original = TensorDict.memmap_like

        def memmap_like(td: TensorDict, prefix: Any = None, *args: Any, **kwargs: Any) -> Any:
            if (
                prefix is not None
                and not args
                and Path(prefix).resolve() == target
                and not td.is_memmap()
            ):
                # torchrl's call: the filled in-RAM dataset, stored with its values.
                return td.memmap(
                    prefix,
                    existsok=kwargs.get("existsok", True),
                    num_threads=kwargs.get("num_threads", 0),
                )
            return original(td, prefix, *args, **kwargs)

        with _CONVERSION_LOCK:
            TensorDict.memmap_like = memmap_like  # type: ignore[method-assign]
            try:
                return super()._download_and_preproc()
            finally:
                if had_own:
                    TensorDict.memmap_like = original  # type: ignore[method-assign]
                else:
                    del TensorDict.memmap_like

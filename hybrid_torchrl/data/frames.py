"""Frame-stacked observations stored once: encoding at write time, rebuilding at read time.

A frame-stacked env (Gopher: ``uint8 [4, 84, 84]``, oldest frame first) repeats every frame in
four consecutive observations and again in the next observations, so a dataset that stores both
stacks whole holds each frame eight times. For such a pair of leaves, ``key`` and
``("next", key)`` of per-step shape ``[K, *frame]``, a dataset stores each frame once, in the
order the episode shows them, and for each transition the positions of the first frame of its
two stacks::

    frames   [F, *frame]    data/<key>.frames
    offsets  int64 [T, 2]   data/<key>.offsets    (stack of key, stack of ("next", key))

    key[t]           == frames[offsets[t, 0] : offsets[t, 0] + K]
    ("next", key)[t] == frames[offsets[t, 1] : offsets[t, 1] + K]

:func:`encode_stacks` finds the frames: a stack equal to the current window reuses it, a stack
that is the window shifted by one new frame appends that frame, anything else is appended whole.
Any data is stored exactly (a transition that breaks the pattern only costs its own frames); a
collector's episode costs ``K + T`` frames for ``T`` transitions. Episodes never share frames.

Rebuilding is one ``index_select`` per stack (:func:`rebuild_stacks`); in a replay buffer it is
:class:`FrameStackTransform`, a torchrl transform applied to each sampled batch, so that samplers
(``RandomSampler``, ``SliceSampler``, ...) see a storage of plain rows and draw exactly the
indices they would draw from a storage of whole stacks.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from hybrid_torchrl.data.meta import OFFSETS_KEY, next_key


def shifted_frames(
    stacks: torch.Tensor,
    next_stacks: torch.Tensor,
    first_frame: int,
    out: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns the frames and offsets of an episode that follows the usual pattern (see
    :func:`is_shifted`), without checking that it does: the first stack, then the newest frame
    of every next stack.

    ``out``, if given, receives the frames (``[K + T, *frame]``, the dtype of ``stacks``) and is
    returned as them: a writer reuses one such buffer from episode to episode instead of new
    memory each time."""
    length = stacks.shape[0]
    frames = torch.cat([stacks[0], next_stacks[:, -1]], 0, out=out)
    steps = torch.arange(length, dtype=torch.int64) + first_frame
    return frames, torch.stack([steps, steps + 1], 1)


def is_shifted(stacks: torch.Tensor, next_stacks: torch.Tensor) -> bool:
    """Whether each next stack is its stack shifted by one new frame and each stack the previous
    next stack: what a torchrl collector records from a frame-stacking env.

    The two conditions ``next_stacks[t, :-1] == stacks[t, 1:]`` and
    ``next_stacks[t] == stacks[t + 1]`` say exactly that (by induction every stack is then a
    window of the frames :func:`shifted_frames` stores). Bytes are compared (a float ``-0.0`` is
    not ``0.0`` here), a block of about 1 MiB of steps at a time, so that the second comparison
    reads the block from the CPU's cache and each input byte comes from memory once.

    Both conditions compare runs of contiguous bytes (a step's last ``K - 1`` frames against the
    first ``K - 1`` of another, a block of whole stacks against the next block), with the C
    library's ``memcmp``: no copy, no temporary, and the GIL released. A numpy comparison of the
    same slices copies the strided ones into buffers and writes a flag per word first, about 1.5
    times the time of ``memcmp`` here (6 against 9 ms for 1000 Gopher steps); it is the fallback
    where no C library is found.
    """
    length = stacks.shape[0]
    now, then = _bytes(stacks), _bytes(next_stacks)
    if _MEMCMP is None:
        return _is_shifted_numpy(now, then)
    step = now[0].nbytes
    frame = step // stacks.shape[1]
    first, second = now.ctypes.data, then.ctypes.data
    block = max(1, (1 << 20) // max(1, step))
    for start in range(0, length, block):
        end = min(length, start + block)
        for t in range(start, end):
            if _MEMCMP(second + t * step, first + t * step + frame, step - frame):
                return False
        last = min(end, length - 1)
        if last > start and _MEMCMP(
            second + start * step, first + (start + 1) * step, (last - start) * step
        ):
            return False
    return True


def _is_shifted_numpy(now: np.ndarray, then: np.ndarray) -> bool:
    """:func:`is_shifted` by numpy, on the inputs' bytes, as the widest unsigned words that
    divide a frame."""
    length = now.shape[0]
    now, then = _words(now), _words(then)
    block = max(1, (1 << 20) // max(1, now[0].nbytes))
    for start in range(0, length, block):
        end = min(length, start + block)
        if not np.array_equal(then[start:end, :-1], now[start:end, 1:]):
            return False
        last = min(end, length - 1)
        if last > start and not np.array_equal(then[start:last], now[start + 1 : last + 1]):
            return False
    return True


def _libc_memcmp() -> Callable[[int, int, int], int] | None:
    try:
        function = ctypes.CDLL(ctypes.util.find_library("c")).memcmp
    except (OSError, AttributeError, TypeError):
        return None
    function.argtypes = (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t)
    function.restype = ctypes.c_int
    return function


_MEMCMP = _libc_memcmp()


def _bytes(tensor: torch.Tensor) -> np.ndarray:
    """Returns a tensor's bytes as a uint8 array of the same leading dimensions."""
    return tensor.detach().contiguous().view(torch.uint8).numpy()


def _words(data: np.ndarray) -> np.ndarray:
    """Returns the bytes of a ``[T, K, *frame]`` array (:func:`_bytes`) as ``[T, K, n]``
    unsigned words, the widest (8, 4, 2 or 1 bytes) that divide a frame's bytes."""
    data = data.reshape(*data.shape[:2], -1)
    for width in (np.uint64, np.uint32, np.uint16):
        if data.shape[-1] % np.dtype(width).itemsize == 0:
            return data.view(width)
    return data


def _same(first: torch.Tensor, second: torch.Tensor) -> bool:
    return first.shape == second.shape and np.array_equal(_bytes(first), _bytes(second))


def encode_stacks(
    stacks: torch.Tensor, next_stacks: torch.Tensor, first_frame: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns the frames to append for one episode and its transitions' offsets.

    Args:
        stacks: ``key`` of the episode, ``[T, K, *frame]``.
        next_stacks: ``("next", key)`` of the episode, same shape and dtype.
        first_frame: frames already in the file before this episode.

    Returns:
        ``(frames [M, *frame], offsets int64 [T, 2])``, global frame positions.
    """
    length, stack = stacks.shape[:2]
    if is_shifted(stacks, next_stacks):
        return shifted_frames(stacks, next_stacks, first_frame)
    pieces: list[torch.Tensor] = []
    count = 0
    window: torch.Tensor | None = None
    offsets = torch.empty(length, 2, dtype=torch.int64)
    for step in range(length):
        for side, current in enumerate((stacks[step], next_stacks[step])):
            if window is not None and _same(current, window):
                pass
            elif window is not None and _same(current[:-1], window[1:]):
                pieces.append(current[-1:])
                count += 1
            else:
                pieces.append(current)
                count += stack
            window = current
            # The window is always the last ``stack`` frames appended.
            offsets[step, side] = first_frame + count - stack
    return torch.cat(pieces, 0), offsets


def rebuild_stacks(frames: torch.Tensor, starts: torch.Tensor, stack: int) -> torch.Tensor:
    """Returns the stacks of ``stack`` frames starting at ``starts`` (any shape), copied."""
    positions = (starts.reshape(-1, 1) + torch.arange(stack, dtype=starts.dtype)).reshape(-1)
    rows = torch.index_select(frames, 0, positions)
    return rows.reshape(*starts.shape, stack, *frames.shape[1:])


class FrameStackTransform(Transform):
    """Rebuilds frame-stacked observations from their frame offsets in a sampled batch.

    The batch holds ``("_frame_offsets", *key)`` (``int64 [..., 2]``) for each frame-stacked key;
    the transform replaces them with ``key`` and ``("next", key)``, each ``[..., K, *frame]``,
    gathered from the dataset's memory-mapped frames. Works for any batch shape (a
    ``SliceSampler``'s flat batch, a single row).

    Args:
        frames: ``{key: (frames [F, *frame], K)}``.
    """

    def __init__(self, frames: Mapping[tuple[str, ...], tuple[torch.Tensor, int]]) -> None:
        keys = list(frames)
        super().__init__(
            in_keys=[(OFFSETS_KEY, *key) for key in keys],
            out_keys=[k for key in keys for k in (key, next_key(key))],
        )
        self.frames = dict(frames)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return rebuild_frames(tensordict, self.frames)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return rebuild_frames(next_tensordict, self.frames)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("a dataset's replay buffer cannot be written to")


def rebuild_frames(
    rows: TensorDictBase, frames: Mapping[tuple[str, ...], tuple[torch.Tensor, int]]
) -> TensorDictBase:
    """Returns ``rows`` with the frame offsets replaced by the stacks they point to."""
    if not frames:
        return rows
    offsets = rows.get(OFFSETS_KEY)
    # A shallow copy: new (unlocked) TensorDicts over the same tensors, none of them copied.
    out = rows.exclude(OFFSETS_KEY).clone(recurse=False)
    for key, (data, stack) in frames.items():
        pair = offsets.get(key)
        out.set(key, rebuild_stacks(data, pair[..., 0], stack))
        out.set(next_key(key), rebuild_stacks(data, pair[..., 1], stack))
    return out


def frame_keys(
    leaves: Mapping[tuple[str, ...], torch.Tensor], wanted: Sequence[tuple[str, ...]] | None
) -> list[tuple[str, ...]]:
    """Returns the root keys stored as frames: each ``key`` whose ``("next", key)`` twin has the
    same dtype and per-step shape of at least two dimensions (``[K, *frame]``), or those of
    ``wanted`` (each must qualify).

    Raises:
        ValueError: if a key of ``wanted`` does not qualify.
    """
    found = []
    for key, value in leaves.items():
        twin = leaves.get(next_key(key)) if key[0] != "next" else None
        if (
            twin is not None
            and value.ndim >= 3
            and twin.dtype == value.dtype
            and twin.shape == value.shape
        ):
            found.append(key)
    if wanted is None:
        return found
    for key in wanted:
        if key not in found:
            raise ValueError(
                f"frame_keys names {'.'.join(key)}, which is not a frame-stacked pair: it needs "
                "a root key and its ('next', ...) twin of the same dtype and a per-step shape "
                "[K, *frame] of at least two dimensions"
            )
    return list(wanted)

"""One call that builds a torchrl collector on one of three backends, and device selection.

- ``"single"``: :class:`torchrl.collectors.Collector`, env and policy in this process.
- ``"multiprocess"``: :class:`~torchrl.collectors.MultiSyncCollector` (``sync=True``) or
  :class:`~torchrl.collectors.MultiAsyncCollector` (``sync=False``), one env per worker process.
- ``"ray"``: :class:`torchrl.collectors.distributed.RayCollector`, one single-process collector
  per Ray actor, on whatever Ray cluster ``ray.init`` connects to (a local one by default).

Every backend yields TensorDicts of collected transitions and takes
``update_policy_weights_()`` after an optimiser step, so a trainer written against one runs on
the others unchanged.
"""

from __future__ import annotations

import importlib.util
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.collectors import BaseCollector, Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs import EnvBase

BACKENDS: tuple[str, ...] = ("single", "multiprocess", "ray")
_CUDA_DEVICE = re.compile(r"cuda(?::(\d+))?")

EnvMaker = Callable[[], EnvBase]
Policy = TensorDictModuleBase | nn.Module | Callable[..., Any]


@dataclass
class CollectorConfig:
    """Which collector backend a run uses; embed it in a config as ``collector``.

    On the command line: ``collector.backend=multiprocess collector.num_workers=4``. Pass it on
    with ``make_collector(make_env, policy, **dataclasses.asdict(config.collector), ...)``.

    Attributes:
        backend: ``"single"``, ``"multiprocess"`` or ``"ray"``.
        num_workers: env copies stepped in parallel (worker processes or Ray actors); 1 for
            ``"single"``.
        sync: multi-worker backends only: ``True`` waits for every worker and yields their
            batches together; ``False`` yields each worker's batch as soon as it is ready.

    Raises:
        ValueError: for an unknown backend, ``num_workers < 1``, ``num_workers > 1`` with
            ``"single"``, or a non-bool ``sync``.

    Examples:
        >>> import dataclasses
        >>> config = CollectorConfig(backend="multiprocess", num_workers=4)
        >>> dataclasses.asdict(config)
        {'backend': 'multiprocess', 'num_workers': 4, 'sync': True}
        >>> CollectorConfig(backend="single", num_workers=2)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: collector.num_workers must be 1 with backend 'single' ...
    """

    backend: str = "single"
    num_workers: int = 1
    sync: bool = True

    def __post_init__(self) -> None:
        _check_backend(self.backend, "collector.backend")
        _check_num_workers(self.num_workers, self.backend, "collector.num_workers")
        if not isinstance(self.sync, bool):
            raise ValueError(f"collector.sync must be true or false, got {self.sync!r}")


def resolve_device(device: str | torch.device) -> torch.device:
    """Turns ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` into a :class:`torch.device`.

    ``"auto"`` is the first CUDA device when torch sees one, else the CPU.

    Args:
        device: the requested device.

    Returns:
        The device to use.

    Raises:
        ValueError: for any other string, or a CUDA device that this machine does not have.

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    if isinstance(device, torch.device):
        device = str(device)
    if not isinstance(device, str):
        raise ValueError(
            f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {type(device).__name__} "
            f"{device!r}"
        )
    name = device.strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    match = _CUDA_DEVICE.fullmatch(name)
    if match is None:
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    if not torch.cuda.is_available():
        raise ValueError(
            f"device {device!r} was asked for but torch sees no CUDA device on this machine "
            "(use device='cpu', or 'auto' to take CUDA only when there is one)"
        )
    if match.group(1) is not None:
        index = int(match.group(1))
        count = torch.cuda.device_count()
        if index >= count:
            raise ValueError(
                f"device {device!r} does not exist: torch sees {count} CUDA device(s), "
                f"cuda:0 to cuda:{count - 1}"
            )
        return torch.device("cuda", index)
    return torch.device("cuda")


def make_collector(
    make_env: EnvMaker | Sequence[EnvMaker] | EnvBase,
    policy: Policy | None,
    *,
    backend: str = "single",
    num_workers: int = 1,
    sync: bool = True,
    frames_per_batch: int,
    total_frames: int = -1,
    device: str | torch.device = "cpu",
    seed: int | None = None,
    **collector_kwargs: Any,
) -> BaseCollector:
    """Builds a torchrl collector for ``backend``.

    Args:
        make_env: a picklable callable returning an env (``functools.partial(make_apple_env,
            8, obs_type="state")``; not a lambda for ``"multiprocess"``), or a list of them, one
            per worker (its length is then the number of workers). ``"single"`` also takes an
            env instance. The env should live on ``device``.
        policy: the policy, e.g. a ``TensorDictModule`` writing ``"action"``; ``None`` acts at
            random. For ``"multiprocess"`` and ``"ray"`` each worker gets a copy, refreshed by
            ``collector.update_policy_weights_()``.

    Keyword Args:
        backend: ``"single"``, ``"multiprocess"`` or ``"ray"``.
        num_workers: worker processes (``"multiprocess"``) or Ray actors (``"ray"``); must be 1
            for ``"single"``.
        sync: multi-worker backends: yield all workers' batches together (``True``) or each as
            it comes (``False``).
        frames_per_batch: transitions per yielded batch, summed over workers (with
            ``sync=False``: per worker batch). With ``sync=True`` and several workers it must
            divide evenly among them.
        total_frames: stop after this many transitions; -1 never stops.
        device: ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` (see :func:`resolve_device`):
            where the policy runs and the batches are stored, in every worker.
        seed: seeds the envs through torchrl's ``collector.set_seed``, which gives each worker
            its own seed derived from this one. ``None`` leaves the envs as ``make_env`` seeded
            them: then one maker with a fixed seed plays the same games in every worker.
        **collector_kwargs: passed on to the torchrl class (``init_random_frames``,
            ``split_trajs``, ``postproc``, ``env_device``, ``trust_policy``...).
            ``auto_register_policy_transforms`` defaults to ``False``: the env is used as given
            (torchrl 0.15 warns when it is left unset, and 0.16 flips its default to appending
            the transforms a policy needs). For ``"ray"`` these are
            :class:`~torchrl.collectors.distributed.RayCollector`'s arguments, such as
            ``ray_init_config`` (the ``ray.init`` keywords used when Ray is not initialised
            yet), ``remote_configs`` (each actor's ``ray.remote`` resources) and
            ``collector_kwargs`` (for the collector inside each actor).

    Returns:
        The collector: iterate over it for batches, call ``update_policy_weights_()`` after
        each optimiser step and ``shutdown()`` at the end.

    ``total_frames`` and ``init_random_frames`` are rounded up to whole batches of
    ``frames_per_batch``. torchrl collects whole batches in any case: it stops at the first
    batch that reaches ``total_frames`` and acts at random in every batch that starts before
    ``init_random_frames``, so the rounded counts collect exactly the same frames, without
    torchrl's note about counts that are not multiples of a batch.

    Raises:
        ValueError: for an unknown backend, bad worker or frame counts, an env instance given to
            a multi-worker backend, or a device this machine does not have.
        ImportError: for ``"ray"`` without the ``ray`` package.

    Notes:
        ``"multiprocess"`` starts its workers with torchrl's start method (``spawn`` unless the
        program set another), so each worker imports torch and the env's module anew; the
        constructor returns when they are ready. Unless ``num_threads`` is passed, torchrl sets
        this process's torch threads to ``max(1, threads - num_workers)`` to leave the workers
        a core each. Unless ``weight_sync_schemes`` (or ``weight_updater``) is passed, a
        ``torch.nn.Module`` policy is shared with ``SharedMemWeightSyncScheme(atomic=True)``:
        workers act with a private copy of the weights and see new ones only after
        ``update_policy_weights_()``, never a half-updated mix.

        ``"ray"`` joins the running Ray session when ``ray.init`` was already called (for a
        cluster: ``ray.init(address="ray://head:10001")`` or ``RAY_ADDRESS``), and otherwise
        calls ``ray.init(**ray_init_config)`` itself and shuts that session down with the
        collector.

    Examples:
        >>> import functools, torch
        >>> from torchrl.modules import QValueActor
        >>> from hybrid_torchrl.envs.apple import make_apple_env
        >>> make_env = functools.partial(make_apple_env, 4, obs_type="state", seed=0)
        >>> env = make_env()
        >>> policy = QValueActor(torch.nn.Linear(7, 9), in_keys=["observation"],
        ...                      spec=env.action_spec_unbatched)
        >>> collector = make_collector(make_env, policy, frames_per_batch=64, total_frames=128)
        >>> [batch.numel() for batch in collector]
        [64, 64]
        >>> collector.shutdown()
    """
    _check_backend(backend, "backend")
    if not isinstance(sync, bool):
        raise ValueError(f"sync must be True or False, got {sync!r}")
    for name, value in (("frames_per_batch", frames_per_batch), ("total_frames", total_frames)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name} must be an int, got {value!r}")
    if frames_per_batch < 1:
        raise ValueError(f"frames_per_batch must be >= 1, got {frames_per_batch}")
    if total_frames < 1 and total_frames != -1:
        raise ValueError(f"total_frames must be >= 1, or -1 to never stop; got {total_frames}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ValueError(f"seed must be an int or None, got {seed!r}")
    init_random_frames = collector_kwargs.get("init_random_frames")
    if init_random_frames is not None and (
        isinstance(init_random_frames, bool)
        or not isinstance(init_random_frames, int)
        or init_random_frames < -1
    ):
        raise ValueError(
            f"init_random_frames must be an int >= 0 (or -1 / None: none), got "
            f"{init_random_frames!r}"
        )
    if total_frames != -1:
        total_frames = _whole_batches(total_frames, frames_per_batch)
    if init_random_frames is not None and init_random_frames > 0:
        collector_kwargs["init_random_frames"] = _whole_batches(
            init_random_frames, frames_per_batch
        )
    resolved = resolve_device(device)
    collector = _build(
        make_env,
        policy,
        backend=backend,
        num_workers=num_workers,
        sync=sync,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        device=resolved,
        collector_kwargs=collector_kwargs,
    )
    if seed is not None:
        _seed(collector, seed)
    return collector


def _whole_batches(frames: int, frames_per_batch: int) -> int:
    return -(-frames // frames_per_batch) * frames_per_batch


def _seed(collector: BaseCollector, seed: int) -> None:
    collector.set_seed(seed)
    # The envs were reset when the collector was built, before the seed: reset them again so
    # that the first batch already comes from the seeded games. The multiprocess collectors'
    # set_seed resets by itself.
    if isinstance(collector, Collector):
        collector.reset()
    elif not isinstance(collector, (MultiSyncCollector, MultiAsyncCollector)):
        collector.map_fn("reset")  # RayCollector: each actor's inner Collector


def _build(
    make_env: Any,
    policy: Policy | None,
    *,
    backend: str,
    num_workers: int,
    sync: bool,
    frames_per_batch: int,
    total_frames: int,
    device: torch.device,
    collector_kwargs: dict[str, Any],
) -> BaseCollector:
    if backend != "ray":
        collector_kwargs.setdefault("auto_register_policy_transforms", False)
    if backend == "single":
        env = _single_env(make_env, num_workers)
        return Collector(
            env,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            device=device,
            **collector_kwargs,
        )

    env_makers = _env_makers(make_env, num_workers, backend)
    workers = len(env_makers)
    if sync and frames_per_batch % workers:
        raise ValueError(
            f"frames_per_batch ({frames_per_batch}) must be a multiple of the number of workers "
            f"({workers}) with sync=True: each worker collects an equal share"
        )
    if backend == "multiprocess":
        if (
            isinstance(policy, nn.Module)
            and "weight_sync_schemes" not in collector_kwargs
            and "weight_updater" not in collector_kwargs
        ):
            from torchrl.weight_update import SharedMemWeightSyncScheme

            collector_kwargs["weight_sync_schemes"] = {
                "policy": SharedMemWeightSyncScheme(atomic=True)
            }
        collector_class = MultiSyncCollector if sync else MultiAsyncCollector
        return collector_class(
            env_makers,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            device=device,
            **collector_kwargs,
        )

    if importlib.util.find_spec("ray") is None:
        raise ImportError("backend 'ray' needs the ray package: pip install 'hybrid-torchrl[ray]'")
    from torchrl.collectors.distributed import RayCollector

    # RayCollector builds a Collector inside each actor: the default goes to those.
    inner = collector_kwargs.get("collector_kwargs")
    if inner is None or isinstance(inner, dict):
        inner = dict(inner or {})
        inner.setdefault("auto_register_policy_transforms", False)
        collector_kwargs["collector_kwargs"] = inner
    return RayCollector(
        env_makers,
        policy,
        frames_per_batch=frames_per_batch,
        # RayCollector loops while collected < total_frames, so -1 would yield nothing.
        total_frames=float("inf") if total_frames == -1 else total_frames,
        device=device,
        sync=sync,
        **collector_kwargs,
    )


def _check_backend(backend: Any, name: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"{name} must be one of {BACKENDS}, got {backend!r}")


def _check_num_workers(num_workers: Any, backend: str, name: str) -> None:
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"{name} must be an int >= 1, got {num_workers!r}")
    if backend == "single" and num_workers != 1:
        raise ValueError(
            f"{name} must be 1 with backend 'single' (one env in this process), got "
            f"{num_workers}; use backend 'multiprocess' or 'ray' for several workers"
        )


def _single_env(make_env: Any, num_workers: int) -> EnvMaker | EnvBase:
    _check_num_workers(num_workers, "single", "num_workers")
    if isinstance(make_env, (list, tuple)):
        if len(make_env) != 1:
            raise ValueError(
                f"backend 'single' runs one env: got a list of {len(make_env)} env makers"
            )
        make_env = make_env[0]
    if not callable(make_env):
        raise ValueError(
            f"make_env must be an env or a callable returning one, got {type(make_env).__name__}"
        )
    return make_env


def _env_makers(make_env: Any, num_workers: int, backend: str) -> list[EnvMaker]:
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be an int >= 1, got {num_workers!r}")
    if isinstance(make_env, (list, tuple)):
        makers = list(make_env)
        if not makers:
            raise ValueError("make_env is an empty list: give at least one env maker")
        if num_workers not in (1, len(makers)):
            raise ValueError(
                f"num_workers ({num_workers}) does not match the {len(makers)} env makers given"
            )
    else:
        makers = [make_env] * num_workers
    for maker in makers:
        if isinstance(maker, EnvBase):
            raise ValueError(
                f"backend {backend!r} builds an env in every worker: give a picklable callable "
                f"that returns the env (e.g. functools.partial), not the {type(maker).__name__} "
                "instance itself"
            )
        if not callable(maker):
            raise ValueError(
                f"make_env must be a callable returning an env, got {type(maker).__name__}"
            )
    return makers

"""Data-parallel helpers: environment detection (torchrun), process groups, seeded sharding.

``train(config)`` calls :func:`init_distributed`, which reads the variables ``torchrun`` sets
(``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``). With
``WORLD_SIZE`` unset or 1 it is a no-op and training runs in one process. Backends: NCCL when
training on CUDA, gloo on CPU.

Data order is global: :class:`SeededBatchSampler` draws the *global* batch of step ``s`` from a
per-epoch permutation seeded by ``(seed, epoch)`` and gives rank ``r`` of ``W`` the ``r``-th
contiguous slice of it. So ``W`` processes with per-process batch ``b`` see exactly the samples one
process with batch ``W * b`` sees, and the sampler's whole state is the step number (which makes
``--resume`` exact).
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from hoisynth.errors import TrainingConfigError


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the job.

    Attributes:
        rank, world_size, local_rank: as set by torchrun (0, 1, 0 in a single process).
        backend: ``"gloo"``, ``"nccl"`` or ``None`` (not distributed).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        """Only the main process (rank 0) writes checkpoints, logs and plots."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError as exc:
        raise TrainingConfigError(
            f"environment variable {name}={value!r} is not an integer"
        ) from exc


def detect_environment() -> DistInfo:
    """Rank / world size from the torchrun environment (no process group is created)."""
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local = _env_int("LOCAL_RANK", rank)
    if world < 1 or not 0 <= rank < world:
        raise TrainingConfigError(
            f"RANK={rank} / WORLD_SIZE={world} are inconsistent; launch with torchrun"
        )
    return DistInfo(rank=rank, world_size=world, local_rank=local)


def init_distributed(device_type: str) -> DistInfo:
    """Join the process group when running under torchrun.

    Args:
        device_type: ``"cuda"`` (NCCL; sets the current device to ``LOCAL_RANK``) or ``"cpu"``
            (gloo).

    Returns:
        :class:`DistInfo` (with ``backend`` set when distributed).
    """
    info = detect_environment()
    if info.world_size == 1:
        return info
    backend = "nccl" if device_type == "cuda" else "gloo"
    if device_type == "cuda":
        torch.cuda.set_device(info.local_rank)
    if not dist.is_initialized():
        for var in ("MASTER_ADDR", "MASTER_PORT"):
            if not os.environ.get(var):
                raise TrainingConfigError(
                    f"WORLD_SIZE={info.world_size} but {var} is not set; launch with torchrun"
                )
        dist.init_process_group(
            backend=backend, rank=info.rank, world_size=info.world_size, init_method="env://"
        )
    return DistInfo(info.rank, info.world_size, info.local_rank, backend)


def cleanup_distributed() -> None:
    """Destroy the process group if this module's caller created one."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.barrier()


def mean_across_ranks(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Average a tensor over all ranks (identity in a single process)."""
    if not info.enabled:
        return values
    out = values.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / info.world_size


def derived_seed(*keys: int) -> int:
    """A well-mixed 63-bit seed from integers (e.g. ``(seed, step)``), same on every platform."""
    state = np.random.SeedSequence([int(k) for k in keys]).generate_state(2, dtype=np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])


def step_generator(seed: int, step: int, stream: int = 0) -> torch.Generator:
    """CPU generator for the random draws of training step ``step`` (identical on every rank)."""
    return torch.Generator().manual_seed(derived_seed(seed, step, stream))


class SeededBatchSampler:
    """Infinite, resumable, sharded batch sampler; its state is the step number.

    Positions ``p = s * B + j`` (global batch ``B``) run through the concatenation of per-epoch
    permutations ``perm_e = randperm(n, seed=(seed, e))``; rank ``r`` of ``W`` takes
    ``j in [r * B / W, (r + 1) * B / W)``.

    Args:
        num_items: dataset length n.
        global_batch: B (summed over ranks; divisible by ``world_size``).
        seed: data-order seed.
        start_step, stop_step: yield the batches of steps ``start_step .. stop_step - 1``.
        rank, world_size: shard.
        shuffle: False gives the identity order in every epoch.
        with_epoch: yield ``index + epoch * n`` instead of ``index``, for datasets that vary an
            item per epoch (e.g. which caption of a motion is used) and take ``item % n``.
    """

    def __init__(
        self,
        num_items: int,
        global_batch: int,
        seed: int,
        start_step: int = 0,
        stop_step: int | None = None,
        rank: int = 0,
        world_size: int = 1,
        shuffle: bool = True,
        with_epoch: bool = False,
    ) -> None:
        if num_items < 1:
            raise TrainingConfigError("the training dataset is empty; point data.path at a dataset")
        if global_batch < world_size or global_batch % world_size != 0:
            raise TrainingConfigError(
                f"batch_size {global_batch} must be a multiple of the number of processes "
                f"{world_size}; change batch_size or --nproc_per_node"
            )
        self.n = int(num_items)
        self.global_batch = int(global_batch)
        self.local_batch = self.global_batch // world_size
        self.seed = int(seed)
        self.start_step = int(start_step)
        self.stop_step = stop_step
        self.rank = int(rank)
        self.shuffle = shuffle
        self.with_epoch = with_epoch
        self._epoch = -1
        self._perm: list[int] = []

    def _permutation(self, epoch: int) -> list[int]:
        if epoch != self._epoch:
            if self.shuffle:
                gen = torch.Generator().manual_seed(derived_seed(self.seed, epoch, 7))
                self._perm = torch.randperm(self.n, generator=gen).tolist()
            else:
                self._perm = list(range(self.n))
            self._epoch = epoch
        return self._perm

    def indices(self, step: int) -> list[int]:
        """Dataset indices of this rank's part of the batch of ``step``."""
        first = step * self.global_batch + self.rank * self.local_batch
        out = []
        for p in range(first, first + self.local_batch):
            epoch = p // self.n
            index = self._permutation(epoch)[p % self.n]
            out.append(index + epoch * self.n if self.with_epoch else index)
        return out

    def __iter__(self) -> Iterator[list[int]]:
        step = self.start_step
        while self.stop_step is None or step < self.stop_step:
            yield self.indices(step)
            step += 1

    def __len__(self) -> int:
        if self.stop_step is None:
            raise TypeError("an endless SeededBatchSampler has no length")
        return max(0, self.stop_step - self.start_step)


def find_free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _local_worker(rank: int, world: int, port: int, fn: Callable[..., Any], args: tuple) -> None:
    os.environ.update(
        {
            "RANK": str(rank),
            "LOCAL_RANK": str(rank),
            "WORLD_SIZE": str(world),
            "LOCAL_WORLD_SIZE": str(world),
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
        }
    )
    torch.set_num_threads(1)
    try:
        fn(*args)
    finally:
        cleanup_distributed()


def launch_local(fn: Callable[..., Any], world_size: int, *args: Any) -> None:
    """Run ``fn(*args)`` in ``world_size`` local processes with a torchrun-like environment.

    A stand-in for ``torchrun --standalone --nproc_per_node=N`` (tests, single-machine use):
    processes are spawned (``fn`` must be importable), talk over 127.0.0.1 on a free port, and an
    exception in any of them is re-raised here.
    """
    import torch.multiprocessing as mp

    port = find_free_port()
    mp.spawn(_local_worker, args=(world_size, port, fn, args), nprocs=world_size, join=True)

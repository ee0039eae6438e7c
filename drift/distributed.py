"""Data-parallel training (``drift train --nproc N``) that is the single-process run, split.

Every rank sees the same global batch order and takes its contiguous slice of each global
batch (:class:`GlobalBatchSampler`); gradients are averaged by torch DDP (gloo on CPU,
nccl on CUDA), so with equal slices the update is the single process's update. What
makes the loss curve match, and not only its statistics:

- Each step's random draws are seeded by (seed, step) on every rank, and the models draw
  them for the *global* batch and keep their own rows (:func:`randn_like`, :func:`rand`,
  :func:`randint` inside :func:`step_noise`). One process draws the same numbers for
  the same sample as N processes do.
- Augmentation is keyed by (seed, epoch, row) (the sampler hands ``(row, epoch)`` keys to
  the dataset), not by a generator that advances with the rows a process happened to see.

Both also make ``--resume`` land on the weights of an uninterrupted run: the sampler
skips the batches of the epoch already done, and the seeds do not depend on the process.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import socket
import threading
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import Sampler

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

_state = threading.local()


@contextlib.contextmanager
def step_noise(seed: int, step: int, total: int, offset: int) -> Iterator[None]:
    """Random draws of one training step: seeded by (seed, step), made for a global batch
    of ``total`` rows, of which this process holds rows ``offset:offset + b``."""
    torch.manual_seed(int(np.random.SeedSequence([seed, step]).generate_state(1)[0]))
    old = getattr(_state, "slice", None)
    _state.slice = (total, offset)
    try:
        yield
    finally:
        _state.slice = old


def _global(b: int) -> tuple[int, int]:
    sl = getattr(_state, "slice", None)
    if sl is None:
        return b, 0
    total, offset = sl
    return max(total, offset + b), offset


def randn_like(x: torch.Tensor) -> torch.Tensor:
    """``torch.randn_like(x)`` for a (B, ...) batch tensor, drawn for the global batch."""
    total, off = _global(x.shape[0])
    full = torch.randn((total, *x.shape[1:]), dtype=x.dtype, device=x.device)
    return full[off : off + x.shape[0]]


def rand(b: int, *shape: int, device: torch.device | str | None = None) -> torch.Tensor:
    """``torch.rand(b, *shape)``, drawn for the global batch."""
    total, off = _global(b)
    return torch.rand((total, *shape), device=device)[off : off + b]


def randint(high: int, b: int, device: torch.device | str | None = None) -> torch.Tensor:
    """``torch.randint(0, high, (b,))``, drawn for the global batch."""
    total, off = _global(b)
    return torch.randint(0, high, (total,), device=device)[off : off + b]


class GlobalBatchSampler(Sampler[list[tuple[int, int]]]):
    """Batches of ``(row, epoch)`` keys: one permutation per epoch seeded by (seed, epoch),
    cut into global batches of ``batch`` rows, of which rank ``rank`` of ``world`` keeps
    its contiguous share. One iteration is one epoch; ``skip`` leaves out the first
    batches of the first epoch iterated (a resumed run).

    With ``weights`` (n,) an epoch is instead ``n`` draws with replacement, row i with
    probability weights[i] / sum, from the same (seed, epoch) generator; the key's second
    element is then unique per draw (epoch · n + draw), so a row drawn twice is augmented
    twice, differently."""

    def __init__(
        self,
        n: int,
        batch: int,
        seed: int,
        *,
        rank: int = 0,
        world: int = 1,
        drop_last: bool = True,
        epoch: int = 0,
        skip: int = 0,
        weights: np.ndarray | None = None,
    ) -> None:
        self.n, self.batch, self.seed = n, batch, seed
        self.p = None
        if weights is not None:
            w = np.asarray(weights, dtype=np.float64)
            if w.shape != (n,) or not np.all(w >= 0) or w.sum() <= 0:
                raise ValueError("GlobalBatchSampler weights: n non-negative values, not all 0")
            self.p = w / w.sum()
        self.rank, self.world, self.drop_last = rank, world, drop_last
        self.epoch, self.skip = epoch, skip

    def batches(self) -> int:
        """Global batches per epoch."""
        return self.n // self.batch if self.drop_last else -(-self.n // self.batch)

    def shares(self, size: int) -> list[tuple[int, int]]:
        """(offset, length) of each rank's share of a global batch of ``size`` rows."""
        cuts = np.linspace(0, size, self.world + 1).round().astype(int)
        return [(int(a), int(b - a)) for a, b in itertools.pairwise(cuts)]

    def __len__(self) -> int:
        return self.batches()

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        epoch, skip = self.epoch, self.skip
        self.epoch, self.skip = epoch + 1, 0
        rng = np.random.default_rng([self.seed, epoch])
        if self.p is None:
            perm = rng.permutation(self.n)
            keys = np.full(self.n, epoch, dtype=np.int64)
        else:
            perm = rng.choice(self.n, size=self.n, replace=True, p=self.p)
            keys = epoch * self.n + np.arange(self.n, dtype=np.int64)
        for b in range(skip, self.batches()):
            lo, hi = b * self.batch, (b + 1) * self.batch
            rows, key = perm[lo:hi], keys[lo:hi]
            off, length = self.shares(len(rows))[self.rank]
            sl = slice(off, off + length)
            yield [(int(r), int(k)) for r, k in zip(rows[sl], key[sl], strict=True)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def from_env() -> tuple[int, int] | None:
    """(rank, world) when started by ``torchrun`` (RANK and WORLD_SIZE set), else None."""
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ:
        return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    return None


def init(rank: int, world: int, device: torch.device) -> None:
    """Join the process group: nccl on CUDA, gloo on CPU."""
    import torch.distributed as dist

    if device.type == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", rank)))
    dist.init_process_group(
        "nccl" if device.type == "cuda" else "gloo", rank=rank, world_size=world
    )


def mean(value: float, world: int) -> float:
    """The mean of ``value`` over the ranks (a float on every rank)."""
    if world == 1:
        return value
    import torch.distributed as dist

    t = torch.tensor([value], dtype=torch.float64)
    dist.all_reduce(t)
    return float(t.item()) / world


def _worker(
    rank: int, world: int, port: int, fn: Callable[..., Any], args: tuple[Any, ...]
) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
        WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
    )  # fmt: skip
    fn(*args)


def spawn(nproc: int, fn: Callable[..., Any], *args: Any) -> None:
    """Run ``fn(*args)`` in ``nproc`` new processes that form one process group (each sees
    RANK/WORLD_SIZE as under torchrun)."""
    import sys
    from pathlib import Path

    from torch.multiprocessing.spawn import spawn as mp_spawn

    # the children re-import this package by name: its own root first, so that a folder
    # of the same name earlier on the path (tests/pipeline under pytest) cannot shadow it
    root = str(Path(__file__).resolve().parents[1])
    added = root not in sys.path[:1]
    if added:
        sys.path.insert(0, root)
    try:
        mp_spawn(_worker, args=(nproc, free_port(), fn, args), nprocs=nproc, join=True)
    finally:
        if added:
            sys.path.remove(root)

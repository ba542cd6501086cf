"""Data-parallel helpers: the process group from torchrun's environment, seeded sharding.

``torchrun --nproc_per_node G [--nnodes K --node_rank i --rdzv_endpoint host:port] -m
priorpose.cli train ...`` sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``; :func:`init_distributed`
joins the group (NCCL on CUDA, gloo on CPU). Without those variables training runs in one
process and nothing is initialised.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

__all__ = ["DistInfo", "init_distributed", "SeededShardSampler", "mix_seed"]


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the data-parallel group.

    Attributes:
        rank: global rank (0 writes checkpoints and logs).
        world_size: number of processes.
        local_rank: rank on this node (picks the GPU).
        initialized: whether a process group was set up (by us or by the caller).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    initialized: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str = "cpu") -> DistInfo:
    """Join the process group described by torchrun's environment variables, if any.

    Args:
        device: ``"cpu"`` (gloo) or ``"cuda"`` (NCCL; also selects ``cuda:LOCAL_RANK``).
    """
    if dist.is_available() and dist.is_initialized():
        return DistInfo(dist.get_rank(), dist.get_world_size(),
                        int(os.environ.get("LOCAL_RANK", 0)), True)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", 0))
    if device.startswith("cuda"):
        torch.cuda.set_device(local)
        dist.init_process_group("nccl")
    else:
        dist.init_process_group("gloo")
    return DistInfo(rank, world, local, True)


def mix_seed(*parts: int) -> int:
    """A 63-bit seed that depends on every part (``numpy.random.SeedSequence`` mixing)."""
    state = np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(2)
    return int((int(state[0]) << 31) ^ int(state[1])) & 0x7FFF_FFFF_FFFF_FFFF


class SeededShardSampler:
    """Batches of a dataset for one rank, a pure function of ``(seed, epoch)``.

    Each epoch is a permutation seeded by ``(seed, epoch)``, padded by wrapping around to a
    multiple of ``world_size * batch_size`` and dealt round-robin to ranks (as
    ``DistributedSampler``), then cut into batches (the last partial global batch is dropped
    only when the dataset is smaller than one global batch, in which case it repeats). Because
    the order depends only on ``(seed, epoch)``, global step ``k`` always sees the same samples,
    which is what makes resuming exact.

    With ``groups`` (a group id per item, e.g. the frame an object comes from) the epoch order
    is a permutation of the groups, each group's items kept together in a shuffled order, and
    each rank gets a contiguous share: consecutive items then come from the same frame, so a
    dataset that caches its last frames decodes each frame once per epoch instead of once per
    object (about 3x fewer image decodes on SynthNOCS). A batch then holds whole frames.

    With ``strata`` and ``shares`` (a stratum id per item, e.g. the dataset folder it comes
    from, and the share of each stratum) an epoch still has ``n`` items, ``round(n * share_k /
    sum(shares))`` of them from stratum ``k``: drawn without replacement while the stratum has
    enough items, else every item the same number of times and the rest without replacement,
    then shuffled together. ``shares=[3, 1]`` over CAMERA25 and REAL275 objects is SPD's 3:1
    mix (``train_deform.py``: every REAL object repeated, CAMERA objects sampled without
    replacement three times as often).

    Args:
        n: dataset length.
        batch_size: samples per batch on each rank.
        seed: the run's seed.
        rank, world_size: the data-parallel group.
        groups: ``(n,)`` group id of each item, or None for an item-level permutation.
        strata: ``(n,)`` stratum id ``0..K-1`` of each item (with ``shares``; not with
            ``groups``).
        shares: ``(K,)`` positive share of each stratum in an epoch.
    """

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world_size: int = 1,
                 groups: Sequence[int] | None = None, strata: Sequence[int] | None = None,
                 shares: Sequence[float] | None = None):
        if n < 1:
            raise ValueError("cannot sample batches from an empty dataset")
        if groups is not None and len(groups) != n:
            raise ValueError(f"groups has {len(groups)} entries for a dataset of {n}")
        self._strata: list[torch.Tensor] | None = None
        self._counts: list[int] = []
        if (strata is None) != (shares is None):
            raise ValueError("strata and shares go together")
        if strata is not None and shares is not None:
            if groups is not None:
                raise ValueError("stratified sampling does not combine with groups")
            st = np.asarray(strata, dtype=np.int64)
            w = np.asarray(shares, dtype=np.float64)
            if st.shape != (n,) or w.ndim != 1 or not np.all(np.isfinite(w) & (w > 0)):
                raise ValueError(f"strata must be (n,) = ({n},) and shares positive, got "
                                 f"{st.shape} and {w.tolist()}")
            if st.min() < 0 or st.max() >= len(w):
                raise ValueError(f"stratum ids must lie in 0..{len(w) - 1}")
            self._strata = [torch.as_tensor(np.flatnonzero(st == k)) for k in range(len(w))]
            empty = [k for k, m in enumerate(self._strata) if len(m) == 0]
            if empty:
                raise ValueError(f"strata {empty} have no items")
            bounds = np.round(np.cumsum(w) / w.sum() * n).astype(np.int64)
            self._counts = np.diff(np.concatenate([[0], bounds])).tolist()
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.rank, self.world_size = rank, world_size
        self._members: list[torch.Tensor] | None = None
        if groups is not None:
            g = torch.as_tensor(np.asarray(groups, dtype=np.int64))
            order = torch.argsort(g, stable=True)
            _, counts = torch.unique_consecutive(g[order], return_counts=True)
            self._members = list(torch.split(order, counts.tolist()))
        per_rank = -(-n // world_size)
        self.batches_per_epoch = max(1, per_rank // batch_size)

    def batches(self, epoch: int) -> list[list[int]]:
        """The ``batches_per_epoch`` index lists of this rank in ``epoch``."""
        g = torch.Generator().manual_seed(mix_seed(self.seed, epoch))
        total = self.batches_per_epoch * self.batch_size * self.world_size
        if self._strata is not None:
            drawn = []
            for members, count in zip(self._strata, self._counts):
                full, rest = divmod(count, len(members))
                drawn += [members[torch.randperm(len(members), generator=g)] for _ in range(full)]
                drawn.append(members[torch.randperm(len(members), generator=g)[:rest]])
            pool = torch.cat(drawn)
            perm = pool[torch.randperm(len(pool), generator=g)]
        elif self._members is None:
            perm = torch.randperm(self.n, generator=g)
        else:
            order = torch.randperm(len(self._members), generator=g).tolist()
            perm = torch.cat([m[torch.randperm(len(m), generator=g)]
                              for m in (self._members[k] for k in order)])
        reps = -(-total // self.n)
        idx = perm.repeat(reps)[:total]
        if self._members is None:
            mine = idx[self.rank::self.world_size].tolist()
        else:
            share = total // self.world_size
            mine = idx[self.rank * share:(self.rank + 1) * share].tolist()
        b = self.batch_size
        return [mine[i * b:(i + 1) * b] for i in range(self.batches_per_epoch)]

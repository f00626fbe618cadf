"""The rotation-balanced partner draw and a rank-sharding sampler.

The draw is a pure function of ``(seed, epoch, anchor key)``: a counter-based hash (splitmix64)
gives the uniform numbers, so results never depend on worker count, rank or call order.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from typing import Any

import numpy as np

from ..errors import ProfileError

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        z = (x + np.uint64(0x9E3779B97F4A7C15)) & _M64
        z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _M64
        z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _M64
        return z ^ (z >> np.uint64(31))


def stable_key(sequence: str, frame: np.ndarray | int) -> np.ndarray:
    """A 64-bit key of (sequence name, frame) that does not depend on which sequences are loaded."""
    h = np.uint64(
        int.from_bytes(hashlib.blake2b(sequence.encode(), digest_size=8).digest(), "little")
    )
    with np.errstate(over="ignore"):
        return _splitmix64(h ^ np.asarray(frame, dtype=np.uint64))


def uniform(seed: int, epoch: int, key: np.ndarray, stream: int) -> np.ndarray:
    """Uniform [0, 1) numbers, one per key, for the given seed, epoch and stream."""
    with np.errstate(over="ignore"):
        s = _splitmix64(
            np.uint64(seed & 0xFFFFFFFFFFFFFFFF)
            ^ _splitmix64(np.uint64(epoch) * np.uint64(2654435761) + np.uint64(stream))
        )
        z = _splitmix64(np.asarray(key, dtype=np.uint64) ^ s)
    return (z >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def draw_partners(
    n_high: np.ndarray,
    n_standard: np.ndarray,
    key: np.ndarray,
    seed: int,
    epoch: int,
    p_high: float = 0.7,
) -> tuple[np.ndarray, np.ndarray]:
    """For anchors with ``n_high`` / ``n_standard`` partners: ``(use_high (A,) bool, pick (A,) int)``.

    With probability ``p_high`` from the high list, else from the standard list; when one list is
    empty, the other. ``pick`` indexes into the chosen list; ``-1`` for anchors with neither.
    """
    n_high = np.asarray(n_high)
    n_standard = np.asarray(n_standard)
    u_kind = uniform(seed, epoch, key, 0)
    u_pick = uniform(seed, epoch, key, 1)
    use_high = np.where(n_high == 0, False, np.where(n_standard == 0, True, u_kind < p_high))
    n = np.where(use_high, n_high, n_standard)
    pick = np.where(n > 0, np.minimum((u_pick * n).astype(np.int64), n - 1), -1)
    return use_high, pick


def draw_epoch(
    n_high: np.ndarray,
    n_standard: np.ndarray,
    key: np.ndarray,
    seed: int,
    epoch: int,
    p_high: float = 0.7,
    reverse_prob: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One epoch's draw for anchors with ``n_high`` / ``n_standard`` partners and stable keys
    ``key``: ``draw_partners``'s ``(use_high, pick)`` and ``reversed (A,) bool``, true with
    probability ``reverse_prob`` (the pair presented as (j, i)). What ``PairDataset`` and
    ``zjhvo.ray.read_pairs`` both draw."""
    use_high, pick = draw_partners(n_high, n_standard, key, seed, epoch, p_high)
    rev = (
        uniform(seed, epoch, key, 2) < reverse_prob
        if reverse_prob > 0
        else np.zeros(len(key), bool)
    )
    return use_high, pick, rev


class SharedEpoch:
    """An epoch number held in shared memory, so that ``set_epoch`` in the main process reaches
    DataLoader workers that already run (``persistent_workers=True``), forked or spawned.

    The DataLoader hands out a new epoch's indices only when its iterator is created, so setting
    the epoch before ``iter(loader)`` (the ``DistributedSampler`` convention) is always seen by the
    workers. Pickled outside a DataLoader (``pickle.dumps``), the value is copied.
    """

    def __init__(self, epoch: int = 0) -> None:
        import torch

        self._cell = torch.zeros(2, dtype=torch.int64).share_memory_()  # (epoch, was it set)
        self._cell[0] = int(epoch)

    @property
    def value(self) -> int:
        return int(self._cell[0])

    @property
    def was_set(self) -> bool:
        """Whether ``set`` was ever called (on this object or a copy sharing its memory)."""
        return bool(self._cell[1])

    def set(self, epoch: int) -> None:
        if int(epoch) != epoch or int(epoch) < 0:
            raise ProfileError(f"epoch must be a whole number >= 0, got {epoch}")
        self._cell[0] = int(epoch)
        self._cell[1] = 1


class PairSampler:
    """Shards anchor indices across ranks like ``DistributedSampler``; yields ``(index, epoch)``.

    ``data``: the number of anchors, or the ``PairDataset`` itself; given the dataset, the sampler
    and the dataset share one epoch, so ``set_epoch`` on either changes both the shuffle and the
    partner draw. The epoch travels with each index, so items are reproducible with any number of
    (persistent) workers.
    """

    def __init__(
        self,
        data: int | Any,
        shuffle: bool = True,
        seed: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
        drop_last: bool = False,
    ) -> None:
        shared = getattr(data, "_epoch_cell", None)  # a PairDataset shares its epoch
        n = len(data) if shared is not None else int(data)  # type: ignore[arg-type]
        self._epoch = shared if isinstance(shared, SharedEpoch) else SharedEpoch()
        if num_replicas is None or rank is None:
            try:
                import torch.distributed as dist

                ready = dist.is_available() and dist.is_initialized()
            except ImportError:  # pragma: no cover
                ready = False
            num_replicas = (
                num_replicas
                if num_replicas is not None
                else (dist.get_world_size() if ready else 1)
            )
            rank = rank if rank is not None else (dist.get_rank() if ready else 0)
        if not 0 <= rank < num_replicas:
            raise ProfileError(f"rank {rank} is not in [0, {num_replicas})")
        self.n, self.shuffle, self.seed = n, shuffle, seed
        self.num_replicas, self.rank, self.drop_last = num_replicas, rank, drop_last
        if drop_last:
            self.num_samples = n // num_replicas
        else:
            self.num_samples = -(-n // num_replicas)
        self.total = self.num_samples * num_replicas

    @property
    def epoch(self) -> int:
        return self._epoch.value

    def set_epoch(self, epoch: int) -> None:
        self._epoch.set(epoch)

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[tuple[int, int]]:
        epoch = self.epoch
        if self.shuffle:
            order = np.random.Generator(np.random.PCG64([self.seed, epoch])).permutation(self.n)
        else:
            order = np.arange(self.n)
        if self.drop_last:
            order = order[: self.total]
        elif self.total > self.n:
            order = np.concatenate([order, order[: self.total - self.n]])
        for k in order[self.rank : self.total : self.num_replicas]:
            yield int(k), epoch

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


SAMPLER_STATE_VERSION = 1
"""The format of ``PairSampler.state_dict()``. History: 1 (zjhvo 0.1): version, epoch,
seed, shuffle, drop_last, n, num_replicas, position."""

_STATE_INTS = ("version", "epoch", "seed", "n", "num_replicas", "position")
_STATE_BOOLS = ("shuffle", "drop_last")


def _pass_order(order: np.ndarray, start: int, num_replicas: int, drop_last: bool) -> np.ndarray:
    """The global order of one pass over an epoch's ``order`` (the shuffled anchors, ``(n,)``)
    from position ``start`` on, for ``num_replicas`` ranks: ``order[start:]`` cut to a multiple
    of ``num_replicas`` (``drop_last``) or padded to one with ``order``'s first items, repeated
    cyclically where ``order`` is shorter than the padding (``DistributedSampler``'s padding for
    ``start`` 0). Padding from the epoch's start, not the pass's, makes a pass resumed with its
    own world size continue exactly, however many resumes came before."""
    rest = order[start:]
    if drop_last:
        return rest[: len(rest) - len(rest) % num_replicas]
    pad = -len(rest) % num_replicas
    return np.concatenate([rest, np.resize(order, pad)]) if pad else rest


class PairSampler:
    """Shards anchor indices across ranks like ``DistributedSampler``; yields ``(index, epoch)``.

    ``data``: the number of anchors, or the ``PairDataset`` itself; given the dataset, the sampler
    and the dataset share one epoch, so ``set_epoch`` on either changes both the shuffle and the
    partner draw. The epoch travels with each index, so items are reproducible with any number of
    (persistent) workers.

    Mid-epoch resumption: ``state_dict(consumed)`` (plain ints and bools, JSON-safe) says where
    the epoch stands; ``load_state_dict`` on a new sampler (same anchors, seed and shuffle; any
    world size) makes its next iterator yield the rest of that epoch. See ``state_dict``.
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
        self._resume: tuple[int, int] | None = None  # (epoch, position) for the next iterator
        self._pass = (-1, 0, self.num_samples)  # the latest iterator's (epoch, start, length)
        self._yielded = 0  # how many items the latest iterator has yielded

    @property
    def epoch(self) -> int:
        return self._epoch.value

    def set_epoch(self, epoch: int) -> None:
        self._epoch.set(epoch)

    def __len__(self) -> int:
        """The number of items the next iterator yields (this rank's share of the epoch, or of
        its rest after ``load_state_dict``), and while one runs, its length: a resumed
        iterator's length holds until ``set_epoch`` moves to another epoch."""
        if self._resume is not None:
            return self._rank_length(self._resume[1])
        epoch, _, length = self._pass
        return length if epoch == self.epoch else self.num_samples

    def _order(self, epoch: int) -> np.ndarray:
        if self.shuffle:
            return np.random.Generator(np.random.PCG64([self.seed, epoch])).permutation(self.n)
        return np.arange(self.n)

    def _rank_length(self, start: int) -> int:
        rest = self.n - start
        return rest // self.num_replicas if self.drop_last else -(-rest // self.num_replicas)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        epoch, start = self.epoch, 0
        if self._resume is not None:
            resume_epoch, start = self._resume
            if resume_epoch != epoch:
                raise ProfileError(
                    f"the sampler was loaded with a state of epoch {resume_epoch} but is asked "
                    f"for epoch {epoch}",
                    hint=f"call set_epoch({resume_epoch}) (the epoch to resume) before iterating, "
                    f"or build a new sampler to start epoch {epoch} from its beginning",
                )
            self._resume = None
        order = _pass_order(self._order(epoch), start, self.num_replicas, self.drop_last)
        mine = order[self.rank :: self.num_replicas]
        self._pass, self._yielded = (epoch, start, len(mine)), 0
        return self._yield(mine, epoch)

    def _yield(self, mine: np.ndarray, epoch: int) -> Iterator[tuple[int, int]]:
        for k in mine:
            self._yielded += 1
            yield int(k), epoch

    def state_dict(self, consumed: int | None = None) -> dict[str, int | bool]:
        """Where this epoch stands, as plain ints and bools (save it in a checkpoint; JSON-safe).

        ``consumed``: the samples this rank has consumed in the current pass over the epoch
        (``batches_done * batch_size``, counting the batches since this iterator started);
        default: what this rank's latest iterator has yielded, which is exact only with
        ``num_workers=0``: a DataLoader with workers draws indices ahead of the batches it has
        handed out, so pass ``consumed=`` then. Every rank gives the same state (the ranks of
        DDP advance in lockstep): save one, load it on every rank.

        ``position`` is the number of samples of the epoch's order (the shuffled anchors
        before any padding) that all ranks together have consumed: ``consumed * num_replicas``
        past the pass's start, and ``n`` once this rank's pass is complete (a finished epoch
        stays finished, its ``drop_last`` tail dropped)."""
        if self._resume is not None:
            epoch, start = self._resume
            length = self._rank_length(start)
        elif self._pass[0] == self.epoch:
            epoch, start, length = self._pass
        else:  # a new epoch whose iterator has not started
            epoch, start, length = self.epoch, 0, self.num_samples
        if consumed is None:
            consumed = self._yielded if self._resume is None and epoch == self._pass[0] else 0
        if not _is_int(consumed) or not 0 <= consumed <= length:
            raise ProfileError(
                f"consumed must be a whole number in [0, {length}] (the samples this rank "
                f"consumed in epoch {epoch}), got {consumed!r}",
                hint="pass consumed=batches_done * batch_size",
            )
        done = consumed == length > 0
        position = self.n if done else start + consumed * self.num_replicas
        return {
            "version": SAMPLER_STATE_VERSION,
            "epoch": int(epoch),
            "seed": int(self.seed),
            "shuffle": bool(self.shuffle),
            "drop_last": bool(self.drop_last),
            "n": int(self.n),
            "num_replicas": int(self.num_replicas),
            "position": int(min(position, self.n)),
        }

    def load_state_dict(self, state: Any) -> None:
        """Resume the epoch ``state`` (from ``state_dict``) describes: sets the epoch (the
        dataset's too, when the sampler shares it) and makes the next iterator, only that one,
        yield the rest of the epoch, sharded across this sampler's ranks.

        With the world size the state was saved with, the items are exactly those the
        uninterrupted run would have yielded next. With another, every sample of the epoch not
        yet consumed is yielded once across the ranks (padded to a multiple of the world size
        with the epoch's first samples, or, with ``drop_last``, the last ones cut), and none
        consumed is yielded again but as that padding. ``len(sampler)`` is then the resumed
        iterator's length.

        A state is checked, never trusted (it may come from a file): a state of other anchors
        (``n``), another ``seed`` or ``shuffle``, an unknown version, a missing or unknown key
        or a value of the wrong type is refused with ``ProfileError``."""
        st = _checked_state(state)
        mine_all = (("n", int(self.n)), ("seed", int(self.seed)), ("shuffle", bool(self.shuffle)))
        for key, mine in mine_all:
            if st[key] != mine:
                raise ProfileError(
                    f"the sampler state was saved with {key}={st[key]!r} but this sampler has "
                    f"{key}={mine!r}: it describes another epoch order"
                    + (" (the dataset changed)" if key == "n" else ""),
                    hint="resume with the dataset and sampler arguments of the saved run, or "
                    "start the epoch afresh without load_state_dict",
                )
        self.set_epoch(st["epoch"])
        self._resume = (st["epoch"], st["position"])


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _checked_state(state: Any) -> dict[str, Any]:
    """``state`` checked as a ``PairSampler`` state: a mapping of the known keys, ints and
    bools of the right kind and range."""
    if not isinstance(state, dict):
        raise ProfileError(
            f"a sampler state is a dict (from PairSampler.state_dict), got {type(state).__name__}"
        )
    version = state.get("version", SAMPLER_STATE_VERSION)  # a missing one: told below
    if not _is_int(version) or version != SAMPLER_STATE_VERSION:
        raise ProfileError(
            f"sampler state format version {version!r} is not known (this zjhvo reads version "
            f"{SAMPLER_STATE_VERSION})",
            hint="a newer zjhvo wrote it: upgrade zjhvo, or start the epoch afresh",
        )
    keys = set(_STATE_INTS + _STATE_BOOLS)
    if set(state) != keys:
        raise ProfileError(
            "the sampler state has "
            + ", ".join(
                f"{what} keys {sorted(map(str, ks))}"
                for what, ks in (("unknown", set(state) - keys), ("missing", keys - set(state)))
                if ks
            ),
            hint="pass the dict PairSampler.state_dict returned, unchanged",
        )
    for key in _STATE_INTS:
        if not _is_int(state[key]):
            raise ProfileError(f"sampler state {key} must be an int, got {state[key]!r}")
    for key in _STATE_BOOLS:
        if not isinstance(state[key], bool):
            raise ProfileError(f"sampler state {key} must be true or false, got {state[key]!r}")
    if not 0 <= state["epoch"] < 1 << 63 or state["n"] < 0 or state["num_replicas"] < 1:
        raise ProfileError(
            f"sampler state has epoch={state['epoch']}, n={state['n']}, num_replicas="
            f"{state['num_replicas']}: they must be in [0, 2**63), >= 0 and >= 1"
        )
    if not 0 <= state["position"] <= state["n"]:
        raise ProfileError(
            f"sampler state position {state['position']} is not in [0, n={state['n']}]"
        )
    return dict(state)

"""Mid-epoch resumption of the pair draw (``PairSampler.state_dict`` / ``load_state_dict``).

Checked against independent computations: an uninterrupted run through a real DataLoader
(workers, and simulated DDP ranks), and the epoch's order written here from numpy's
permutation rule and torch's ``DistributedSampler`` sharding; a run stopped after k batches and
resumed in a new sampler (a new process) yields what the uninterrupted run yields after k, and
with another world size every not-yet-consumed sample once (plus the padding), none skipped.
"""

from __future__ import annotations

import json
from collections import Counter
from itertools import cycle, islice

import numpy as np
import pytest
import torch
from conftest import converted_recording
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.utils.data import DataLoader, DistributedSampler

from zjhvo import PairDataset
from zjhvo.datasets import collate
from zjhvo.errors import ProfileError
from zjhvo.pairs import PairSampler

BATCH = 3


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Two short sequences (22 anchors), converted once for the module."""
    d = tmp_path_factory.mktemp("resume")
    for name, seconds, seed in (("a", 6.0, 0), ("b", 5.0, 1)):
        rig = dict(duration_s=seconds, width=96, height=64, seed=seed)
        converted_recording(d / f"{name}.mcap", d / "root", pairs=True, **rig)
    return d / "root"


def make_ds(root):
    return PairDataset(root, split=None, size=(32, 48), seed=7, reverse_prob=0.5)


def loader(ds, sampler, workers=0):
    return DataLoader(
        ds, batch_size=BATCH, sampler=sampler, collate_fn=collate, num_workers=workers
    )


def ids(batch) -> list[tuple]:
    """Per item: sequence, i, j, kind, reversed."""
    return list(
        zip(
            batch["sequence"],
            batch["i"].tolist(),
            batch["j"].tolist(),
            batch["kind"],
            batch["reversed"].tolist(),
            strict=True,
        )
    )


def epoch_order(n: int, seed: int, epoch: int, shuffle: bool) -> list[int]:
    """The epoch's order of the anchors: numpy's PCG64 permutation seeded ``[seed, epoch]``."""
    if not shuffle:
        return list(range(n))
    return [int(x) for x in np.random.Generator(np.random.PCG64([seed, epoch])).permutation(n)]


def first_shards(order: list[int], w: int, drop_last: bool) -> list[list[int]]:
    """``DistributedSampler``'s rule on ``order``: cut to, or padded (cyclically, from the
    start) to, a multiple of ``w``; rank r takes every w-th item from r."""
    n = len(order)
    if drop_last:
        full = order[: n // w * w]
    else:
        full = order + list(islice(cycle(order), -n % w)) if n else []
    return [full[r::w] for r in range(w)]


def resumed_pass(order: list[int], position: int, w: int, drop_last: bool) -> list[int]:
    """The documented rule: the order's rest from ``position``, cut to a multiple of ``w``
    (``drop_last``) or padded to one with the epoch's first items (cyclically)."""
    rest = order[position:]
    if drop_last:
        return rest[: len(rest) // w * w]
    return rest + list(islice(cycle(order), -len(rest) % w)) if rest else []


def json_trip(state: dict) -> dict:
    assert all(type(v) in (int, bool) for v in state.values()), state
    out = json.loads(json.dumps(state))
    assert out == state and all(type(out[k]) is type(state[k]) for k in state)
    return out


def test_a_resumed_loader_with_workers_yields_the_uninterrupted_batches(root):
    epoch, k = 3, 3
    ds = make_ds(root)
    ds.set_epoch(epoch)
    full = list(loader(ds, PairSampler(ds, shuffle=True, seed=11), workers=2))
    assert len(full) == -(-len(ds) // BATCH) > k + 2

    ds2 = make_ds(root)
    s2 = PairSampler(ds2, shuffle=True, seed=11)
    ds2.set_epoch(epoch)
    it = iter(loader(ds2, s2, workers=2))
    first = [next(it) for _ in range(k)]
    del it
    assert [ids(b) for b in first] == [ids(b) for b in full[:k]]
    state = json_trip(s2.state_dict(consumed=k * BATCH))

    ds3 = make_ds(root)  # as a new process would: a new dataset, sampler and loader
    s3 = PairSampler(ds3, shuffle=True, seed=11)
    s3.load_state_dict(state)
    assert ds3.epoch == epoch  # the partner draw of the saved epoch
    resumed_loader = loader(ds3, s3, workers=2)
    assert len(s3) == len(ds) - k * BATCH and len(resumed_loader) == len(full) - k
    resumed = list(resumed_loader)
    assert [ids(b) for b in resumed] == [ids(b) for b in full[k:]]
    for a, b in zip(resumed[:2], full[k : k + 2], strict=True):
        for key in ("images", "T_rel", "flow", "flow_valid"):
            assert torch.equal(a[key], b[key]), key

    ds3.set_epoch(epoch + 1)  # the epoch after: whole, from its start
    fresh = make_ds(root)
    fresh.set_epoch(epoch + 1)
    whole = [ids(b) for b in loader(fresh, PairSampler(fresh, shuffle=True, seed=11))]
    assert [ids(b) for b in loader(ds3, s3)] == whole


@pytest.mark.parametrize("new_world", [2, 1, 3])
def test_ddp_ranks_resume_with_the_same_or_another_world_size(root, new_world):
    world, k, seed, epoch = 2, 2, 5, 1
    ref = make_ds(root)
    n = len(ref)
    key_of = {}  # (sequence, anchor frame) -> index, and each index's partner in this epoch
    for x in range(n):
        name, i, j, kind = ref.partner(x, epoch)
        key_of[(name, i)] = (x, j, kind)

    def anchors(batches) -> list[int]:
        out = []
        for b in batches:
            for name, i, j, kind, rev in ids(b):
                i, j = (j, i) if rev else (i, j)
                x, j_drawn, kind_drawn = key_of[(name, i)]
                assert (j, kind) == (j_drawn, kind_drawn)  # the saved epoch's partner
                out.append(x)
        return out

    full, consumed, states = [], [], []
    for r in range(world):
        ds = make_ds(root)
        ds.set_epoch(epoch)
        full.append(list(loader(ds, PairSampler(ds, seed=seed, num_replicas=world, rank=r))))
        ds = make_ds(root)
        ds.set_epoch(epoch)
        s = PairSampler(ds, seed=seed, num_replicas=world, rank=r)
        it = iter(loader(ds, s))
        consumed.append([next(it) for _ in range(k)])
        states.append(s.state_dict())  # num_workers=0: what the iterator yielded is exact
        assert states[-1] == s.state_dict(consumed=k * BATCH)
    assert all(st == states[0] for st in states)

    state = json_trip(states[0])
    resumed = []
    for r in range(new_world):
        ds = make_ds(root)
        s = PairSampler(ds, seed=seed, num_replicas=new_world, rank=r)
        s.load_state_dict(state)
        resumed.append(list(loader(ds, s)))
        assert len(s) == sum(len(b["i"]) for b in resumed[-1])
    if new_world == world:
        for r in range(world):
            assert [ids(b) for b in resumed[r]] == [ids(b) for b in full[r][k:]]

    order = epoch_order(n, seed, epoch, True)
    p = k * BATCH * world
    assert Counter(x for c in consumed for x in anchors(c)) == Counter(order[:p])
    got = Counter(x for b in resumed for x in anchors(b))
    rest = Counter(order[p:])
    assert not rest - got  # none skipped
    assert sum((got - rest).values()) == -(n - p) % new_world  # only the padding twice
    assert got == Counter(resumed_pass(order, p, new_world, False))
    per_rank = {len(anchors(b)) for b in resumed}
    assert len(per_rank) == 1  # DDP ranks step together


@settings(max_examples=50, deadline=None)
@given(
    n=st.integers(0, 40),
    w=st.integers(1, 5),
    w2=st.integers(1, 5),
    w3=st.integers(1, 5),
    shuffle=st.booleans(),
    drop_last=st.booleans(),
    seed=st.integers(0, 3),
    epoch=st.integers(0, 3),
    data=st.data(),
)
def test_resume_property(n, w, w2, w3, shuffle, drop_last, seed, epoch, data):
    kw = dict(shuffle=shuffle, seed=seed, drop_last=drop_last)

    def samplers(world):
        out = [PairSampler(n, num_replicas=world, rank=r, **kw) for r in range(world)]
        for s in out:
            s.set_epoch(epoch)
        return out

    order = epoch_order(n, seed, epoch, shuffle)
    full = [list(s) for s in samplers(w)]
    assert [[x for x, _ in f] for f in full] == first_shards(order, w, drop_last)
    if not shuffle:
        torch_shards = [
            list(DistributedSampler(range(n), w, r, shuffle=False, drop_last=drop_last))
            for r in range(w)
        ]
        assert [[x for x, _ in f] for f in full] == torch_shards
    assert all(e == epoch for f in full for _, e in f)

    length = len(full[0])
    k = data.draw(st.integers(0, length), label="k")
    states = []
    for s in samplers(w):
        it = iter(s)
        for _ in range(k):
            next(it)
        states.append(json_trip(s.state_dict()))
        assert states[-1] == s.state_dict(consumed=k)
    assert all(x == states[0] for x in states)
    p = n if k == length > 0 else k * w
    assert states[0]["position"] == p and states[0]["epoch"] == epoch

    def resume(state, world):
        out = [PairSampler(n, num_replicas=world, rank=r, **kw) for r in range(world)]
        for s in out:
            s.load_state_dict(state)
        lengths = [len(s) for s in out]
        shards = [list(s) for s in out]
        assert lengths == [len(x) for x in shards] and len(set(lengths)) <= 1
        return out, shards

    new, shards = resume(states[0], w2)
    if w2 == w:
        assert shards == [f[k:] for f in full]
    model = resumed_pass(order, p, w2, drop_last)
    assert [[x for x, _ in sh] for sh in shards] == [model[r::w2] for r in range(w2)]
    got, rest = Counter(x for sh in shards for x, _ in sh), Counter(order[p:])
    if not drop_last:
        assert not rest - got and sum((got - rest).values()) < w2  # none skipped; padding
    else:
        assert not got - rest and sum((rest - got).values()) < w2  # the cut tail only

    k2 = data.draw(st.integers(0, len(shards[0])), label="k2")
    again = [json_trip(s.state_dict(consumed=k2)) for s in new]
    assert all(x == again[0] for x in again)
    _, same = resume(again[0], w2)
    assert same == [sh[k2:] for sh in shards]  # a second resume, same world size: exact
    _, other = resume(again[0], w3)
    p2 = again[0]["position"]
    model = resumed_pass(order, p2, w3, drop_last)
    assert [[x for x, _ in sh] for sh in other] == [model[r::w3] for r in range(w3)]

    whole = first_shards(order, w2, drop_last)
    for s, f in zip(new, whole, strict=True):  # only the loaded iterator resumes
        it = iter(s)  # the same epoch again (no set_epoch): a whole pass
        assert len(s) == len(f) and list(it) == [(x, epoch) for x in f]
        s.set_epoch(epoch + 1)
        assert len(s) == len(first_shards(order, w2, drop_last)[0])


def test_an_iterator_after_set_epoch_to_another_epoch_is_refused():
    s = PairSampler(10, seed=1)
    s.set_epoch(3)
    state = s.state_dict(consumed=4)
    t = PairSampler(10, seed=1)
    t.load_state_dict(state)
    t.set_epoch(4)
    with pytest.raises(ProfileError, match=r"epoch 3 .* epoch 4.*set_epoch\(3\)"):
        iter(t)
    t.set_epoch(3)
    assert [x for x, _ in t] == epoch_order(10, 1, 3, True)[4:]


def test_a_new_epoch_not_started_is_saved_from_its_start():
    s = PairSampler(10, seed=2)
    list(s)
    s.set_epoch(1)  # its iterator not created yet
    assert s.state_dict()["epoch"] == 1 and s.state_dict()["position"] == 0
    assert s.state_dict(consumed=3)["position"] == 3


@pytest.mark.parametrize("consumed", [11, -1, 2.0, True, "3"])
def test_a_consumed_count_out_of_range_or_of_another_type_is_refused(consumed):
    with pytest.raises(ProfileError, match="consumed must be a whole number in"):
        PairSampler(20, num_replicas=2, rank=0).state_dict(consumed=consumed)


BAD_STATES = [
    ("n", 11, r"n=11 but this sampler has n=10.*dataset changed"),
    ("seed", 4, r"seed=4 but this sampler has seed=3"),
    ("shuffle", False, r"shuffle=False but this sampler has shuffle=True"),
    ("version", 2, r"version 2 is not known.*upgrade zjhvo"),
    ("version", "1", r"version '1' is not known"),
    ("epoch", "2", r"epoch must be an int"),
    ("position", 1.5, r"position must be an int"),
    ("position", True, r"position must be an int"),
    ("num_replicas", None, r"num_replicas must be an int"),
    ("shuffle", 1, r"shuffle must be true or false"),
    ("drop_last", "no", r"drop_last must be true or false"),
    ("position", 11, r"position 11 is not in \[0, n=10\]"),
    ("position", -1, r"position -1 is not in"),
    ("epoch", -1, r"epoch=-1.*must be in \[0, 2\*\*63\)"),
    ("epoch", 1 << 63, r"epoch=9223372036854775808.*must be in \[0, 2\*\*63\)"),
    ("num_replicas", 0, r"num_replicas=0: they must be .* and >= 1"),
    ("rank", 0, r"unknown keys \['rank'\]"),
    ("epoch", ..., r"missing keys \['epoch'\]"),
]


@pytest.mark.parametrize(("key", "value", "match"), BAD_STATES)
def test_a_state_of_another_order_version_or_type_is_refused(key, value, match):
    saved = PairSampler(10, seed=3, num_replicas=2, rank=0)
    saved.set_epoch(2)
    state = saved.state_dict(consumed=2)
    if value is ...:
        del state[key]
    else:
        state[key] = value
    s = PairSampler(10, seed=3)
    before = (len(s), list(s), s.epoch)
    with pytest.raises(ProfileError, match=match):
        s.load_state_dict(state)
    assert (len(s), list(s), s.epoch) == before  # a refused state changes nothing


@pytest.mark.parametrize("state", [None, [], "state", {"version": 1}])
def test_what_is_no_state_is_refused(state):
    with pytest.raises(ProfileError, match="a sampler state is a dict|missing keys"):
        PairSampler(10).load_state_dict(state)

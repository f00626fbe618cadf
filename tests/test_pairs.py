"""Pairs: exact semantics against a plain per-frame implementation, the index, the draw, splits."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SMALL, copy_of, recording_path
from hypothesis import given, settings
from hypothesis import strategies as st

from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.errors import PairsError, ProfileError
from zjhvo.layout.root import Root
from zjhvo.pairs import (
    PairIndex,
    PairOptions,
    PairSampler,
    build_pairs,
    compute_pairs,
    draw_partners,
    load_pair_index,
    load_split,
    split_sequences,
)
from zjhvo.pairs.sampler import stable_key
from zjhvo.synth import RigOptions, synthesize


def reference_pairs(frame, t_ns, xyz, q, has, opt: PairOptions):
    """The rules of DESIGN, one frame at a time, with full 4x4 matrices."""
    from zjhvo.geometry import make_T

    T = make_T(xyz, q)
    sel = [k for k in range(len(frame)) if frame[k] % opt.stride == 0 and has[k]]
    out = {}
    for a in sel:
        for b in sel:
            if a == b or abs(int(t_ns[b]) - int(t_ns[a])) > round(opt.window_s * 1e9):
                continue
            if np.linalg.norm(xyz[a] - xyz[b]) > opt.max_dist_m:
                continue
            T_rel = np.linalg.inv(T[b]) @ T[a]
            yaw = abs(np.degrees(np.arctan2(T_rel[1, 0], T_rel[0, 0])))
            if yaw > opt.high_deg[1]:
                continue
            kind = "high" if yaw >= opt.high_deg[0] else "standard"
            out[(int(frame[a]), int(frame[b]))] = (kind, T_rel[0, 3], T_rel[1, 3], yaw)
    return out


def _traj(draw_yaw, n, seed, stop_frac, dup):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.integers(0 if dup else 1, 3_000_000_000, n)).astype(np.int64)
    step = rng.normal(0, 0.8, (n, 2)) * (rng.random((n, 1)) > stop_frac)
    xy = np.cumsum(step, 0)
    yaw = np.cumsum(draw_yaw)
    xyz = np.column_stack([xy, rng.normal(0, 0.01, n)])
    q = np.column_stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)])
    return np.arange(n), t, xyz, q


def _near_boundaries(yaw_deg_steps):
    return np.radians(np.asarray(yaw_deg_steps))


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 60),
    seed=st.integers(0, 10_000),
    stop_frac=st.sampled_from([0.0, 0.5, 0.9]),
    dup=st.booleans(),
    stride=st.sampled_from([1, 2, 8]),
    yaw_mode=st.sampled_from(["random", "near15", "near45", "spin"]),
)
def test_pairs_match_the_plain_rules(n, seed, stop_frac, dup, stride, yaw_mode):
    rng = np.random.default_rng(seed + 1)
    if yaw_mode == "random":
        steps = rng.normal(0, 0.3, n)
    elif yaw_mode == "spin":  # pure rotation in place at large rates
        steps = rng.uniform(-1.5, 1.5, n)
    else:
        b = 15.0 if yaw_mode == "near15" else 45.0
        steps = _near_boundaries(
            np.where(rng.random(n) < 0.5, b + rng.uniform(-1e-4, 1e-4, n), 0.0)
        )
        steps *= np.where(rng.random(n) < 0.5, 1, -1) * (rng.random(n) < 0.7)
    frame, t, xyz, q = _traj(steps, n, seed, stop_frac, dup)
    has = rng.random(n) > 0.1
    opt = PairOptions(stride=stride, window_s=8.0, max_dist_m=3.0)
    got = compute_pairs(
        frame,
        t,
        xyz,
        q,
        has,
        opt,
        chunk_candidates=int(rng.integers(1, 50)),
        block=[None, 1, 2, 3, 8, 32][int(rng.integers(0, 6))],
    )
    ref = reference_pairs(frame, t, xyz, q, has, opt)
    keys = list(zip(got["i"].tolist(), got["j"].tolist(), strict=True))
    assert keys == sorted(keys)
    assert set(keys) == set(ref)
    for k, (i, j) in enumerate(keys):
        kind, tx, ty, yaw = ref[(i, j)]
        assert got["kind"][k] == kind
        assert got["tx"][k] == pytest.approx(tx, abs=1e-9) and got["ty"][k] == pytest.approx(
            ty, abs=1e-9
        )
        assert got["yaw_deg"][k] == pytest.approx(yaw, abs=1e-9)
        assert got["dt_s"][k] == pytest.approx((t[j] - t[i]) / 1e9)


def test_inclusive_bounds_exactly():
    # frames exactly 60 s and exactly 4 m apart are pairs; 1 ns / 1 um further are not
    t = np.array([0, 60_000_000_000, 60_000_000_001, 60_000_000_002], dtype=np.int64)
    xyz = np.array([[0, 0, 0], [4.0, 0, 0], [4.0, 4.000001, 0], [4.0, 4.0, 0]], float)
    q = np.tile([0, 0, 0, 1.0], (4, 1))
    got = compute_pairs(np.arange(4), t, xyz, q, np.ones(4, bool), PairOptions(stride=1))
    pairs = sorted(zip(got["i"].tolist(), got["j"].tolist(), strict=True))
    assert pairs == [(0, 1), (1, 0), (1, 3), (2, 3), (3, 1), (3, 2)]


@pytest.fixture
def root(tmp_path, root_template):
    return copy_of(root_template, tmp_path)


@pytest.fixture(scope="module")
def root_template(tmp_path_factory):
    d = tmp_path_factory.mktemp("pairs")
    opts = RigOptions(**{**SMALL, "duration_s": 30.0, "width": 96, "height": 60})
    truth = synthesize(recording_path(d, "mcap-ros2"), "mcap-ros2", opts)
    convert([truth.path], d / "out", ConvertOptions(progress=False))
    return d / "out"


def test_a_rebuild_without_plots_leaves_no_stale_picture_or_checksum(root):
    """pairs_stats.png describes the pairs it was drawn from: a rebuild with other options and
    no plots removes it, and checksums.sha256 forgets it (validate stays clean)."""
    from zjhvo.validation import validate

    build_pairs(root, progress=False, plots=True)
    seq = next(p for p in root.iterdir() if p.is_dir())
    assert (seq / "pairs_stats.png").is_file()
    assert "pairs_stats.png" in (seq / "checksums.sha256").read_text()
    build_pairs(root, options=PairOptions(stride=4), overwrite=True, progress=False, plots=False)
    assert not (seq / "pairs_stats.png").exists()
    assert "pairs_stats.png" not in (seq / "checksums.sha256").read_text()
    assert validate(root) == []


def test_build_pairs_is_idempotent_and_guards_parameters(root):
    s1 = build_pairs(root, progress=False)
    assert s1[0].status == "built" and s1[0].pairs_high > 0 and s1[0].pairs_standard > 0
    assert build_pairs(root, progress=False, plots=False)[0].status == "unchanged"
    with pytest.raises(PairsError, match="other parameters"):
        build_pairs(root, options=PairOptions(stride=4), progress=False)
    assert (
        build_pairs(
            root, options=PairOptions(stride=4), overwrite=True, plots=False, progress=False
        )[0].status
        == "built"
    )
    seq = next(iter(Root(root)))
    assert not (
        seq.dir / "pairs_stats.png"
    ).exists()  # it described the stride-8 pairs: gone, not stale
    assert build_pairs(root, options=PairOptions(stride=4), progress=False)[0].status == "repaired"
    assert (
        seq.dir / "pairs_stats.png"
    ).is_file()  # asked for again: made, with the pairs it describes
    from zjhvo.validation import validate

    assert validate(root) == []
    import pyarrow.parquet as pq

    from zjhvo.layout.schema import check_table

    assert check_table("pairs", pq.read_schema(seq.dir / "pairs.parquet")) == []


def test_stale_index_is_detected(root):
    build_pairs(root, progress=False, plots=False)
    seq = next(iter(Root(root)))
    idx = load_pair_index(seq)
    assert isinstance(idx, PairIndex)
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = seq.dir / "frames.parquet"  # the frames change under the index (e.g. a re-conversion)
    t = pq.read_table(path)
    t = t.set_column(t.column_names.index("x"), "x", pa.array(t.column("x").to_numpy() + 1.0))
    pq.write_table(t, path)
    with pytest.raises(PairsError, match="stale"):
        load_pair_index(Root(root)[seq.name])
    with pytest.raises(PairsError, match="frames changed"):
        build_pairs(root, progress=False, plots=False)


def test_index_partners_match_table(root):
    import pyarrow.parquet as pq

    build_pairs(root, progress=False, plots=False)
    seq = next(iter(Root(root)))
    idx = load_pair_index(seq)
    t = pq.read_table(seq.dir / "pairs.parquet").to_pydict()
    for f in idx.anchors()[:10]:
        for kind in ("high", "standard"):
            want = sorted(
                j for i, j, k in zip(t["i"], t["j"], t["kind"], strict=True) if i == f and k == kind
            )
            assert idx.partners(int(f), kind).tolist() == want


def test_draw_is_70_30_and_pure():
    n = 200_000
    key = stable_key("seq", np.arange(n))
    use_high, pick = draw_partners(np.full(n, 4), np.full(n, 9), key, seed=0, epoch=0)
    assert abs(use_high.mean() - 0.7) < 0.005
    assert set(np.unique(pick[use_high])) == {0, 1, 2, 3}
    again = draw_partners(np.full(n, 4), np.full(n, 9), key, seed=0, epoch=0)
    assert np.array_equal(again[0], use_high) and np.array_equal(again[1], pick)
    other = draw_partners(np.full(n, 4), np.full(n, 9), key, seed=0, epoch=1)
    assert not np.array_equal(other[1], pick)
    uh, pk = draw_partners(
        np.array([0, 3, 0]), np.array([2, 0, 0]), stable_key("s", np.arange(3)), 0, 0
    )
    assert (
        uh.tolist() == [False, True, False]
        and pk[2] == -1
        and pk[0] in (0, 1)
        and pk[1] in (0, 1, 2)
    )


def test_sampler_shards_like_distributed_sampler():
    shards = [list(PairSampler(10, shuffle=True, seed=1, num_replicas=3, rank=r)) for r in range(3)]
    idx = sorted(i for s in shards for i, _ in s)
    assert len(idx) == 12 and set(idx) == set(range(10))
    s = PairSampler(10, seed=1, num_replicas=1, rank=0)
    a = list(s)
    s.set_epoch(1)
    b = list(s)
    assert [i for i, _ in a] != [i for i, _ in b] and all(e == 1 for _, e in b)


def test_default_split_is_the_papers_and_says_its_assumption():
    sp = load_split("paper")
    assert len(sp["train"]) == 8 and len(sp["test"]) == 4
    assert "assum" in sp["assumption"]
    names = [f"Floor_{f}_traj_{k}" for f in ("00", "01", "04", "09") for k in (1, 2, 3)]
    assert split_sequences(sp, names, "test") == [
        "Floor_00_traj_3",
        "Floor_01_traj_3",
        "Floor_04_traj_3",
        "Floor_09_traj_3",
    ]
    with pytest.raises(ProfileError, match="no split"):
        load_split("nope")


def test_indices_filter_by_kind_and_sequence(root):
    from zjhvo.pairs import load_pair_indices

    build_pairs(root, progress=False, plots=False)
    name = Root(root).names[0]
    both = load_pair_indices(root, sequences=[name])[name]
    high = load_pair_indices(root, kind="high")[name]
    assert high.counts("standard").sum() == 0
    assert np.array_equal(high.counts("high"), both.counts("high"))
    with pytest.raises(PairsError, match="kind must be"):
        load_pair_indices(root, kind="huge")


def test_exact_15_and_45_degree_turns_count_as_inside():
    yaw = np.radians([0.0, 15.0, 45.0, 60.0])
    q = np.column_stack([np.zeros(4), np.zeros(4), np.sin(yaw / 2), np.cos(yaw / 2)])
    t = np.arange(4, dtype=np.int64) * 1_000_000_000
    got = compute_pairs(
        np.arange(4), t, np.zeros((4, 3)), q, np.ones(4, bool), PairOptions(stride=1)
    )
    kinds = {(int(i), int(j)): k for i, j, k in zip(got["i"], got["j"], got["kind"], strict=True)}
    assert (
        kinds[(0, 1)] == "high" and kinds[(0, 2)] == "high" and kinds[(2, 3)] == "high"
    )  # 15, 45, 15 deg
    assert (0, 3) not in kinds and kinds[(1, 3)] == "high"

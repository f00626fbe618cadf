"""``zjhvo migrate`` on crafted schema-1 roots: a root from elsewhere is rewritten in place, so
a damaged or hostile one must be refused before anything is rewritten: within seconds, under
1 GiB, a clear error naming the file (exit 1 or 2, a ``ZjhvoError`` in Python), and every byte of
the root as it was. Each case runs in its own forked process (``forkcases``)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import forkcases
import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

import zjhvo.migration  # noqa: F401 - loaded once, before the cases fork
from zjhvo.cli import main
from zjhvo.errors import ZjhvoError
from zjhvo.migration import migrate

V1 = Path(__file__).parent / "data" / "v1_root"
SEQ = "rec_a"
LIMIT_S = 20


def _digest(root: Path) -> dict[str, str]:
    """Every file of ``root`` (not the lock) and its sha256; FIFOs as ``fifo``."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.name == ".zjhvo.lock":
            continue
        if p.is_fifo():
            out[rel] = "fifo"
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def check_migrate(root: str) -> dict:
    before = _digest(Path(root))
    try:
        migrate(root)
        api = "ok"
    except ZjhvoError as err:
        api = f"{type(err).__name__}: {err}"
    res = CliRunner().invoke(main, ["migrate", root])
    escaped = res.exception is not None and not isinstance(res.exception, SystemExit)
    return {
        "api": api,
        "exit": res.exit_code,
        "output": res.output[-2000:],
        "escaped": repr(res.exception) if escaped else None,
        "unchanged": _digest(Path(root)) == before,
    }


# --------------------------------------------------------------------------------- damages
def _resum(seq: Path) -> None:
    """checksums.sha256 rewritten for the damaged files: the damage's own error, not a mismatch."""
    lines = []
    for line in (seq / "checksums.sha256").read_text().splitlines():
        digest, _, name = line.partition("  ")
        p = seq / name
        if p.is_file():
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
        lines.append(f"{digest}  {name}")
    (seq / "checksums.sha256").write_text("\n".join(lines) + "\n")


def _fifo(name: str) -> Callable[[Path], None]:
    def damage(seq: Path) -> None:
        (seq / name).unlink()
        os.mkfifo(seq / name)

    return damage


def _h5(edit: Callable[[h5py.File], None]) -> Callable[[Path], None]:
    def damage(seq: Path) -> None:
        with h5py.File(seq / "images.h5", "a") as h:
            edit(h)
        _resum(seq)

    return damage


def _cam(h: h5py.File) -> str:
    return json.loads(h.attrs["cameras"])[0]


def _replace(h: h5py.File, name: str, **kw: object) -> None:
    attrs = dict(h[name].attrs)
    del h[name]
    h.create_dataset(name, **kw).attrs.update(attrs)


def _images_declare_3e8(h: h5py.File) -> None:
    c = _cam(h)
    _replace(
        h, f"{c}/jpeg", shape=(300_000_000,), dtype=h5py.vlen_dtype(np.uint8), chunks=(1 << 16,)
    )


def _stamps_declare_3e8(h: h5py.File) -> None:
    _replace(h, f"{_cam(h)}/t_ns", shape=(300_000_000,), dtype="i8", chunks=True)


def _pairs_bomb(seq: Path) -> None:
    """pairs.parquet: 4 million copies of its first row (a few MB on disk)."""
    p = seq / "pairs.parquet"
    meta = {k: v for k, v in pq.read_metadata(p).metadata.items() if k != b"ARROW:schema"}
    t = pq.read_table(p)
    schema = t.schema.with_metadata(meta)  # the build's metadata kept: only the rows lie
    block = pa.Table.from_arrays(
        [pa.repeat(col[0], 1_000_000) for col in t.slice(0, 1).columns], schema=schema
    )
    with pq.ParquetWriter(p, schema, compression="zstd") as w:
        for _ in range(4):
            w.write_table(block)
    _resum(seq)


def _sequence_cameras(seq: Path) -> None:
    doc = json.loads((seq / "sequence.json").read_text())
    doc["cameras"][0] = "../../elsewhere"
    (seq / "sequence.json").write_text(json.dumps(doc))
    _resum(seq)


def _checksum_escape(seq: Path) -> None:
    with (seq / "checksums.sha256").open("a") as f:
        f.write(f"{'0' * 64}  ../../../../etc/hostname\n")


def _calibration_laughs(seq: Path) -> None:
    lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    for k in range(1, 9):
        prev = chr(ord("a") + k - 1)
        cur = chr(ord("a") + k)
        lines.append(f"{cur}: &{cur} [*{prev},*{prev},*{prev},*{prev},*{prev},*{prev},*{prev}]")
    lines.append("cameras: *i")
    (seq / "calibration.yaml").write_text("\n".join(lines) + "\n")
    _resum(seq)


def _link_out(seq: Path) -> None:
    p = seq / "pairs_stats.png"
    p.unlink()
    p.symlink_to("/etc/hostname")


# name: (damage of rec_a, what the error says)
CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "fifo-images": (_fifo("images.h5"), "FIFO"),
    "fifo-pairs": (_fifo("pairs.parquet"), "FIFO"),
    "fifo-sequence-json": (_fifo("sequence.json"), "not a regular file"),
    "images-declare-3e8": (_h5(_images_declare_3e8), "300000000"),
    "stamps-declare-3e8": (_h5(_stamps_declare_3e8), "300000000"),
    "pairs-bomb": (_pairs_bomb, "4000000"),
    "hostile-camera-name": (_sequence_cameras, "camera names"),
    "checksums-escape": (_checksum_escape, "not a file of this folder"),
    "calibration-aliases": (_calibration_laughs, "alias"),
    "link-out-of-the-root": (_link_out, "symbolic link"),
}


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    base = tmp_path_factory.mktemp("migrate")
    roots = {}
    for name, (damage, _) in CASES.items():
        root = base / name
        shutil.copytree(V1, root)
        damage(root / SEQ)
        roots[name] = str(root)
    return forkcases.run_cases(roots, "test_untrusted_migrate:check_migrate", LIMIT_S)


@pytest.mark.parametrize("name", list(CASES))
def test_a_crafted_schema_1_root_is_refused_before_anything_is_rewritten(name, outcomes):
    out = outcomes[name]
    text = CASES[name][1]
    assert "crash" not in out and out["escaped"] is None, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < forkcases.GIB, out
    assert out["exit"] in (1, 2) and out["api"] != "ok", out
    assert SEQ in out["output"] and text in out["output"], out
    assert out["unchanged"], out  # every byte as it was: nothing migrated, nothing lost

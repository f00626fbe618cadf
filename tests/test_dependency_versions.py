"""Behaviour of the dependencies that zjhvo relies on and that changed between releases its
version ranges allow; each test sits where zjhvo depends on it, and passes both in the newest
environment (.ci/run) and at the lower bounds (.ci/lowest.sh, .ci/constraints-lowest.txt).

- pyarrow: ``DataType.to_pandas_dtype`` imports pandas (no dependency of zjhvo) before some
  release after 20; Parquet dictionary columns read back with their int8 indices from 20.0.
- OpenCV: a JPEG cut short does not decode from 4.11 (4.10 and earlier return the image with the
  missing part filled grey); ``validate --decode`` and the datasets count on that.
- numpy 2: a numpy scalar's repr is ``np.float64(1.5)``; zjhvo's JSON holds plain numbers.
- click 8.2: ``CliRunner`` keeps stderr apart from stdout (the suite reads ``result.stderr``).
- rosbags 0.11.6: the decompressors zjhvo bounds (``zjhvo.read.bounded``) are where it looks.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


# ------------------------------------------------------------------------------------- pyarrow
def test_tables_are_written_and_read_without_pandas(tmp_path: Path) -> None:
    """The Parquet tables (frames.parquet through ``write_table``, pairs.parquet through
    ``PairsWriter``) are written and read back as numpy where pandas (no dependency of zjhvo)
    is not installed: a fresh interpreter that cannot import it."""
    code = r"""
import importlib.abc, sys
from pathlib import Path


class NoPandas(importlib.abc.MetaPathFinder):  # as where pandas is not installed
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "pandas":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)


sys.meta_path.insert(0, NoPandas())
import numpy as np, pyarrow as pa, pyarrow.parquet as pq
from zjhvo.layout.tables import read_columns, numpy_dtype, write_table
from zjhvo.layout.pairs_table import PairsWriter, read_pairs, read_pairs_meta

d = Path(sys.argv[1])
k = 5
frames = {c: np.linspace(0, 1, k) for c in ("x", "y", "z", "qx", "qy", "qz", "qw", "yaw")}
frames.update(frame=np.arange(k, dtype=np.int32), t_ns=np.arange(k, dtype=np.int64) * 10**12,
              has_pose=np.array([True, False, True, True, False]))
write_table(d / "frames.parquet", "frames", frames)
got = read_columns(d / "frames.parquet")
assert [str(got[c].dtype) for c in ("frame", "t_ns", "x", "has_pose")] == [
    "int32", "int64", "float64", "bool"], got
assert got["t_ns"][-1] == 4 * 10**12 and got["has_pose"].tolist() == frames["has_pose"].tolist()
for t, want in ((pa.int8(), "int8"), (pa.int32(), "int32"), (pa.int64(), "int64"),
                (pa.uint16(), "uint16"), (pa.float32(), "float32"), (pa.float64(), "float64")):
    assert numpy_dtype(t) == np.dtype(want), (t, numpy_dtype(t))
n = 7
w = PairsWriter(d / "pairs.parquet")
w.write({
    "i": np.arange(n), "j": np.arange(n) + 1, "dt_s": np.full(n, 0.5), "dist_m": np.ones(n),
    "yaw_deg": np.zeros(n), "tx": np.ones(n), "ty": np.zeros(n), "dyaw": np.zeros(n),
    "high": np.arange(n) % 2 == 1,
})
w.finish({"summary": {"pairs": n}})
p = read_pairs(d / "pairs.parquet")
assert p["i"].dtype == np.int32 and p["dt_s"].dtype == np.float32, p
assert p["high"].tolist() == [k % 2 == 1 for k in range(n)]
assert read_pairs_meta(d / "pairs.parquet") == {"summary": {"pairs": n}}
print("ok", "pandas" in sys.modules)
"""
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["ok", "False"], out.stdout


def test_pairs_kind_reads_back_as_the_schema_types_it(tmp_path: Path) -> None:
    """pairs.parquet's ``kind`` is a dictionary with int8 indices as read back by pyarrow
    itself (pyarrow 20 reads the stored Arrow index type; 19 and earlier say int32), so that
    ``validate`` finds nothing to say about a freshly written file."""
    import pyarrow.parquet as pq

    from zjhvo.layout.pairs_table import PairsWriter
    from zjhvo.layout.schema import check_table

    w = PairsWriter(tmp_path / "pairs.parquet")
    n = 3
    w.write(
        {
            **{k: np.zeros(n) for k in ("dt_s", "dist_m", "yaw_deg", "tx", "ty", "dyaw")},
            "i": np.arange(n),
            "j": np.arange(n) + 1,
            "high": np.array([True, False, True]),
        }
    )
    w.finish({})
    schema = pq.read_schema(tmp_path / "pairs.parquet")
    assert str(schema.field("kind").type) == "dictionary<values=string, indices=int8, ordered=0>"
    assert check_table("pairs", schema) == []


# -------------------------------------------------------------------------------------- OpenCV
def _scene(h: int = 64, w: int = 96) -> np.ndarray:
    """A smooth BGR picture (JPEG's good case: the round-trip error is small and stable)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([x * 255 / w, y * 255 / h, 128 + 60 * np.sin(x / 7) * np.cos(y / 5)], -1)
    return np.clip(img, 0, 255).astype(np.uint8)


def _sampling_factors(jpeg: bytes) -> list[int]:
    """The per-component sampling bytes of a baseline/progressive JPEG's frame header."""
    k = 2
    while k + 4 <= len(jpeg):
        assert jpeg[k] == 0xFF, "not a marker"
        marker, length = jpeg[k + 1], int.from_bytes(jpeg[k + 2 : k + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2):
            count = jpeg[k + 9]
            return [jpeg[k + 10 + 3 * c + 1] for c in range(count)]
        k += 2 + length
    raise AssertionError("no SOF marker")


def test_jpeg_encode_decode_round_trip_as_conversion_stores_it() -> None:
    """``pixels.encode`` (raw topics, release trees) writes a 4:4:4 JPEG at the quality asked,
    that decodes to the same size, close to the original, full size and reduced (the datasets'
    ``IMREAD_REDUCED_COLOR_f`` path gives exactly 1/f); 16-bit images become lossless PNG."""
    import cv2

    from zjhvo.datasets.decode import decode_bgr
    from zjhvo.read.codecs import has_codec
    from zjhvo.read.pixels import encode

    img = _scene()
    data, codec = encode(img, "jpeg", quality=95)
    assert codec == "jpeg" and has_codec(data, "jpeg")
    assert _sampling_factors(data) == [0x11, 0x11, 0x11]  # no chroma subsampling
    back = decode_bgr(data, (96, 64), None)
    assert back.shape == img.shape and back.dtype == np.uint8
    assert np.abs(back.astype(int) - img).mean() < 2.0
    assert decode_bgr(data, (96, 64), (32, 48)).shape == (32, 48, 3)  # reduced by 2 in libjpeg
    assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_COLOR_2).shape == (
        32,
        48,
        3,
    )
    deep = (np.arange(64 * 96, dtype=np.uint16).reshape(64, 96) * 7) % 65535
    png, codec = encode(deep.astype(np.uint16), "jpeg")
    assert codec == "png" and has_codec(png, "png")
    assert np.array_equal(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED), deep)


@pytest.mark.parametrize("cut", [2, 100, 2000])
def test_a_jpeg_cut_short_does_not_decode(cut: int) -> None:
    """A JPEG missing its last bytes (a short write or copy) is refused, not returned with the
    rest filled grey: ``validate --decode`` reports it and the datasets raise, full size and
    reduced (OpenCV 4.11 and later; 4.10 decoded it)."""
    import cv2

    from zjhvo.datasets.decode import decode_bgr
    from zjhvo.errors import LayoutError
    from zjhvo.read.pixels import encode

    data, _ = encode(_scene(), "jpeg", quality=95)
    short = np.frombuffer(data[:-cut], np.uint8)
    assert cv2.imdecode(short, cv2.IMREAD_UNCHANGED) is None
    with pytest.raises(LayoutError, match="does not decode"):
        decode_bgr(short, (96, 64), None)
    with pytest.raises(LayoutError, match="does not decode"):
        decode_bgr(short, (96, 64), (32, 48))


# --------------------------------------------------------------------------------------- numpy
def _plain(obj: object) -> bool:
    """Whether ``obj`` holds only what ``json`` itself makes: dict, list, str, int, float,
    bool, None (numpy scalars are none of these, however they print)."""
    if isinstance(obj, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in obj.items())
    if isinstance(obj, list):
        return all(_plain(v) for v in obj)
    return obj is None or type(obj) in (str, int, float, bool)


def test_strict_json_gives_plain_numbers_whatever_numpy_prints() -> None:
    from zjhvo.evaluation.run import strict_json

    doc = strict_json(
        {
            "f": np.float64(1.5),
            "g": np.float32(0.25),
            "i": np.int64(3),
            "b": np.bool_(True),
            "a": np.arange(3, dtype=np.int32),
            "nan": np.float64("nan"),
            "t": (np.uint8(7), np.float16(2.0)),
        }
    )
    assert doc == {
        "f": 1.5,
        "g": 0.25,
        "i": 3,
        "b": True,
        "a": [0, 1, 2],
        "nan": None,
        "t": [7, 2.0],
    }
    assert _plain(doc)
    text = json.dumps(doc, allow_nan=False)
    assert "np." not in text and "float64" not in text and "int64" not in text


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import converted_recording

    d = tmp_path_factory.mktemp("versions")
    return converted_recording(
        d / "rec.mcap", d / "root", pairs=True, duration_s=12.0, width=64, height=40
    )


def test_json_that_zjhvo_writes_holds_plain_numbers(tiny_root: Path, tmp_path: Path) -> None:
    """``--json`` of info, validate and eval, the eval report, sequence.json and zjhvo.json and
    pairs.parquet's metadata: strict JSON of plain numbers, no ``np.float64(...)`` anywhere."""
    import pyarrow.parquet as pq
    from click.testing import CliRunner

    from zjhvo.cli import main

    seq = next(p.name for p in tiny_root.iterdir() if (p / "sequence.json").is_file())
    tum = tmp_path / "pred.tum"
    r = CliRunner().invoke(main, ["export-tum", str(tiny_root), seq, "-o", str(tum)])
    assert r.exit_code == 0, r.output
    texts = {}
    for args in (
        ["info", str(tiny_root), "--json"],
        ["validate", str(tiny_root), "--json"],
        ["eval", seq, str(tum), "--root", str(tiny_root), "--preset", "short", "--json"],
    ):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, (args, r.output)
        texts[args[0]] = r.stdout
    r = CliRunner().invoke(
        main,
        ["eval", seq, str(tum), "--root", str(tiny_root), "--preset", "short"]
        + ["-o", str(tmp_path / "report.json")],
    )
    assert r.exit_code == 0, r.output
    texts["report.json"] = (tmp_path / "report.json").read_text()
    texts["sequence.json"] = (tiny_root / seq / "sequence.json").read_text()
    texts["zjhvo.json"] = (tiny_root / "zjhvo.json").read_text()
    texts["pairs meta"] = (
        pq.read_metadata(tiny_root / seq / "pairs.parquet").metadata[b"zjhvo"].decode()
    )
    for name, text in texts.items():
        doc = json.loads(text, parse_constant=_no_constant)
        assert _plain(doc), name
        for bad in ("np.", "float64(", "float32(", "int64(", "int32(", "bool_("):
            assert bad not in text, (name, bad)
    ate = json.loads(texts["eval"])["sequences"][seq]
    assert any(isinstance(v, float) and math.isfinite(v) for v in _leaves(ate))


def _no_constant(c: str) -> None:
    raise AssertionError(f"{c} in JSON (strict JSON says null)")


def _leaves(obj: object) -> list[object]:
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _leaves(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in _leaves(v)]
    return [obj]


# --------------------------------------------------------------------------------------- click
def test_errors_go_to_stderr_apart_from_stdout(tmp_path: Path) -> None:
    """The one ``error: ...`` line of bad input is on stderr and stdout stays empty, as the
    suite's ``CliRunner`` checks read it (``result.stderr``: click 8.2)."""
    from click.testing import CliRunner

    from zjhvo.cli import main

    r = CliRunner().invoke(main, ["info", str(tmp_path / "nowhere")])
    assert r.exit_code == 2
    assert r.stdout == ""
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr


# ------------------------------------------------------------------------------------- rosbags
def test_the_rosbags_decompressors_zjhvo_bounds_are_where_it_looks() -> None:
    """``rosbags_limits`` swaps rosbags' ROS1 chunk decompressors, its MCAP-storage chunk
    decompressors and the ``zstd`` module its ROS2 reader calls; a rosbags release that lays
    them out otherwise would leave them unbounded without a word (before 0.11.6 the ROS2 reader
    called ``zstandard`` directly)."""
    import importlib

    from zjhvo.read import bounded

    r1 = importlib.import_module("rosbags.rosbag1.reader")
    mcap = importlib.import_module("rosbags.rosbag2.storage_mcap")
    r2 = importlib.import_module("rosbags.rosbag2.reader")
    before = (dict(r1.decompressors), dict(mcap.DECOMPRESSORS), r2.zstd)
    assert {"bz2", "lz4"} <= set(before[0]) and {"lz4", "zstd"} <= set(before[1])
    with bounded.rosbags_limits(1 << 20):
        assert all(r1.decompressors[k] is not before[0][k] for k in ("bz2", "lz4"))
        assert all(mcap.DECOMPRESSORS[k] is not before[1][k] for k in ("lz4", "zstd"))
        assert isinstance(r2.zstd, bounded._BoundedZstdModule)
        with pytest.raises(bounded.DecompressionLimitError):
            r2.zstd.decompress(_zstd_of(b"\0" * (2 << 20)))
    assert (dict(r1.decompressors), dict(mcap.DECOMPRESSORS), r2.zstd) == before


def _zstd_of(data: bytes) -> bytes:
    import zstandard

    return zstandard.ZstdCompressor().compress(data)

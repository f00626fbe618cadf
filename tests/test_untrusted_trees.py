"""Crafted source trees (KITTI odometry, NCLT, Oxford RobotCar, the release's image folders), each
a small valid tree with one file made hostile: a link out of the tree, a FIFO or folder in a
file's place, a 100 MB line, NaN / infinite / huge numbers, stamps that repeat or go back, image
files that are decompression bombs, huge or no images. ``zjhvo convert`` (and ``zjhvo inspect``,
which reads the same files) must end within seconds, its peak memory under 1 GiB, with a clear
error naming the file (exit 1: the sequence failed; exit 2: bad input), never a hang, a
traceback, exit 3 or a conversion that stores the damage; the root it converts into, which holds
a good sequence, still validates.

Each case runs in its own forked process (``forkcases``): its peak memory and time are its own,
and a case still running after ``LIMIT_S`` is killed and reported as a hang.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import forkcases
import numpy as np
import pytest
from click.testing import CliRunner
from published_formats import write_kitti, write_nclt, write_oxford

import zjhvo.conversion.convert  # noqa: F401 - loaded once, before the cases fork
import zjhvo.inspection  # noqa: F401
from zjhvo.cli import main
from zjhvo.synth import RigOptions, synthesize_release

LIMIT_S = 20
GIB = forkcases.GIB
LONG_BYTES = 100 << 20  # one line without a newline
BOMB_SIDE = 30_000  # 900 Mpx: under OpenCV's own 2**30-pixel ceiling, 2.7 GB decoded in colour


# ------------------------------------------------------------------- checks (in a forked child)
def check_convert(arg: dict) -> dict:
    run = CliRunner().invoke(main, ["convert", arg["src"], "-o", arg["root"], "--no-progress"])
    out = {"exit": run.exit_code, "output": run.output[-3000:]}
    if run.exception is not None and not isinstance(run.exception, SystemExit):
        out["escaped"] = f"{type(run.exception).__name__}: {run.exception}"
    out["validate"] = CliRunner().invoke(main, ["validate", arg["root"]]).exit_code
    out["dropped"] = {}  # frames dropped per reason, over the root's sequences
    for doc in Path(arg["root"]).glob("*/sequence.json"):
        for why, n in json.loads(doc.read_text())["counts"]["dropped_frames"].items():
            out["dropped"][why] = out["dropped"].get(why, 0) + n
    return out


def check_inspect(src: str) -> dict:
    run = CliRunner().invoke(main, ["inspect", src])
    out = {"exit": run.exit_code, "output": run.output[-3000:]}
    if run.exception is not None and not isinstance(run.exception, SystemExit):
        out["escaped"] = f"{type(run.exception).__name__}: {run.exception}"
    return out


# ---------------------------------------------------------------------------- the valid trees
# the files of each format (relative to the tree converted) that the cases damage
KITTI = {
    "calib": "dataset/sequences/00/calib.txt",
    "times": "dataset/sequences/00/times.txt",
    "poses": "dataset/poses/00.txt",
    "camdir": "dataset/sequences/00/image_2",
}
DATE = "2012-02-02"
NCLT = {
    "gt": f"{DATE}/ground_truth/groundtruth_{DATE}.csv",
    "K": "cam_params/K_cam5.csv",
    "x": "cam_params/x_lb3_c5.csv",
    "params": "cam_params",
    "camdir": f"{DATE}/lb3_u_s_384/Cam5",
}
RUN = "2019-01-11-12-26-55"
OXFORD = {
    "ts": f"{RUN}/mono_rear.timestamps",
    "ins": f"{RUN}/gps/ins.csv",
    "ext": "extrinsics/ins.txt",
    "ext_cam": "extrinsics/mono_rear.txt",
    "model": "models/mono_rear.txt",
    "lut": "models/mono_rear_distortion_lut.bin",
    "models": "models",
    "camdir": f"{RUN}/mono_rear",
}
TRAJ = "ZJH-VO/Floor_00/traj_1"
RELEASE = {
    "pose": f"{TRAJ}/tum_gt.txt",
    "calib": "ZJH-VO/calibration.yaml",
    "camdir": f"{TRAJ}/cam_left",
}
FORMATS = {"kitti": KITTI, "nclt": NCLT, "oxford": OXFORD, "release": RELEASE}


def _write(fmt: str, base: Path, other: bool = False) -> str:
    """A valid tree of ``fmt`` under ``base``; the path to convert (relative to ``base``).
    ``other``: one of another sequence name (for the good root)."""
    if fmt == "kitti":
        write_kitti(base, "01" if other else "00", n=8)
        return "dataset"
    if fmt == "nclt":
        write_nclt(base, "2012-03-03" if other else DATE, n=10)
        return "."
    if fmt == "oxford":
        write_oxford(base, "2019-02-02-10-00-00" if other else RUN, n=10)
        return "."
    traj = "Floor_01/traj_1" if other else "Floor_00/traj_1"
    synthesize_release(base / "ZJH-VO", {traj: RigOptions(duration_s=1.0, width=96, height=64)})
    return "ZJH-VO"


def _nth_image(d: Path, k: int) -> Path:
    return sorted(p for p in d.iterdir() if p.is_file())[k]


# ---------------------------------------------------------------------------------- damages
Damage = Callable[[Path, dict], None]  # (the case folder: src/ and outside/, shared inputs)


def _at(fmt: str, key: str) -> str:
    return FORMATS[fmt][key]


def _image(fmt: str, k: int = 3) -> Callable[[Path], Path]:
    def find(src: Path) -> Path:
        return _nth_image(src / _at(fmt, "camdir"), k)

    return find


def _target(fmt: str, key: str) -> Callable[[Path], Path]:
    if key == "image":
        return _image(fmt)
    return lambda src: src / _at(fmt, key)


def link_out(fmt: str, key: str) -> Damage:
    """The file (or folder) moved out of the tree, a link to it in its place."""

    def damage(case: Path, shared: dict) -> None:
        p = _target(fmt, key)(case / "src")
        out = case / "outside" / p.name
        out.parent.mkdir(exist_ok=True)
        shutil.move(p, out)
        p.symlink_to(out)

    return damage


def fifo(fmt: str, key: str) -> Damage:
    def damage(case: Path, shared: dict) -> None:
        p = _target(fmt, key)(case / "src")
        p.unlink()
        os.mkfifo(p)

    return damage


def folder(fmt: str, key: str) -> Damage:
    def damage(case: Path, shared: dict) -> None:
        p = _target(fmt, key)(case / "src")
        p.unlink()
        p.mkdir()
        (p / "x").write_text("x\n")

    return damage


def long_line(fmt: str, key: str, keep_head: int = 0) -> Damage:
    """The file replaced by one 100 MB line of numbers (after its first ``keep_head`` lines,
    written for the case; else a hard link to the one shared file)."""

    def damage(case: Path, shared: dict) -> None:
        p = _target(fmt, key)(case / "src")
        if keep_head:
            head = p.read_text().splitlines(keepends=True)[:keep_head]
            with p.open("w") as f:
                f.write("".join(head))
                f.write(shared["chunk"] * (LONG_BYTES // len(shared["chunk"])))
        else:
            p.unlink()
            os.link(shared["long"], p)

    return damage


def token(fmt: str, key: str, line: int, col: int, value: str, sep: str | None = None) -> Damage:
    """Field ``col`` of line ``line`` (1-based, as the file counts) set to ``value``."""

    def damage(case: Path, shared: dict) -> None:
        p = _target(fmt, key)(case / "src")
        lines = p.read_text().splitlines()
        s = sep if sep is not None else ("," if "," in lines[line - 1] else " ")
        parts = lines[line - 1].split(s)
        parts[col] = value
        lines[line - 1] = s.join(parts)
        p.write_text("\n".join(lines) + "\n")

    return damage


def copy_line(fmt: str, key: str, line: int, src_line: int) -> Damage:
    """Line ``line`` replaced by a copy of line ``src_line`` (a repeated or earlier stamp)."""

    def damage(case: Path, shared: dict) -> None:
        p = _target(fmt, key)(case / "src")
        lines = p.read_text().splitlines()
        lines[line - 1] = lines[src_line - 1]
        p.write_text("\n".join(lines) + "\n")

    return damage


def image_bytes(fmt: str, what: str, k: int = 3) -> Damage:
    """Image ``k`` of the camera replaced: ``bomb`` (a small file of the image's format declaring
    30000 x 30000 pixels), ``huge`` (a 1.5 GB sparse file), ``text`` (not an image)."""

    def damage(case: Path, shared: dict) -> None:
        p = _image(fmt, k)(case / "src")
        if what == "bomb":
            data = shared["png_bomb"] if p.suffix == ".png" else _jpeg_bomb(p.read_bytes())
            p.write_bytes(data)
        elif what == "huge":
            p.unlink()
            with p.open("wb") as f:
                f.truncate(1536 << 20)
        else:
            p.write_bytes(b"these are not the pixels you are looking for\n" * 20)

    return damage


def lut_nan(case: Path, shared: dict) -> None:
    p = case / "src" / OXFORD["lut"]
    lut = np.fromfile(p, dtype=np.float64)
    lut[100] = np.nan
    lut.tofile(p)


def _png_bomb(side: int) -> bytes:
    """A gray 8-bit PNG of ``side`` x ``side`` zero pixels: ~1 MB on disk."""
    z = zlib.compressobj(9)
    row = b"\0" * (side + 1)
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (
            struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
        )

    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _jpeg_bomb(jpeg: bytes) -> bytes:
    """A valid JPEG whose frame header is made to declare ``BOMB_SIDE`` x ``BOMB_SIDE``."""
    b = bytearray(jpeg)
    i = 2
    while i < len(b):
        marker, seg = b[i + 1], (b[i + 2] << 8) | b[i + 3]
        if marker in (0xC0, 0xC1, 0xC2):
            b[i + 5 : i + 9] = struct.pack(">HH", BOMB_SIDE, BOMB_SIDE)
            return bytes(b)
        i += 2 + seg
    raise AssertionError("no frame header")


LINK = "leads out of the dataset folder"
FIFO = "FIFO"
DIR = "a folder, not a regular file"
LONG = ("longer than 4096 characters", "more than the")
NOT_FINITE = "is not a finite number"
BEYOND = "is beyond 1e+09 in magnitude"

# name: (format, damage, the file the error names, a part of its text (or one of several))
CASES: dict[str, tuple[str, Damage, str, str | tuple[str, ...]]] = {
    # ---------------------------------------------------------------------------------- KITTI
    "kitti-link-calib": ("kitti", link_out("kitti", "calib"), "calib.txt", LINK),
    "kitti-link-times": ("kitti", link_out("kitti", "times"), "times.txt", LINK),
    "kitti-link-poses": ("kitti", link_out("kitti", "poses"), "00.txt", LINK),
    "kitti-link-camera-folder": ("kitti", link_out("kitti", "camdir"), "image_2", LINK),
    "kitti-fifo-calib": ("kitti", fifo("kitti", "calib"), "calib.txt", FIFO),
    "kitti-fifo-times": ("kitti", fifo("kitti", "times"), "times.txt", FIFO),
    "kitti-fifo-poses": ("kitti", fifo("kitti", "poses"), "00.txt", FIFO),
    "kitti-fifo-image": ("kitti", fifo("kitti", "image"), "000003.png", FIFO),
    "kitti-folder-calib": ("kitti", folder("kitti", "calib"), "calib.txt", DIR),
    "kitti-long-calib": ("kitti", long_line("kitti", "calib"), "calib.txt", LONG),
    "kitti-long-times": ("kitti", long_line("kitti", "times"), "times.txt", LONG),
    "kitti-long-poses": ("kitti", long_line("kitti", "poses"), "00.txt", LONG),
    "kitti-calib-nan": ("kitti", token("kitti", "calib", 1, 1, "nan"), "calib.txt", NOT_FINITE),
    "kitti-calib-1e308": ("kitti", token("kitti", "calib", 5, 4, "1e308"), "calib.txt", BEYOND),
    "kitti-poses-nan": ("kitti", token("kitti", "poses", 5, 3, "nan"), "00.txt", NOT_FINITE),
    "kitti-poses-1e308": ("kitti", token("kitti", "poses", 5, 3, "1e308"), "00.txt", BEYOND),
    "kitti-poses-2e9": ("kitti", token("kitti", "poses", 5, 7, "2e9"), "00.txt", BEYOND),
    "kitti-times-nan": ("kitti", token("kitti", "times", 5, 0, "nan"), "times.txt", "line 5"),
    "kitti-times-1e308": ("kitti", token("kitti", "times", 5, 0, "1e308"), "times.txt", "line 5"),
    "kitti-times-word": ("kitti", token("kitti", "times", 5, 0, "soon"), "times.txt", "line 5"),
    "kitti-times-repeat": ("kitti", copy_line("kitti", "times", 5, 4), "times.txt", "line 5"),
    "kitti-times-back": ("kitti", copy_line("kitti", "times", 6, 2), "times.txt", "line 6"),
    "kitti-image-bomb": ("kitti", image_bytes("kitti", "bomb"), "000003.png", "30000x30000"),
    "kitti-first-image-bomb": (
        "kitti",
        image_bytes("kitti", "bomb", 0),
        "000000.png",
        "30000x30000",
    ),
    "kitti-image-huge": ("kitti", image_bytes("kitti", "huge"), "000003.png", "more than the"),
    "kitti-image-text": ("kitti", image_bytes("kitti", "text"), "000003.png", "corrupt_png"),
    # ----------------------------------------------------------------------------------- NCLT
    "nclt-link-gt": ("nclt", link_out("nclt", "gt"), "groundtruth_", LINK),
    "nclt-link-K": ("nclt", link_out("nclt", "K"), "K_cam5.csv", LINK),
    "nclt-link-params-folder": ("nclt", link_out("nclt", "params"), "cam_params", LINK),
    "nclt-link-camera-folder": ("nclt", link_out("nclt", "camdir"), "Cam5", LINK),
    "nclt-fifo-gt": ("nclt", fifo("nclt", "gt"), "groundtruth_", FIFO),
    "nclt-fifo-K": ("nclt", fifo("nclt", "K"), "K_cam5.csv", FIFO),
    "nclt-fifo-x": ("nclt", fifo("nclt", "x"), "x_lb3_c5.csv", FIFO),
    "nclt-fifo-image": ("nclt", fifo("nclt", "image"), ".jpg", FIFO),
    "nclt-long-gt": ("nclt", long_line("nclt", "gt", keep_head=5), "groundtruth_", LONG),
    "nclt-long-K": ("nclt", long_line("nclt", "K"), "K_cam5.csv", LONG),
    "nclt-long-x": ("nclt", long_line("nclt", "x"), "x_lb3_c5.csv", LONG),
    "nclt-gt-nan-x": ("nclt", token("nclt", "gt", 5, 1, "nan"), "groundtruth_", "line 5"),
    "nclt-gt-inf": ("nclt", token("nclt", "gt", 5, 2, "inf"), "groundtruth_", "line 5"),
    "nclt-gt-1e308": ("nclt", token("nclt", "gt", 5, 3, "1e308"), "groundtruth_", "line 5"),
    "nclt-gt-utime-fraction": (
        "nclt",
        token("nclt", "gt", 5, 0, "1328199999999999.5"),
        "groundtruth_",
        "line 5",
    ),
    "nclt-x-inf": ("nclt", token("nclt", "x", 1, 3, "inf"), "x_lb3_c5.csv", NOT_FINITE),
    "nclt-image-bomb": ("nclt", image_bytes("nclt", "bomb"), ".jpg", "30000x30000"),
    "nclt-image-huge": ("nclt", image_bytes("nclt", "huge"), ".jpg", "more than the"),
    # --------------------------------------------------------------------------------- Oxford
    "oxford-link-timestamps": ("oxford", link_out("oxford", "ts"), "mono_rear.timestamps", LINK),
    "oxford-link-ins": ("oxford", link_out("oxford", "ins"), "ins.csv", LINK),
    "oxford-link-extrinsics": ("oxford", link_out("oxford", "ext"), "ins.txt", LINK),
    "oxford-link-model": ("oxford", link_out("oxford", "model"), "mono_rear.txt", LINK),
    "oxford-link-lut": ("oxford", link_out("oxford", "lut"), "distortion_lut.bin", LINK),
    "oxford-link-models-folder": ("oxford", link_out("oxford", "models"), "models", LINK),
    "oxford-fifo-timestamps": ("oxford", fifo("oxford", "ts"), "mono_rear.timestamps", FIFO),
    "oxford-fifo-ins": ("oxford", fifo("oxford", "ins"), "ins.csv", FIFO),
    "oxford-fifo-extrinsics": ("oxford", fifo("oxford", "ext"), "ins.txt", FIFO),
    "oxford-fifo-camera-extrinsics": (
        "oxford",
        fifo("oxford", "ext_cam"),
        "mono_rear.txt",
        FIFO,
    ),
    "oxford-fifo-model": ("oxford", fifo("oxford", "model"), "mono_rear.txt", FIFO),
    "oxford-fifo-lut": ("oxford", fifo("oxford", "lut"), "distortion_lut.bin", FIFO),
    "oxford-fifo-image": ("oxford", fifo("oxford", "image"), ".png", FIFO),
    "oxford-long-timestamps": (
        "oxford",
        long_line("oxford", "ts"),
        "mono_rear.timestamps",
        LONG,
    ),
    "oxford-long-ins": ("oxford", long_line("oxford", "ins", keep_head=5), "ins.csv", LONG),
    "oxford-long-extrinsics": ("oxford", long_line("oxford", "ext"), "ins.txt", LONG),
    "oxford-long-model": ("oxford", long_line("oxford", "model"), "mono_rear.txt", LONG),
    "oxford-ins-nan": ("oxford", token("oxford", "ins", 5, 5, "nan"), "ins.csv", "line 5"),
    "oxford-ins-inf": ("oxford", token("oxford", "ins", 6, 12, "-inf"), "ins.csv", "line 6"),
    "oxford-ins-1e308": ("oxford", token("oxford", "ins", 7, 6, "1e308"), "ins.csv", "line 7"),
    "oxford-ins-stamp-float": (
        "oxford",
        token("oxford", "ins", 5, 0, "1.5472096e15"),
        "ins.csv",
        "line 5",
    ),
    "oxford-timestamps-nan": (
        "oxford",
        token("oxford", "ts", 3, 0, "nan"),
        "mono_rear.timestamps",
        "line 3",
    ),
    "oxford-timestamps-inf": (
        "oxford",
        token("oxford", "ts", 3, 0, "inf"),
        "mono_rear.timestamps",
        "line 3",
    ),
    "oxford-timestamps-repeat": (
        "oxford",
        copy_line("oxford", "ts", 4, 3),
        "mono_rear.timestamps",
        "line 4",
    ),
    "oxford-timestamps-back": (
        "oxford",
        copy_line("oxford", "ts", 5, 2),
        "mono_rear.timestamps",
        "line 5",
    ),
    "oxford-extrinsics-nan": ("oxford", token("oxford", "ext", 1, 2, "nan"), "ins.txt", NOT_FINITE),
    "oxford-model-inf": (
        "oxford",
        token("oxford", "model", 1, 0, "inf"),
        "mono_rear.txt",
        NOT_FINITE,
    ),
    "oxford-model-1e308": (
        "oxford",
        token("oxford", "model", 2, 2, "1e308"),
        "mono_rear.txt",
        BEYOND,
    ),
    "oxford-lut-nan": ("oxford", lut_nan, "distortion_lut.bin", "not finite"),
    "oxford-image-bomb": ("oxford", image_bytes("oxford", "bomb"), ".png", "30000x30000"),
    "oxford-image-huge": ("oxford", image_bytes("oxford", "huge"), ".png", "more than the"),
    # -------------------------------------------------------------------------------- release
    "release-link-pose": ("release", link_out("release", "pose"), "tum_gt.txt", LINK),
    "release-link-calibration": (
        "release",
        link_out("release", "calib"),
        "calibration.yaml",
        LINK,
    ),
    "release-link-camera-folder": ("release", link_out("release", "camdir"), "cam_left", LINK),
    "release-fifo-pose": ("release", fifo("release", "pose"), "tum_gt.txt", FIFO),
    "release-fifo-calibration": ("release", fifo("release", "calib"), "calibration.yaml", FIFO),
    "release-fifo-image": ("release", fifo("release", "image"), ".jpg", FIFO),
    "release-long-pose": ("release", long_line("release", "pose"), "tum_gt.txt", LONG),
    "release-pose-nan": (
        "release",
        token("release", "pose", 5, 1, "nan"),
        "tum_gt.txt",
        NOT_FINITE,
    ),
    "release-pose-inf": (
        "release",
        token("release", "pose", 5, 2, "inf"),
        "tum_gt.txt",
        NOT_FINITE,
    ),
    "release-pose-1e308": (
        "release",
        token("release", "pose", 5, 1, "1e308"),
        "tum_gt.txt",
        BEYOND,
    ),
    "release-pose-2e9": ("release", token("release", "pose", 5, 3, "2e9"), "tum_gt.txt", BEYOND),
    "release-pose-stamp-1e308": (
        "release",
        token("release", "pose", 5, 0, "1e308"),
        "tum_gt.txt",
        "line 5",
    ),
    "release-image-bomb": ("release", image_bytes("release", "bomb"), ".jpg", "30000x30000"),
    "release-image-huge": ("release", image_bytes("release", "huge"), ".jpg", "more than the"),
    "release-image-text": ("release", image_bytes("release", "text"), ".jpg", "corrupt_jpeg"),
    "release-first-image-huge": (
        "release",
        image_bytes("release", "huge", k=0),
        ".jpg",
        "more than the",
    ),
    "release-first-image-bomb": (
        "release",
        image_bytes("release", "bomb", k=0),
        ".jpg",
        "30000x30000",
    ),
}
# the tree already converted into the root (same sequence name), then damaged: the re-run
# compares the source's digest with the one recorded, so it reads the files first
RERUN = {"kitti-rerun-fifo-poses"}
CASES["kitti-rerun-fifo-poses"] = ("kitti", fifo("kitti", "poses"), "00.txt", FIFO)

#: the cases ``inspect`` is run on as well: it opens a published dataset's source as conversion
#: does (its file lists, frame stamps, calibration), so it must say the same. (The published
#: datasets' pose files are not read by inspect, so their long lines are not its cases; of a
#: release tree, inspect reads the pose file and each camera's first image.)
INSPECT = [
    n
    for n in CASES
    if n.startswith(("kitti", "nclt", "oxford"))
    and ("-fifo-" in n or "-long-" in n or "-huge" in n)
    and n not in RERUN | {"kitti-long-poses", "nclt-long-gt", "oxford-long-ins"}
] + [
    "release-fifo-pose",
    "release-long-pose",
    "release-first-image-huge",
    "release-first-image-bomb",
]


@pytest.fixture(scope="module")
def trees(tmp_path_factory: pytest.TempPathFactory) -> dict:
    from zjhvo.conversion.convert import ConvertOptions, convert

    base = tmp_path_factory.mktemp("trees")
    shared: dict = {"chunk": "0.1, " * 1000, "png_bomb": _png_bomb(BOMB_SIDE)}
    shared["long"] = base / "long.txt"
    with shared["long"].open("w") as f:  # "P0: 0.1, 0.1, ..." without a newline
        f.write("P0: ")
        f.write(shared["chunk"] * (LONG_BYTES // len(shared["chunk"])))
    valid, good, again = {}, {}, {}
    for fmt in FORMATS:
        rel = _write(fmt, base / f"valid-{fmt}")
        valid[fmt] = (base / f"valid-{fmt}", rel)
        other = _write(fmt, base / f"other-{fmt}", other=True)
        root = base / f"good-{fmt}"
        res = convert([base / f"other-{fmt}" / other], root, ConvertOptions(progress=False))
        assert [r.status for r in res] == ["converted"], [r.error for r in res]
        good[fmt] = root
        if any(n.startswith(fmt) for n in RERUN):
            again[fmt] = base / f"again-{fmt}"
            shutil.copytree(root, again[fmt])
            res = convert([base / f"valid-{fmt}" / rel], again[fmt], ConvertOptions(progress=False))
            assert [r.status for r in res] == ["converted"], [r.error for r in res]
    args, inspect_args = {}, {}
    for name, (fmt, damage, _, _) in CASES.items():
        case = base / name
        src_base, rel = valid[fmt]
        shutil.copytree(src_base, case / "src", symlinks=True)
        shutil.copytree(again[fmt] if name in RERUN else good[fmt], case / "root")
        damage(case, shared)
        args[name] = {"src": str(case / "src" / rel), "root": str(case / "root")}
        if name in INSPECT:
            inspect_args[name] = str(case / "src" / rel)
    return {"base": base, "args": args, "inspect": inspect_args}


@pytest.fixture(scope="module")
def outcomes(trees: dict) -> dict[str, dict]:
    return forkcases.run_cases(trees["args"], "test_untrusted_trees:check_convert", LIMIT_S)


@pytest.fixture(scope="module")
def inspect_outcomes(trees: dict) -> dict[str, dict]:
    return forkcases.run_cases(trees["inspect"], "test_untrusted_trees:check_inspect", LIMIT_S)


def _clear(out: dict, file: str, text: str | tuple[str, ...]) -> None:
    texts = (text,) if isinstance(text, str) else text
    assert "crash" not in out and "escaped" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    assert "internal error" not in out["output"] and "unexpected" not in out["output"], out
    assert file in out["output"] and any(t in out["output"] for t in texts), out


#: a file that is no image where an image should be: its frame is dropped and counted by reason
#: (as for recordings); the rest of the tree converts
DROPS = {"kitti-image-text", "release-image-text"}


@pytest.mark.parametrize("name", sorted(DROPS))
def test_an_image_that_is_no_image_drops_its_frame(name: str, outcomes: dict) -> None:
    out = outcomes[name]
    reason = CASES[name][3]
    assert "crash" not in out and "escaped" not in out, out
    assert out["seconds"] < LIMIT_S and out["maxrss_bytes"] < GIB, out
    assert out["exit"] == 0 and out["validate"] == 0, out
    assert out["dropped"] == {reason: 1}, out


@pytest.mark.parametrize("name", [n for n in CASES if n not in DROPS])
def test_a_hostile_tree_fails_clearly_within_bounds(name: str, outcomes: dict) -> None:
    out = outcomes[name]
    _, _, file, text = CASES[name]
    _clear(out, file, text)
    assert out["exit"] in (1, 2), out
    assert out["validate"] == 0, out  # the good sequence already there is untouched


@pytest.mark.parametrize("name", INSPECT)
def test_inspect_of_a_hostile_tree_says_why_within_bounds(
    name: str, inspect_outcomes: dict
) -> None:
    out = inspect_outcomes[name]
    _, _, file, text = CASES[name]
    _clear(out, file, text)  # an error (exit 2) or a note that conversion would fail
    assert out["exit"] == 2 or "conversion would fail" in out["output"], out

"""Every finding ``zjhvo validate`` can report, each triggered by the smallest realistic damage to
one valid root (``validate``, ``validate_sequence``, ``_decode_all`` and what they call: the
manifest, ``checksums.sha256``, ``SequenceInfo.load``, ``RigCalibration.load``, ``check_table``,
``check_store``, the outdated-calibration check).

Each case copies the root, damages one file, rewrites that file's line of ``checksums.sha256``
(unless the checksums are what the case tests, so the finding is the damage's own) and checks that
``validate`` names the file and the problem and that nothing else is reported; where the images or
the calibration are damaged, also that ``decode=True`` reports rather than raises.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from click.testing import CliRunner
from conftest import converted_recording, overwrite_image

from zjhvo.cli import main
from zjhvo.validation import Finding, validate

SEQ = "rec"  # the sequence of the root below (named after rec.mcap)
N = 30  # its frames (2 s at 15 Hz)
V1_ROOT = Path(__file__).parent / "data" / "v1_root"  # written by the first release (schema 1)


@pytest.fixture(scope="module")
def valid_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One small converted root (30 frames of 96x64, with pairs) that validates clean."""
    base = tmp_path_factory.mktemp("valid")
    root = converted_recording(
        base / f"{SEQ}.mcap", base / "root", pairs=True, duration_s=2.0, width=96, height=64
    )
    assert pq.read_metadata(root / SEQ / "frames.parquet").num_rows == N
    assert validate(root) == []
    assert validate(root, decode=True, jobs=1) == []
    return root


# ------------------------------------------------------------------------------- damage helpers
Damage = Callable[[Path, Path], None]  # (root, sequence folder) -> None, damages in place


def resum(root: Path) -> None:
    """Rewrite the line of every file whose sha256 no longer matches ``checksums.sha256``."""
    for sums in root.glob("*/checksums.sha256"):
        lines = []
        for line in sums.read_text().splitlines():
            digest, _, name = line.partition("  ")
            p = sums.parent / name
            if p.is_file() and not p.is_symlink():
                digest = hashlib.sha256(p.read_bytes()).hexdigest()
            lines.append(f"{digest}  {name}")
        sums.write_text("\n".join(lines) + "\n")


def manifest(edit: Callable[[dict[str, Any]], Any]) -> Damage:
    """Damage ``zjhvo.json``: ``edit(doc)`` changes it in place."""

    def damage(root: Path, seq: Path) -> None:
        doc = json.loads((root / "zjhvo.json").read_text())
        edit(doc)
        (root / "zjhvo.json").write_text(json.dumps(doc))

    return damage


def sequence_json(edit: Callable[[dict[str, Any]], Any]) -> Damage:
    def damage(root: Path, seq: Path) -> None:
        doc = json.loads((seq / "sequence.json").read_text())
        edit(doc)
        (seq / "sequence.json").write_text(json.dumps(doc, indent=2))

    return damage


def _sequence_json_in_a_list(root: Path, seq: Path) -> None:
    doc = json.loads((seq / "sequence.json").read_text())
    (seq / "sequence.json").write_text(json.dumps([doc]))


def calibration(edit: Callable[[dict[str, Any]], Any]) -> Damage:
    """Damage ``calibration.yaml``; ``edit`` gets the whole document."""

    def damage(root: Path, seq: Path) -> None:
        doc = yaml.safe_load((seq / "calibration.yaml").read_text())
        edit(doc)
        (seq / "calibration.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))

    return damage


def camera(edit: Callable[[dict[str, Any]], Any]) -> Damage:
    """Damage camera ``cam_left``'s entry of ``calibration.yaml``."""
    return calibration(lambda doc: edit(doc["cameras"]["cam_left"]))


def k_entry(row: int, col: int, value: float) -> Damage:
    return camera(lambda c: c["K"][row].__setitem__(col, value))


def table(name: str, edit: Callable[[pa.Table], pa.Table]) -> Damage:
    """Rewrite ``<name>.parquet`` as ``edit`` returns its table."""

    def damage(root: Path, seq: Path) -> None:
        p = seq / f"{name}.parquet"
        pq.write_table(edit(pq.read_table(p)), p)

    return damage


def set_values(col: str, rows: dict[int, Any]) -> Callable[[pa.Table], pa.Table]:
    def edit(t: pa.Table) -> pa.Table:
        k = t.schema.get_field_index(col)
        values = t.column(col).to_numpy().copy()
        for row, v in rows.items():
            values[row] = v(values) if callable(v) else v
        return t.set_column(k, t.schema.field(k), pa.array(values, t.schema.field(k).type))

    return edit


def cast(col: str, to: pa.DataType) -> Callable[[pa.Table], pa.Table]:
    def edit(t: pa.Table) -> pa.Table:
        k = t.schema.get_field_index(col)
        return t.set_column(k, pa.field(col, to, nullable=False), t.column(col).cast(to))

    return edit


def drop(col: str) -> Callable[[pa.Table], pa.Table]:
    return lambda t: t.drop_columns([col])


def images(edit: Callable[[h5py.File, Path], None]) -> Damage:
    """Damage ``images.h5`` with h5py; ``edit(file, folder_outside_the_root)``."""

    def damage(root: Path, seq: Path) -> None:
        with h5py.File(seq / "images.h5", "a") as h:
            edit(h, root.parent)

    return damage


def write(name: str, data: bytes) -> Damage:
    return lambda root, seq: (seq / name).write_bytes(data)


def remove(name: str) -> Damage:
    return lambda root, seq: (seq / name).unlink()


def _repeat_a_stamp(h: h5py.File, _: Path) -> None:
    t = h["cam_left/t_ns"]
    t[3] = t[2]


def _drop_the_last_stamp(h: h5py.File, _: Path) -> None:
    t = h["cam_left/t_ns"]
    t.resize((t.shape[0] - 1,))


def _drop_the_last_image(h: h5py.File, _: Path) -> None:
    off = h["cam_left/offsets"]
    off.resize((off.shape[0] - 1,))
    h["cam_left/bytes"].resize((int(off[-1]),))


def _cut_the_last_image(h: h5py.File, _: Path) -> None:
    """The last image of cam_left loses its last 100 bytes (a short write or read of it)."""
    off = h["cam_left/offsets"]
    off[-1] = off[-1] - 100
    h["cam_left/bytes"].resize((int(off[-1]),))


def _break_offsets(h: h5py.File, _: Path) -> None:
    h["cam_left/offsets"][3] = 10**9


def _stamps_as_soft_link(h: h5py.File, _: Path) -> None:
    del h["cam_left/t_ns"]
    h["cam_left/t_ns"] = h5py.SoftLink("/cam_right/t_ns")


def _stamps_as_group(h: h5py.File, _: Path) -> None:
    del h["cam_left/t_ns"]
    h["cam_left"].create_group("t_ns")


def _stamps_stored_outside(h: h5py.File, outside: Path) -> None:
    t = h["cam_left/t_ns"][:]
    del h["cam_left/t_ns"]
    raw = outside / "stamps.bin"
    raw.write_bytes(t.tobytes())
    h["cam_left"].create_dataset(
        "t_ns", shape=t.shape, dtype=t.dtype, external=[(str(raw), 0, t.nbytes)]
    )


def _camera_as_external_link(h: h5py.File, outside: Path) -> None:
    with h5py.File(outside / "outside.h5", "w") as o:
        o.copy(h["cam_left"], "cam_left")
    del h["cam_left"]
    h["cam_left"] = h5py.ExternalLink(str(outside / "outside.h5"), "/cam_left")


def _link_a_sequence_into_the_manifest(root: Path, seq: Path) -> None:
    (root / "rec2").symlink_to(seq, target_is_directory=True)
    manifest(lambda d: d["sequences"].append("rec2"))(root, seq)


def _link_a_file_into_the_root(root: Path, seq: Path) -> None:
    (root.parent / "notes.txt").write_text("x")
    (root / "notes").symlink_to(root.parent / "notes.txt")


def _link_a_file_into_the_sequence(root: Path, seq: Path) -> None:
    (root.parent / "notes.txt").write_text("x")
    (seq / "notes.txt").symlink_to(root.parent / "notes.txt")


def _converted_by_the_old_oxford_reader(root: Path, seq: Path) -> None:
    sequence_json(lambda d: d["source"].__setitem__("kind", "oxford"))(root, seq)
    calibration(lambda d: d.__setitem__("source", "RobotCar SDK extrinsics/ + models/"))(root, seq)


def _append_line(name: str, line: str) -> Damage:
    def damage(root: Path, seq: Path) -> None:
        p = seq / name
        p.write_text(p.read_text() + line + "\n")

    return damage


# ------------------------------------------------------------------------------- the findings
@dataclass(frozen=True)
class Case:
    damage: Damage
    file: str  # the finding's file ("" for the sequence or entry itself)
    text: str  # a distinctive part of its problem
    seq: str = SEQ  # the finding's sequence ("" for the manifest)
    decode: bool = False  # found only by validate --decode
    resum: bool = True  # rewrite the damaged files' checksums (not where they are the point)
    v1: bool = False  # damage the schema-1 root of tests/data instead


def _root_file(name: str, data: bytes) -> Damage:
    return lambda root, seq: (root / name).write_bytes(data)


def _copy_sequence(as_name: str) -> Damage:
    def damage(root: Path, seq: Path) -> None:
        shutil.copytree(seq, root / as_name)

    return damage


def _rename_cam_left(doc: dict[str, Any]) -> None:
    doc["cameras"] = {("cam_x" if k == "cam_left" else k): v for k, v in doc["cameras"].items()}


CAM = "camera cam_left"
CAL = "calibration.yaml"
SJ = "sequence.json"
IMG = "images.h5"
FR = "frames.parquet"
PO = "poses.parquet"
PA = "pairs.parquet"
SUMS = "checksums.sha256"

CASES: dict[str, Case] = {
    # --- zjhvo.json (read_manifest: one finding for the whole root)
    "manifest-not-json": Case(
        _root_file("zjhvo.json", b"{"), "zjhvo.json", "is not valid JSON", ""
    ),
    # ("format" of another program: not a dataset, an error: test_cli_conventions.py)
    "manifest-newer-version": Case(
        manifest(lambda d: d.__setitem__("schema_version", 3)),
        "zjhvo.json",
        "written with schema version 3, this zjhvo reads up to 2",
        "",
    ),
    "manifest-unknown-old-version": Case(
        manifest(lambda d: d.__setitem__("schema_version", 0)),
        "zjhvo.json",
        "written with old schema version 0 -> no migration from version 0",
        "",
    ),
    "manifest-version-not-integer": Case(
        manifest(lambda d: d.__setitem__("schema_version", "2")),
        "zjhvo.json",
        "schema_version is '2', expected an integer",
        "",
    ),
    "manifest-version-a-bool": Case(
        manifest(lambda d: d.__setitem__("schema_version", True)),
        "zjhvo.json",
        "key 'schema_version' should be integer",
        "",
    ),
    "manifest-without-sequences": Case(
        manifest(lambda d: d.pop("sequences")), "zjhvo.json", "missing key 'sequences'", ""
    ),
    "manifest-sequences-not-a-list": Case(
        manifest(lambda d: d.__setitem__("sequences", SEQ)),
        "zjhvo.json",
        "key 'sequences' should be array",
        "",
    ),
    "manifest-writer-not-a-string": Case(
        manifest(lambda d: d.__setitem__("writer", 5)),
        "zjhvo.json",
        "key 'writer' should be string",
        "",
    ),
    "manifest-sequence-name-a-path": Case(
        manifest(lambda d: d["sequences"].append("../elsewhere")),
        "zjhvo.json",
        "'../elsewhere' is not a valid sequence name",
        "",
    ),
    "manifest-sequence-a-link": Case(
        _link_a_sequence_into_the_manifest,
        "zjhvo.json",
        "sequence 'rec2' is a link out of the root",
        "",
    ),
    # --- the root's entries (validate)
    "listed-but-missing": Case(
        manifest(lambda d: d["sequences"].append("ghost")),
        "",
        "listed in zjhvo.json but missing (or without sequence.json)",
        "ghost",
    ),
    "on-disk-not-listed": Case(
        _copy_sequence("rec2"), "", "on disk but not listed in zjhvo.json", "rec2"
    ),
    "root-entry-a-link": Case(_link_a_file_into_the_root, "", "is a symbolic link (to ", "notes"),
    "unfinished-draft": Case(
        _copy_sequence(".tmp-rec-host-1"), "", "unfinished draft", ".tmp-rec-host-1"
    ),
    "moved-aside-copy": Case(
        _copy_sequence(".old-rec"), "", "a copy moved aside by a killed --overwrite", ".old-rec"
    ),
    # --- links and checksums (validate_sequence)
    "file-a-link": Case(_link_a_file_into_the_sequence, "notes.txt", "roots hold real files"),
    "checksum-listed-file-missing": Case(
        remove(PA), PA, "listed in checksums.sha256 but missing", resum=False
    ),
    "checksum-mismatch": Case(
        _append_line(CAL, "# edited"), CAL, "sha256 does not match checksums.sha256", resum=False
    ),
    "file-not-covered": Case(
        write("notes.txt", b"x"), "notes.txt", "not covered by checksums.sha256"
    ),
    "checksums-missing": Case(remove(SUMS), SUMS, "no checksums.sha256", resum=False),
    "checksums-malformed": Case(
        _append_line(SUMS, "deadbeef  frames.parquet"), SUMS, "malformed line 7", resum=False
    ),
    "checksums-not-text": Case(
        write(SUMS, b"\xff\xfe\x00\x01"),
        SUMS,
        "cannot read checksums.sha256: 'utf-8' codec",
        resum=False,
    ),
    # --- sequence.json (SequenceInfo.load)
    "sequence-json-not-json": Case(write(SJ, b"{"), SJ, "sequence.json is not valid JSON"),
    "sequence-json-not-utf8": Case(write(SJ, b"\xff{}"), SJ, "sequence.json is not UTF-8 text"),
    "sequence-json-not-an-object": Case(
        _sequence_json_in_a_list, SJ, "expected a JSON object, found list"
    ),
    "sequence-json-newer-version": Case(
        sequence_json(lambda d: d.__setitem__("schema_version", 3)),
        SJ,
        "written with schema version 3, this zjhvo reads up to 2",
    ),
    "sequence-json-unknown-old-version": Case(
        sequence_json(lambda d: d.__setitem__("schema_version", 0)),
        SJ,
        "written with old schema version 0",
    ),
    "sequence-json-version-not-integer": Case(
        sequence_json(lambda d: d.__setitem__("schema_version", "2")),
        SJ,
        "schema_version is '2', expected an integer",
    ),
    "sequence-json-missing-key": Case(
        sequence_json(lambda d: d.pop("name")), SJ, "does not match its schema: missing key 'name'"
    ),
    "sequence-json-wrong-type": Case(
        sequence_json(lambda d: d.__setitem__("path_length_m", "far")),
        SJ,
        "key 'path_length_m' should be number",
    ),
    "sequence-json-cameras-not-names": Case(
        sequence_json(lambda d: d.__setitem__("cameras", [1, 2, 3, 4])),
        SJ,
        "key 'cameras' should list camera names",
    ),
    "sequence-json-counts-incomplete": Case(
        sequence_json(lambda d: d["counts"].pop("frames")),
        SJ,
        "counts or time_span incomplete",
    ),
    "sequence-json-duration-not-its-span": Case(
        sequence_json(lambda d: d["time_span"].__setitem__("duration_s", 1933.0)),
        SJ,
        "time_span.duration_s 1933 is not end_ns - start_ns (1.93333 s)",
    ),
    "sequence-json-span-not-the-frames": Case(
        sequence_json(
            lambda d: d["time_span"].__setitem__("start_ns", d["time_span"]["start_ns"] - 1)
        ),
        SJ,
        "is not the frames'",
    ),
    "sequence-behind-its-root": Case(
        manifest(lambda d: d.__setitem__("schema_version", 1)),
        SJ,
        "schema version 2 in a root of version 1 (an unfinished migration: run zjhvo migrate",
    ),
    # --- calibration.yaml (RigCalibration.load, the cameras, the outdated check)
    "calibration-cameras-differ": Case(
        calibration(_rename_cam_left),
        CAL,
        "cameras ['cam_front_left', 'cam_front_right', 'cam_x', 'cam_right'] differ from "
        "sequence.json ['cam_front_left', 'cam_front_right', 'cam_left', 'cam_right']",
    ),
    "calibration-missing": Case(remove(CAL), CAL, "cannot read calibration: [Errno 2]"),
    "calibration-not-yaml": Case(
        write(CAL, b"cameras: [\n"), CAL, "cannot read calibration: while parsing"
    ),
    "calibration-not-text": Case(
        write(CAL, b"\xff\xfe: ["), CAL, "cannot read calibration: 'utf-8' codec"
    ),
    "calibration-without-cameras": Case(
        calibration(lambda d: d.pop("cameras")), CAL, "not a zjhvo calibration (no 'cameras'"
    ),
    "calibration-cameras-not-a-mapping": Case(
        calibration(lambda d: d.__setitem__("cameras", [])), CAL, "no 'cameras' mapping"
    ),
    "calibration-newer-version": Case(
        calibration(lambda d: d.__setitem__("schema_version", 3)),
        CAL,
        "written with schema version 3, this zjhvo reads up to 2",
    ),
    "calibration-unknown-key": Case(
        calibration(lambda d: d.__setitem__("extra", 1)), CAL, "unknown top-level keys ['extra']"
    ),
    "camera-unknown-key": Case(
        camera(lambda c: c.__setitem__("foo", 1)), CAL, "[camera cam_left]: unknown keys ['foo']"
    ),
    "camera-missing-key": Case(
        camera(lambda c: c.pop("D")), CAL, "[camera cam_left]: missing keys ['D']"
    ),
    "camera-size-not-a-number": Case(
        camera(lambda c: c.__setitem__("width", "wide")),
        CAL,
        "[camera cam_left]: width must be an integer, got 'wide'",
    ),
    "camera-size-not-positive": Case(
        camera(lambda c: c.__setitem__("height", 0)), CAL, "image size 96x0 is not positive"
    ),
    "camera-K-not-numeric": Case(
        camera(lambda c: c.__setitem__("K", "eye")), CAL, "K is not numeric: 'eye'"
    ),
    "camera-K-wrong-shape": Case(
        camera(lambda c: c.__setitem__("K", [1.0, 2.0, 3.0])),
        CAL,
        "K has shape (3,), expected (3, 3)",
    ),
    "camera-K-nan": Case(k_entry(0, 1, float("nan")), CAL, "K has NaN or infinite entries"),
    "camera-D-nan": Case(
        camera(lambda c: c["D"].__setitem__(0, float("inf"))), CAL, "D has NaN or infinite"
    ),
    "camera-T-wrong-shape": Case(
        camera(lambda c: c.__setitem__("T_ego_cam", [1.0, 2.0, 3.0])),
        CAL,
        "T_ego_cam has shape (3,), expected (4, 4)",
    ),
    "camera-focal-negative": Case(
        k_entry(0, 0, -1.0), CAL, "focal lengths must be positive, got fx=-1.0"
    ),
    "camera-principal-point-beyond-width": Case(
        k_entry(0, 2, 96.0), CAL, "principal point (96.0, "
    ),
    "camera-principal-point-beyond-height": Case(
        k_entry(1, 2, 64.5), CAL, ", 64.5) lies outside the 96x64 image"
    ),
    "camera-K-last-row": Case(k_entry(2, 2, 2.0), CAL, "K's last row must be [0, 0, 1]"),
    "camera-K-skew-of-y": Case(k_entry(1, 0, 0.5), CAL, "K[1][0] must be 0, got 0.5"),
    "camera-not-a-mapping": Case(
        calibration(lambda d: d["cameras"].__setitem__("cam_left", [1, 2])),
        CAL,
        "[camera cam_left]: is list [1, 2], not a mapping",
    ),
    "camera-D-not-numeric": Case(
        camera(lambda c: c.__setitem__("D", ["x"])), CAL, "D is not numeric: ['x']"
    ),
    "camera-T-not-a-rotation": Case(
        camera(lambda c: c["T_ego_cam"][0].__setitem__(0, 2.0)),
        CAL,
        "T_ego_cam's rotation is not orthonormal with det +1",
    ),
    "camera-T-last-row": Case(
        camera(lambda c: c["T_ego_cam"][3].__setitem__(0, 1.0)),
        CAL,
        "T_ego_cam's last row must be [0, 0, 0, 1]",
    ),
    "calibration-outdated": Case(
        _converted_by_the_old_oxford_reader,
        CAL,
        "read the RobotCar SDK's camera extrinsics as the cameras' poses",
    ),
    # --- frames.parquet
    "frames-not-parquet": Case(write(FR, b"PAR1 not really"), FR, "unreadable: "),
    "frames-missing-column": Case(table("frames", drop("yaw")), FR, "missing column 'yaw'"),
    "frames-wrong-type": Case(
        table("frames", cast("yaw", pa.float32())),
        FR,
        "column 'yaw' has type float, expected double",
    ),
    "frames-not-numbered": Case(
        table("frames", set_values("frame", {0: 5})), FR, "column 'frame' is not 0..N-1"
    ),
    "frames-stamps-repeat": Case(
        table("frames", set_values("t_ns", {3: lambda v: v[2]})),
        FR,
        "t_ns is not strictly increasing",
    ),
    "frames-pose-nan": Case(
        table("frames", set_values("x", {4: np.nan})), FR, "rows with has_pose hold NaN"
    ),
    "frames-quaternion-not-unit": Case(
        table("frames", set_values("qw", {4: lambda v: 2 * v[4] + 0.1})),
        FR,
        "rows with has_pose hold non-unit quaternions",
    ),
    "frames-quaternion-off-by-a-thousandth": Case(  # the tolerance is 1e-6, not a percent
        table("frames", set_values("qw", {4: lambda v: v[4] * 1.001})),
        FR,
        "rows with has_pose hold non-unit quaternions",
    ),
    "frames-count-differs": Case(
        sequence_json(lambda d: d["counts"].__setitem__("frames", 999)),
        FR,
        "rows but sequence.json counts 999 frames",
    ),
    # --- poses.parquet
    "poses-not-parquet": Case(write(PO, b"garbage"), PO, "unreadable: "),
    "poses-missing-column": Case(table("poses", drop("source")), PO, "missing column 'source'"),
    "poses-wrong-type": Case(
        table("poses", cast("x", pa.float32())), PO, "column 'x' has type float, expected double"
    ),
    "poses-stamps-repeat": Case(
        table("poses", set_values("t_ns", {3: lambda v: v[2]})),
        PO,
        "t_ns is not strictly increasing",
    ),
    # --- images.h5 (check_store)
    "images-missing": Case(remove(IMG), IMG, "unreadable: "),
    "images-not-hdf5": Case(write(IMG, b"garbage"), IMG, "unreadable: "),
    "images-other-version": Case(
        images(lambda h, _: h.attrs.__setitem__("schema_version", 1)),
        IMG,
        "schema version 1, sequence.json says 2",
    ),
    "images-camera-missing": Case(
        images(lambda h, _: h.__delitem__("cam_left")), IMG, f"{CAM}: no /cam_left in images.h5"
    ),
    "images-stamps-missing": Case(
        images(lambda h, _: h.__delitem__("cam_left/t_ns")),
        IMG,
        f"{CAM}: no /cam_left/t_ns in images.h5",
    ),
    "images-stamps-a-soft-link": Case(
        images(_stamps_as_soft_link), IMG, f"{CAM}: /cam_left/t_ns is a SoftLink"
    ),
    "images-camera-an-external-link": Case(
        images(_camera_as_external_link), IMG, f"{CAM}: /cam_left is an ExternalLink"
    ),
    "images-stamps-not-a-dataset": Case(
        images(_stamps_as_group), IMG, f"{CAM}: /cam_left/t_ns is not a dataset"
    ),
    "images-stamps-stored-outside": Case(
        images(_stamps_stored_outside),
        IMG,
        f"{CAM}: /cam_left/t_ns keeps its data outside the file (virtual or external storage)",
    ),
    "images-unknown-codec": Case(
        images(lambda h, _: h["cam_left"].attrs.__setitem__("codec", "webp")),
        IMG,
        f"{CAM} stores images as 'webp'; this zjhvo reads jpeg and png",
    ),
    "images-offsets-do-not-fit": Case(
        images(_break_offsets), IMG, f"{CAM}: offsets do not describe its bytes"
    ),
    "images-one-image-short": Case(
        images(_drop_the_last_image), IMG, f"{CAM}: {N - 1} images, {N} stamps for {N} frames"
    ),
    "images-stamps-short": Case(
        images(_drop_the_last_stamp), IMG, f"{CAM}: {N} images, {N - 1} stamps for {N} frames"
    ),
    "images-stamps-repeat": Case(
        images(_repeat_a_stamp), IMG, f"{CAM}: t_ns is not strictly increasing"
    ),
    "images-v1-without-jpeg": Case(
        images(lambda h, _: h.__delitem__("cam_left/jpeg")),
        IMG,
        f"{CAM}: no /cam_left/jpeg in images.h5",
        "rec_a",
        v1=True,
    ),
    # --- pairs.parquet
    "pairs-not-parquet": Case(write(PA, b"garbage"), PA, "unreadable: "),
    "pairs-missing-column": Case(table("pairs", drop("kind")), PA, "missing column 'kind'"),
    "pairs-wrong-type": Case(
        table("pairs", cast("dt_s", pa.float64())),
        PA,
        "column 'dt_s' has type double, expected float",
    ),
    # --- the images themselves (validate --decode: _decode_all)
    "decode-not-the-codec": Case(
        lambda root, seq: overwrite_image(seq, "cam_left", 3, b"\x89PNG\r\n\x1a\n"),
        IMG,
        f"{CAM} frame 3: is not a JPEG (the codec named for cam_left)",
        decode=True,
    ),
    "decode-image-cut-short": Case(
        images(_cut_the_last_image), IMG, f"{CAM} frame {N - 1}: does not decode", decode=True
    ),
    "decode-other-size": Case(
        camera(lambda c: c.__setitem__("width", 128)),
        IMG,
        f"{CAM} frame 0: decodes to 96x64, calibration says 128x64",
        decode=True,
    ),
}


def damaged(case: Case, valid_root: Path, tmp_path: Path) -> Path:
    """A copy of the valid root (or of the schema-1 root) with ``case``'s damage."""
    root = tmp_path / "root"
    shutil.copytree(V1_ROOT if case.v1 else valid_root, root, symlinks=True)
    case.damage(root, root / ("rec_a" if case.v1 else SEQ))
    if case.resum:
        resum(root)
    return root


@pytest.mark.parametrize("case", [pytest.param(c, id=k) for k, c in CASES.items()])
def test_each_finding_is_reported(case: Case, valid_root: Path, tmp_path: Path) -> None:
    root = damaged(case, valid_root, tmp_path)
    plain = validate(root)
    # --decode reads the images with the calibration: where either is damaged it must report,
    # never raise (elsewhere it only adds a process pool's start-up to the test's time)
    full = validate(root, decode=True, jobs=1) if case.file in (IMG, CAL) else plain
    found = full if case.decode else plain
    hits = [f for f in found if (f.sequence, f.file) == (case.seq, case.file)]
    assert any(case.text in f.problem for f in hits), [str(f) for f in found]
    # the damage's own finding only: nothing about other files
    assert {(f.sequence, f.file) for f in full} == {(case.seq, case.file)}, [str(f) for f in full]
    if case.decode:  # decoding found it, the structure checks could not
        assert set(plain) < set(full)
        assert not any(case.text in f.problem for f in plain)
    else:
        assert full == plain


def test_the_cli_prints_findings_and_exits_1(valid_root: Path, tmp_path: Path) -> None:
    root = damaged(CASES["images-stamps-repeat"], valid_root, tmp_path)
    r = CliRunner().invoke(main, ["validate", str(root)])
    assert r.exit_code == 1, r.output
    assert f"FAIL {SEQ}/images.h5: camera cam_left: t_ns is not strictly increasing" in r.output
    assert r.output.rstrip().endswith("\n1 finding")
    r = CliRunner().invoke(main, ["validate", str(root), "--json"])
    assert r.exit_code == 1, r.output
    doc = json.loads(r.output)
    assert not doc["ok"]
    assert doc["findings"] == [
        Finding(SEQ, "images.h5", "camera cam_left: t_ns is not strictly increasing").to_dict()
    ]


def test_decode_on_a_broken_store_is_findings_not_a_crash(valid_root: Path, tmp_path: Path) -> None:
    """--decode over a store whose offsets do not fit reports them (exit 1) instead of raising
    the reader's LayoutError (exit 2)."""
    root = damaged(CASES["images-offsets-do-not-fit"], valid_root, tmp_path)
    r = CliRunner().invoke(main, ["validate", str(root), "--decode", "-j", "1"])
    assert r.exit_code == 1, r.output
    assert "camera cam_left: offsets do not describe its bytes" in r.output

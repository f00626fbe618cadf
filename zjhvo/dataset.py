"""Reading a converted root: ``Dataset(root)`` -> sequences -> frames, poses, calibration, images.

Nothing is loaded until asked for; ``images.h5`` is opened lazily and reopened in a forked child
(each DataLoader worker gets its own handle, never one shared across a fork).
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import pyarrow.parquet as pq

from . import layout
from .calibration import RigCalibration
from .errors import LayoutError
from .geometry import make_T
from .read.codecs import has_codec
from .schema import check_version


class Sequence:
    """One converted sequence (read-only)."""

    def __init__(self, path: str | Path) -> None:
        self.dir = Path(path)
        meta_path = self.dir / layout.SEQUENCE_JSON
        if not meta_path.is_file():
            raise LayoutError(
                "not a complete sequence (no sequence.json)",
                path=self.dir,
                hint="re-run zjhvo convert for its source",
            )
        try:
            self.meta: dict[str, Any] = json.loads(meta_path.read_text())
        except json.JSONDecodeError as err:
            raise LayoutError(f"sequence.json is not valid JSON: {err}", path=meta_path) from err
        check_version(self.meta.get("schema_version"), meta_path)
        self.name: str = self.meta.get("name", self.dir.name)
        self._forget_handles()

    def __repr__(self) -> str:
        return f"Sequence({self.name!r}, frames={len(self)})"

    def __len__(self) -> int:
        return int(self.meta["counts"]["frames"])

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.meta["cameras"])

    @cached_property
    def calibration(self) -> RigCalibration:
        return RigCalibration.load(self.dir / layout.CALIBRATION)

    @cached_property
    def frames(self) -> dict[str, np.ndarray]:
        """Columns of ``frames.parquet`` as numpy arrays."""
        return _read_columns(self.dir / layout.FRAMES)

    @cached_property
    def poses(self) -> dict[str, np.ndarray]:
        return _read_columns(self.dir / layout.POSES)

    @cached_property
    def T_map_ego(self) -> np.ndarray:
        """``(N, 4, 4)`` frame poses; NaN rows where ``has_pose`` is false."""
        f = self.frames
        xyz = np.stack([f["x"], f["y"], f["z"]], 1)
        q = np.stack([f["qx"], f["qy"], f["qz"], f["qw"]], 1)
        out = np.full((len(xyz), 4, 4), np.nan)
        ok = f["has_pose"]
        out[ok] = make_T(xyz[ok], q[ok])
        return out

    @property
    def t_ns(self) -> np.ndarray:
        return self.frames["t_ns"]

    @property
    def has_pose(self) -> np.ndarray:
        return self.frames["has_pose"]

    def _forget_handles(self) -> None:
        """Drop (without closing) every per-process handle: a forked child opens its own."""
        self._h5: h5py.File | None = None
        self._fd: int | None = None
        self._pid: int | None = None
        self._jpeg_ds: dict[str, h5py.Dataset] = {}
        self._fast: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
        self._codecs: dict[str, str] = {}

    def _images(self) -> h5py.File:
        """This process's ``images.h5`` (h5py handle and raw fd, opened together on first use)."""
        if self._h5 is None or self._pid != os.getpid():
            self._forget_handles()
            path = self.dir / layout.IMAGES
            try:
                self._h5 = h5py.File(path, "r", rdcc_nbytes=16 << 20)
                self._fd = os.open(path, os.O_RDONLY)
            except OSError as err:
                raise LayoutError(f"cannot open images.h5: {err}", path=path) from err
            self._pid = os.getpid()
        return self._h5

    def jpeg_array(self, cam: str, frame: int) -> np.ndarray:
        """The original JPEG bytes of ``cam`` at ``frame`` as a uint8 array (no extra copy).

        Reads by file offset when the offsets of the stored bytes could be resolved and verified
        (see ``_vlen_offsets``), which skips h5py's per-element vlen machinery; else through h5py.
        """
        f = self._images()
        ds = self._jpeg_ds.get(cam)
        if ds is None:
            if cam not in self.cameras:
                raise LayoutError(
                    f"no camera {cam!r}; cameras are {list(self.cameras)}", path=self.dir
                )
            ds = self._jpeg_ds[cam] = local_dataset(f, f"{cam}/jpeg", self.dir / layout.IMAGES)
            self._fast[cam] = _vlen_offsets(ds, self._fd) if self._fd is not None else None
        fast = self._fast.get(cam)
        k = int(frame)
        if fast is not None and self._fd is not None and 0 <= k < len(fast[0]):
            off, n = int(fast[0][k]), int(fast[1][k])
            raw = os.pread(self._fd, n, off)
            if len(raw) == n and has_codec(raw, self.codec(cam)):
                return np.frombuffer(raw, np.uint8)
        return ds[k]

    def codec(self, cam: str) -> str:
        """How ``cam``'s images are stored: ``"jpeg"`` or ``"png"`` (the group's ``codec``
        attribute; ``jpeg`` when absent, as in files written before it existed)."""
        c = self._codecs.get(cam)
        if c is None:
            f = self._images()
            if cam not in f:
                raise LayoutError(
                    f"no camera {cam!r}; cameras are {list(self.cameras)}", path=self.dir
                )
            raw = f[cam].attrs.get("codec", "jpeg")
            c = self._codecs[cam] = raw.decode() if isinstance(raw, bytes) else str(raw)
            if c not in ("jpeg", "png"):
                raise LayoutError(
                    f"camera {cam} stores images as {c!r}; this zjhvo reads jpeg and png",
                    path=self.dir / layout.IMAGES,
                    hint="upgrade zjhvo",
                )
        return c

    def jpeg(self, cam: str, frame: int) -> bytes:
        """The original JPEG bytes of camera ``cam`` at frame ``frame``."""
        return self.jpeg_array(cam, frame).tobytes()

    def image(self, cam: str, frame: int) -> np.ndarray:
        """Decoded ``(H, W, 3)`` uint8 RGB image."""
        buf = self.jpeg_array(cam, frame)
        codec = self.codec(cam)
        if not has_codec(buf, codec):
            raise LayoutError(
                f"image of {cam} frame {frame} is not a {codec.upper()} (the codec images.h5 "
                "names for this camera)",
                path=self.dir / layout.IMAGES,
                hint="re-convert the sequence; run zjhvo validate --decode",
            )
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if img is None:
            raise LayoutError(
                f"{codec.upper()} of {cam} frame {frame} does not decode",
                path=self.dir / layout.IMAGES,
            )
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        if self._h5 is not None and self._pid == os.getpid():
            self._h5.close()
            if self._fd is not None:
                os.close(self._fd)
        self._forget_handles()

    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d.update(_h5=None, _fd=None, _pid=None, _jpeg_ds={}, _fast={})
        return d


class Dataset:
    """A converted root. ``Dataset(root)["Floor_00_traj_1"]`` is a ``Sequence``."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).expanduser()
        self.manifest = layout.read_manifest(self.root)
        self.names: list[str] = list(self.manifest["sequences"])
        self._seqs: dict[str, Sequence] = {}

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, sequences={self.names})"

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return (self[n] for n in self.names)

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def select(self, names: list[str] | tuple[str, ...] | str | None = None) -> list[str]:
        """``names`` (or every sequence) after checking that each exists; a root without
        sequences is a ``LayoutError`` that says to convert first."""
        if not self.names:
            raise LayoutError(
                "the root holds no sequences",
                path=self.root,
                hint="convert recordings into it first: zjhvo convert SRC -o ROOT",
            )
        chosen = [names] if isinstance(names, str) else list(names or self.names)
        for n in chosen:
            self[n]  # an unknown name is an error that lists the sequences
        return chosen

    def __getitem__(self, name: str) -> Sequence:
        if name not in self.names:
            raise LayoutError(f"no sequence {name!r}; sequences are {self.names}", path=self.root)
        if name not in self._seqs:
            self._seqs[name] = Sequence(self.root / name)
        return self._seqs[name]


def local_dataset(f: h5py.File, name: str, path: Path) -> h5py.Dataset:
    """The dataset ``name`` of ``f`` if its data lives inside the file: every link on the way a
    hard link (no external or soft link), not virtual, no external storage; else ``LayoutError``."""
    node: h5py.Group | h5py.Dataset = f
    parts = [p for p in name.split("/") if p]
    for k, part in enumerate(parts):
        link = node.get(part, getlink=True)
        here = "/" + "/".join(parts[: k + 1])
        if link is None:
            raise LayoutError(f"no {here} in images.h5", path=path, hint="re-convert the sequence")
        if not isinstance(link, h5py.HardLink):
            raise LayoutError(
                f"{here} is a {type(link).__name__} (a link to data outside the file is refused)",
                path=path,
                hint="re-convert the sequence; never link data into a root",
            )
        node = node[part]
    if not isinstance(node, h5py.Dataset):
        raise LayoutError(f"/{name} is not a dataset", path=path)
    if node.is_virtual or node.external:
        raise LayoutError(
            f"/{name} keeps its data outside the file (virtual or external storage): refused",
            path=path,
        )
    return node


def _vlen_offsets(ds: h5py.Dataset, fd: int) -> tuple[np.ndarray, np.ndarray] | None:
    """File offsets and sizes of every element of a 1-D, unfiltered, chunked vlen-uint8 dataset.

    HDF5 stores each element as (length u32, global-heap collection address u64, object index
    u32) in the chunk; the bytes live in the collection, after its 16-byte header and the
    object's 16-byte header. Resolved once per process, then checked against h5py on three
    elements; any doubt returns ``None`` and reads go through h5py.
    """
    try:
        n = ds.shape[0]
        if n == 0 or ds.compression or ds.chunks is None or len(ds.shape) != 1:
            return None
        offs = np.zeros(n, np.int64)
        sizes = np.zeros(n, np.int64)
        per = ds.chunks[0]
        for c in range(ds.id.get_num_chunks()):
            info = ds.id.get_chunk_info(c)
            if info.filter_mask != 0:
                return None
            raw = os.pread(fd, info.size, info.byte_offset)
            start = info.chunk_offset[0]
            m = min(per, n - start)
            if len(raw) < 16 * m:
                return None
            recs = np.frombuffer(
                raw[: 16 * m], dtype=[("len", "<u4"), ("addr", "<u8"), ("idx", "<u4")]
            )
            for k, (length, addr, idx) in enumerate(recs):
                head = os.pread(fd, 16, int(addr))
                if head[:4] != b"GCOL":
                    return None
                pos, end = int(addr) + 16, int(addr) + int.from_bytes(head[8:16], "little")
                while pos < end:
                    oh = os.pread(fd, 16, pos)
                    oi = int.from_bytes(oh[0:2], "little")
                    osz = int.from_bytes(oh[8:16], "little")
                    if oi == idx:
                        break
                    if oi == 0:  # free space: not found
                        return None
                    pos += 16 + ((osz + 7) // 8) * 8
                else:
                    return None
                if osz != length:
                    return None
                offs[start + k], sizes[start + k] = pos + 16, osz
        for k in {0, n // 2, n - 1}:  # verify against h5py
            if os.pread(fd, int(sizes[k]), int(offs[k])) != ds[k].tobytes():
                return None
        return offs, sizes
    except Exception:  # any surprise in the file: use h5py
        return None


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    try:
        t = pq.read_table(path)
    except (OSError, Exception) as err:
        raise LayoutError(f"cannot read table: {err}", path=path) from err
    return {n: t.column(n).to_numpy(zero_copy_only=False) for n in t.column_names}

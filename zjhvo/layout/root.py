"""Reading a converted root: ``Root(root)`` -> sequences -> frames, poses, calibration, images.

Nothing is loaded until asked for; ``images.h5`` is opened lazily and reopened in a forked child
(each DataLoader worker gets its own handle, never one shared across a fork). A root of an older
schema version is refused with the command that migrates it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import LayoutError, ZjhvoError
from ..geometry import make_T
from ..read.codecs import has_codec
from .calibration import RigCalibration
from .documents import SequenceInfo
from .manifest import read_manifest
from .names import CALIBRATION, FRAMES, IMAGES, POSES, SEQUENCE_JSON
from .outdated import check_calibration
from .tables import count_rows, read_columns

if TYPE_CHECKING:
    from .images import ImageReader
    from .remote import RemoteImageReader, RemoteRoot


class Sequence:
    """One converted sequence (read-only). ``info`` is its typed ``sequence.json``.

    ``remote``: the sequence is in a root on object storage; ``path`` is then its folder in the
    local cache, which holds its documents and tables (fetched on open), and images are read by
    range from the store (``layout.remote``)."""

    def __init__(self, path: str | Path, remote: RemoteRoot | None = None) -> None:
        self._remote = remote
        if remote is not None:
            path = remote.sequence_dir(Path(path).name)
        self.dir = Path(path)
        meta_path = self.dir / SEQUENCE_JSON
        if not meta_path.exists():  # one that is no regular file: SequenceInfo.load says so
            raise LayoutError(
                "not a complete sequence (no sequence.json)",
                path=self.dir,
                hint="re-run zjhvo convert for its source",
            )
        self.info: SequenceInfo = SequenceInfo.load(meta_path)
        self.name: str = self.info.name
        self._forget_handles()

    def __repr__(self) -> str:
        return f"Sequence({self.name!r}, frames={len(self)})"

    def __len__(self) -> int:
        """The frames: the rows of ``frames.parquet``, from its footer (a ``LayoutError`` where
        it declares more than ``sequence.json`` counts). A count in ``sequence.json`` alone
        decides nothing: the tables say how many frames there are."""
        return self._n_frames

    @cached_property
    def _n_frames(self) -> int:
        return count_rows(self.dir / FRAMES, max_rows=self.info.counts.frames)

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.info.cameras

    @property
    def meta(self) -> dict[str, Any]:
        """``sequence.json`` as a plain dict (``info`` is the typed form)."""
        return self.info.to_dict()

    @cached_property
    def calibration(self) -> RigCalibration:
        """``calibration.yaml``; ``OutdatedSequenceError`` for a sequence whose camera
        extrinsics an older zjhvo is known to have stored wrongly (``layout.outdated``)."""
        rig = RigCalibration.load(self.dir / CALIBRATION, follow=False)
        check_calibration(self.info, rig.source, self.dir)
        return rig

    @cached_property
    def frames(self) -> dict[str, np.ndarray]:
        """Columns of ``frames.parquet`` as numpy arrays."""
        return read_columns(self.dir / FRAMES, max_rows=self.info.counts.frames)

    @cached_property
    def poses(self) -> dict[str, np.ndarray]:
        return read_columns(self.dir / POSES, max_rows=self.info.counts.poses)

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
        """Drop (without closing) this process's reader: a forked child opens its own."""
        self._reader: ImageReader | RemoteImageReader | None = None
        self._pid: int | None = None

    def _images(self) -> ImageReader | RemoteImageReader:
        """This process's image reader (opened on first use, and again after a fork)."""
        if self._reader is None or self._pid != os.getpid():
            from .images import ImageReader  # h5py, on first use

            self._forget_handles()
            if self._remote is not None:
                self._reader = self._remote.image_reader(self.dir.name, max_images=len(self))
            else:
                self._reader = ImageReader(self.dir / IMAGES, max_images=len(self))
            self._pid = os.getpid()
        return self._reader

    @property
    def location(self) -> str:
        """Where the sequence is: its folder, or its URL for a root on object storage."""
        if self._remote is not None:
            return self._remote.storage.where(self.dir.name)
        return str(self.dir)

    def prefetch(self, items: list[tuple[str, int]]) -> None:
        """Fetch the images ``(camera, frame)`` ahead, together (for a root on object storage:
        concurrent ranged GETs, then ``encoded`` answers from memory; locally nothing to do)."""
        n = len(self)
        self._images().prefetch([(c, f + n if -n <= f < 0 else f) for c, f in items])

    def _check_camera(self, cam: str) -> None:
        if cam not in self.info.cameras:
            raise LayoutError(f"no camera {cam!r}; cameras are {list(self.cameras)}", path=self.dir)

    def encoded(self, cam: str, frame: int) -> np.ndarray:
        """The stored (encoded) bytes of ``cam`` at ``frame`` as a uint8 array; ``codec(cam)``
        says whether they are a JPEG or a PNG. ``frame`` counts from the end when negative, as
        Python's indexing does (``-1``: the last frame)."""
        r = self._images()
        if not r.is_open(cam):  # first read of this camera in this process
            self._check_camera(cam)
        return r.read(cam, frame + len(self) if -len(self) <= frame < 0 else frame)

    #: the name before PNG storage existed
    jpeg_array = encoded

    def codec(self, cam: str) -> str:
        """How ``cam``'s images are stored: ``"jpeg"`` or ``"png"``."""
        self._check_camera(cam)
        return self._images().codec(cam)

    def image_attrs(self, cam: str) -> dict[str, Any]:
        """How ``cam``'s images are stored: ``codec``, ``encoded_by`` and, for images zjhvo
        encoded, ``quality`` and ``raw_encoding``."""
        self._check_camera(cam)
        return self._images().attrs(cam)

    def jpeg(self, cam: str, frame: int) -> bytes:
        """The stored bytes of camera ``cam`` at frame ``frame`` (a JPEG or PNG: see ``codec``)."""
        return self.encoded(cam, frame).tobytes()

    def image(self, cam: str, frame: int) -> np.ndarray:
        """Decoded ``(H, W, 3)`` uint8 RGB image (``frame`` as in ``encoded``: -1 is the last)."""
        buf = self.encoded(cam, frame)
        codec = self.codec(cam)
        if not has_codec(buf, codec):
            raise LayoutError(
                f"image of {cam} frame {frame} is not a {codec.upper()} (the codec images.h5 "
                "names for this camera)",
                path=self.dir / IMAGES,
                hint="re-convert the sequence; run zjhvo validate --decode",
            )
        import cv2

        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if img is None:
            raise LayoutError(
                f"{codec.upper()} of {cam} frame {frame} does not decode",
                path=self.dir / IMAGES,
            )
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        if self._reader is not None and self._pid == os.getpid():
            self._reader.close()
        self._forget_handles()

    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d.update(_reader=None, _pid=None)
        return d


class Root:
    """A converted root. ``Root(root)["Floor_00_traj_1"]`` is a ``Sequence``.

    ``root``: a folder, or a URL (``s3://bucket/zjhvo``, ``gs://``, ``https://``, anything
    fsspec reaches) read with ``storage_options`` (fsspec's: ``key``, ``secret``,
    ``endpoint_url``, ``client_kwargs``, ...; none given: those of
    ``zjhvo.storage.defaults.configure``, then the store's environment variables). ``cache_bytes``: the local image cache of a URL root
    (default 2 GiB; 0: none). ``root.url`` is what was given, ``root.root`` the folder the
    readers read (for a URL, the copy of its small files in the cache)."""

    def __init__(
        self,
        root: str | Path,
        storage_options: Mapping[str, Any] | None = None,
        cache_bytes: int | None = None,
    ) -> None:
        from ..storage import defaults, is_url, open_storage

        self.remote: RemoteRoot | None = None
        if is_url(root):
            from .remote import RemoteRoot

            opts = defaults.options() if storage_options is None else storage_options
            self.storage_options: dict[str, Any] = dict(opts)
            self.url = str(root).rstrip("/")
            budget = defaults.cache_bytes() if cache_bytes is None else cache_bytes
            self.remote = RemoteRoot(open_storage(self.url, opts), budget)
            self.root = self.remote.files
        else:
            self.storage_options = {}
            self.root = Path(root).expanduser()
            self.url = str(self.root)
        try:
            self.manifest = read_manifest(self.root)
        except ZjhvoError as err:
            raise self._shown(err) from err
        self.names: list[str] = list(self.manifest.sequences)
        self._seqs: dict[str, Sequence] = {}

    def _shown(self, err: ZjhvoError) -> ZjhvoError:
        return err if self.remote is None else self.remote.shown(err)

    def __repr__(self) -> str:
        return f"Root({self.url!r}, sequences={self.names})"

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
            try:
                self._seqs[name] = Sequence(self.root / name, self.remote)
            except ZjhvoError as err:
                raise self._shown(err) from err
        return self._seqs[name]


def open_root(
    root: str | Path | Root,
    storage_options: Mapping[str, Any] | None = None,
    cache_bytes: int | None = None,
) -> Root:
    """``root`` itself if it is a ``Root``, else ``Root(root, storage_options, cache_bytes)``."""
    if isinstance(root, Root):
        return root
    return Root(root, storage_options, cache_bytes)

"""``ObjectStorage``: a root in a bucket or behind an HTTP server, through fsspec.

fsspec reaches ``s3://`` (s3fs; also S3-protocol servers: MinIO, R2, moto), ``gs://``
(gcsfs), ``az://`` (adlfs), ``http(s)://`` (aiohttp) and every other filesystem it has.
``storage_options`` are fsspec's, as pandas, Dask, Ray and LeRobot take them: for S3 ``key``,
``secret``, ``endpoint_url``, ``client_kwargs={"region_name": ...}``, ``anon``; without them
the store's own environment variables and files (``AWS_*``) apply.

Why fsspec, measured here: obstore (0.12.1) hangs in a forked child once its parent has used
it (its Rust runtime does not survive ``fork``), and a DataLoader's workers are forked by
default on Linux; a new s3fs filesystem in the child works. The filesystem is made again in
each process. obstore still reads the image bytes (``read_ranges(fast=True)``,
``submit_ranges``) in each process where it is safe, one not forked from a process that used it:
its GETs cost 0.75 ms of CPU here against s3fs's 4.2 ms.

On S3, image ranges are fetched with ``If-Match`` on the version indexed (an object rewritten
meanwhile is a ``StorageError``, never another image), concurrently (obstore's threads or
s3fs's event loop); the
manifest is written with ``If-Match``/``If-None-Match``, so two writers never lose a sequence.
Other stores check the version with one HEAD after a batch, and refuse conditional writes.
"""

from __future__ import annotations

import asyncio
import os
import weakref
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from ..errors import LayoutError, StorageError
from .base import STREAM_BYTES, ObjectMeta, Storage

#: Requests in flight at once, per process.
CONCURRENCY = 16
SCHEMES = ("s3", "s3a", "gs", "gcs", "az", "abfs", "http", "https", "memory")
#: S3 requests give up after these (an unreachable endpoint is an error in seconds, not a hang)
S3_CONFIG = {"connect_timeout": 5, "read_timeout": 30, "retries": {"max_attempts": 2}}
S3_RETRIES = 2


def is_url(root: object) -> bool:
    """Whether ``root`` names a root on object storage (``s3://...``), not a folder."""
    if not isinstance(root, str) or "://" not in root:
        return False
    return root.split("://", 1)[0].lower() in SCHEMES


def import_fsspec() -> Any:
    try:
        import fsspec
    except ImportError as err:  # pragma: no cover (fsspec comes with the s3 extra)
        raise StorageError(
            "reading a root from a URL needs fsspec", hint='pip install "zjhvo[s3]"'
        ) from err
    return fsspec


def _describe(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0][:300] if text else type(err).__name__


def storage_error(err: BaseException, where: str, doing: str) -> StorageError:
    """A store's error as a ``StorageError`` that says what to check."""
    text = f"{type(err).__name__} {err}"
    if isinstance(err, PermissionError) or any(
        s in text for s in ("AccessDenied", "InvalidAccessKeyId", "SignatureDoesNotMatch", "403")
    ):
        return StorageError(
            f"access denied while {doing}: {_describe(err)}",
            path=where,
            hint="check the credentials in storage_options (key, secret) or AWS_* variables",
        )
    if "NoSuchBucket" in text:
        return StorageError(
            f"no such bucket ({doing})",
            path=where,
            hint="check the bucket's name and endpoint_url in storage_options",
        )
    if any(s in text for s in ("PreconditionFailed", "412", "pre-conditions you specified")):
        return StorageError(
            f"the object changed while it was read ({doing})",
            path=where,
            hint="the root was rewritten meanwhile: open it again",
        )
    if any(
        s in text.lower()
        for s in ("connect", "endpoint", "timed out", "timeout", "name or service", "refused")
    ):
        return StorageError(
            f"cannot reach the store ({doing}): {_describe(err)}",
            path=where,
            hint="check endpoint_url in storage_options and the network",
        )
    return StorageError(f"{doing} failed: {_describe(err)}", path=where)


#: Filesystems a forked child inherited (kept, see ``ObjectStorage._fs``).
_INHERITED: list[Any] = []
#: The filesystems this process made (weak references), for ``_quiet_inherited``.
_MADE: list[weakref.ref[Any]] = []


def _quiet_inherited() -> None:
    """In a forked child: drop the finalizers s3fs registered for the parent's filesystems.
    Each would close its client at the child's exit on the parent's event loop, which the
    child does not run ("Task exception was never retrieved ... attached to a different loop"
    on stderr from every DataLoader worker). The parent closes its own."""
    registry = getattr(weakref.finalize, "_registry", None)  # CPython's; absent: noise only
    made = [r() for r in _MADE]
    if not registry or not made:
        return
    for fin, info in list(registry.items()):
        obj = info.weakref()
        if obj is not None and any(obj is m for m in made):
            fin.detach()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_quiet_inherited)
#: The process that first used obstore (its Rust runtime does not survive ``fork``): a child
#: forked after that must not use it; one forked before (or spawned) may.
_OBSTORE_PID: int | None = None
_OBSTORE_KEYS = {
    "key": "access_key_id",
    "secret": "secret_access_key",
    "token": "session_token",
    "endpoint_url": "endpoint",
}


def _obstore_config(options: Mapping[str, Any]) -> dict[str, Any] | None:
    """obstore's S3 configuration for fsspec-style ``options``, or None where they hold
    something obstore would not read the same way (then s3fs serves every read)."""
    out: dict[str, Any] = {}
    for k, v in options.items():
        if k in _OBSTORE_KEYS:
            out[_OBSTORE_KEYS[k]] = v
        elif k == "client_kwargs" and set(v) <= {"region_name", "endpoint_url"}:
            if "region_name" in v:
                out["region"] = v["region_name"]
            if "endpoint_url" in v:
                out["endpoint"] = v["endpoint_url"]
        elif k == "anon":
            out["skip_signature"] = bool(v)
        elif k not in ("config_kwargs",):
            return None
    client = {"timeout": "30s", "connect_timeout": "5s"}
    if str(out.get("endpoint", "")).startswith("http://"):
        client["allow_http"] = "true"
    out["client_options"] = client
    return out


def _obstore_usable() -> bool:
    """Whether this process may use obstore: installed, and not forked from a process that
    had used it."""
    if _OBSTORE_PID is not None and os.getpid() != _OBSTORE_PID:
        return False
    try:
        import obstore  # noqa: F401
    except ImportError:
        return False
    return True


def _options(protocol: str, options: Mapping[str, Any] | None) -> dict[str, Any]:
    opts = dict(options or {})
    if protocol in ("s3", "s3a"):
        config = {**S3_CONFIG, **dict(opts.pop("config_kwargs", None) or {})}
        opts["config_kwargs"] = config
        if "endpoint" in opts:  # obstore's name for it
            opts["endpoint_url"] = opts.pop("endpoint")
        if "region" in opts:
            opts.setdefault("client_kwargs", {})["region_name"] = opts.pop("region")
    return opts


class ObjectStorage(Storage):
    """The objects under ``url`` (a bucket and prefix, or an HTTP folder)."""

    def __init__(self, url: str, storage_options: Mapping[str, Any] | None = None) -> None:
        self.url = url.rstrip("/")
        self.protocol = self.url.split("://", 1)[0].lower()
        self.storage_options = dict(storage_options or {})
        self._pid: int | None = None
        self._fs_obj: Any = None
        fs = self._fs()  # a bad option is an error here, not at the first read
        self.base = str(fs._strip_protocol(self.url)).rstrip("/")
        self.is_s3 = self.protocol in ("s3", "s3a")

    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d.update(_fs_obj=None, _pid=None, _fast_obj=None, _fast_pid=None, _pool=None)
        return d

    def __repr__(self) -> str:
        return f"ObjectStorage({self.url!r})"

    def _fs(self) -> Any:
        if self._fs_obj is not None and self._pid != os.getpid():
            # a parent's filesystem, inherited through fork: never used here, and never
            # collected either (closing it would run its client's close on the parent's event
            # loop: "attached to a different loop" on stderr in every DataLoader worker)
            _INHERITED.append(self._fs_obj)
            self._fs_obj = None
        if self._fs_obj is None or self._pid != os.getpid():
            fsspec = import_fsspec()
            try:
                fs = fsspec.filesystem(
                    self.protocol,
                    skip_instance_cache=True,
                    **_options(self.protocol, self.storage_options),
                )
            except (ImportError, ValueError, TypeError) as err:
                raise StorageError(
                    f"cannot open the store: {_describe(err)}",
                    path=self.url,
                    hint='check the URL and storage_options; pip install "zjhvo[s3]" for s3://',
                ) from err
            if self.protocol in ("s3", "s3a"):
                fs.retries = S3_RETRIES
            _MADE[:] = [r for r in _MADE if r() is not None] + [weakref.ref(fs)]
            self._fs_obj, self._pid = fs, os.getpid()
        return self._fs_obj

    def _path(self, name: str) -> str:
        return f"{self.base}/{name}" if name else self.base

    def _wrap(self, doing: str, name: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except FileNotFoundError:
            raise
        except StorageError:
            raise
        except Exception as err:  # the store's own errors: botocore, aiohttp, OSError
            raise storage_error(err, self.where(name), doing) from err

    def _gone(self, name: str) -> StorageError:
        return StorageError(
            "the object is gone (deleted while it was read?)",
            path=self.where(name),
            hint="the root was changed meanwhile: open it again",
        )

    def _changed(self, name: str) -> StorageError:
        return StorageError(
            "the object changed while it was read",
            path=self.where(name),
            hint="the root was rewritten meanwhile: open it again",
        )

    def _cut_short(self, name: str, a: int, b: int, got: int) -> StorageError:
        return StorageError(
            f"bytes {a}..{b} came back as {got} bytes: the object is cut short",
            path=self.where(name),
            hint="run zjhvo validate on the root; upload the object again",
        )

    def head(self, name: str) -> ObjectMeta | None:
        try:
            info = self._wrap(f"looking up {name}", name, self._fs().info, self._path(name))
        except FileNotFoundError:
            return None
        if info.get("type") == "directory":
            return None
        tag = info.get("ETag") or info.get("etag") or info.get("LastModified") or info.get("mtime")
        return ObjectMeta(name, int(info.get("size") or 0), str(tag))

    def bucket_missing(self) -> bool:
        """Whether the URL's bucket does not exist (S3; other stores: False)."""
        if not self.is_s3:
            return False
        bucket = self.base.split("/", 1)[0]
        try:
            return not self._wrap("looking up the bucket", "", self._fs().exists, bucket)
        except FileNotFoundError:
            return True

    def _missing(self, name: str) -> LayoutError:
        return LayoutError("no such object", path=self.where(name))

    def read(self, name: str, max_bytes: int) -> bytes:
        meta = self.head(name)
        if meta is None:
            raise self._missing(name)
        if meta.size > max_bytes:
            raise LayoutError(
                f"is {meta.size} bytes, more than the {max_bytes} a file of this kind may have",
                path=self.where(name),
                hint="re-convert the sequence",
            )
        if meta.size == 0:
            return b""
        return self.read_ranges(name, [(0, meta.size)], meta.etag)[0]

    async def _s3_get(self, name: str, a: int, b: int, etag: str | None) -> bytes:
        fs = self._fs()
        bucket, key, _ = fs.split_path(self._path(name))
        extra = {"IfMatch": etag} if etag else {}
        resp = await fs._call_s3(
            "get_object", Bucket=bucket, Key=key, Range=f"bytes={a}-{b - 1}", **extra
        )
        try:
            return bytes(await resp["Body"].read())
        finally:
            resp["Body"].close()

    def _fast_store(self) -> Any:
        """This process's obstore store for image reads, or None (see ``read_ranges``)."""
        global _OBSTORE_PID
        if not self.is_s3 or not _obstore_usable():
            return None
        if getattr(self, "_fast_pid", None) != os.getpid():
            config = _obstore_config(self.storage_options)
            self._fast_obj = None
            if config is not None:
                from obstore.store import S3Store

                bucket, _, prefix = self.base.partition("/")
                try:
                    self._fast_obj = S3Store(bucket, prefix=prefix or None, **config)
                except Exception:  # options obstore refuses: s3fs reads instead
                    self._fast_obj = None
            self._fast_pid = os.getpid()
        if self._fast_obj is not None:
            _OBSTORE_PID = os.getpid()
        return self._fast_obj

    def _fast_pool(self) -> Any:
        pool = getattr(self, "_pool", None)
        if pool is None or getattr(self, "_pool_pid", None) != os.getpid():
            from concurrent.futures import ThreadPoolExecutor

            pool = self._pool = ThreadPoolExecutor(CONCURRENCY, thread_name_prefix="zjhvo-get")
            self._pool_pid = os.getpid()
        return pool

    def _get_fast(self, store: Any, name: str, r: tuple[int, int], etag: str | None) -> bytes:
        """One ranged GET through obstore, its length checked."""
        import obstore

        opts: Any = {"range": r}
        if etag:
            opts["if_match"] = etag
        try:
            data = bytes(obstore.get(store, name, options=opts).bytes())
        except obstore.exceptions.NotFoundError as err:
            raise FileNotFoundError(name) from err
        except obstore.exceptions.PreconditionError as err:
            raise self._changed(name) from err
        except obstore.exceptions.BaseError as err:
            raise storage_error(err, self.where(name), f"reading {name}") from err
        if len(data) != r[1] - r[0]:
            raise self._cut_short(name, r[0], r[1], len(data))
        return data

    def _fetch_fast(
        self, store: Any, name: str, ranges: list[tuple[int, int]], etag: str | None
    ) -> list[bytes]:
        if len(ranges) == 1:
            return [self._get_fast(store, name, ranges[0], etag)]
        return list(self._fast_pool().map(lambda r: self._get_fast(store, name, r, etag), ranges))

    def _fetch(
        self, name: str, ranges: list[tuple[int, int]], etag: str | None, fast: bool = False
    ) -> list[bytes]:
        store = self._fast_store() if fast else None
        if store is not None:
            return self._fetch_fast(store, name, ranges, etag)
        fs = self._fs()
        if self.is_s3:
            from fsspec.asyn import sync

            sem = asyncio.Semaphore(CONCURRENCY)

            async def one(a: int, b: int) -> bytes:
                async with sem:
                    return await self._s3_get(name, a, b, etag)

            async def every() -> list[bytes]:
                return list(await asyncio.gather(*(one(a, b) for a, b in ranges)))

            return list(sync(fs.loop, every))
        path = self._path(name)
        got = fs.cat_ranges([path] * len(ranges), [a for a, _ in ranges], [b for _, b in ranges])
        for g in got:
            if isinstance(g, BaseException):
                raise g
        if etag is not None:
            now = self.head(name)
            if now is None or now.etag != etag:
                raise self._changed(name)
        return [bytes(g) for g in got]

    def read_ranges(
        self,
        name: str,
        ranges: Sequence[tuple[int, int]],
        etag: str | None = None,
        fast: bool = False,
    ) -> list[bytes]:
        """See ``Storage.read_ranges``. ``fast``: through obstore (its GETs cost a fifth of
        s3fs's CPU: 0.75 vs 4.2 ms each here) where this process may use it: obstore's runtime
        does not survive ``fork``, so a process forked after its parent used obstore reads
        through s3fs (``layout.remote`` asks it for image bytes only, which a DataLoader's
        workers read, not their parent)."""
        todo = sorted({(a, b) for a, b in ranges if b > a})
        if not todo:
            return [b"" for _ in ranges]
        try:
            got = dict(
                zip(
                    todo,
                    self._wrap(f"reading {name}", name, self._fetch, name, todo, etag, fast),
                    strict=True,
                )
            )
        except FileNotFoundError as err:
            raise self._gone(name) from err
        for (a, b), data in got.items():
            if len(data) != b - a:
                raise self._cut_short(name, a, b, len(data))
        return [got[(a, b)] if b > a else b"" for a, b in ranges]

    def submit_ranges(
        self, name: str, ranges: Sequence[tuple[int, int]], etag: str | None = None
    ) -> list[Future[bytes]]:
        """Each range a GET in flight (obstore's pool, where this process may use obstore; else
        read at once through s3fs, as ``read_ranges``)."""
        store = self._fast_store()
        if store is None or not ranges:
            return super().submit_ranges(name, ranges, etag)
        pool = self._fast_pool()
        return [pool.submit(self._get_fast, store, name, r, etag) for r in ranges]

    def result(self, future: Future[bytes], name: str) -> bytes:
        try:
            data = future.result()
        except FileNotFoundError as err:
            raise self._gone(name) from err
        except StorageError:
            raise
        except Exception as err:
            raise storage_error(err, self.where(name), f"reading {name}") from err
        return data

    def stream(self, name: str) -> Iterator[bytes]:
        meta = self.head(name)
        if meta is None:
            raise self._missing(name)
        for a in range(0, meta.size, STREAM_BYTES):
            b = min(meta.size, a + STREAM_BYTES)
            yield self.read_ranges(name, [(a, b)], meta.etag)[0]

    def put(self, name: str, data: bytes | Path, *, if_absent: bool = False) -> None:
        if if_absent and self.head(name) is not None:
            raise StorageError("exists already", path=self.where(name))
        fs = self._fs()
        if isinstance(data, Path):  # in parts of 8 MiB, 8 at a time (s3fs's default: one)
            extra = {"chunksize": 8 << 20, "max_concurrency": 8} if self.is_s3 else {}
            self._wrap(f"writing {name}", name, fs.put_file, str(data), self._path(name), **extra)
        else:
            self._wrap(f"writing {name}", name, fs.pipe_file, self._path(name), data)

    def put_if(self, name: str, data: bytes, etag: str | None) -> bool:
        if not self.is_s3:
            raise StorageError(
                "this store has no conditional write, so two writers could lose a sequence: "
                "refused",
                path=self.where(name),
                hint="write the root to a folder or an S3 bucket, then copy it",
            )
        fs = self._fs()
        bucket, key, _ = fs.split_path(self._path(name))
        cond = {"IfNoneMatch": "*"} if etag is None else {"IfMatch": etag}

        async def put() -> None:
            await fs._call_s3("put_object", Bucket=bucket, Key=key, Body=data, **cond)

        from fsspec.asyn import sync

        try:
            self._wrap(f"writing {name}", name, sync, fs.loop, put)
        except StorageError as err:
            text = f"{err.__cause__}"
            if any(
                s in text
                for s in (
                    "PreconditionFailed",
                    "412",
                    "pre-conditions",
                    "ConditionalRequestConflict",
                )
            ):
                return False
            raise
        fs.invalidate_cache(self._path(name))
        return True

    def listing(self, prefix: str = "") -> list[ObjectMeta]:
        fs = self._fs()
        try:
            found = self._wrap(
                "listing", prefix, fs.find, self._path(prefix.rstrip("/")), detail=True
            )
        except FileNotFoundError:
            return []
        out = []
        cut = len(self.base) + 1
        for path, info in found.items():
            rel = str(path)[cut:] if str(path).startswith(self.base + "/") else str(path)
            tag = info.get("ETag") or info.get("LastModified") or ""
            out.append(ObjectMeta(rel, int(info.get("size") or 0), str(tag)))
        return sorted(out, key=lambda m: m.name)

    def delete(self, name: str) -> None:
        try:
            self._wrap(f"deleting {name}", name, self._fs().rm_file, self._path(name))
        except FileNotFoundError:
            return

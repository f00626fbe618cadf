"""Real servers on 127.0.0.1 for the object-storage tests and benchmark.

- ``S3Server``: moto's S3 server (``moto.server.ThreadedMotoServer``, as Ray's own tests use
  it), with ``upload(folder, bucket, prefix)`` through boto3;
- ``RangeServer``: a plain HTTP server of a folder that answers ``Range`` requests (the
  standard library's ``SimpleHTTPRequestHandler`` ignores them), for ``https://``-style roots;
- ``Proxy``: an HTTP proxy in front of either that adds ``latency_s`` to each request, counts
  requests and response bytes, and can inject faults: a denied key (403 ``AccessDenied`` for a
  request signed with ``deny_key``), a body cut short (``truncate[path] = n`` bytes), a failed
  upload (``fail_put[path] = status``).

Every socket binds 127.0.0.1, and every client the tests make is given explicit credentials
with ``AWS_EC2_METADATA_DISABLED=true``, so nothing else is contacted.
"""

from __future__ import annotations

import http.client
import os
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

KEY, SECRET, REGION = "zjhvo-test-key", "zjhvo-test-secret", "us-east-1"


def no_metadata_service() -> None:
    """Never ask the cloud metadata address (169.254.169.254) for credentials."""
    os.environ["AWS_EC2_METADATA_DISABLED"] = "true"


class S3Server:
    """moto's S3 server on 127.0.0.1 (a free port)."""

    def __init__(self) -> None:
        no_metadata_service()
        import logging

        from moto.server import ThreadedMotoServer

        logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one line a request otherwise

        self._server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
        self._server.start()
        host, port = self._server.get_host_and_port()
        self.endpoint = f"http://{host}:{port}"

    def client(self) -> Any:
        import boto3

        return boto3.client(
            "s3",
            endpoint_url=self.endpoint,
            aws_access_key_id=KEY,
            aws_secret_access_key=SECRET,
            region_name=REGION,
        )

    def options(self, endpoint: str | None = None) -> dict[str, Any]:
        """``storage_options`` for a root here (or behind ``endpoint``, a proxy)."""
        return {
            "endpoint_url": endpoint or self.endpoint,
            "key": KEY,
            "secret": SECRET,
            "client_kwargs": {"region_name": REGION},
        }

    def bucket(self, name: str) -> None:
        self.client().create_bucket(Bucket=name)

    def upload(self, folder: Path, bucket: str, prefix: str) -> str:
        """Every file under ``folder`` to ``s3://bucket/prefix/...``; the root's URL."""
        c = self.client()
        for p in sorted(Path(folder).rglob("*")):
            if p.is_file() and not p.is_symlink():
                c.upload_file(str(p), bucket, f"{prefix}/{p.relative_to(folder).as_posix()}")
        return f"s3://{bucket}/{prefix}"

    def stop(self) -> None:
        self._server.stop()


class S3rver:
    """The ``s3rver`` S3 server (Node.js, ``npm install s3rver``: objects as files, ranges read
    from disk) on 127.0.0.1, for the benchmark: moto keeps each object in memory and copies the
    whole of it for every ranged GET (86 ms for 100 kB of an 80 MB object here, against 14 ms
    for a small one), which would measure moto. No conditional writes: the tests use moto."""

    KEY = SECRET = "S3RVER"

    def __init__(self, folder: Path, bucket: str, binary: str) -> None:
        import socket
        import subprocess

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.proc = subprocess.Popen(
            [
                binary,
                "-d",
                str(folder),
                "-a",
                "127.0.0.1",
                "-p",
                str(port),
                "-s",
                "--configure-bucket",
                bucket,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self.endpoint = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # a server starting: poll its port
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.05)
        else:
            self.stop()
            raise RuntimeError("s3rver did not start")

    def options(self, endpoint: str | None = None) -> dict[str, Any]:
        return {
            "endpoint_url": endpoint or self.endpoint,
            "key": self.KEY,
            "secret": self.SECRET,
            "client_kwargs": {"region_name": REGION},
        }

    def client(self) -> Any:
        import boto3

        return boto3.client(
            "s3",
            endpoint_url=self.endpoint,
            aws_access_key_id=self.KEY,
            aws_secret_access_key=self.SECRET,
            region_name=REGION,
        )

    def upload(self, folder: Path, bucket: str, prefix: str) -> str:
        return S3Server.upload(self, folder, bucket, prefix)  # type: ignore[arg-type]

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


class _RangeHandler(SimpleHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
        pass

    def send_head(self) -> Any:
        rng = self.headers.get("Range")
        path = Path(self.translate_path(self.path))
        if not rng or not path.is_file():
            return super().send_head()
        m = re.fullmatch(r"bytes=(\d+)-(\d*)", rng.strip())
        size = path.stat().st_size
        if not m:
            self.send_error(416)
            return None
        a = int(m.group(1))
        b = min(int(m.group(2)) if m.group(2) else size - 1, size - 1)
        if a > b:
            self.send_error(416)
            return None
        f = open(path, "rb")  # noqa: SIM115 (closed by copyfile's caller)
        f.seek(a)
        self.send_response(206)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Range", f"bytes {a}-{b}/{size}")
        self.send_header("Content-Length", str(b - a + 1))
        self.send_header("Accept-Ranges", "bytes")
        st = path.stat()
        self.send_header("ETag", f'"{st.st_size}-{st.st_mtime_ns}"')
        self.send_header("Last-Modified", self.date_time_string(int(st.st_mtime)))
        self.end_headers()
        return _Limited(f, b - a + 1)

    def send_response(self, code: int, message: str | None = None) -> None:
        super().send_response(code, message)
        path = Path(self.translate_path(self.path))
        if code == 200 and path.is_file():  # a version tag, as object stores send
            st = path.stat()
            self.send_header("ETag", f'"{st.st_size}-{st.st_mtime_ns}"')


class _Limited:
    def __init__(self, f: Any, n: int) -> None:
        self.f, self.n = f, n

    def read(self, size: int = -1) -> bytes:
        if self.n <= 0:
            return b""
        data = self.f.read(self.n if size < 0 else min(size, self.n))
        self.n -= len(data)
        return data

    def close(self) -> None:
        self.f.close()


class RangeServer:
    """``folder`` over plain HTTP with range requests, on 127.0.0.1."""

    def __init__(self, folder: Path) -> None:
        folder = Path(folder)

        class Handler(_RangeHandler):
            def __init__(self, *a: Any, **kw: Any) -> None:
                super().__init__(*a, directory=str(folder), **kw)

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._httpd.server_address[1]}"
        threading.Thread(target=self._httpd.serve_forever, daemon=True).start()

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()


class Proxy:
    """Forwards every request to ``upstream`` (``http://127.0.0.1:PORT``) after ``latency_s``,
    counting ``requests`` and ``bytes_out`` (response bodies), by method in ``by_method``."""

    def __init__(self, upstream: str, latency_s: float = 0.0) -> None:
        self.upstream = upstream.removeprefix("http://")
        self.latency_s = latency_s
        self.requests = 0
        self.bytes_out = 0
        self.by_method: dict[str, int] = {}
        self.deny_key: str | None = None
        self.truncate: dict[str, int] = {}
        self.fail_put: dict[str, int] = {}  # a PUT whose path holds the key gets that status
        self.lock = threading.Lock()
        proxy = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
                pass

            def _forward(self) -> None:
                if proxy.latency_s:
                    time.sleep(proxy.latency_s)  # the latency under test, not a wait for state
                n = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(n) if n else None
                with proxy.lock:
                    proxy.requests += 1
                    proxy.by_method[self.command] = proxy.by_method.get(self.command, 0) + 1
                auth = self.headers.get("Authorization", "")
                if proxy.deny_key and f"Credential={proxy.deny_key}/" in auth:
                    msg = (
                        b"<Error><Code>AccessDenied</Code><Message>Access Denied</Message></Error>"
                    )
                    self.send_response(403)
                    self.send_header("Content-Type", "application/xml")
                    self.send_header("Content-Length", str(len(msg)))
                    self.end_headers()
                    self.wfile.write(msg)
                    return
                failing = [v for k, v in proxy.fail_put.items() if k in self.path]
                if failing and self.command == "PUT":
                    msg = b"<Error><Code>InternalError</Code><Message>planted</Message></Error>"
                    self.send_response(failing[0])
                    self.send_header("Content-Length", str(len(msg)))
                    self.end_headers()
                    self.wfile.write(msg)
                    return
                headers = {k: v for k, v in self.headers.items() if k.lower() != "connection"}
                conn = getattr(self, "_upstream", None)  # one kept-alive connection a client's
                for attempt in (0, 1):
                    if conn is None:
                        conn = self._upstream = http.client.HTTPConnection(
                            proxy.upstream, timeout=30
                        )
                    try:
                        conn.request(self.command, self.path, body=body, headers=headers)
                        resp = conn.getresponse()
                        data = resp.read()
                        break
                    except (OSError, http.client.HTTPException):
                        conn.close()
                        conn = self._upstream = None
                        if attempt:
                            raise
                cut = next((v for k, v in proxy.truncate.items() if k in self.path), None)
                if cut is not None and self.command == "GET" and resp.status in (200, 206):
                    data = data[:cut]
                self.send_response(resp.status)
                for k, v in resp.getheaders():
                    if k.lower() not in ("content-length", "connection", "transfer-encoding"):
                        self.send_header(k, v)
                length = resp.getheader("Content-Length") if self.command == "HEAD" else None
                self.send_header("Content-Length", length or str(len(data)))
                self.end_headers()
                if self.command != "HEAD":
                    self.wfile.write(data)
                    with proxy.lock:
                        proxy.bytes_out += len(data)

            do_GET = do_PUT = do_POST = do_DELETE = do_HEAD = _forward

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self.endpoint = f"http://127.0.0.1:{self._httpd.server_address[1]}"
        threading.Thread(target=self._httpd.serve_forever, daemon=True).start()

    def reset(self) -> None:
        with self.lock:
            self.requests = self.bytes_out = 0
            self.by_method = {}

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()

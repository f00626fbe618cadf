"""A real Ray cluster on this machine for the tests: a head and worker nodes (one CPU each),
each started by ``ray start --block`` inside a network namespace made for the cluster, so every
Ray process (and the driver, run with ``nsenter``) sees only 127.0.0.1 and no other host.
Processes are stopped by their own ids, never by a broad ``ray stop``.

    with RayCluster(workers=1) as c:
        out = c.python("import ray; ...", "arg")   # a driver inside the namespace
        c.stop_node(1)                              # the first worker node, mid-run
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PORT = 6379
NS_HOLDER = "ip link set lo up && exec sleep 86400"


def can_run() -> str | None:
    """Why a cluster cannot run here (``None``: it can)."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:  # not imported here: drivers run in the cluster
        return 'Ray is not installed (pip install -e ".[ray]")'
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not on PATH (a network namespace is needed)"
    probe = subprocess.run(
        ["unshare", "--net", "--fork", "sh", "-c", "ip link set lo up"],
        capture_output=True,
        text=True,
    )
    if probe.returncode != 0:
        return f"cannot make a network namespace: {probe.stderr.strip()}"
    return None


class RayCluster:
    """A head and ``workers`` worker nodes, each with ``cpus`` CPUs (see the module text);
    ``pin``: node k and every process it starts run on core k only (``taskset``), so that a
    one-CPU node is one core, as on a cluster of small machines."""

    def __init__(self, workers: int = 1, cpus: int = 1, pin: bool = False) -> None:
        self.workers, self.cpus, self.pin = workers, cpus, pin
        self.tmp = Path(tempfile.mkdtemp(prefix="zr", dir="/tmp"))  # short: Ray's socket paths
        self.holder: subprocess.Popen | None = None
        self.nodes: list[subprocess.Popen] = []
        self.stopped: set[int] = set()  # nodes stopped on purpose
        self.address = f"127.0.0.1:{PORT}"

    def __enter__(self) -> RayCluster:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "RAY_USAGE_STATS_ENABLED": "0",
            "RAY_ADDRESS": self.address,
            "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), *sys.path]),
        }

    def _in_ns(self) -> list[str]:
        assert self.holder is not None
        return ["nsenter", "-t", str(self._holder_pid()), "-n"]

    def _holder_pid(self) -> int:
        """The namespace's ``sleep`` (``unshare --fork`` runs it as its child)."""
        assert self.holder is not None
        kids = Path(f"/proc/{self.holder.pid}/task/{self.holder.pid}/children")
        pids = kids.read_text().split() if kids.exists() else []
        return int(pids[0]) if pids else self.holder.pid

    def start(self) -> None:
        self.holder = subprocess.Popen(
            ["unshare", "--net", "--fork", "sh", "-c", NS_HOLDER],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for _ in range(200):
            if Path(f"/proc/{self.holder.pid}/task/{self.holder.pid}/children").read_text().split():
                break
            time.sleep(0.01)
        self._start_node(head=True)
        for _ in range(self.workers):
            self._start_node(head=False)

    def _start_node(self, head: bool) -> None:
        base = ["ray", "start", "--block", f"--num-cpus={self.cpus}", "--node-ip-address=127.0.0.1"]
        if self.pin:
            base = ["taskset", "-c", str(len(self.nodes) % (os.cpu_count() or 1)), *base]
        if head:
            base += [
                "--head",
                f"--port={PORT}",
                "--include-dashboard=false",
                "--disable-usage-stats",
                f"--temp-dir={self.tmp}",
            ]
        else:
            base += [f"--address={self.address}"]
        log = open(self.tmp / f"node{len(self.nodes)}.log", "w")  # noqa: SIM115 (kept open)
        self.nodes.append(
            subprocess.Popen(
                self._in_ns() + base,
                env=self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group: stopped with all it started
            )
        )
        self._wait_for_nodes(self.alive())

    def _wait_for_nodes(self, n: int, timeout_s: float = 120) -> None:
        code = (
            "import ray, sys; ray.init(log_to_driver=False); "
            "print(sum(x['Alive'] for x in ray.nodes()))"
        )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            run = subprocess.run(
                self._in_ns() + [sys.executable, "-c", code],
                env=self.env,
                capture_output=True,
                text=True,
                timeout=timeout_s,
            )
            if run.returncode == 0 and run.stdout.strip() == str(n):
                return
            for k, p in enumerate(self.nodes):
                if k not in self.stopped and p.poll() is not None:
                    raise RuntimeError(f"a Ray node exited: {self._logs()}")
            time.sleep(0.5)
        raise RuntimeError(f"the cluster did not reach {n} nodes: {self._logs()}")

    def _logs(self) -> str:
        return " | ".join(p.read_text()[-800:] for p in sorted(self.tmp.glob("node*.log")))

    def run(self, args: list[str], timeout_s: float = 300) -> subprocess.CompletedProcess:
        """A command inside the cluster's namespace (a driver: ``RAY_ADDRESS`` is set)."""
        return subprocess.run(
            self._in_ns() + args, env=self.env, capture_output=True, text=True, timeout=timeout_s
        )

    def python(self, code: str, *args: str, timeout_s: float = 300) -> subprocess.CompletedProcess:
        return self.run([sys.executable, "-c", code, *args], timeout_s)

    def popen(self, args: list[str]) -> subprocess.Popen:
        return subprocess.Popen(
            self._in_ns() + args,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def add_worker(self) -> None:
        """One more worker node (after ``stop_node``, to bring the cluster back)."""
        self._start_node(head=False)

    def alive(self) -> int:
        return sum(p.poll() is None for p in self.nodes)

    def stop_node(self, k: int) -> None:
        """Stop node ``k`` (0: the head) and every process it started (its process group), at
        once, as a machine going down would."""
        p = self.nodes[k]
        self.stopped.add(k)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()

    def close(self) -> None:
        for k in reversed(range(len(self.nodes))):
            self.stop_node(k)
        if self.holder is not None:
            if self.holder.poll() is None:
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(self._holder_pid(), signal.SIGKILL)  # the namespace's sleep
                self.holder.kill()
            self.holder.wait()
        shutil.rmtree(self.tmp, ignore_errors=True)

"""A real Ray cluster on this machine for the tests: a head and worker nodes (one CPU each),
each started by ``ray start --block`` inside a network namespace made for the cluster, so every
Ray process (and the driver, run with ``nsenter``) sees only 127.0.0.1 and no other host.
Processes are stopped by their own ids, never by a broad ``ray stop``.

The cluster depends on nothing Ray left on this machine before: its nodes and drivers run with
a ``HOME`` of its own (so a ``~/.ray/auth_token`` an earlier ``ray.init`` wrote is never read:
with one, ``ray start --head`` would turn token authentication on and every driver without the
token would be refused), with ``RAY_AUTH_MODE=token`` and the cluster's own token
(``RAY_AUTH_TOKEN_PATH``), and with ``ray_bootstrap_config.yaml`` there and
``RAY_USAGE_STATS_REPORT_URL`` empty, so that no node even tries the cloud metadata address or
Ray's usage server (see ``zjhvo.cluster``).

    with RayCluster(workers=1) as c:
        out = c.python("import ray; ...", "arg")   # a driver inside the namespace
        c.stop_node(1)                              # the first worker node, mid-run
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import site
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PORT = 6379
NS_HOLDER = "ip link set lo up && exec sleep 86400"
STARTED = "Ray runtime started."  # what ``ray start`` prints once its node is up
PROBE = r"""
import socket, sys, time
port, n, deadline = int(sys.argv[1]), int(sys.argv[2]), time.monotonic() + float(sys.argv[3])
import ray

while True:  # the head's port first (ray.init would wait for it a second at a time)
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        break
    except OSError:
        if time.monotonic() > deadline:
            sys.exit(f"nothing listens on port {port}")
        time.sleep(0.05)
ray.init(log_to_driver=False)
while (alive := sum(x["Alive"] for x in ray.nodes())) != n:
    if time.monotonic() > deadline:
        sys.exit(f"{alive} live nodes, not {n}")
    time.sleep(0.05)
"""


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

    def __init__(
        self,
        workers: int = 1,
        cpus: int = 1,
        pin: bool = False,
        environ: dict[str, str] | None = None,
    ) -> None:
        self.workers, self.cpus, self.pin = workers, cpus, pin
        self.environ = dict(os.environ if environ is None else environ)  # what it starts from
        self.tmp = Path(tempfile.mkdtemp(prefix="zr", dir="/tmp"))  # short: Ray's socket paths
        self.home = self.tmp / "home"
        self.token = self.home / "auth_token"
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
        """Of every node and driver (see the module text)."""
        return {
            **{k: v for k, v in self.environ.items() if k != "RAY_AUTH_TOKEN"},
            "HOME": str(self.home),
            "PYTHONUSERBASE": self.environ.get("PYTHONUSERBASE") or site.getuserbase(),
            "RAY_AUTH_MODE": "token",
            "RAY_AUTH_TOKEN_PATH": str(self.token),
            "RAY_USAGE_STATS_ENABLED": "0",
            "RAY_USAGE_STATS_REPORT_URL": "",  # else ray start sends "disabled" to Ray's server
            "RAY_ADDRESS": self.address,
            # a node stopped is seen as dead after 3 failed health checks 1 s apart (Ray's
            # default: 5 checks 3 s apart), so the cluster is whole again sooner after
            # ``stop_node``; a check waits for its answer as long as by default (10 s)
            "RAY_health_check_period_ms": "1000",
            "RAY_health_check_failure_threshold": "3",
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
        self.home.mkdir(mode=0o700)
        (self.home / "ray_bootstrap_config.yaml").write_text("{}\n")
        fd = os.open(self.token, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_hex(32))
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
        if self.workers:
            self._wait_started(0)  # the workers join the head's GCS
            for _ in range(self.workers):
                self._start_node(head=False)
        self._wait_for_nodes(self.alive())

    def _start_node(self, head: bool) -> None:
        """Start node (``ray start``) and return at once (``_wait_for_nodes`` waits)."""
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

    def _check_nodes(self) -> None:
        for k, p in enumerate(self.nodes):
            if k not in self.stopped and p.poll() is not None:
                raise RuntimeError(f"a Ray node exited: {self._logs()}")

    def _wait_started(self, k: int, timeout_s: float = 120) -> None:
        """Until node ``k`` says it is up (``ray start`` prints that last; its log, polled)."""
        deadline = time.monotonic() + timeout_s
        while STARTED not in (self.tmp / f"node{k}.log").read_text(errors="replace"):
            self._check_nodes()
            if time.monotonic() > deadline:
                raise RuntimeError(f"Ray node {k} did not start: {self._logs()}")
            time.sleep(0.05)

    def _wait_for_nodes(self, n: int, timeout_s: float = 120) -> None:
        """Until the cluster counts ``n`` live nodes, as a driver sees them: one driver that
        polls, started at once (its ``import ray`` overlaps the nodes' start)."""
        probe = subprocess.Popen(
            self._in_ns() + [sys.executable, "-c", PROBE, str(PORT), str(n), str(timeout_s)],
            env=self.env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + timeout_s + 60  # it gives up itself after timeout_s
        try:
            while probe.poll() is None and time.monotonic() < deadline:
                self._check_nodes()
                time.sleep(0.05)
        finally:
            if probe.poll() is None:
                probe.kill()
            err = probe.communicate()[1]
        if probe.returncode != 0:
            lines = err.strip().splitlines()
            said = [x[:400] for x in lines if "AuthenticationError" in x][-1:] or lines[-1:]
            raise RuntimeError(
                f"the cluster did not reach {n} nodes (the driver: {said}): {self._logs()}"
            )

    def _logs(self) -> str:
        return " | ".join(p.read_text()[-800:] for p in sorted(self.tmp.glob("node*.log")))

    def run(
        self, args: list[str], timeout_s: float = 300, env: dict[str, str | None] | None = None
    ) -> subprocess.CompletedProcess:
        """A command inside the cluster's namespace (a driver: ``RAY_ADDRESS`` is set), with
        ``env`` changing its environment (``None``: unset)."""
        run_env = self.env
        for k, v in (env or {}).items():
            if v is None:
                run_env.pop(k, None)
            else:
                run_env[k] = v
        return subprocess.run(
            self._in_ns() + args, env=run_env, capture_output=True, text=True, timeout=timeout_s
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
        self._wait_for_nodes(self.alive())

    def ensure_workers(self, n: int, wait: bool = True) -> None:
        """At least ``n`` live worker nodes (started now where fewer are); ``wait=False``:
        return as they start (``wait_for_nodes`` waits)."""
        for _ in range(n - (self.alive() - 1)):
            self._start_node(head=False)
        if wait:
            self.wait_for_nodes()

    def wait_for_nodes(self) -> None:
        """Until every node started and not stopped is up and in the cluster."""
        self._wait_for_nodes(self.alive())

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

"""``convert --ray``: one Ray task per planned source, on any node of a cluster.

Every task runs ``convert_job`` as a ``--jobs`` process would, writing into a root on storage
that every node sees (a shared POSIX folder): its draft is renamed into place under the root
lock, and the driver refreshes the manifest as each task ends. So a task killed midway (its node
stopped) leaves only a draft, which the next run removes, and the same command run again
converts what is missing and skips what is done. The result is the same, byte for byte, as on
one machine.

Ray is imported here and in ``zjhvo.ray`` only (the ``ray`` extra: ``pip install "zjhvo[ray]"``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ..errors import ProfileError, SourceError
from .options import ConvertOptions

log = logging.getLogger(__name__)

#: times Ray runs a task again after its worker or node died (a ``ZjhvoError`` is never retried:
#: it is the source's, and comes back as a failed summary)
RETRIES = 2


def import_ray() -> Any:
    """The ``ray`` module, or a ``ProfileError`` saying how to install it."""
    try:
        import ray
    except ImportError as err:
        raise ProfileError(
            "--ray needs Ray, which is not installed",
            hint='pip install "zjhvo[ray]" on every node of the cluster',
        ) from err
    return ray


def connect(address: str) -> bool:
    """Join the cluster at ``address`` (``auto``: the one ``RAY_ADDRESS`` or ``ray start`` names;
    ``local``: a new one on this machine); ``True`` when this call connected (and so
    disconnects at the end), ``False`` when the program had joined one already."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    try:
        ray.init(
            address=None if address == "local" else address,
            log_to_driver=False,
            configure_logging=False,
        )
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise ProfileError(
            f"cannot join the Ray cluster at {address!r}: {err}",
            hint="start it first (ray start --head on one node, ray start --address HEAD:6379 "
            "on the others), then pass --ray HEAD:6379, or --ray auto on a node of it",
        ) from err
    return True


def _on_node(job: Any, root: str, opt: ConvertOptions) -> tuple[Any, str]:
    """The task: one job converted on whichever node runs it; its summary and that node."""
    import ray

    from .convert import _run_job

    ctx = ray.get_runtime_context()
    node = _node_name(ctx.get_node_id())
    return _run_job((job, root, opt)), node


def _node_name(node_id: str) -> str:
    """``<address> (<id, 8 hex digits>)`` of a node of the cluster the program has joined."""
    import ray

    for n in ray.nodes():
        if n.get("NodeID") == node_id:
            return f"{n.get('NodeManagerAddress', '?')} ({node_id[:8]})"
    return node_id[:8]


def _task_node(ref: Any) -> str | None:
    """Where a task that died last ran, when Ray's state API still knows it."""
    try:
        from ray.util.state import get_task

        got = get_task(ref.task_id().hex())
        tasks = got if isinstance(got, list) else [got]
        ids = [getattr(t, "node_id", None) for t in tasks if t is not None]
        return _node_name(ids[-1]) if ids and ids[-1] else None
    except Exception:  # the state API is optional help for the message, never a failure
        log.debug("no node for task %s", ref, exc_info=True)
        return None


def run_on_ray(
    jobs: list[Any],
    root: Path,
    opt: ConvertOptions,
    done: Callable[[Any], None],
) -> None:
    """Each job as a Ray task on the cluster ``opt.ray`` names; ``done`` is called on the driver
    as each ends (a failure names its node)."""
    from .convert import SequenceSummary

    address = opt.ray or "auto"
    joined = connect(address)
    ray = import_ray()
    try:
        task = ray.remote(num_cpus=1, max_retries=RETRIES)(_on_node)
        sub = replace(opt, jobs=1, progress=False, ray=None)
        refs = {task.remote(j, str(root), sub): j for j in jobs}
        pending = list(refs)
        bar = tqdm(total=len(refs), desc="tasks", unit="task", disable=not opt.progress)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                ref = ready[0]
                j = refs[ref]
                try:
                    s, node = ray.get(ref)
                    if s.exception is not None:
                        s = replace(s, error=f"on node {node}: {s.error}")
                except ray.exceptions.RayError as err:
                    where = _task_node(ref)
                    died = SourceError(
                        f"the Ray task converting it failed"
                        f"{f' on node {where}' if where else ''} ({type(err).__name__}: "
                        f"{str(err).strip().splitlines()[0] if str(err).strip() else err!r})",
                        path=j.path,
                        hint="run the same command again: it converts what is missing",
                    )
                    s = SequenceSummary(j.name, j.path, "failed", error=str(died), exception=died)
                bar.update()
                done(s)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            bar.close()
    finally:
        if joined:
            ray.shutdown()

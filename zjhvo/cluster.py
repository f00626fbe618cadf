"""Joining a Ray cluster and running tasks on it, for ``convert --ray`` and
``render-flow --ray``: the only module of zjhvo that imports Ray (the ``ray`` extra:
``pip install "zjhvo[ray]"``).

``session(address)`` joins the cluster at ``address`` (``auto``: the one ``RAY_ADDRESS`` or
``ray start`` names; ``local``: a new one on this machine) and leaves it at the end if it
joined; ``each(fn, args, ...)`` runs ``fn(*a)`` for every ``a`` as one task and yields
``(a, result, node)`` or ``(a, error, node)`` as each ends.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from .errors import ProfileError

log = logging.getLogger(__name__)

#: times Ray runs a task again after its worker or node died (an exception the task raises
#: itself is never retried)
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


@contextlib.contextmanager
def session(address: str) -> Iterator[Any]:
    """The ``ray`` module, joined to the cluster at ``address`` for the ``with`` block (left at
    its end when this call joined it; a program that joined one already keeps it)."""
    ray = import_ray()
    joined = False
    if not ray.is_initialized():
        try:
            ray.init(
                address=None if address == "local" else address,
                log_to_driver=False,
                configure_logging=False,
            )
        except (ConnectionError, RuntimeError, ValueError) as err:
            raise ProfileError(
                f"cannot join the Ray cluster at {address!r}: {err}",
                hint="start it first (ray start --head on one node, ray start --address "
                "HEAD:6379 on the others), then pass --ray HEAD:6379, or --ray auto on a node "
                "of it",
            ) from err
        joined = True
    try:
        yield ray
    finally:
        if joined:
            ray.shutdown()


def node_name(node_id: str) -> str:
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
        return node_name(ids[-1]) if ids and ids[-1] else None
    except Exception:  # the state API is optional help for a message, never a failure
        log.debug("no node for task %s", ref, exc_info=True)
        return None


def _on_node(fn: Callable[..., Any], args: tuple) -> tuple[Any, str]:
    """The task: ``fn(*args)`` on whichever node runs it, with that node's name."""
    import ray

    return fn(*args), node_name(ray.get_runtime_context().get_node_id())


def each(
    ray: Any, fn: Callable[..., Any], args: Sequence[tuple], num_cpus: float = 1
) -> Iterator[tuple[int, Any, str | None, BaseException | None]]:
    """``fn(*args[k])`` for every ``k``, one task each; yields ``(k, result, node, None)`` or,
    for a task that failed (its exception, or its worker or node died past the retries),
    ``(k, None, node or None, error)``, in the order they end. Leaving the loop early cancels
    the tasks still running."""
    task = ray.remote(num_cpus=num_cpus, max_retries=RETRIES)(_on_node)
    refs = {task.remote(fn, a): k for k, a in enumerate(args)}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            ref = ready[0]
            try:
                result, node = ray.get(ref)
            except ray.exceptions.RayTaskError as err:  # fn raised: its own exception
                yield refs[ref], None, _task_node(ref), getattr(err, "cause", None) or err
                continue
            except ray.exceptions.RayError as err:
                yield refs[ref], None, _task_node(ref), err
                continue
            yield refs[ref], result, node, None
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)

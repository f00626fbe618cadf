"""Joining a Ray cluster and running tasks on it, for ``convert --ray`` and
``render-flow --ray``: the only module of zjhvo that imports Ray (the ``ray`` extra:
``pip install "zjhvo[ray]"``).

``session(address)`` joins the cluster at ``address`` (``auto``: the one ``RAY_ADDRESS`` or
``ray start`` names; ``local``: a new one on this machine) and leaves it at the end if it
joined; ``each(fn, args, ...)`` runs ``fn(*a)`` for every ``a`` as one task and yields
``(a, result, node)`` or ``(a, error, node)`` as each ends.

A ``local`` cluster contacts nothing but this machine. Its node address is 127.0.0.1, as Ray
makes it on Windows and macOS (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``; on Linux Ray would
take the address this machine reaches 8.8.8.8 from, and listen there), and its processes
(GCS, raylet, dashboard, workers) run with a ``HOME`` of their own, a temporary folder removed
at the end, that holds

- ``ray_bootstrap_config.yaml`` (``{}``): without one, Ray 2.60's dashboard asks the cloud
  metadata services which cloud it runs in (HTTP to 169.254.169.254:80, Azure's and AWS's, and
  a DNS lookup of ``metadata.google.internal``), usage statistics on or off
  (``ray._common.usage.usage_lib.get_cluster_config_to_report``); no variable turns that off;
- the cluster's own token (``RAY_AUTH_MODE=token``, ``RAY_AUTH_TOKEN_PATH``), so that a
  ``~/.ray/auth_token`` an earlier Ray left is neither needed nor read nor written.

Settings of the user's own are kept: ``RAY_AUTH_MODE``, ``RAY_AUTH_TOKEN``,
``RAY_AUTH_TOKEN_PATH``, ``RAY_USAGE_STATS_ENABLED``, ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``
and ``PYTHONUSERBASE`` (set to the user's own, so that ``pip install --user`` packages still
import in the workers).
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import secrets
import shutil
import site
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from .errors import ProfileError

log = logging.getLogger(__name__)

#: times Ray runs a task again after its worker or node died (an exception the task raises
#: itself is never retried)
RETRIES = 2

#: where a Ray driver or node reads its token from, the first that is set (then
#: ``~/.ray/auth_token``), when ``RAY_AUTH_MODE`` is ``token``
TOKEN_VARS = ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")

#: ``0``: Ray's nodes take 127.0.0.1 for their address (a cluster of one machine)
LOOPBACK_VAR = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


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


def _token_file(env: Mapping[str, str]) -> Path | None:
    """The file a Ray process with environment ``env`` reads its token from when
    ``RAY_AUTH_MODE`` is ``token`` (``None``: the ``RAY_AUTH_TOKEN`` variable holds it)."""
    if env.get("RAY_AUTH_TOKEN"):
        return None
    if env.get("RAY_AUTH_TOKEN_PATH"):
        return Path(env["RAY_AUTH_TOKEN_PATH"])
    return Path(env.get("HOME") or Path.home()) / ".ray" / "auth_token"


def _token_source(env: Mapping[str, str]) -> str:
    """Where that token comes from, in words."""
    path = _token_file(env)
    if path is None:
        return "the RAY_AUTH_TOKEN variable"
    return f"{path} (RAY_AUTH_TOKEN_PATH)" if env.get("RAY_AUTH_TOKEN_PATH") else str(path)


def _token_problem(env: Mapping[str, str]) -> str | None:
    """Why that token cannot be read (``None``: it can)."""
    path = _token_file(env)
    if path is None:
        return None
    try:
        if not path.read_text().strip():
            return f"the token file {path} is empty"
    except FileNotFoundError:
        return f"there is no token file {path}"
    except OSError as err:
        return f"the token file {path} cannot be read ({err.strerror or err})"
    except UnicodeDecodeError:
        return f"the token file {path} is not text"
    return None


def _token_refused(err: BaseException) -> bool:
    """Whether the cluster refused ``err``'s driver for its token: Ray's
    ``AuthenticationError`` in the chain of ``err``, or named in its text (``ray.init`` raises
    a ``ConnectionError`` from a ``RuntimeError`` that quotes the traceback)."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if type(e).__name__ == "AuthenticationError" or any(
            w in str(e) for w in ("AuthenticationError", "InvalidAuthToken")
        ):
            return True
        e = e.__cause__ or e.__context__
    return False


def _reset_ray_auth() -> None:
    """Make this process's Ray read its auth mode and token anew at the next ``ray.init``
    (Ray keeps both for the life of the process: a second ``local`` cluster, or one after
    another cluster, would meet the first one's)."""
    try:
        raylet: Any = importlib.import_module("ray._raylet")
        raylet.Config.initialize("")  # as Ray's own tests reset it, config first
        raylet.AuthenticationTokenLoader.instance().reset_cache()
    except Exception:  # a Ray without these: nothing is cached to reset
        log.debug("could not reset Ray's auth state", exc_info=True)


@contextlib.contextmanager
def _environment(values: dict[str, str | None]) -> Iterator[None]:
    """This process's environment with ``values`` (``None``: unset) for the ``with`` block,
    as it was after it."""
    before = {k: os.environ.get(k) for k in values}
    try:
        _set_environment(values)
        yield
    finally:
        _set_environment(before)


def _set_environment(values: dict[str, str | None]) -> None:
    """Set each of ``values`` in this process's environment (``None``: unset it)."""
    for k, v in values.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _local_environment(home: Path) -> dict[str, str]:
    """The variables a ``local`` cluster starts with (see the module text), its ``HOME`` the
    folder ``home`` (filled here: the bootstrap file, the token when this one is used)."""
    (home / "ray_bootstrap_config.yaml").write_text("{}\n")
    env = {
        "HOME": str(home),
        "PYTHONUSERBASE": os.environ.get("PYTHONUSERBASE") or site.getuserbase(),
        "RAY_USAGE_STATS_ENABLED": os.environ.get("RAY_USAGE_STATS_ENABLED", "0"),
        "RAY_AUTH_MODE": os.environ.get("RAY_AUTH_MODE", "token"),
        LOOPBACK_VAR: os.environ.get(LOOPBACK_VAR, "0"),
    }
    if env["RAY_AUTH_MODE"].lower() == "token" and not any(os.environ.get(v) for v in TOKEN_VARS):
        token = home / ".ray" / "auth_token"
        token.parent.mkdir(mode=0o700)
        fd = os.open(token, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_hex(32))
        env["RAY_AUTH_TOKEN_PATH"] = str(token)
    return env


@contextlib.contextmanager
def _loopback_node(on: bool) -> Iterator[None]:
    """``on``: this driver's Ray takes 127.0.0.1 for its node's address for the ``with`` block,
    as the processes started with ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` do (this one read
    the variable when it imported Ray)."""
    try:
        import ray._private.ray_constants as constants
    except ImportError:  # another Ray: its own default
        on = False
    if not on or not hasattr(constants, "ENABLE_RAY_CLUSTER"):
        yield
        return
    before = constants.ENABLE_RAY_CLUSTER
    constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        constants.ENABLE_RAY_CLUSTER = before


def _init_error(address: str, err: BaseException) -> ProfileError:
    """``err``, from ``ray.init`` for ``address``, as the ``ProfileError`` a user can act on
    (for a token: which one was read, from where, or why it could not be)."""
    mode = os.environ.get("RAY_AUTH_MODE", "disabled").lower()
    unreadable = _token_problem(os.environ) if mode == "token" else None
    if unreadable or _token_refused(err):
        if unreadable:
            problem = unreadable
        elif mode == "token":
            problem = f"it refused the token read from {_token_source(os.environ)}"
        else:
            problem = (
                f"it wants a token, and this driver sent none (RAY_AUTH_MODE is {mode!r}: a "
                "cluster started with RAY_AUTH_MODE=token, or by ray start where "
                "~/.ray/auth_token exists, needs RAY_AUTH_MODE=token in its drivers too)"
            )
        return ProfileError(
            f"cannot join the Ray cluster at {address!r}: {problem}",
            hint="set RAY_AUTH_MODE=token and the cluster's token (ray get-auth-token on its "
            "head node) in ~/.ray/auth_token, or in a file RAY_AUTH_TOKEN_PATH names, or in "
            "RAY_AUTH_TOKEN; or start every node with RAY_AUTH_MODE=disabled",
        )
    return ProfileError(
        f"cannot join the Ray cluster at {address!r}: {err}",
        hint="start it first (ray start --head on one node, ray start --address "
        "HEAD:6379 on the others), then pass --ray HEAD:6379, or --ray auto on a node "
        "of it",
    )


@contextlib.contextmanager
def session(address: str) -> Iterator[Any]:
    """The ``ray`` module, joined to the cluster at ``address`` for the ``with`` block (left at
    its end when this call joined it; a program that joined one already keeps it). A
    ``local`` cluster is started as the module text says."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    with contextlib.ExitStack() as stack:
        env: dict[str, str | None] = {}
        loopback = address == "local" and LOOPBACK_VAR not in os.environ
        if address == "local":
            home = Path(tempfile.mkdtemp(prefix="zjhvo-ray-"))
            stack.callback(shutil.rmtree, home, ignore_errors=True)
            env = {**_local_environment(home)}
        try:
            # the environment the cluster's processes start with; the driver's is as it was
            # once they have started
            with _environment(env), _loopback_node(loopback):
                _reset_ray_auth()
                ray.init(
                    address=None if address == "local" else address,
                    log_to_driver=False,
                    configure_logging=False,
                )
        except Exception as err:
            if isinstance(err, (ConnectionError, RuntimeError, ValueError)) or _token_refused(err):
                with _environment(env):
                    raise _init_error(address, err) from err
            raise
        # at the end, in this order: the cluster stops (its workers run in the folder), this
        # process's Ray forgets a local cluster's token (a later ray.init would meet it), the
        # folder goes
        if address == "local":
            stack.callback(_reset_ray_auth)
        stack.callback(ray.shutdown)
        yield ray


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

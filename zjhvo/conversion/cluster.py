"""``convert --ray``: one Ray task per planned source, on any node of a cluster
(``zjhvo.cluster``).

Every task runs ``convert_job`` as a ``--jobs`` process would, writing into a root on storage
that every node sees (a shared POSIX folder): its draft is renamed into place under the root
lock, and the driver refreshes the manifest as each task ends. So a task killed midway (its node
stopped) leaves only a draft, which the next run removes, and the same command run again
converts what is missing and skips what is done. The result is the same, byte for byte, as on
one machine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ..cluster import each, session
from ..errors import SourceError
from .options import ConvertOptions


def _convert_one(job: Any, root: str, opt: ConvertOptions) -> Any:
    from .convert import _run_job

    return _run_job((job, root, opt))


def run_on_ray(
    jobs: list[Any],
    root: Path,
    opt: ConvertOptions,
    done: Callable[[Any], None],
) -> None:
    """Each job as a Ray task on the cluster ``opt.ray`` names; ``done`` is called on the driver
    as each ends (a failure names its node)."""
    from .convert import SequenceSummary

    sub = replace(opt, jobs=1, progress=False, ray=None)
    with session(opt.ray or "auto") as ray:
        bar = tqdm(total=len(jobs), desc="tasks", unit="task", disable=not opt.progress)
        try:
            for k, s, node, err in each(ray, _convert_one, [(j, str(root), sub) for j in jobs]):
                j = jobs[k]
                if err is not None:
                    died = SourceError(
                        f"the Ray task converting it failed"
                        f"{f' on node {node}' if node else ''} ({type(err).__name__}: "
                        f"{_first_line(err)})",
                        path=j.path,
                        hint="run the same command again: it converts what is missing",
                    )
                    s = SequenceSummary(j.name, j.path, "failed", error=str(died), exception=died)
                elif s.exception is not None:
                    s = replace(s, error=f"on node {node}: {s.error}")
                bar.update()
                done(s)
        finally:
            bar.close()


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else repr(err)

"""``build-pairs`` of a root on object storage (see ``build_pairs_at_url``)."""

from __future__ import annotations

import shutil
from typing import Any

from .. import layout
from ..errors import OutputError
from ..layout.publish import commit
from ..storage.cache import cache_home, digest


def build_pairs_at_url(
    url: str,
    sequences: list[str] | str | None,
    options: Any,
    overwrite: bool,
    progress: bool,
    plots: bool,
) -> list[Any]:
    """``build_pairs`` of a root on object storage: each sequence's documents and tables are
    copied from the cache into a staging folder, its pairs built there as in any root, and
    ``pairs.parquet``, ``pairs_stats.png`` and ``checksums.sha256`` uploaded (the checksums
    last: images.h5's entry is kept as fetched); the manifest is then rewritten (conditionally)
    so that readers see the new pairs in a cache of their own."""
    from ..layout.root import Root, Sequence
    from .build import build_sequence_pairs

    root = Root(url)
    if root.remote is None:  # pragma: no cover (is_url decided)
        raise OutputError("not a URL root", path=url)
    storage = root.remote.storage
    if not getattr(storage, "is_s3", False):
        raise OutputError(
            "writing to a root needs a store with conditional writes (S3)",
            path=url,
            hint="build the pairs in a folder copy of the root, then upload it",
        )
    names = root.select(sequences)
    out = []
    staging = cache_home() / "staging" / f"pairs-{digest(url)[:20]}"
    shutil.rmtree(staging, ignore_errors=True)
    from tqdm import tqdm

    for name in tqdm(names, desc="pairs", unit="seq", disable=not progress or len(names) < 2):
        staged = staging / name
        shutil.copytree(root[name].dir, staged, ignore=shutil.ignore_patterns(".*"))
        summary = build_sequence_pairs(Sequence(staged), options, overwrite, plots)
        if summary.status != "unchanged":
            for f in (layout.PAIRS, layout.PAIRS_STATS, layout.CHECKSUMS):
                if (staged / f).is_file():
                    storage.put(f"{name}/{f}", staged / f)
                elif f == layout.PAIRS_STATS:
                    storage.delete(f"{name}/{f}")  # it would describe other pairs
            commit(storage, [name])
        shutil.rmtree(staged, ignore_errors=True)
        out.append(summary)
    return out

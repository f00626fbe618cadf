"""Pairs: the high/standard-rotation partner lists, their index and the partner draw.

The names load on first use, so reading one sequence's pair index (the viewer) does not import
the builder's progress bars or the sampler."""

from .._lazy import lazy_getattr

_MODULES = {
    "PairOptions": ".options",
    **dict.fromkeys(("PairSummary", "build_pairs", "compute_pairs"), ".build"),
    **dict.fromkeys(("PairIndex", "load_pair_index", "load_pair_indices"), ".index"),
    **dict.fromkeys(("PairSampler", "draw_partners"), ".sampler"),
    **dict.fromkeys(("load_split", "split_sequences"), ".splits"),
}
__getattr__ = lazy_getattr(__name__, _MODULES, globals())

__all__ = [
    "PairIndex",
    "PairOptions",
    "PairSampler",
    "PairSummary",
    "build_pairs",
    "compute_pairs",
    "draw_partners",
    "load_pair_index",
    "load_pair_indices",
    "load_split",
    "split_sequences",
]

"""Pairs: the high/standard-rotation partner lists, their index and the partner draw."""

from .build import PairOptions, PairSummary, build_pairs, compute_pairs
from .index import PairIndex, load_pair_index, load_pair_indices
from .sampler import PairSampler, draw_partners
from .splits import load_split, split_sequences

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

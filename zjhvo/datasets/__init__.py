"""PyTorch datasets over a converted root: single frames, consecutive pairs, rotation-balanced pairs."""

from .augment import PhotometricAugment
from .decode import decode_resized, reduced_factor
from .frames import FrameDataset
from .pairs import PairDataset, collate

__all__ = [
    "FrameDataset",
    "PairDataset",
    "PhotometricAugment",
    "collate",
    "decode_resized",
    "reduced_factor",
]

"""GPU-side batch augmentation with kornia. Photometric only: no pixel moves, so ``K``,
``T_rel`` and the flow stay valid. (Geometric changes are done in the dataset, where they are
applied to images, poses, flow and intrinsics together; see ``PairDataset(reverse_prob=...)``.)
"""

from __future__ import annotations

import torch
from torch import nn


class PhotometricAugment(nn.Module):
    """Colour jitter on ``images`` ``(B, 2, N_cam, 3, H, W)`` (uint8 or float in [0, 1]).

    Each image gets its own draw; returns float in [0, 1] on the input's device.
    """

    def __init__(
        self,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.02,
        p: float = 0.8,
    ) -> None:
        super().__init__()
        from kornia.augmentation import ColorJiggle

        self.jiggle = ColorJiggle(brightness, contrast, saturation, hue, p=p)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images
        shape = x.shape
        out = self.jiggle(x.reshape(-1, *shape[-3:]))
        return out.reshape(shape).clamp_(0, 1)

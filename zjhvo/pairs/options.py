"""``PairOptions``: the pair rules of ``build-pairs``, in a module of their own that imports
nothing heavy (the command line reads their defaults before any command runs;
``zjhvo.pairs.build`` imports it from here)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from ..errors import ProfileError


@dataclass(frozen=True, slots=True)
class PairOptions:
    """Pair rules; defaults are the BEV-ODOM2 paper's."""

    stride: int = 8
    window_s: float = 60.0
    max_dist_m: float = 4.0
    high_deg: tuple[float, float] = (15.0, 45.0)

    def __post_init__(self) -> None:
        lo, hi = self.high_deg
        finite = all(math.isfinite(x) for x in (self.window_s, self.max_dist_m, lo, hi))
        if (
            not finite
            or self.stride < 1
            or self.window_s < 0
            or self.max_dist_m < 0
            or not 0 <= lo <= hi <= 180
        ):
            raise ProfileError(
                f"invalid pair options {self}",
                hint="stride >= 1, window/dist >= 0, 0 <= lo <= hi <= 180",
            )
        object.__setattr__(self, "high_deg", (float(lo), float(hi)))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["high_deg"] = list(self.high_deg)
        return d

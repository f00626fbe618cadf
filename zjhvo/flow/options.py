"""``FlowExportOptions``: what ``render-flow`` exports, in a module of their own that imports
nothing heavy (the command line reads their defaults before any command runs;
``zjhvo.flow.export`` imports it from here)."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ProfileError
from .grid import BevGrid


@dataclass(frozen=True, slots=True)
class FlowExportOptions:
    grid: BevGrid = BevGrid()
    region: str = "full"
    pairs: int | None = None  # None = all
    camera: str | None = None  # footprint mask camera (None: grid mask only)
    seed: int = 0
    batch: int = 256

    def __post_init__(self) -> None:
        if self.pairs is not None and (not isinstance(self.pairs, int) or self.pairs < 1):
            raise ProfileError(
                f"pairs must be a whole number >= 1 or None (all), got {self.pairs!r}",
                hint="e.g. --pairs 100, or --pairs all",
            )
        if self.batch < 1:
            raise ProfileError(f"batch must be >= 1, got {self.batch}")
        self.grid.region(self.region)  # an unknown region is an error now, not after the work

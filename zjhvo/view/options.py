"""What ``zjhvo view`` is asked to show and where it goes (no Rerun import here)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ProfileError
from ..evaluation.options import ALIGNS
from ..flow.grid import REGIONS, BevGrid

SINKS = ("save", "serve", "spawn")


@dataclass(frozen=True, slots=True)
class ViewOptions:
    """Options of ``view``.

    ``save``: write an ``.rrd`` file (headless); ``serve``: the web viewer; neither: the native
    viewer is spawned. ``every``, ``start``, ``stop``: the frames shown (``stop`` exclusive).
    ``pairs``: lines from each anchor to its partners. ``flow``: the ``(i, j)`` frames whose BEV
    flow is shown (default: the first anchor in range and its first high partner, else its first
    standard one), on ``grid`` (its ``convention`` is the user's) cropped to ``region``.
    ``pred``: a predicted trajectory (any format ``zjhvo eval`` reads; ``times`` for KITTI's
    12-column files), aligned as ``eval`` does (``align``). ``cameras``: which cameras (default all).
    """

    save: Path | None = None
    serve: bool = False
    every: int = 1
    start: int = 0
    stop: int | None = None
    pairs: bool = True
    flow: tuple[int, int] | None = None
    grid: BevGrid = field(default_factory=BevGrid)
    region: str = "full"
    arrow_step: int = 8  # one flow arrow every this many cells
    pred: Path | None = None
    times: Path | None = None
    align: str = "se3"
    cameras: tuple[str, ...] | None = None
    batch: int = 64  # frames per column batch sent to Rerun

    def __post_init__(self) -> None:
        if self.save is not None and self.serve:
            raise ProfileError("give --save or --serve, not both")
        if self.save is not None and Path(self.save).suffix != ".rrd":
            raise ProfileError(
                f"--save {self.save}: Rerun recordings end in .rrd", hint="e.g. --save run.rrd"
            )
        if int(self.every) < 1 or int(self.arrow_step) < 1 or int(self.batch) < 1:
            raise ProfileError("every, arrow_step and batch must be >= 1")
        if int(self.start) < 0 or (self.stop is not None and int(self.stop) <= int(self.start)):
            raise ProfileError(
                f"frame range {self.start}..{self.stop} is empty",
                hint="--start must be >= 0 and below --stop",
            )
        if self.region not in REGIONS:
            raise ProfileError(
                f"unknown BEV region {self.region!r}", hint=f"regions: {sorted(REGIONS)}"
            )
        if self.align not in ALIGNS:
            raise ProfileError(
                f"unknown alignment {self.align!r}", hint=f"use one of {', '.join(ALIGNS)}"
            )

    @property
    def sink(self) -> str:
        return "save" if self.save is not None else "serve" if self.serve else "spawn"

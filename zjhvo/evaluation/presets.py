"""Evaluation presets: per dataset of the paper, the RTE/RRE segment lengths, the split file of
its test sequences, and the lateral ceiling of its dead-reckoning tier.

The paper's tiers bound the lateral error that dead reckoning may reach over 5-30 s windows:
KITTI 3.66 m (a lane), Oxford 1.83 m (half a lane), NCLT 0.50 m, ZJH-VO 0.25 m (indoor
corridors). A preset reports, per horizon, the share of windows whose lateral error stays under
its ceiling (``dr_within_ceiling``). ``short`` and ``kitti`` are also plain segment-length
presets for data of no particular dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

from .metrics import DR_CEILINGS_M, KITTI_LENGTHS_M, SHORT_LENGTHS_M

DR_HORIZONS_S = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


@dataclass(frozen=True, slots=True)
class Preset:
    """``lengths_m``: RTE/RRE segment lengths; ``lateral_ceiling_m``: the dead-reckoning tier
    (``None``: no tier); ``split``: the shipped split file of the dataset (``zjhvo.pairs.splits``)."""

    name: str
    lengths_m: tuple[float, ...]
    lateral_ceiling_m: float | None = None
    split: str | None = None
    describe: str = ""

    def __post_init__(self) -> None:
        if self.lateral_ceiling_m is not None and self.lateral_ceiling_m not in DR_CEILINGS_M:
            raise ValueError(f"ceiling {self.lateral_ceiling_m} is not one of {DR_CEILINGS_M}")


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset("kitti", KITTI_LENGTHS_M, 3.66, "kitti", "KITTI odometry: 100..800 m, tier 3.66 m"),
        Preset("oxford", KITTI_LENGTHS_M, 1.83, "oxford", "Oxford RobotCar: 100..800 m, 1.83 m"),
        Preset("nclt", KITTI_LENGTHS_M, 0.50, "nclt", "NCLT: 100..800 m, tier 0.50 m"),
        Preset("zjhvo", SHORT_LENGTHS_M, 0.25, "paper", "ZJH-VO (indoor): 10..80 m, 0.25 m"),
        Preset("short", SHORT_LENGTHS_M, None, None, "indoor: 10..80 m, no tier"),
    )
}

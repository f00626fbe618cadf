import sys
from pathlib import Path

from zjhvo.synth import RigOptions, synthesize
from zjhvo.synth.record import Faults

out = Path(sys.argv[1])
synthesize(
    out / "rec_a.bag",
    "ros1",
    RigOptions(
        duration_s=2.0, width=96, height=64, camera_hz=8.0, seed=3, jpeg_quality=80, radius_m=0.4
    ),
    Faults(loc_gap_s=(0.7, 0.6)),
)
synthesize(
    out / "rec_b.mcap",
    "mcap-ros2",
    RigOptions(
        duration_s=1.0, width=96, height=64, camera_hz=10.0, seed=4, jpeg_quality=80, radius_m=0.8
    ),
)

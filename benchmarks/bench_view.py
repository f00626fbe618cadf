"""``zjhvo view --save``: how much faster than real time a 4-camera 1152x720 sequence is written
to an .rrd (images passed through encoded, never decoded), beside the bare read of the same
encoded images from the layout.

Data: a synthetic four-camera recording at 1152x720 (the ZJH-VO size), converted, pairs built
(shared with bench_loader's work folder when it exists).

    python benchmarks/bench_view.py [--seconds 40] [--workdir /tmp/zjhvo-bench-loader-v2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _data import synthetic_root

from zjhvo import Root


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--workdir", default="/tmp/zjhvo-bench-loader-v2")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    wd = Path(a.workdir)
    root = synthetic_root(wd, a.seconds)
    from zjhvo.view import ViewOptions, view

    seq = Root(root)["rec"]
    duration = seq.info.time_span.duration_s
    n_img = len(seq) * len(seq.cameras)
    size = sum(len(seq.encoded(c, k)) for c in seq.cameras for k in range(len(seq)))
    out = wd / "bench.rrd"
    rounds = []
    for _ in range(a.rounds):
        t = time.perf_counter()
        for c in seq.cameras:
            for k in range(len(seq)):
                seq.encoded(c, k)
        read = time.perf_counter() - t
        s = view(root, "rec", ViewOptions(save=out))
        rounds.append((s.seconds, read))
    wall, read = sorted(rounds)[len(rounds) // 2]
    print(
        f"data: {len(seq)} frames x {len(seq.cameras)} cameras at 1152x720 ({n_img} images, "
        f"{size / 2**20:.0f} MiB of JPEG), {duration:.1f} s of recording"
    )
    print(
        f"view --save: {wall:.2f} s (median of {len(rounds)}: "
        f"{', '.join(f'{r[0]:.2f}' for r in rounds)}) = {duration / wall:.0f}x real time "
        f"(goal >= 20x); {out.stat().st_size / 2**20:.0f} MiB .rrd"
    )
    print(f"the bare read of the same encoded images: {read:.2f} s ({wall / read:.1f}x of it)")


if __name__ == "__main__":
    main()

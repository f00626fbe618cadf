"""Convert a recording (or the release folder) and look at what came out.

    python examples/convert_and_inspect.py [SOURCE ...] [-o ROOT]

Without a source it synthesises a small ROS1 bag first, so it runs anywhere.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from zjhvo import Root
from zjhvo.conversion.convert import ConvertOptions, convert
from zjhvo.overview import format_table, info
from zjhvo.validation import validate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("sources", nargs="*")
    ap.add_argument("-o", "--output", default=None)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="zjhvo-example-"))
    sources = a.sources
    if not sources:
        from zjhvo.synth import RigOptions, synthesize

        bag = work / "example.bag"
        synthesize(bag, "ros1", RigOptions(duration_s=10.0))
        sources = [str(bag)]
    root = Path(a.output) if a.output else work / "data"
    for r in convert(sources, root, ConvertOptions(progress=False)):
        print(
            f"{r.name}: {r.status}, {r.frames} frames, dropped {r.dropped or 'none'} {r.error or ''}"
        )
    print(
        format_table(
            info(root)["sequences"],
            ["name", "frames", "frames_with_pose", "duration_s", "path_length_m"],
        )
    )
    findings = validate(root)
    print("validate:", "clean" if not findings else [str(f) for f in findings])

    ds = Root(root)
    seq = ds[ds.names[0]]
    print(seq, "cameras:", seq.cameras)
    cam = seq.calibration[seq.cameras[0]]
    print(
        f"{cam.name}: {cam.width}x{cam.height}, fx={cam.K[0, 0]:.1f}, T_ego_cam translation {cam.T_ego_cam[:3, 3]}"
    )
    k = len(seq) // 2
    print(
        f"frame {k}: t_ns={seq.t_ns[k]}, has_pose={seq.has_pose[k]}, position {seq.T_map_ego[k][:3, 3].round(3)}"
    )
    print(
        f"{seq.codec(cam.name).upper()} of {cam.name} at frame {k}: {seq.encoded(cam.name, k).size} bytes, decoded {seq.image(cam.name, k).shape}"
    )
    print(
        f"source sha256 {seq.info.source['sha256'][:16]}..., counts {dict(seq.info.counts.dropped_frames)}"
    )


if __name__ == "__main__":
    main()

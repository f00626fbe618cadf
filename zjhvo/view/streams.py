"""A converted sequence as Rerun entities (this module imports ``rerun``; nothing else in zjhvo
does, except ``zjhvo.view``).

Entities (``map`` is z up, REP-103 as the layout; timelines ``stamp``, the frame stamps in
nanoseconds, and ``frame``, the frame index):

    map                         view coordinates (right-handed, z up); positions are relative to
                                ``origin`` (the first frame pose's position, logged as
                                ``map/origin``): Rerun keeps float32, which a UTM coordinate
                                (Oxford: 5.7e6 m) would round to half a metre
    map/path                    the frame poses as one line (static)
    map/localisation            the localisation samples of poses.parquet (static points)
    map/ego                     T_map_ego at every frame with a pose
    map/ego/<cam>               T_ego_cam (static)
    map/ego/<cam>/image         Pinhole (K, size; static) and the stored image, encoded as stored
    map/pairs/high, .../standard  at each anchor frame, lines to its partners
    map/flow_pair               the two frames whose flow is shown (static)
    bev/flow, bev/valid, bev/arrows  the BEV flow of that pair (static): colour wheel, mask, arrows
    map/pred/path, map/pred/ego the prediction, aligned as eval aligns it
    status/has_pose             1 or 0 per frame (a scalar plot), and a text log at frames without
    errors/position_m           per matched frame, the aligned prediction's position error
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import rerun as rr

from ..calibration import CameraCalibration
from ..flow.grid import BevGrid
from ..flow.render import flow_mask, flow_numpy
from ..flow.viz import flow_to_rgb
from ..geometry import relative_pose, rotmat_to_quat
from ..layout.root import Sequence

MEDIA = {"jpeg": "image/jpeg", "png": "image/png"}
HIGH_RGB = (230, 80, 40)
STANDARD_RGB = (60, 120, 230)
PRED_RGB = (40, 180, 90)


def _stamps(t_ns: np.ndarray) -> np.ndarray:
    return np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]")


def _batches(idx: np.ndarray, size: int) -> Iterator[np.ndarray]:
    for k in range(0, idx.size, size):
        yield idx[k : k + size]


def _time(rec: rr.RecordingStream, seq: Sequence, k: int) -> None:
    rec.set_time("stamp", timestamp=np.datetime64(int(seq.t_ns[k]), "ns"))
    rec.set_time("frame", sequence=int(k))


def blueprint(cams: tuple[str, ...], flow: bool, pred: bool) -> Any:
    """The first layout of the viewer: the map in 3D beside the camera images, the BEV flow and
    the plots (the user may rearrange it)."""
    import rerun.blueprint as rrb

    side: list[Any] = [
        rrb.Grid(*(rrb.Spatial2DView(origin=f"map/ego/{c}/image", name=c) for c in cams))
    ]
    if flow:
        side.append(rrb.Spatial2DView(origin="bev", name="BEV flow"))
    plots: list[Any] = [rrb.TimeSeriesView(origin="status", name="has pose")]
    if pred:
        plots.append(rrb.TimeSeriesView(origin="errors", name="prediction error (m)"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="map", name="map"),
                *plots,
                row_shares=[3] + [1] * len(plots),
            ),
            rrb.Vertical(*side),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def origin_of(seq: Sequence) -> np.ndarray:
    """``(3,)`` the position of the first frame with a pose (zeros without any)."""
    ok = np.flatnonzero(np.asarray(seq.has_pose, bool))
    return seq.T_map_ego[ok[0], :3, 3].copy() if ok.size else np.zeros(3)


def log_static(
    rec: rr.RecordingStream, seq: Sequence, cams: tuple[str, ...], origin: np.ndarray
) -> None:
    """The map frame, the path, the localisation samples, each camera's mount and pinhole."""
    rec.log("map", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(
        "map/origin",
        rr.TextDocument(
            f"map positions are relative to {origin.tolist()} (m, in the layout's map)"
        ),
        static=True,
    )
    rec.log("map/ego", rr.TransformAxes3D(1.0), static=True)  # the current pose, drawn
    T = seq.T_map_ego
    ok = np.asarray(seq.has_pose, bool)
    if ok.any():
        rec.log("map/path", rr.LineStrips3D([T[ok, :3, 3] - origin], radii=0.02), static=True)
    p = seq.poses
    if len(p["t_ns"]):
        xyz = np.stack([p["x"], p["y"], p["z"]], 1) - origin
        rec.log(
            "map/localisation", rr.Points3D(xyz, radii=0.03, colors=(160, 160, 160)), static=True
        )
    for cam in cams:
        c = seq.calibration[cam]
        _log_camera(rec, cam, c)


def _log_camera(rec: rr.RecordingStream, cam: str, c: CameraCalibration) -> None:
    T = c.T_ego_cam
    rec.log(
        f"map/ego/{cam}",
        rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
        static=True,
    )
    rec.log(
        f"map/ego/{cam}/image",
        rr.Pinhole(
            image_from_camera=c.K,
            resolution=[c.width, c.height],
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.5,
        ),
        static=True,
    )


def log_frames(
    rec: rr.RecordingStream,
    seq: Sequence,
    frames: np.ndarray,
    cams: tuple[str, ...],
    batch: int,
    origin: np.ndarray,
) -> dict[str, int]:
    """Ego poses, pose status and every camera's stored images at ``frames``, sent as columns.
    Returns the number of images sent per camera."""
    ok = np.asarray(seq.has_pose, bool)
    T = seq.T_map_ego
    posed = frames[ok[frames]]
    if posed.size:
        rec.send_columns(
            "map/ego",
            indexes=[
                rr.TimeColumn("stamp", timestamp=_stamps(seq.t_ns[posed])),
                rr.TimeColumn("frame", sequence=posed),
            ],
            columns=rr.Transform3D.columns(
                translation=T[posed, :3, 3] - origin,
                quaternion=rotmat_to_quat(T[posed, :3, :3]),
            ),
        )
    rec.send_columns(
        "status/has_pose",
        indexes=[
            rr.TimeColumn("stamp", timestamp=_stamps(seq.t_ns[frames])),
            rr.TimeColumn("frame", sequence=frames),
        ],
        columns=rr.Scalars.columns(scalars=ok[frames].astype(np.float64)),
    )
    for k in frames[~ok[frames]]:
        _time(rec, seq, int(k))
        rec.log("status/log", rr.TextLog("no pose at this frame", level=rr.TextLogLevel.WARN))
    sent = {}
    for cam in cams:
        media = MEDIA[seq.codec(cam)]
        for part in _batches(frames, batch):
            blobs = [seq.encoded(cam, int(k)) for k in part]
            rec.send_columns(
                f"map/ego/{cam}/image",
                indexes=[
                    rr.TimeColumn("stamp", timestamp=_stamps(seq.t_ns[part])),
                    rr.TimeColumn("frame", sequence=part),
                ],
                columns=rr.EncodedImage.columns(blob=blobs, media_type=[media] * len(part)),
            )
        sent[cam] = int(frames.size)
    return sent


def log_pairs(
    rec: rr.RecordingStream, seq: Sequence, index: Any, frames: np.ndarray, origin: np.ndarray
) -> int:
    """At each anchor among ``frames``, lines from it to its high and standard partners."""
    P = seq.T_map_ego[:, :3, 3] - origin
    anchors = np.intersect1d(index.anchors(), frames)
    for a in anchors:
        _time(rec, seq, int(a))
        for kind, rgb in (("high", HIGH_RGB), ("standard", STANDARD_RGB)):
            js = index.partners(int(a), kind)
            strips = [[P[a], P[j]] for j in js]
            rec.log(f"map/pairs/{kind}", rr.LineStrips3D(strips, colors=rgb, radii=0.015))
    return int(anchors.size)


def first_pair(index: Any, frames: np.ndarray) -> tuple[int, int] | None:
    """The first anchor among ``frames`` and its first high partner (else its first standard)."""
    for a in np.intersect1d(index.anchors(), frames):
        for kind in ("high", "standard"):
            js = index.partners(int(a), kind)
            if len(js):
                return int(a), int(js[0])
    return None


def log_flow(
    rec: rr.RecordingStream,
    seq: Sequence,
    pair: tuple[int, int],
    grid: BevGrid,
    region: str,
    arrow_step: int,
    origin: np.ndarray,
) -> dict[str, Any]:
    """The BEV flow of frames ``pair`` (static): colour wheel, valid mask and arrows, on the
    grid in its convention; the pair drawn in the map."""
    i, j = pair
    T = seq.T_map_ego
    T_rel = relative_pose(T[i], T[j])
    flow = flow_numpy(T_rel, grid, region)
    valid = flow_mask(flow, grid, region)
    rec.log("bev/flow", rr.Image(flow_to_rgb(flow, valid)), static=True)
    rec.log("bev/valid", rr.SegmentationImage(valid.astype(np.uint8)), static=True)
    h, w = flow.shape[1:]
    vv, uu = np.mgrid[0:h:arrow_step, 0:w:arrow_step]
    keep = valid[vv, uu]
    origins = np.stack([uu[keep], vv[keep]], 1).astype(np.float32) + 0.5
    vectors = np.stack([flow[0][vv, uu][keep], flow[1][vv, uu][keep]], 1)
    rec.log("bev/arrows", rr.Arrows2D(origins=origins, vectors=vectors), static=True)
    rec.log(
        "map/flow_pair",
        rr.LineStrips3D(
            [[T[i, :3, 3] - origin, T[j, :3, 3] - origin]], colors=(250, 200, 0), radii=0.04
        ),
        static=True,
    )
    rec.log(
        "bev/about",
        rr.TextDocument(
            f"flow of frames {i} -> {j} ({grid.size} cells of {grid.resolution_m} m, region "
            f"{region}, convention {grid.convention}); arrows every {arrow_step} cells"
        ),
        static=True,
    )
    return {"i": i, "j": j, "valid_cells": int(valid.sum())}


def log_prediction(
    rec: rr.RecordingStream,
    t_ns: np.ndarray,
    T_aligned: np.ndarray,
    error_m: np.ndarray,
    origin: np.ndarray,
) -> int:
    """The aligned prediction: its path (static), its pose and position error per matched stamp."""
    xyz = T_aligned[:, :3, 3] - origin
    rec.log("map/pred/path", rr.LineStrips3D([xyz], colors=PRED_RGB, radii=0.02), static=True)
    idx = [rr.TimeColumn("stamp", timestamp=_stamps(t_ns))]
    rec.send_columns(
        "map/pred/ego",
        indexes=idx,
        columns=rr.Transform3D.columns(
            translation=xyz, quaternion=rotmat_to_quat(T_aligned[:, :3, :3])
        ),
    )
    rec.log("map/pred/ego", rr.TransformAxes3D(0.5), static=True)
    rec.send_columns("errors/position_m", indexes=idx, columns=rr.Scalars.columns(scalars=error_m))
    return int(len(t_ns))

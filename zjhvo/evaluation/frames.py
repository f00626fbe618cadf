"""Which axes a trajectory file uses, and the map into REP-103 (x forward, y left, z up).

KITTI ground truth is camera 0 in the frame of camera 0 at frame 0: x right, y down, z forward,
for the world and the body alike. The SE(2) alignment and the dead-reckoning lateral error need
a z-up world and an x-forward body, so such trajectories are mapped once before those metrics.
"""

from __future__ import annotations

import numpy as np

from ..errors import ZjhvoError
from .trajectory import Trajectory

FRAMES = ("auto", "rep103", "camera")

# camera axes (x right, y down, z forward) -> REP-103 (x forward, y left, z up)
C_FLU_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def detect_frame(tr: Trajectory) -> str:
    """``"camera"`` when the body moves mostly along its own z axis (an optical frame, as KITTI's
    ground truth), else ``"rep103"``."""
    if len(tr) < 2:
        return "rep103"
    d = np.diff(tr.positions, axis=0)
    body = np.einsum("nji,nj->ni", tr.T[:-1, :3, :3], d)  # R^T d: each step in the body's axes
    s = np.abs(body).sum(0)
    return "camera" if s[2] > s[0] and s[2] > s[1] else "rep103"


def resolve_frame(tr: Trajectory, frame: str) -> str:
    if frame not in FRAMES:
        raise ZjhvoError(f"unknown frame convention {frame!r}", hint=f"use one of {FRAMES}")
    return detect_frame(tr) if frame == "auto" else frame


def to_rep103(tr: Trajectory, frame: str) -> Trajectory:
    """The trajectory with world and body axes in REP-103 (a no-op for ``"rep103"``)."""
    if frame == "camera":
        return tr.with_frames(C_FLU_CAM, C_FLU_CAM)
    return tr

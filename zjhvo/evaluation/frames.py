"""Which frame a trajectory file is in, told from its motion, and the map onto the ground truth.

Odometry files come in two conventions of axes (world and body alike):

- ``ego`` (REP-103): x forward, y left, z up: what zjhvo stores (``T_map_ego``), what
  ``FrameDataset`` and ``RelativePredictionWriter`` give and what ``export-tum`` writes;
- ``camera`` (optical): x right, y down, z forward: KITTI's ``poses/NN.txt`` (camera 0 in camera
  0 at frame 0) and what most KITTI methods write.

A converted sequence records how its dataset's published ground truth sits in the ego frame
(``sequence.json`` ``source.frames.T_ego_gt``: KITTI camera 0, NCLT's body and Oxford's INS, the
last two x forward and z down). Its ``gt`` frame is that body; without ``T_ego_gt`` (ZJH-VO and
other recordings) the ground truth is the ego itself.

``detect_axes`` reads the axes from the motion alone: the body's *forward* axis (along which it
moves, in its own axes), its *turn* axis (about which it rotates) and the *up* axis of the path
(the normal of the plane the path spans, in the body's axes). A ground vehicle moves along +x and
turns about z in the ego convention, moves along +z and turns about y in the camera one. Whether
an x-forward body has z up (ego) or down (NCLT's and Oxford's ground truth) cannot be told from
the motion alone: ``place`` decides it from the sense of the turns, against the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import ZjhvoError
from .metrics import so3_angle
from .trajectory import Trajectory

FRAMES = ("auto", "ego", "camera", "gt", "rep103")  # rep103: the older name of ego
#: the frame of a placement in which the metrics are scored
SCORE_FRAMES = ("ego", "gt")

# camera axes (x right, y down, z forward) -> REP-103 (x forward, y left, z up)
C_FLU_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

_AXES = "xyz"
MIN_SHARE = 0.6  # an axis decides when it carries this share of the motion
MIN_TURN_DEG = 10.0  # total rotation below which the turn axis says nothing
MIN_PATH_M = 1e-3


@dataclass(frozen=True, slots=True)
class Axes:
    """What the motion of a trajectory says about its axes.

    ``forward``: ``"+x"``, ``"-z"``, ... (the body's axis of motion) with ``forward_share`` of the
    motion along it; ``turn``: the axis of the body's rotations (``None`` when it turns less than
    ``MIN_TURN_DEG`` in all, or about no axis with ``MIN_SHARE`` of it) with ``turn_share``;
    ``up``: the body axis along the normal of the path's plane (``None`` for a straight or tiny
    path, or none near it); ``path_m``, ``turned_deg``: totals. Only a decided axis is evidence."""

    forward: str | None
    forward_share: float
    turn: str | None
    turn_share: float
    up: str | None
    path_m: float
    turned_deg: float

    @property
    def convention(self) -> str | None:
        """``"ego"`` (x forward, z vertical), ``"camera"`` (z forward, y vertical) or ``None``."""
        for name, fwd, vert in (("ego", "+x", "z"), ("camera", "+z", "y")):
            if self.forward == fwd and all(a in (None, vert) for a in (self.turn, self.up)):
                return name
        return None

    def describe(self) -> str:
        if self.path_m < MIN_PATH_M:
            return f"it hardly moves ({self.path_m:.2g} m)"
        parts = [
            f"moves along {self.forward or 'no single axis'} ({100 * self.forward_share:.0f} % "
            f"of {self.path_m:.1f} m)"
        ]
        if self.turn is not None:
            parts.append(
                f"turns about {self.turn} ({100 * self.turn_share:.0f} % of {self.turned_deg:.0f} deg)"
            )
        elif self.turned_deg >= MIN_TURN_DEG:
            parts.append(f"turns about no single axis ({self.turned_deg:.0f} deg in all)")
        else:
            parts.append(f"turns {self.turned_deg:.1f} deg in all")
        if self.up is not None:
            parts.append(f"its path lies across {self.up}")
        return ", ".join(parts)


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(N, 3)`` of rotations ``(N, 3, 3)`` (axis times angle, radians): the
    skew part scaled to the angle ``so3_angle`` gives."""
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    s = 0.5 * np.linalg.norm(v, axis=1)
    scale = np.where(s > 1e-12, so3_angle(R) / np.maximum(2 * s, 1e-300), 0.5)
    return v * scale[:, None]


def _step_rotvecs(tr: Trajectory) -> np.ndarray:
    """Per step, the body's rotation ``R_k^T R_k+1`` as a rotation vector ``(N - 1, 3)``."""
    R = tr.T[:, :3, :3]
    return _rotvec(np.einsum("nji,njk->nik", R[:-1], R[1:]))


def detect_axes(tr: Trajectory) -> Axes:
    """The body's forward, turn and path-up axes of ``tr`` (see the module text)."""
    if len(tr) < 2:
        return Axes(None, 0.0, None, 0.0, None, 0.0, 0.0)
    R, p = tr.T[:, :3, :3], tr.positions
    d = np.einsum("nji,nj->ni", R[:-1], np.diff(p, axis=0))  # each step in the body's axes
    a = np.abs(d).sum(0)
    path_m = float(np.linalg.norm(d, axis=1).sum())
    forward, share = None, 0.0
    if a.sum() > 0:
        k = int(np.argmax(a))
        share = float(a[k] / a.sum())
        if share >= MIN_SHARE:
            forward = ("+" if d[:, k].sum() > 0 else "-") + _AXES[k]
    w = _step_rotvecs(tr)
    b = np.abs(w).sum(0)
    turned = float(np.degrees(np.linalg.norm(w, axis=1).sum()))
    turn, turn_share = None, 0.0
    if turned >= MIN_TURN_DEG:
        k = int(np.argmax(b))
        turn_share = float(b[k] / b.sum())
        turn = _AXES[k] if turn_share >= MIN_SHARE else None
    up = None
    if len(p) >= 3:
        _, sv, Vt = np.linalg.svd(p - p.mean(0), full_matrices=False)
        if sv[0] > MIN_PATH_M and sv[1] > 0.1 * sv[0]:
            nb = np.abs(np.einsum("nji,j->ni", R, Vt[-1])).mean(0)  # the normal in body axes
            k = int(np.argmax(nb))
            up = _AXES[k] if nb[k] >= 0.8 else None
    return Axes(forward, share, turn, turn_share, up, path_m, turned)


def is_optical(T_ego_body: np.ndarray) -> bool:
    """Whether a body mounted at ``T_ego_body`` has camera axes (z forward, y down)."""
    R = np.asarray(T_ego_body)[:3, :3]
    return bool(R[0, 2] > 0.9 and R[2, 1] < -0.9)


def is_z_down(T_ego_body: np.ndarray) -> bool:
    """Whether a body mounted at ``T_ego_body`` is x forward with z down (NCLT, Oxford's INS)."""
    R = np.asarray(T_ego_body)[:3, :3]
    return bool(R[0, 0] > 0.9 and R[2, 2] < -0.9)


def yaw_rates(tr: Trajectory) -> np.ndarray:
    """Per step, the rotation about the body's z axis (radians) of an ego-frame trajectory."""
    if len(tr) < 2:
        return np.zeros(0)
    return _step_rotvecs(tr)[:, 2]


def turn_agreement(ref: Trajectory, est: Trajectory) -> float:
    """The correlation ``(-1..1)`` of the per-step yaw of two associated ego-frame trajectories
    (0 when either hardly turns)."""
    a, b = yaw_rates(ref), yaw_rates(est)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-9 or nb < 1e-9:
        return 0.0
    return float(a @ b / (na * nb))


@dataclass(frozen=True, slots=True)
class Placement:
    """How a prediction was placed onto its ground truth.

    ``frame``: the frame the file was found in (``ego``, ``camera``, ``gt``); ``how``: how that
    was found (detected from the motion, asked for, or given by the format); ``mapped_by``: what
    mapped it onto the ground truth's ego frame (``none``, ``T_ego_gt``, ``axes``)."""

    frame: str
    how: str
    mapped_by: str
    warning: str | None = None

    def as_dict(self) -> dict[str, str | None]:
        return {
            "frame": self.frame,
            "how": self.how,
            "mapped_by": self.mapped_by,
            "warning": self.warning,
        }


def _axes_of(frame: str, E: np.ndarray | None) -> str:
    """The axes (``ego`` or ``camera`` convention) a file in ``frame`` has."""
    if frame == "camera" or (frame == "gt" and E is not None and is_optical(E)):
        return "camera"
    return "ego"


def _told(placement: Placement, tr: Trajectory, what: str, E: np.ndarray | None) -> Placement:
    """``placement`` as asked for, with a warning when the motion says other axes."""
    axes = detect_axes(tr)
    conv = axes.convention
    if conv is None or axes.path_m < MIN_PATH_M or conv == _axes_of(placement.frame, E):
        return placement
    return replace(
        placement,
        warning=f"{placement.how} was given, but the {what}'s motion says {conv} axes "
        f"({axes.describe()}): its figures are then those of a turned trajectory",
    )


def conj(tr: Trajectory, T_ego_body: np.ndarray) -> Trajectory:
    """A trajectory of a body mounted at ``T_ego_body`` as the ego's: ``E @ T @ inv(E)`` (the
    world likewise: the body's world at the ego's)."""
    return tr.with_frames(T_ego_body, T_ego_body)


def _cannot_place(what: str, axes: Axes, hint: str = "") -> ZjhvoError:
    return ZjhvoError(
        f"cannot tell the frame of the {what}: {axes.describe()}",
        hint=hint
        or "pass --frame ego (x forward, y left, z up) or --frame camera (x right, y down, z "
        "forward; KITTI's poses/NN.txt)",
    )


def place_on_sequence(
    est: Trajectory,
    ref: Trajectory,
    T_ego_gt: np.ndarray | None,
    frame: str = "auto",
    dataset_gt: str = "the ground truth",
) -> tuple[Trajectory, Placement]:
    """``est`` (associated with ``ref``, a converted sequence's ego poses) mapped into the ego
    frame, and how. ``T_ego_gt``: the dataset's ground-truth body in the ego frame (``None``: the
    ego itself); ``frame``: ``auto`` or the frame the file is in."""
    if frame == "rep103":
        frame = "ego"
    E = None if T_ego_gt is None else np.asarray(T_ego_gt, dtype=np.float64)
    if est.kind == "relative":
        return est, Placement("ego", "relative 3-DoF predictions are in the ego frame", "none")
    if est.kind == "sequence":
        return est, Placement("ego", "a converted sequence's poses", "none")
    if frame == "auto":
        axes = detect_axes(est)
        if axes.path_m < MIN_PATH_M:
            return est, Placement("ego", f"taken as it is: {axes.describe()}", "none")
        conv = axes.convention
        if conv is None:
            raise _cannot_place("prediction", axes)
        how = f"detected from the motion: {axes.describe()}"
        if conv == "camera":
            return _camera(est, E, dataset_gt, how)
        if E is not None and is_z_down(E):
            r = turn_agreement(ref, est)
            if r < 0:
                placed = conj(est, E)
                return placed, Placement(
                    "gt",
                    f"{how}; with z down, as {dataset_gt} (its turns agree with the ground "
                    f"truth's only so: correlation {-r:.2f})",
                    "T_ego_gt",
                )
            how += f"; z up (its turns agree with the ground truth's: correlation {r:.2f})"
        return est, Placement("ego", how, "none")
    if frame == "ego":
        return est, _told(Placement("ego", "--frame ego", "none"), est, "prediction", E)
    if frame == "camera":
        placed, pl = _camera(est, E, dataset_gt, "--frame camera")
        return placed, _told(pl, est, "prediction", E)
    if frame == "gt":
        if E is None:
            pl = Placement("gt", "--frame gt (the ground truth is the ego itself)", "none")
            return est, _told(pl, est, "prediction", E)
        pl = Placement("gt", f"--frame gt ({dataset_gt})", "T_ego_gt")
        return conj(est, E), _told(pl, est, "prediction", E)
    raise ZjhvoError(f"unknown frame {frame!r}", hint=f"use one of {FRAMES}")


def _camera(
    est: Trajectory, E: np.ndarray | None, dataset_gt: str, how: str
) -> tuple[Trajectory, Placement]:
    if E is not None and is_optical(E):
        return conj(est, E), Placement("camera", f"{how}; as {dataset_gt}", "T_ego_gt")
    return conj(est, C_FLU_CAM), Placement(
        "camera",
        f"{how}; the sequence's ground truth is no camera, so only the axes were turned (a "
        "camera at the ego's origin)",
        "axes",
    )


AS_READ = "as read"  # two files whose axes are not known: scored as read, no SE(2) or lateral error


def files_frame(ref: Trajectory, est: Trajectory, frame: str = "auto") -> tuple[str, Placement]:
    """The common frame (``ego`` or ``camera``) of a ground-truth file and a prediction file,
    which are compared as they are (nothing maps one file's frame onto the other's)."""
    if frame == "rep103":
        frame = "ego"
    if frame in ("ego", "camera"):
        pl = _told(
            Placement(frame, f"--frame {frame} (both files)", "none"), est, "prediction", None
        )
        return frame, _told(pl, ref, "ground truth", None) if pl.warning is None else pl
    if frame == "gt":
        raise ZjhvoError(
            "--frame gt needs a converted sequence as ground truth (its sequence.json says where "
            "the dataset's ground truth sits)",
            hint="give the ground truth as a sequence name with --root ROOT",
        )
    g = detect_axes(ref)
    conv = g.convention
    if conv is None and est.kind != "relative":
        # a hand-held camera, a mocap body: one body in one world frame in both files, scored
        # as read (as evo and the devkit do); only SE(2) and the lateral error need the axes
        return AS_READ, Placement(
            AS_READ,
            f"both files scored as read, one body in one world frame (the ground truth "
            f"{g.describe()}); ate_se2_m and the lateral error need the ego axes: pass --frame "
            "ego or --frame camera for them",
            "none",
        )
    if conv is None:
        raise _cannot_place("ground truth", g)
    if est.kind == "relative":
        if conv != "ego":
            raise ZjhvoError(
                f"relative 3-DoF predictions are in the ego frame, the ground-truth file is in "
                f"camera axes ({g.describe()})",
                hint="give the ground truth as a converted sequence (--root ROOT, GT = its name), "
                "which knows where its ground truth sits in the ego frame",
            )
        return "ego", Placement("ego", "relative 3-DoF predictions are in the ego frame", "none")
    p = detect_axes(est)
    if p.path_m < MIN_PATH_M:
        return conv, Placement(conv, f"taken as the ground truth's: {p.describe()}", "none")
    pc = p.convention
    if pc is None:  # one world frame in both files: the prediction's axes are the ground truth's
        return conv, Placement(
            conv,
            f"taken as the ground truth's ({g.describe()}): the prediction {p.describe()}",
            "none",
        )
    if pc != conv:
        raise ZjhvoError(
            f"the ground-truth file is in {conv} axes ({g.describe()}), the prediction in {pc} "
            f"axes ({p.describe()}); between two files the map is not known",
            hint="give the ground truth as a converted sequence (--root ROOT, GT = its name), "
            "which knows its ground truth's frame, or write both in the same frame",
        )
    return conv, Placement(
        conv, f"detected from the motion of both files: the prediction {p.describe()}", "none"
    )


def to_rep103(tr: Trajectory, frame: str) -> Trajectory:
    """The trajectory with world and body axes in REP-103 (a no-op for ``"ego"``)."""
    if frame == "camera":
        return tr.with_frames(C_FLU_CAM, C_FLU_CAM)
    return tr


def resolve_frame(tr: Trajectory, frame: str) -> str:
    """The axes (``ego`` or ``camera``) of a trajectory: ``frame``, or detected for ``auto``."""
    if frame not in FRAMES:
        raise ZjhvoError(f"unknown frame convention {frame!r}", hint=f"use one of {FRAMES}")
    if frame == "rep103":
        return "ego"
    if frame != "auto":
        return "camera" if frame == "camera" else "ego"
    return detect_axes(tr).convention or "ego"

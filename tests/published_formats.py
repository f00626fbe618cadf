"""Small trees in the published formats of KITTI odometry, NCLT and Oxford Radar RobotCar, with
known truth.

Written from each dataset's documentation (KITTI's devkit readme, NCLT's paper and tools, the
RobotCar SDK), with its own arithmetic: nothing here imports ``zjhvo.sources``, so a reader that
gets a convention wrong disagrees with these files instead of agreeing with itself.

The truth is a drive in REP-103 (ego x forward, y left, z up; map z up): ``Truth.T_map_ego``
``(N, 4, 4)`` at ``Truth.t_ns``, and per camera the intrinsics of the stored (upright) image,
``T_ego_cam`` and the pixels expected in store.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

FLIP = np.diag([1.0, -1.0, -1.0, 1.0])  # x fwd y right z down <-> x fwd y left z up


def rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def hom(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = float(np.arcsin(-R[2, 0]))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def texture(h: int, w: int, seed: int, channels: int = 3) -> np.ndarray:
    """A smooth texture (uint8 BGR or gray): low-frequency noise plus gradients."""
    rng = np.random.default_rng(seed)
    small = rng.uniform(40, 215, (max(2, h // 8), max(2, w // 8), channels)).astype(np.float32)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    if img.ndim == 2:
        img = img[..., None]
    img += np.linspace(-20, 20, w, dtype=np.float32)[None, :, None]
    out = np.clip(img, 0, 255).astype(np.uint8)
    return out[..., 0] if channels == 1 else out


def drive(n: int, hz: float, t0_ns: int, speed: float = 2.0, seed: int = 0):
    """``(t_ns (n,), T_map_ego (n, 4, 4))``: a curving drive with some roll, pitch and climb."""
    dt = 1.0 / hz
    t_ns = t0_ns + np.round(np.arange(n) * dt * 1e9).astype(np.int64)
    x = y = yaw = 0.0
    T = np.zeros((n, 4, 4))
    for k in range(n):
        s = k * dt
        roll, pitch = 0.02 * np.sin(1.3 * s + seed), 0.015 * np.cos(0.9 * s)
        z = 0.05 * np.sin(0.5 * s)
        T[k] = hom(rz(yaw) @ ry(pitch) @ rx(roll), (x, y, z))
        yaw_rate = 0.35 * np.sin(0.4 * s + seed)
        x += speed * dt * np.cos(yaw)
        y += speed * dt * np.sin(yaw)
        yaw += yaw_rate * dt
    return t_ns, T


@dataclass
class CameraTruth:
    K: np.ndarray  # of the stored image
    T_ego_cam: np.ndarray
    width: int
    height: int
    images: list[np.ndarray] = field(default_factory=list)  # BGR (or gray) as stored
    source_bytes: list[bytes] = field(default_factory=list)  # the files as written
    t_ns: list[int] = field(default_factory=list)  # the stamp of each file as written


@dataclass
class Truth:
    root: Path
    sequence: str  # the folder converted
    name: str  # the sequence name zjhvo should give it
    t_ns: np.ndarray
    T_map_ego: np.ndarray
    has_pose: bool
    cameras: dict[str, CameraTruth]
    no_solution_rows: int = 0  # ground-truth rows without a solution (NaN poses), written
    statuses: dict[str, int] = field(default_factory=dict)  # Oxford's INS rows by ins_status


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


# ------------------------------------------------------------------------------------ KITTI
def _fmt_e(vals) -> str:
    return " ".join(f"{v:e}" for v in np.ravel(vals))


# calib.txt as data_odometry_calib publishes it: every P_i = K [I | t_i] shares the rectified K,
# and the 4th columns K t_i are nonzero in all three rows: the colour cameras 2 and 3 sit 6 cm
# left / 48 cm right of camera 0 and also a few millimetres off its optical axis and its image
# plane (t_y, t_z). P2's and P3's 4th columns as quoted from the published files
# (4.485728e+01 2.163791e-01 2.745884e-03; -3.395242e+02 2.199936e+00 2.729905e-03); K, P1's
# -3.798145e+02 and the 1226 x 370 images are those of the sequences these columns belong to,
# recalled, not checked against the download (the tests derive everything from the file).
KITTI_K = np.array([[7.070912e02, 0.0, 6.018873e02], [0.0, 7.070912e02, 1.831104e02], [0, 0, 1.0]])
KITTI_P_COL4 = {
    0: (0.0, 0.0, 0.0),
    1: (-3.798145e02, 0.0, 0.0),
    2: (4.485728e01, 2.163791e-01, 2.745884e-03),
    3: (-3.395242e02, 2.199936e00, 2.729905e-03),
}
KITTI_SIZE = (1226, 370)


def kitti_offsets() -> dict[int, np.ndarray]:
    """Camera i's ``t_i`` (``X_cam_i = X_cam0 + t_i``) of the published calib.txt:
    ``K^-1 P_i[:, 3]``."""
    return {i: np.linalg.solve(KITTI_K, np.array(c)) for i, c in KITTI_P_COL4.items()}


def write_kitti(
    base: Path,
    seq: str = "00",
    n: int = 30,
    with_poses: bool = True,
    cameras: tuple[str, ...] = ("image_0", "image_2"),
    missing_last: dict[str, int] | None = None,
    calib: str = "scaled",
) -> Truth:
    """``base/dataset/sequences/<seq>/`` (``cameras``: image_0/1 gray, image_2/3 colour, each
    missing its last ``missing_last[cam]`` images; calib.txt, times.txt) and
    ``base/dataset/poses/<seq>.txt``, as the odometry devkit describes them.

    ``calib``: ``"scaled"`` (96 x 40 images with a small K, the cameras at the published offsets
    ``t_i``: P_i = K [I | t_i]) or ``"published"`` (the published P0..P3 rows themselves, with
    images of the published 1226 x 370)."""
    if calib not in ("scaled", "published"):
        raise ValueError(calib)
    w, h = (96, 40) if calib == "scaled" else KITTI_SIZE
    sdir = base / "dataset" / "sequences" / seq
    t_rel_ns, T_map_velo = drive(n, 10.0, 0, speed=3.0)
    # velodyne -> camera 0 (rectified): x right = -y_velo, y down = -z_velo, z fwd = x_velo, with
    # a small misalignment and the lever arm, as the real calibration has
    R0 = np.array([[0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0]])
    Tr = hom(rx(0.01) @ R0 @ rz(0.004), (-0.0119, -0.0540, -0.2921))
    K = np.array([[60.0, 0, 47.3], [0, 60.0, 19.6], [0, 0, 1.0]]) if calib == "scaled" else KITTI_K
    offsets = kitti_offsets()
    cams: dict[str, CameraTruth] = {}
    lines = []
    for i in range(4):
        if calib == "published":
            P = np.hstack([KITTI_K, np.array(KITTI_P_COL4[i])[:, None]])
        else:
            P = K @ np.hstack([np.eye(3), offsets[i][:, None]])
        lines.append(f"P{i}: {_fmt_e(P)}")
        P_file = np.array([float(v) for v in _fmt_e(P).split()]).reshape(3, 4)  # as printed
        t = np.linalg.solve(P_file[:, :3], P_file[:, 3])  # X_cam_i = X_cam0 + t
        name = f"image_{i}"
        if name in cameras:
            T_cam0_cami = hom(np.eye(3), -t)
            cams[name] = CameraTruth(P_file[:, :3], inv(Tr) @ T_cam0_cami, w, h)
    lines.append(f"Tr: {_fmt_e(Tr[:3])}")
    sdir.mkdir(parents=True)
    (sdir / "calib.txt").write_text("\n".join(lines) + "\n")
    (sdir / "times.txt").write_text("".join(f"{t / 1e9:e}\n" for t in t_rel_ns))
    t_ns = np.array([round(float(f"{t / 1e9:e}") * 1e9) for t in t_rel_ns], dtype=np.int64)
    for name, cam in cams.items():
        (sdir / name).mkdir()
        gray = name in ("image_0", "image_1")
        for k in range(n - (missing_last or {}).get(name, 0)):
            img = texture(h, w, 100 * k + int(name[-1]), 1 if gray else 3)
            data = _png(img)
            (sdir / name / f"{k:06d}.png").write_bytes(data)
            cam.images.append(img)
            cam.source_bytes.append(data)
            cam.t_ns.append(int(t_ns[k]))
    if with_poses:
        pdir = base / "dataset" / "poses"
        pdir.mkdir(parents=True, exist_ok=True)
        T_cam = Tr @ inv(T_map_velo[0]) @ T_map_velo @ inv(Tr)  # camera 0 in camera 0 at frame 0
        (pdir / f"{seq}.txt").write_text("".join(_fmt_e(m[:3]) + "\n" for m in T_cam))
    return Truth(base / "dataset", seq, f"kitti_{seq}", t_ns, T_map_velo, with_poses, cams)


# ------------------------------------------------------------------------------------- NCLT
def ssc(x, y, z, roll_deg, pitch_deg, yaw_deg) -> np.ndarray:
    """NCLT's ``ssc_to_homo``: R = Rz(h) Ry(p) Rx(r), degrees."""
    d = np.pi / 180
    return hom(rz(yaw_deg * d) @ ry(pitch_deg * d) @ rx(roll_deg * d), (x, y, z))


X_BODY_LB3 = (0.035, 0.002, -1.23, -179.93, -0.23, 0.50)  # NCLT's project_vel_to_cam.py
X_LB3_C5 = (0.041862, -0.001905, -0.000212, 160.868615, 89.914152, 160.619894)


def write_nclt(
    base: Path, date: str = "2012-02-02", n: int = 25, raw: bool = False, missing_last: int = 0
) -> Truth:
    """``base/<date>/`` with ``ground_truth/groundtruth_<date>.csv`` (utime, x, y, z, roll,
    pitch, yaw in NCLT's body (x fwd, y right, z down) and world (z down) frames) and either the
    undistorted, scaled ``lb3_u_s_384/Cam5/<utime>.jpg`` (``raw=False``) or the raw Ladybug3
    ``lb3/Cam5/<utime>.tiff`` (``raw=True``, with an undistortion map ``U2D_Cam5_*.txt``);
    ``base/cam_params/`` with ``K_cam5.csv`` and ``x_lb3_c5.csv``. Images are stored sideways, as
    the Ladybug3 records them; upright is 90 degrees clockwise. ``missing_last``: the camera
    stops that many frames before the end (the ground truth goes on); the truth's frames are the
    images written."""
    if raw:  # a small camera, its size given by the undistortion map's header
        full_w, full_h = 64, 48
        K_full = np.array([[40.0, 0, 31.2], [0, 41.0, 24.3], [0, 0, 1.0]])
    else:  # the Ladybug3's 1616 x 1232 (K_cam5.csv as published, about)
        full_w, full_h = 1616, 1232
        K_full = np.array([[399.433184, 0, 826.361952], [0, 399.433184, 621.668624], [0, 0, 1.0]])
    t0 = 1328200000000000  # microseconds
    t_ns, T_map_ego = drive(n, 5.0, t0 * 1000, speed=1.2, seed=1)
    t_us = t_ns // 1000
    t_ns = t_us * 1000
    sdir = base / date
    (sdir / "ground_truth").mkdir(parents=True)
    # NCLT's quirks (README, "Published formats as they are"): the file starts with a row of
    # NaN, and rows with a utime and six NaN (no solution then) stand among the others, as
    # published loaders read them (they keep ~isnan(poses).any(axis=1)); here they are extra
    # rows between two solutions, so the truth is the solutions' drive
    rows = ["nan,nan,nan,nan,nan,nan,nan"]
    # ground truth at 100 Hz (as NCLT's) around the images at 5 Hz; body and world z down
    g_ns, g_T = drive(20 * n + 40, 100.0, t0 * 1000 - 200_000_000, speed=1.2, seed=1)
    # the drive was generated from a start 0.2 s earlier: re-sample the truth at the images
    T_map_ego = _resample(g_ns, g_T, t_ns)
    for k, (tt, T) in enumerate(zip(g_ns // 1000, g_T, strict=True)):
        W = FLIP @ T @ FLIP  # world (z down) <- body (z down)
        r, p, y = rpy_of(W[:3, :3])
        rows.append(f"{tt},{W[0, 3]:.9f},{W[1, 3]:.9f},{W[2, 3]:.9f},{r:.12f},{p:.12f},{y:.12f}")
        if k % 37 == 5:
            rows.append(f"{tt + 4000},nan,nan,nan,nan,nan,nan")
    (sdir / "ground_truth" / f"groundtruth_{date}.csv").write_text("\n".join(rows) + "\n")
    pdir = base / "cam_params"
    pdir.mkdir(exist_ok=True)
    (pdir / "K_cam5.csv").write_text(
        "\n".join(",".join(f"{v:.6f}" for v in row) for row in K_full) + "\n"
    )
    (pdir / "x_lb3_c5.csv").write_text(",".join(f"{v}" for v in X_LB3_C5) + "\n")
    # NCLT's project_vel_to_cam.py: pixel = K @ inv(T_lb3_c) @ inv(T_body_lb3) @ p_body on the
    # (undistorted) image as stored: the x_lb3_c frame is the optical frame of the sideways image
    T_body_cam = ssc(*X_BODY_LB3) @ ssc(*X_LB3_C5)
    T_ego_cam_side = FLIP @ T_body_cam
    # turned upright (clockwise): x' = -y, y' = x of the sideways image's optical frame
    R_turn = np.array([[0, 1.0, 0], [-1.0, 0, 0], [0, 0, 1.0]])
    cam = "Cam5"
    if raw:
        w, h = full_w, full_h
        K_side = K_full
        folder = sdir / "lb3" / cam
        # a mild barrel distortion, given as NCLT does: per undistorted pixel, the distorted one
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        xn, yn = (uu - K_full[0, 2]) / K_full[0, 0], (vv - K_full[1, 2]) / K_full[1, 1]
        r2 = xn**2 + yn**2
        ud = K_full[0, 0] * xn * (1 + 0.05 * r2) + K_full[0, 2]
        vd = K_full[1, 1] * yn * (1 + 0.05 * r2) + K_full[1, 2]
        lines = [f"{w},{h}"]
        lines += [
            f"{int(v)} {int(u)} {vd[v, u]:.6f} {ud[v, u]:.6f}" for v in range(h) for u in range(w)
        ]
        (pdir / f"U2D_{cam}_1616X1232.txt").write_text("\n".join(lines) + "\n")
    else:
        s = 0.0625  # undistorted and scaled, as lb3_u_s_384 is (101 x 77 here)
        w, h = round(full_w * s), round(full_h * s)
        K_side = np.array(
            [
                [K_full[0, 0] * s, 0, (K_full[0, 2] + 0.5) * s - 0.5],
                [0, K_full[1, 1] * s, (K_full[1, 2] + 0.5) * s - 0.5],
                [0, 0, 1.0],
            ]
        )
        folder = sdir / "lb3_u_s_384" / cam
    folder.mkdir(parents=True)
    K_up = np.array(
        [[K_side[1, 1], 0, h - 1 - K_side[1, 2]], [0, K_side[0, 0], K_side[0, 2]], [0, 0, 1.0]]
    )
    T_up = T_ego_cam_side.copy()
    T_up[:3, :3] = T_ego_cam_side[:3, :3] @ R_turn
    truth = CameraTruth(K_up, T_up, h, w)  # upright: h wide, w tall
    for k, tt in enumerate(t_us[: n - missing_last]):
        up = texture(w, h, 7 * k + 3)  # the upright image (h wide, w tall)
        side = cv2.rotate(up, cv2.ROTATE_90_COUNTERCLOCKWISE)  # as recorded
        if raw:
            # distort: the recorded pixel at (ud, vd) shows the undistorted pixel (u, v); write
            # the sideways image through the inverse by sampling the ideal image at the
            # undistorted position of every recorded pixel (a fine search is not needed for the
            # mild distortion: one fixed-point step)
            vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
            xd, yd = (uu - K_full[0, 2]) / K_full[0, 0], (vv - K_full[1, 2]) / K_full[1, 1]
            xu, yu = xd.copy(), yd.copy()
            for _ in range(10):
                r2 = xu**2 + yu**2
                xu, yu = xd / (1 + 0.05 * r2), yd / (1 + 0.05 * r2)
            mx = (xu * K_full[0, 0] + K_full[0, 2]).astype(np.float32)
            my = (yu * K_full[1, 1] + K_full[1, 2]).astype(np.float32)
            recorded = cv2.remap(side, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            ok, buf = cv2.imencode(".tiff", recorded)
            name = f"{tt}.tiff"
        else:
            ok, buf = cv2.imencode(".jpg", side, [cv2.IMWRITE_JPEG_QUALITY, 98])
            name = f"{tt}.jpg"
        assert ok
        (folder / name).write_bytes(buf.tobytes())
        truth.images.append(up)
        truth.source_bytes.append(buf.tobytes())
        truth.t_ns.append(int(tt) * 1000)
    kept = n - missing_last
    nan_rows = sum(row.endswith("nan,nan,nan,nan,nan,nan") for row in rows)
    return Truth(
        base, date, f"nclt_{date}", t_ns[:kept], T_map_ego[:kept], True, {cam: truth}, nan_rows
    )


def _resample(g_ns: np.ndarray, g_T: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """Truth at ``t_ns``: linear in translation, the rotation's axis-angle step scaled (exact
    for the generator's slowly varying drive to well below the tolerances)."""
    out = np.zeros((t_ns.size, 4, 4))
    for k, t in enumerate(t_ns):
        j = int(np.searchsorted(g_ns, t, side="right") - 1)
        a = (t - g_ns[j]) / (g_ns[j + 1] - g_ns[j])
        d = g_T[j][:3, :3].T @ g_T[j + 1][:3, :3]
        rvec, _ = cv2.Rodrigues(d)
        R = g_T[j][:3, :3] @ cv2.Rodrigues(rvec * a)[0]
        out[k] = hom(R, (1 - a) * g_T[j][:3, 3] + a * g_T[j + 1][:3, 3])
    return out


# ----------------------------------------------------------------------------------- Oxford
# RobotCar SDK: extrinsics/<sensor>.txt "x y z roll pitch yaw", built as build_se3_transform
# (R = Rz(yaw) Ry(pitch) Rx(roll); vehicle frame x fwd, y right, z down), means two things:
# - ins.txt (and the lasers'): the sensor's pose in the vehicle frame, p_vehicle = T p_ins
#   (build_pointcloud.py);
# - a camera's: vehicle -> camera, G_camera_vehicle, p_camera = T p_vehicle
#   (project_laser_into_camera.py: G_camera_posesource = G_camera_vehicle * build(ins.txt));
# models/<camera>.txt: "fx fy cx cy", then the 4x4 G_camera_image (image/optical -> camera), and
# a point projects as CameraModel.project does: K, pinhole of inv(G_camera_image) p_camera.
# The mono cameras' files as published in the SDK:
EXT_MONO = {
    "mono_rear": (-2.0582, 0.0894, 0.3675, -0.0119, -0.2498, 3.1283),
    "mono_left": (-0.0905, 1.6375, 0.2803, 0.2079, -0.2339, 1.2321),
    "mono_right": (-0.2587, -1.6810, 0.3226, -0.1961, -0.2469, -1.2675),
}
EXT_MONO_REAR = EXT_MONO["mono_rear"]
EXT_INS = (-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050)  # the SDK's, about
G_CAMERA_IMAGE = np.array([[0, 0, 1.0, 0], [1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])


def build_se3(xyzrpy) -> np.ndarray:
    """The SDK's ``build_se3_transform``: ``x y z roll pitch yaw`` -> 4x4."""
    x, y, z, roll, pitch, yaw = xyzrpy
    return hom(rz(yaw) @ ry(pitch) @ rx(roll), (x, y, z))


def write_oxford(
    base: Path,
    run: str = "2019-01-11-12-26-55",
    n: int = 24,
    rect: bool = False,
    stereo: bool = False,
    camera: str = "mono_rear",
    also: tuple[str, ...] = (),
    missing_last: dict[str, int] | None = None,
    listed: bool = True,
):
    """``base/<run>/`` with ``<camera>/<us>.png`` (Bayer RGGB, one channel) or
    ``<camera>_rect/<us>.png`` (colour), ``<camera>.timestamps`` and ``gps/ins.csv`` at 50 Hz;
    ``base/models/<camera>.txt`` (+ ``<camera>_distortion_lut.bin``) and
    ``base/extrinsics/{<camera>,ins}.txt``; ``camera``: one of ``EXT_MONO`` (the SDK's published
    extrinsics). ``stereo``: the Bumblebee's centre camera instead: ``stereo/centre/<us>.png``
    (Bayer GBRG), ``stereo.timestamps``, model ``stereo_narrow_left``, extrinsics ``stereo.txt``
    (the vehicle frame's origin).

    ``also``: more mono cameras (of ``EXT_MONO``) written the same way, the m-th exposed
    ``150 * m`` us after the first. ``missing_last``: camera -> how many of its last images are
    missing; ``listed``: whether its ``.timestamps`` still lists them (a chunk not downloaded)
    or ends with its images (the camera stopped). The truth's frames (``t_ns``, ``T_map_ego``:
    the first camera's stamps) are those every camera has; each camera's truth holds the images
    written, with their stamps."""
    if stereo and also:
        raise ValueError("also: mono cameras beside a mono camera")
    missing_last = missing_last or {}
    w, h = 48, 32
    fx, fy, cx, cy = 30.0, 31.0, 23.4, 15.8
    t0_us = 1547209615000000
    # images at ~16 Hz with jitter: stamps that fall between INS samples
    rng = np.random.default_rng(3)
    t_us = t0_us + 400_000 + np.cumsum(rng.integers(58_000, 67_000, n))
    t_ns = t_us * 1000
    g_ns, g_T_vehicle_rep = drive(int((t_us[-1] - t0_us) / 20_000) + 30, 50.0, t0_us * 1000, 4.0, 2)
    T_map_ego = _resample(g_ns, g_T_vehicle_rep, t_ns)
    sdir = base / run
    (sdir / "gps").mkdir(parents=True)
    T_v_ins = build_se3(EXT_INS)  # the INS's pose in the vehicle frame
    head = (
        "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
        "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
    )
    rows = [head]
    # Oxford's quirk (README, "Published files as they are"): rows whose ins_status is not
    # INS_SOLUTION_GOOD stand among the others (the INS aligning at the start, a poor GPS
    # agreement later), with numbers the RobotCar SDK reads like any other row's
    statuses: dict[str, int] = {}
    for k, (tt, T) in enumerate(zip(g_ns // 1000, g_T_vehicle_rep, strict=True)):
        status = (
            "INS_ALIGNMENT_COMPLETE"
            if k < 3
            else "INS_BAD_GPS_AGREEMENT"
            if k % 29 == 11
            else "INS_SOLUTION_GOOD"
        )
        statuses[status] = statuses.get(status, 0) + 1
        T_ned_vehicle = FLIP @ T @ FLIP
        T_ned_ins = T_ned_vehicle @ T_v_ins
        T_ned_ins[:3, 3] += (5735400.0, 620000.0, -110.0)  # UTM northing, easting; 110 m up
        r, p, y = rpy_of(T_ned_ins[:3, :3])
        n_, e_, d_ = T_ned_ins[:3, 3]
        rows.append(
            f"{tt},{status},51.76,-1.26,110.0,{n_:.6f},{e_:.6f},{d_:.6f},30U,"
            f"0,0,0,{r:.9f},{p:.9f},{y:.9f}"
        )
    (sdir / "gps" / "ins.csv").write_text("\n".join(rows) + "\n")
    mdir, edir = base / "models", base / "extrinsics"
    mdir.mkdir(exist_ok=True)
    edir.mkdir(exist_ok=True)
    (edir / "ins.txt").write_text(" ".join(f"{v}" for v in EXT_INS) + "\n")
    # the SDK's bilinear LUT: per undistorted pixel (row-major), the distorted x, then y
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    xn, yn = (uu - cx) / fx, (vv - cy) / fy
    r2 = xn**2 + yn**2
    lut = np.stack(
        [(fx * xn * (1 + 0.04 * r2) + cx).ravel(), (fy * yn * (1 + 0.04 * r2) + cy).ravel()]
    )
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    cams: dict[str, CameraTruth] = {}
    for ci, name in enumerate((camera, *also)):
        folder_name, ts_name, model, ext_name = (
            ("stereo/centre", "stereo", "stereo_narrow_left", "stereo")
            if stereo
            else (name, name, name, name)
        )
        ext_cam = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0) if stereo else EXT_MONO[name]
        cam_us = t_us + 150 * ci
        cam_name = "stereo_centre" if stereo else name
        written = n - missing_last.get(cam_name, 0)
        ts_rows = cam_us if listed else cam_us[:written]
        (sdir / f"{ts_name}.timestamps").write_text("".join(f"{t} 1\n" for t in ts_rows))
        (mdir / f"{model}.txt").write_text(
            f"{fx} {fy} {cx} {cy}\n"
            + "".join(" ".join(f"{v:g}" for v in r) + "\n" for r in G_CAMERA_IMAGE)
        )
        lut.astype(np.float64).tofile(mdir / f"{model}_distortion_lut.bin")
        (edir / f"{ext_name}.txt").write_text(" ".join(f"{v}" for v in ext_cam) + "\n")
        T_v_cam = inv(build_se3(ext_cam))  # the file is G_camera_vehicle: the pose is its inverse
        cam = CameraTruth(K, FLIP @ T_v_cam @ G_CAMERA_IMAGE, w, h)
        folder = sdir / (f"{folder_name}_rect" if rect else folder_name)
        folder.mkdir(parents=True)
        for k, tt in enumerate(cam_us[:written]):
            ideal = texture(h, w, 11 * k + 5 + 1000 * ci)  # BGR, undistorted
            if rect:
                data = _png(ideal)
            else:
                # distort (the LUT's inverse by fixed-point steps), then mosaic RGGB: row 0 R G
                # R G, row 1 G B G B
                xd, yd = (uu - cx) / fx, (vv - cy) / fy
                xu, yu = xd.copy(), yd.copy()
                for _ in range(10):
                    r2 = xu**2 + yu**2
                    xu, yu = xd / (1 + 0.04 * r2), yd / (1 + 0.04 * r2)
                mx = (xu * fx + cx).astype(np.float32)
                my = (yu * fy + cy).astype(np.float32)
                dist = cv2.remap(ideal, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
                b, g, r = dist[..., 0], dist[..., 1], dist[..., 2]
                mosaic = np.empty((h, w), np.uint8)
                first, second = (g, b), (r, g)  # GBRG: row 0 G B G B, row 1 R G R G
                if not stereo:
                    first, second = (r, g), (g, b)
                mosaic[0::2, 0::2] = first[0][0::2, 0::2]
                mosaic[0::2, 1::2] = first[1][0::2, 1::2]
                mosaic[1::2, 0::2] = second[0][1::2, 0::2]
                mosaic[1::2, 1::2] = second[1][1::2, 1::2]
                data = _png(mosaic)
            (folder / f"{tt}.png").write_bytes(data)
            cam.images.append(ideal)
            cam.source_bytes.append(data)
            cam.t_ns.append(int(tt) * 1000)
        cams[cam_name] = cam
    kept = min(len(c.images) for c in cams.values())
    return Truth(base, run, f"oxford_{run}", t_ns[:kept], T_map_ego[:kept], True, cams, 0, statuses)

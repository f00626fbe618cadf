"""Geometry of the synthetic rig: cameras, a planar path, a textured ground plane and its views.

Convention: map frame z up with the ground at z = 0; ego frame REP-103 on the ground under the
robot; cameras optical (x right, y down, z forward); ``T_ego_cam`` maps camera into ego.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import DEFAULT_CAMERAS, CameraCalibration, RigCalibration
from ..geometry import planar_T, se3_inverse

# name -> (x, y, z) in ego (m), yaw (deg, left positive), pitch down (deg)
_MOUNTS = {
    "cam_front_left": ((0.30, 0.06, 0.50), 0.0, 25.0),
    "cam_front_right": ((0.30, -0.06, 0.50), 0.0, 25.0),
    "cam_left": ((0.10, 0.15, 0.50), 65.0, 25.0),
    "cam_right": ((0.10, -0.15, 0.50), -65.0, 25.0),
}


def optical_rotation(yaw_deg: float, pitch_down_deg: float) -> np.ndarray:
    """``R_ego_cam`` (3, 3) of an optical camera looking along yaw, tilted down by pitch."""
    psi, phi = np.radians(yaw_deg), np.radians(pitch_down_deg)
    z = np.array([np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), -np.sin(phi)])
    x = np.array([np.sin(psi), -np.cos(psi), 0.0])
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def default_rig_calibration(width: int = 1152, height: int = 720) -> RigCalibration:
    """The synthetic rig's calibration: pinhole cameras (zero distortion), ~96 deg horizontal FOV."""
    cams = []
    f = 520.0 * width / 1152.0
    for name in DEFAULT_CAMERAS:
        xyz, yaw, pitch = _MOUNTS[name]
        t = np.eye(4)
        t[:3, :3] = optical_rotation(yaw, pitch)
        t[:3, 3] = xyz
        k = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
        cams.append(CameraCalibration(name, width, height, k, np.zeros(5), "plumb_bob", t))
    return RigCalibration(tuple(cams), source="synthetic rig")


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Piecewise constant (v, omega) commands, integrated in closed form (exact arcs).

    ``t0_ns`` start; per segment: start offset ``seg_t_s`` (K,), start pose ``seg_x, seg_y, seg_yaw``,
    and commands ``seg_v`` (m/s), ``seg_w`` (rad/s). Ends at ``duration_s``.
    """

    t0_ns: int
    duration_s: float
    seg_t_s: np.ndarray
    seg_x: np.ndarray
    seg_y: np.ndarray
    seg_yaw: np.ndarray
    seg_v: np.ndarray
    seg_w: np.ndarray

    def planar_at(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, yaw)`` (N,) at stamps (N,) int64."""
        t = (np.asarray(t_ns, dtype=np.int64) - self.t0_ns).astype(np.float64) / 1e9
        k = np.clip(np.searchsorted(self.seg_t_s, t, side="right") - 1, 0, len(self.seg_t_s) - 1)
        tau = t - self.seg_t_s[k]
        v, w, th0 = self.seg_v[k], self.seg_w[k], self.seg_yaw[k]
        th = th0 + w * tau
        small = np.abs(w) < 1e-12
        ws = np.where(small, 1.0, w)
        x = self.seg_x[k] + np.where(
            small, v * tau * np.cos(th0), v / ws * (np.sin(th) - np.sin(th0))
        )
        y = self.seg_y[k] + np.where(
            small, v * tau * np.sin(th0), -v / ws * (np.cos(th) - np.cos(th0))
        )
        return x, y, th

    def T_map_ego(self, t_ns: np.ndarray) -> np.ndarray:
        """True poses ``(N, 4, 4)`` at stamps ``(N,)``."""
        return planar_T(*self.planar_at(t_ns))

    def path_length_m(self) -> float:
        dur = np.diff(np.append(self.seg_t_s, self.duration_s))
        return float(np.sum(np.abs(self.seg_v) * dur))


def make_trajectory(
    duration_s: float,
    seed: int = 0,
    t0_ns: int = 1_700_000_000_000_000_000,
    radius_m: float = 12.0,
    quantum_s: float = 0.05,
) -> Trajectory:
    """A random path of straight runs, arcs, turns in place and stops, kept within ``radius_m``.

    Speeds 0-0.55 m/s and yaw rates up to 40 deg/s, like the ZJH-VO robot. Segment lengths are
    multiples of ``quantum_s`` so that, sampled at ``1 / quantum_s`` Hz, every sample interval has
    constant commands: SE(3) interpolation of those samples is then exact in yaw and within the
    arc's sagitta (< 0.1 mm) in position, which makes the truth of a test unambiguous.
    """
    rng = np.random.default_rng(seed)
    ts: list[float] = []
    xs: list[float] = []
    ys: list[float] = []
    ths: list[float] = []
    vs: list[float] = []
    ws: list[float] = []
    t, x, y, th = 0.0, 0.0, 0.0, 0.0
    while t < duration_s:
        kind = rng.choice(["straight", "arc", "turn", "stop"], p=[0.45, 0.27, 0.18, 0.10])
        dist = np.hypot(x, y)
        if kind == "straight":
            v, w, d = rng.uniform(0.3, 0.55), 0.0, rng.uniform(4.0, 12.0)
        elif kind == "arc":
            v, w, d = (
                rng.uniform(0.2, 0.45),
                np.radians(rng.uniform(8, 25)) * rng.choice([-1, 1]),
                rng.uniform(3, 8),
            )
        elif kind == "turn":
            v, w, d = (
                0.0,
                np.radians(rng.uniform(15, 40)) * rng.choice([-1, 1]),
                rng.uniform(1.0, 3.0),
            )
        else:
            v, w, d = 0.0, 0.0, rng.uniform(0.5, 2.0)
        if dist > radius_m * 0.6 and v > 0:
            # head home: turn in place towards the origin first
            bearing = np.arctan2(-y, -x)
            err = (bearing - th + np.pi) % (2 * np.pi) - np.pi
            if abs(err) > np.radians(20):
                v, w = 0.0, np.sign(err) * np.radians(35)
                d = abs(err) / np.radians(35)
            else:
                w = 0.0
        d = max(quantum_s, round(d / quantum_s) * quantum_s) if quantum_s > 0 else d
        for lst, val in ((ts, t), (xs, x), (ys, y), (ths, th), (vs, v), (ws, w)):
            lst.append(val)
        if abs(w) < 1e-12:
            x, y = x + v * d * np.cos(th), y + v * d * np.sin(th)
        else:
            x = x + v / w * (np.sin(th + w * d) - np.sin(th))
            y = y - v / w * (np.cos(th + w * d) - np.cos(th))
        th = th + w * d
        t += d
    arr = [np.asarray(a, dtype=np.float64) for a in (ts, xs, ys, ths, vs, ws)]
    return Trajectory(t0_ns, float(duration_s), *arr)


class GroundTexture:
    """A colour texture on the ground plane z = 0, covering ``[-half, half]^2`` metres."""

    def __init__(self, half_extent_m: float = 20.0, res_m: float = 0.02, seed: int = 0) -> None:
        rng = np.random.default_rng(seed + 1000)
        n = round(2 * half_extent_m / res_m)
        img = np.zeros((n, n, 3), np.float32)
        for cells, amp in ((8, 0.35), (32, 0.3), (128, 0.25), (512, 0.2), (n // 2, 0.12)):
            small = rng.random((cells, cells, 3)).astype(np.float32)
            img += amp * cv2.resize(small, (n, n), interpolation=cv2.INTER_CUBIC)
        img = (img - img.min()) / (img.max() - img.min())
        tex = (img * 235 + 10).astype(np.uint8)
        # painted lines every 2.5 m, like a garage floor
        step, width = round(2.5 / res_m), max(1, round(0.08 / res_m))
        for k in range(width):
            tex[:, k::step] = (240, 240, 240)
            tex[k::step, :] = (200, 220, 40)
        tex.setflags(write=False)  # shared by ground_texture's cache
        self.image = tex
        self.res_m = res_m
        self.half = half_extent_m
        # texture pixel (col, row) -> map (x, y): x = -half + col*res, y = half - row*res
        self.A_map_tex = np.array(
            [[res_m, 0, -half_extent_m], [0, -res_m, half_extent_m], [0, 0, 1]]
        )


@functools.lru_cache(maxsize=4)
def ground_texture(half_extent_m: float, res_m: float, seed: int) -> GroundTexture:
    """A ``GroundTexture``, made once per process for the same arguments (it is read-only, and
    a 54 m texture at 2 cm takes ~0.8 s to make)."""
    return GroundTexture(half_extent_m, res_m, seed)


def ground_mask(cam: CameraCalibration, max_range_m: float = 40.0) -> np.ndarray:
    """``(H, W)`` bool: pixels whose ray meets the ground within ``max_range_m`` (planar robot)."""
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rays = (
        np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).astype(np.float64)
        @ np.linalg.inv(cam.K).T
    )
    d = rays @ cam.T_ego_cam[:3, :3].T
    h = cam.T_ego_cam[2, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -h / d[:, 2]
        reach = np.hypot(d[:, 0] * s, d[:, 1] * s)
    ok = (d[:, 2] < -1e-6) & (reach < max_range_m)
    return ok.reshape(cam.height, cam.width)


def render_view(
    tex: GroundTexture,
    cam: CameraCalibration,
    T_map_ego: np.ndarray,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """The ``(H, W, 3)`` uint8 BGR image camera ``cam`` sees of the ground at pose ``T_map_ego``."""
    T_cam_map = se3_inverse(T_map_ego @ cam.T_ego_cam)
    H_img_map = cam.K @ np.column_stack([T_cam_map[:3, 0], T_cam_map[:3, 1], T_cam_map[:3, 3]])
    H = H_img_map @ tex.A_map_tex
    img = cv2.warpPerspective(
        tex.image,
        H,
        (cam.width, cam.height),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(90, 60, 40),
    )
    if mask is None:
        mask = ground_mask(cam)
    img[~mask] = (235, 206, 135)
    return img

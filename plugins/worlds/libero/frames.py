"""Rigid transforms at the simulator boundary (numpy only).

Conventions: the project's robot frame is the robot's base (`robot0_base`,
metres, z up); quaternions leave here as xyzw. MuJoCo cameras look along
their -z with y up (OpenGL); the project's camera frame is OpenCV's (x right,
y down, z forward): R_cv = R_gl @ diag(1, -1, -1).
"""

from __future__ import annotations

import math

import numpy as np

GL_TO_CV = np.diag([1.0, -1.0, -1.0])


def homogeneous(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def invert(t: np.ndarray) -> np.ndarray:
    r = t[:3, :3]
    return homogeneous(r.T, -r.T @ t[:3, 3])


def quat_xyzw(r: np.ndarray) -> list[float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w >= 0."""
    m = r
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return [float(v) for v in q]


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Extrinsic roll, pitch, yaw about the fixed x, y, z axes:
    R = Rz(yaw) Ry(pitch) Rx(roll), the interface's `EndEffectorDeltas`."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis * angle of a rotation matrix, angle in [0, pi]."""
    cos = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    angle = math.acos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-9:
        # angle = pi: the axis is the eigenvector of eigenvalue 1.
        w, v = np.linalg.eigh((r + r.T) / 2.0)
        axis = v[:, np.argmax(w)]
        return axis * angle
    return axis / n * angle


def axis_angle_matrix(v: np.ndarray) -> np.ndarray:
    """The rotation of rotation vector `v` (axis * angle), Rodrigues' formula."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = np.asarray(v) / angle
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def lift_pixels(depth: np.ndarray, rows: np.ndarray, cols: np.ndarray, camera: dict, world_from_cam: np.ndarray) -> np.ndarray:
    """The points (..., 3) that pixels (`rows`, `cols`) at `depth` (metres
    along the optical axis) are, through the observation's `camera` (fx, fy,
    cx, cy) and the camera's pose `world_from_cam` (OpenCV axes)."""
    rays = np.stack([(cols - camera["cx"]) / camera["fx"], (rows - camera["cy"]) / camera["fy"], np.ones_like(depth)], axis=-1)
    return (rays * depth[..., None]) @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]

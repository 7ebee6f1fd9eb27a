"""The robot as `pvla robot export` writes it: a cuRobo robot configuration
(format 2.0) and the URDF it names, read with the standard library and
PyYAML, with numpy forward kinematics and collision spheres.

Only what the exported files hold is read: a serial chain of revolute or
prismatic joints from `base_link`, fixed joints (the tool frame), and the
configuration's `collision_spheres`, `cspace.joint_names` and
`cspace.default_joint_position`. Anything else in the files is a
`RobotFileError` naming the file and what was wrong.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import yaml


class RobotFileError(ValueError):
    """An exported robot file that cannot be read."""


@dataclass
class Joint:
    name: str
    kind: str  # revolute, prismatic, fixed
    parent: str
    child: str
    origin: np.ndarray  # 4x4, parent link -> joint frame
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float


def rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """URDF roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y))
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    t = 1.0 - c
    return np.array(
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    )


def _floats(text: str | None, n: int, where: str) -> np.ndarray:
    try:
        values = [float(v) for v in (text or "").split()]
    except ValueError as e:
        raise RobotFileError(f"{where}: {e}") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise RobotFileError(f"{where}: expected {n} finite numbers, got {text!r}")
    return np.array(values)


class Robot:
    """A serial chain with collision spheres, from exported files."""

    def __init__(self, config_path: str):
        self.config_path = config_path
        try:
            with open(config_path) as f:
                config = yaml.safe_load(f)
            k = config["robot_cfg"]["kinematics"]
            if float(k["format_version"]) != 2.0:
                raise RobotFileError(f"{config_path}: format_version {k['format_version']}, expected 2.0")
            root = os.path.join(os.path.dirname(config_path), k.get("asset_root_path", "."))
            self.urdf_path = os.path.join(root, k["urdf_path"]) if not os.path.isabs(k["urdf_path"]) else k["urdf_path"]
            self.base_link = k["base_link"]
            self.tool_frame = k["tool_frames"][0]
            self.joint_names = list(k["cspace"]["joint_names"])
            self.default_position = np.array(k["cspace"]["default_joint_position"], dtype=float)
            spheres = k.get("collision_spheres") or {}
        except (OSError, KeyError, TypeError, IndexError, yaml.YAMLError) as e:
            raise RobotFileError(f"{config_path}: {type(e).__name__}: {e}") from None
        self._read_urdf()
        # Spheres as (link index in self.link_order, centre, radius).
        self.sphere_links, centers, radii = [], [], []
        for link, items in spheres.items():
            if link not in self.link_index:
                raise RobotFileError(f"{config_path}: collision_spheres names link `{link}`, not in {self.urdf_path}")
            for s in items:
                centers.append([float(c) for c in s["center"]])
                radii.append(float(s["radius"]))
                self.sphere_links.append(self.link_index[link])
        self.sphere_centers = np.array(centers).reshape(-1, 3)
        self.sphere_radii = np.array(radii)
        self.sphere_links = np.array(self.sphere_links, dtype=int)

    def _read_urdf(self) -> None:
        try:
            tree = ET.parse(self.urdf_path)
        except (OSError, ET.ParseError) as e:
            raise RobotFileError(f"{self.urdf_path}: {e}") from None
        joints = {}
        for j in tree.getroot().iter("joint"):
            name = j.get("name")
            where = f"{self.urdf_path}: joint `{name}`"
            kind = j.get("type")
            if kind not in ("revolute", "prismatic", "fixed"):
                raise RobotFileError(f"{where}: type `{kind}` is not revolute, prismatic or fixed")
            origin = j.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else "0 0 0", 3, where + " origin xyz")
            rpy = _floats(origin.get("rpy", "0 0 0") if origin is not None else "0 0 0", 3, where + " origin rpy")
            frame = np.eye(4)
            frame[:3, :3] = rpy_matrix(*rpy)
            frame[:3, 3] = xyz
            axis = np.zeros(3)
            lower = upper = velocity = 0.0
            if kind != "fixed":
                axis = _floats(j.find("axis").get("xyz"), 3, where + " axis")
                axis = axis / np.linalg.norm(axis)
                limit = j.find("limit")
                lower, upper, velocity = (float(limit.get(a)) for a in ("lower", "upper", "velocity"))
            joints[j.find("child").get("link")] = Joint(
                name, kind, j.find("parent").get("link"), j.find("child").get("link"), frame, axis, lower, upper, velocity
            )
        # Walk from the tool frame back to the base: the chain.
        chain, link = [], self.tool_frame
        while link != self.base_link:
            if link not in joints:
                raise RobotFileError(f"{self.urdf_path}: link `{link}` has no parent joint on the way to `{self.base_link}`")
            chain.append(joints[link])
            link = joints[link].parent
        self.chain = list(reversed(chain))
        moving = [j.name for j in self.chain if j.kind != "fixed"]
        if moving != self.joint_names:
            raise RobotFileError(
                f"{self.config_path}: cspace.joint_names {self.joint_names} are not the chain's joints {moving}"
            )
        self.link_order = [self.base_link] + [j.child for j in self.chain]
        self.link_index = {l: i for i, l in enumerate(self.link_order)}
        active = [j for j in self.chain if j.kind != "fixed"]
        self.lower = np.array([j.lower for j in active])
        self.upper = np.array([j.upper for j in active])
        self.velocity = np.array([j.velocity for j in active])

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def link_frames(self, q: np.ndarray):
        """Base-frame 4x4 pose of every link in `link_order`, and for each
        moving joint its world axis and origin (for the Jacobian)."""
        frames = [np.eye(4)]
        axes, origins = [], []
        i = 0
        for j in self.chain:
            t = frames[-1] @ j.origin
            motion = np.eye(4)
            if j.kind == "revolute":
                axes.append(t[:3, :3] @ j.axis)
                origins.append(t[:3, 3].copy())
                motion[:3, :3] = axis_angle(j.axis, q[i])
                i += 1
            elif j.kind == "prismatic":
                axes.append(t[:3, :3] @ j.axis)
                origins.append(None)
                motion[:3, 3] = j.axis * q[i]
                i += 1
            frames.append(t @ motion)
        return frames, axes, origins

    def tool_pose(self, q: np.ndarray) -> np.ndarray:
        return self.link_frames(q)[0][-1]

    def jacobian(self, q: np.ndarray):
        """Tool pose and its 6 x n geometric Jacobian (linear; angular)."""
        frames, axes, origins = self.link_frames(q)
        tool = frames[-1]
        p = tool[:3, 3]
        jac = np.zeros((6, self.dof))
        for k, (a, o) in enumerate(zip(axes, origins)):
            if o is None:
                jac[:3, k] = a
            else:
                jac[:3, k] = np.cross(a, p - o)
                jac[3:, k] = a
        return tool, jac

    def spheres(self, q: np.ndarray):
        """Base-frame sphere centres (m x 3) and radii."""
        frames = self.link_frames(q)[0]
        stacked = np.stack([frames[l] for l in self.sphere_links]) if len(self.sphere_links) else np.zeros((0, 4, 4))
        centers = np.einsum("kij,kj->ki", stacked[:, :3, :3], self.sphere_centers) + stacked[:, :3, 3]
        return centers, self.sphere_radii


def curobo_robot_config(config_path: str) -> dict:
    """The exported configuration as the dict cuRobo's `MotionPlannerCfg.create`
    takes, with `urdf_path` and `asset_root_path` made absolute: cuRobo
    resolves relative ones against its own packaged assets, not against the
    file that names them."""
    try:
        with open(config_path) as f:
            config = yaml.safe_load(f)
        k = config["robot_cfg"]["kinematics"]
    except (OSError, KeyError, TypeError, yaml.YAMLError) as e:
        raise RobotFileError(f"{config_path}: {type(e).__name__}: {e}") from None
    here = os.path.dirname(os.path.abspath(config_path))
    root = os.path.normpath(os.path.join(here, k.get("asset_root_path") or "."))
    k["asset_root_path"] = root
    k["urdf_path"] = os.path.normpath(os.path.join(root, k["urdf_path"]))
    return config


def _main() -> None:
    """`python3 robot.py CONFIG`: a JSON list of joint vectors on stdin, the
    tool frame's positions (a JSON list of [x, y, z]) on stdout. What the
    exported-files test compares with pvla-motion."""
    import json
    import sys

    robot = Robot(sys.argv[1])
    qs = json.load(sys.stdin)
    json.dump([robot.tool_pose(np.array(q, dtype=float))[:3, 3].tolist() for q in qs], sys.stdout)


if __name__ == "__main__":
    _main()

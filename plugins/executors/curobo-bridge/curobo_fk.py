#!/usr/bin/env python3
"""Forward kinematics of the exported robot in cuRobo (v0.8's API; PyPI
`curobo-metal` or real cuRobo), loaded the way the sidecar loads it.

    python curobo_fk.py robot/wx250s.yml < joints.json > tool_poses.json

stdin: a JSON list of joint vectors (the configuration's `cspace.joint_names`
order); stdout: a JSON list of `{"position": [x, y, z], "quaternion_wxyz":
[w, x, y, z]}` of the tool frame, robot base frame. What `examples/fk.rs`
compares with pvla-motion. The planner is built with
`MotionPlannerCfg.create(curobo_robot_config(path))` as in `sidecar.py`, so a file that
loads here loads there.
"""

from __future__ import annotations

import json
import os
import sys


def main() -> None:
    import torch
    from curobo.motion_planner import MotionPlanner, MotionPlannerCfg
    from curobo.types import DeviceCfg, JointState

    config_path = sys.argv[1]
    device = torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    device_cfg = DeviceCfg(device)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from robot import curobo_robot_config

    config = curobo_robot_config(config_path)
    planner = MotionPlanner(MotionPlannerCfg.create(config, device_cfg=device_cfg, use_cuda_graph=False))
    tool = planner.tool_frames[-1]
    qs = json.load(sys.stdin)
    positions = torch.tensor(qs, dtype=device_cfg.dtype, device=device_cfg.device)
    state = planner.compute_kinematics(JointState.from_position(positions, list(planner.joint_names)))
    pose = state.tool_poses.get_link_pose(tool)
    xyz = pose.position.reshape(-1, 3).cpu().tolist()
    wxyz = pose.quaternion.reshape(-1, 4).cpu().tolist()
    json.dump([{"position": p, "quaternion_wxyz": q} for p, q in zip(xyz, wxyz)], sys.stdout)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""The lockstep job of `doggy-rt start --lockstep --no-camera --policy doggybot_gru.toml`,
done the way MuJoCo deployment scripts usually do it: one Python loop with MuJoCo's Python
bindings and onnxruntime.

Same MJCF (hal/mujoco/models/go2_doggybot.xml), PD at 500 Hz (one mj_step of 2 ms per PD
tick, tau = kp (q* - q) - kd dq clamped to the actuator range), policy at 50 Hz: a 2 s
linear ramp to the default pose and a 1 s hold (the spec's stand phase), then the GRU-256
ONNX policy on the 56-value observation (gyro, projected gravity, joint positions and
velocities, previous action, target terms, command), hidden state carried.

Prints one JSON line: {"sim_s", "wall_s", "realtime_factor", "physics_only_s" (the same
number of bare mj_step calls), "mujoco", "onnxruntime"}.

Usage: python3 bench/lockstep_python.py [SIM_SECONDS] [MODEL.onnx]
Needs: pip install -r bench/requirements.txt
"""

import json
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = np.array([0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5], np.float32)
KP, KD, ACTION_SCALE = 35.0, 0.6, 0.5


def quat_rotate_inverse(q, v):
    w, x, y, z = q
    qv = np.array([x, y, z])
    return v * (2.0 * w * w - 1.0) - np.cross(qv, v) * w * 2.0 + qv * np.dot(qv, v) * 2.0


def main():
    sim_s = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    onnx = sys.argv[2] if len(sys.argv) > 2 else str(ROOT / "policies/doggybot_gru.onnx")
    model = mujoco.MjModel.from_xml_path(str(ROOT / "hal/mujoco/models/go2_doggybot.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    qadr = np.array([model.jnt_qposadr[model.actuator_trnid[a, 0]] for a in range(12)])
    vadr = np.array([model.jnt_dofadr[model.actuator_trnid[a, 0]] for a in range(12)])
    lo, hi = model.actuator_ctrlrange[:12, 0], model.actuator_ctrlrange[:12, 1]

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(onnx, opts, providers=["CPUExecutionProvider"])
    h = np.zeros([d if isinstance(d, int) else 1 for d in sess.get_inputs()[1].shape], np.float32)

    pd_dt = model.opt.timestep  # 0.002
    ticks = int(round(sim_s / pd_dt))
    per_policy = int(round(0.02 / pd_dt))
    q_target = data.qpos[qadr].astype(np.float32).copy()
    start_pose = q_target.copy()
    action = np.zeros(12, np.float32)
    t0 = time.perf_counter()
    for k in range(ticks):
        q = data.qpos[qadr]
        dq = data.qvel[vadr]
        if k % per_policy == 0:
            t = k * pd_dt
            if t < 3.0:
                a = min(t / 2.0, 1.0)
                q_target = (1 - a) * start_pose + a * DEFAULT
            else:
                quat = data.qpos[3:7]
                gyro = data.qvel[3:6]
                gravity = quat_rotate_inverse(quat, np.array([0.0, 0.0, -1.0]))
                obs = np.concatenate(
                    [
                        np.zeros(3),  # base_lin_vel (scale 0)
                        gyro * 0.25,
                        gravity,
                        q - DEFAULT,
                        dq * 0.05,
                        action,
                        np.zeros(3),  # target_position (none)
                        np.zeros(1),  # constant
                        np.zeros(1),  # target_detected
                        np.zeros(1),  # constant
                        np.zeros(1),  # catch_mode
                        np.zeros(3),  # velocity_command
                        np.zeros(1),  # constant
                    ]
                ).astype(np.float32)[None, :]
                out, h = sess.run(None, {"obs": obs, "h_in": h})
                action = np.clip(out[0], -100.0, 100.0)
                q_target = DEFAULT + ACTION_SCALE * action
        tau = np.clip(KP * (q_target - q) - KD * dq, lo, hi)
        data.ctrl[:12] = tau
        mujoco.mj_step(model, data)
    wall = time.perf_counter() - t0
    # Physics alone, same number of steps from the same start: how much of the loop is MuJoCo.
    mujoco.mj_resetData(model, data)
    t1 = time.perf_counter()
    for _ in range(ticks):
        mujoco.mj_step(model, data)
    physics = time.perf_counter() - t1
    print(
        json.dumps(
            {
                "sim_s": sim_s,
                "wall_s": wall,
                "realtime_factor": sim_s / wall,
                "physics_only_s": physics,
                "mujoco": mujoco.__version__,
                "onnxruntime": ort.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""The MuJoCo side of `wbumi bench-policies`: holosoma's G1 policies in MuJoCo.

usage: mujoco_policies.py SCENE_XML MODELS_DIR CASES_JSON [DT]

SCENE_XML is holosoma's G1 scene (`scene_g1_29dof_wbt_plane.xml`); as in
`mujoco_step.py`, the model XML beside it is loaded with its mesh geoms dropped (visual only:
its collisions are primitives) and a ground plane added. MODELS_DIR holds the vendored ONNX
files. CASES_JSON is a JSON list of cases, each {"kind": "walk", "vx", "vy", "yaw_rate",
"seconds"} (stand 1 s, the command from 1 s to seconds - 2, stand after) or {"kind": "track",
"seconds"} (the embedded clip from its first frame). Physics at DT (default 0.005, the
policies' training rate), torque PD at every physics step with the file's kp/kd, clipped by
the actuators' ranges; the policy at 50 Hz through onnxruntime, its observation built as
holosoma_inference 0.1.3 does (terms in alphabetical order; see src/policy/obs.rs for the
same rules in Rust). Prints one JSON object: {"mujoco": version, "dt": DT, "results": [...]}
with the fields of wbumi's WalkSummary / TrackSummary that both engines measure.
A measurement tool (`pip install mujoco onnxruntime`), not a dependency of wbumi.
"""
import json
import math
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import onnx
import onnxruntime as ort

DEFAULT = {
    "left_hip_pitch_joint": -0.312, "left_knee_joint": 0.669, "left_ankle_pitch_joint": -0.363,
    "right_hip_pitch_joint": -0.312, "right_knee_joint": 0.669, "right_ankle_pitch_joint": -0.363,
    "left_shoulder_pitch_joint": 0.2, "left_shoulder_roll_joint": 0.2, "left_elbow_joint": 0.6,
    "right_shoulder_pitch_joint": 0.2, "right_shoulder_roll_joint": -0.2, "right_elbow_joint": 0.6,
}
RATE = 50.0


def load_model(scene: Path, dt: float):
    root = ET.parse(scene.parent / "g1_29dof.xml").getroot()
    for parent in root.iter():
        for child in list(parent):
            if child.tag == "mesh" or (child.tag == "geom" and child.get("mesh")):
                parent.remove(child)
            if child.tag == "compiler":
                child.attrib.pop("meshdir", None)
    ET.SubElement(root, "option", {"timestep": str(dt), "iterations": "50", "solver": "Newton"})
    ET.SubElement(root.find("worldbody"), "geom", {"name": "floor", "type": "plane", "size": "0 0 0.05"})
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def quat_inv_rotate(q_wxyz, v):
    w, x, y, z = q_wxyz
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    return r.T @ v


def quat_mat(q_wxyz):
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q_wxyz, dtype=float))
    return m.reshape(3, 3)


def yaw_of(q_wxyz):
    w, x, y, z = q_wxyz
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


class Robot:
    def __init__(self, m, dof_names):
        self.m = m
        self.d = mujoco.MjData(m)
        self.qadr, self.vadr, self.act = [], [], []
        for n in dof_names:
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
            self.qadr.append(m.jnt_qposadr[j])
            self.vadr.append(m.jnt_dofadr[j])
            a = [i for i in range(m.nu) if m.actuator_trnid[i, 0] == j]
            self.act.append(a[0])
        self.qadr, self.vadr, self.act = map(np.array, (self.qadr, self.vadr, self.act))
        self.lo = m.actuator_ctrlrange[self.act, 0]
        self.hi = m.actuator_ctrlrange[self.act, 1]
        self.torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
        self.feet = [g for g in range(m.ngeom) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").find("foot") >= 0]
        self.ankles = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{s}_ankle_roll_link") for s in ("left", "right")]
        self.floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self.weight = float(sum(m.body_mass)) * 9.81

    def soles(self):
        """Sole centres (wbumi's left_sole/right_sole: ankle roll link + (0.035, 0, -0.035)) and yaws."""
        out = []
        for b in self.ankles:
            rot = self.d.xmat[b].reshape(3, 3)
            p = self.d.xpos[b] + rot @ np.array([0.035, 0.0, -0.035])
            out.append((p.copy(), math.atan2(rot[1, 0], rot[0, 0])))
        return out

    def sole_forces(self):
        f = [0.0, 0.0]
        f6 = np.zeros(6)
        for i in range(self.d.ncon):
            c = self.d.contact[i]
            other = c.geom2 if c.geom1 == self.floor else c.geom1 if c.geom2 == self.floor else None
            if other is None:
                continue
            body = self.m.geom_bodyid[other]
            if body in self.ankles:
                mujoco.mj_contactForce(self.m, self.d, i, f6)
                f[self.ankles.index(body)] += f6[0]
        return f

    def q(self):
        return self.d.qpos[self.qadr].copy()

    def qd(self):
        return self.d.qvel[self.vadr].copy()

    def place(self, base_pos, base_quat, q):
        d = self.d
        d.qpos[:] = 0
        d.qvel[:] = 0
        d.qpos[0:3] = base_pos
        d.qpos[3:7] = base_quat
        d.qpos[self.qadr] = q
        mujoco.mj_forward(self.m, d)
        # lowest foot capsule point on the ground
        low = min(self.capsule_bottom(g) for g in self.feet)
        d.qpos[2] -= low
        mujoco.mj_forward(self.m, d)

    def capsule_bottom(self, g):
        d, m = self.d, self.m
        c = d.geom_xpos[g]
        ax = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
        return min(c[2] + ax[2], c[2] - ax[2]) - m.geom_size[g, 0]

    def step(self, target, kp, kd, n):
        for _ in range(n):
            tau = kp * (target - self.q()) - kd * self.qd()
            self.d.ctrl[self.act] = np.clip(tau, self.lo, self.hi)
            mujoco.mj_step(self.m, self.d)

    def fallen(self, ref_z=10.0, ref_up=(0.0, 0.0, 1.0)):
        # wbumi's rule (sim::episode::has_fallen): pelvis below min(0.5, reference - 0.2) m
        # or tilted over 45 degrees from the reference pelvis
        z = self.d.qpos[2]
        up = quat_mat(self.d.qpos[3:7])[:, 2]
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(up, ref_up))))))
        return z < min(0.5, ref_z - 0.2) or tilt > 45.0


def session(path):
    meta = {p.key: json.loads(p.value) for p in onnx.load(str(path)).metadata_props if p.key in ("dof_names", "kp", "kd")}
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]), meta


def clip_rows(path):
    """Rows of the constant table the output joint_pos is gathered from."""
    g = onnx.load(str(path)).graph
    gather = next(n for n in g.node if n.op_type == "Gather" and n.output[0] == "joint_pos")
    const = next(n for n in g.node if n.op_type == "Constant" and n.output[0] == gather.input[0])
    return int(next(a for a in const.attribute if a.name == "value").t.dims[0])


def walk(m, models, case, dt):
    sess, meta = session(models / "ppo_g1_29dof.onnx")
    names = meta["dof_names"]
    kp, kd = np.array(meta["kp"]), np.array(meta["kd"])
    default = np.array([DEFAULT.get(n, 0.0) for n in names])
    r = Robot(m, names)
    r.place([0, 0, 1.0], [1, 0, 0, 0], default)
    p0, yaw0 = r.d.qpos[0:3].copy(), yaw_of(r.d.qpos[3:7])
    n = int(round(1.0 / (RATE * dt)))
    seconds = case["seconds"]
    last = np.zeros(29)
    phase, standing = np.array([0.0, math.pi]), False
    cx = cy = cyaw = 0.0
    fell, fall_t, t_pol = False, None, 0.0
    ticks = int(round(seconds * RATE))
    slip, twist, yaw_sum, loaded = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0, 0]
    last_sole = [None, None]
    turned, last_yaw = 0.0, yaw0
    for k in range(ticks):
        soles, forces = r.soles(), r.sole_forces()
        for s in range(2):
            if forces[s] > 0.05 * r.weight:
                loaded[s] += 1
                if last_sole[s] is not None:
                    slip[s] += float(np.linalg.norm(soles[s][0][:2] - last_sole[s][0][:2]))
                    dy = (soles[s][1] - last_sole[s][1] + math.pi) % (2 * math.pi) - math.pi
                    twist[s] += abs(dy)
                    yaw_sum[s] += dy
                last_sole[s] = soles[s]
            else:
                last_sole[s] = None
        t = k / RATE
        on = 1.0 <= t + 1e-9 < max(seconds - 2.0, 1.0)
        vx, vy, wz = (case["vx"], case["vy"], case["yaw_rate"]) if on else (0.0, 0.0, 0.0)
        phase = np.fmod(phase + 2 * math.pi / RATE + math.pi, 2 * math.pi) - math.pi
        if math.hypot(vx, vy) < 0.01 and abs(wz) < 0.01:
            phase[:], standing = math.pi, True
        elif standing:
            phase, standing = np.array([0.0, math.pi]), False
        quat = r.d.qpos[3:7]
        gyro = r.d.qvel[3:6]
        grav = quat_inv_rotate(quat, np.array([0, 0, -1.0]))
        terms = {
            "actions": last, "base_ang_vel": gyro * 0.25, "command_ang_vel": [wz],
            "command_lin_vel": [vx, vy], "cos_phase": np.cos(phase), "dof_pos": r.q() - default,
            "dof_vel": r.qd() * 0.05, "projected_gravity": grav, "sin_phase": np.sin(phase),
        }
        obs = np.concatenate([np.asarray(terms[k2], dtype=float) for k2 in sorted(terms)]).astype(np.float32)[None]
        t0 = time.perf_counter()
        a = sess.run(None, {"actor_obs": obs})[0][0]
        t_pol += time.perf_counter() - t0
        last = np.clip(a, -100, 100).astype(float)
        r.step(default + 0.25 * last, kp, kd, n)
        s, c = math.sin(cyaw), math.cos(cyaw)
        cx += (vx * c - vy * s) / RATE
        cy += (vx * s + vy * c) / RATE
        cyaw += wz / RATE
        yaw = yaw_of(r.d.qpos[3:7])
        turned += (yaw - last_yaw + math.pi) % (2 * math.pi) - math.pi
        last_yaw = yaw
        if not fell and r.fallen():
            fell, fall_t = True, r.d.time
            break
    rot0 = rz(yaw0)
    d = rot0.T @ (r.d.qpos[0:3] - p0)
    dyaw = turned
    norm = math.hypot(cx, cy)
    if norm > 1e-6:
        ux, uy = cx / norm, cy / norm
        dist, lat = d[0] * ux + d[1] * uy, -d[0] * uy + d[1] * ux
    else:
        dist, lat = math.hypot(d[0], d[1]), 0.0
    return {
        "case": case, "seconds": r.d.time, "fell": fell, "fall_time_s": fall_t,
        "dx_m": d[0], "dy_m": d[1], "dyaw_rad": dyaw, "distance_m": dist, "lateral_m": lat,
        "heading_error_rad": dyaw - cyaw,
        "stance_slip_m": slip, "stance_twist_rad": twist, "stance_yaw_rad": yaw_sum,
        "stance_share": [loaded[0] / ticks, loaded[1] / ticks],
        "policy_us_per_tick": 1e6 * t_pol / max(1, k + 1),
    }


def track(m, models, case, dt):
    path = models / "ppo_g1_29dof_dancing.onnx"
    sess, meta = session(path)
    names = meta["dof_names"]
    kp, kd = np.array(meta["kp"]), np.array(meta["kd"])
    default = np.array([DEFAULT.get(n, 0.0) for n in names])
    effort = np.array([88, 139, 88, 139, 50, 50, 88, 139, 88, 139, 50, 50, 88, 50, 50,
                       25, 25, 25, 25, 25, 5, 5, 25, 25, 25, 25, 25, 5, 5], dtype=float)
    scale = 0.25 * effort / kp
    frames = clip_rows(path)
    # the clip: every frame's reference outputs (they do not depend on the observation)
    clip_q, clip_pos, clip_quat = [], [], []
    for k in range(frames):
        o = sess.run(["joint_pos", "ref_pos_xyz", "ref_quat_xyzw"], {"obs": np.zeros((1, 154), np.float32), "time_step": np.array([[k]], np.float32)})
        clip_q.append(o[0][0].astype(float)); clip_pos.append(o[1][0].astype(float)); clip_quat.append(o[2][0].astype(float))
    r = Robot(m, names)
    scratch = mujoco.MjData(m)

    def pelvis_of(k):
        """The pelvis pose of clip frame k: torso_world * inverse(torso_in_pelvis)."""
        scratch.qpos[:] = 0
        scratch.qpos[3] = 1.0
        scratch.qpos[r.qadr] = clip_q[k]
        mujoco.mj_kinematics(m, scratch)
        tp_pos = scratch.xpos[r.torso].copy()
        tp_rot = quat_mat(scratch.xquat[r.torso])
        x, y, z, w = clip_quat[k]
        rot = quat_mat([w, x, y, z]) @ tp_rot.T
        return clip_pos[k] - rot @ tp_pos, rot

    base_pos, base_rot = pelvis_of(0)
    bq = np.zeros(4)
    mujoco.mju_mat2Quat(bq, base_rot.reshape(-1))
    r.place(base_pos, bq, clip_q[0])
    dz = r.d.qpos[2] - base_pos[2]
    ref_pelvis = [pelvis_of(k) for k in range(frames)]
    n = int(round(1.0 / (RATE * dt)))
    out = sess.run(None, {"obs": np.zeros((1, 154), np.float32), "time_step": np.array([[0]], np.float32)})
    named = {o.name: v for o, v in zip(sess.get_outputs(), out)}
    motion_cmd = np.concatenate([named["joint_pos"][0], named["joint_vel"][0]]).astype(float)
    ref_q = named["ref_quat_xyzw"][0].astype(float)
    motion_yaw0 = yaw_of([ref_q[3], ref_q[0], ref_q[1], ref_q[2]])
    robot_yaw0 = None
    last = np.zeros(29)
    ticks = min(frames, int(round(case["seconds"] * RATE)))
    err_sum, n_err = 0.0, 0
    fell, fall_t, t_pol = False, None, 0.0
    for k in range(ticks):
        err_sum += float(np.mean(np.abs(r.q() - clip_q[k])))
        n_err += 1
        torso_q = r.d.xquat[r.torso].copy()
        if robot_yaw0 is None:
            robot_yaw0 = yaw_of(torso_q)
        rob = rz(-robot_yaw0) @ quat_mat(torso_q)
        refm = rz(-motion_yaw0) @ quat_mat([ref_q[3], ref_q[0], ref_q[1], ref_q[2]])
        rel = rob.T @ refm
        terms = {
            "actions": last, "base_ang_vel": r.d.qvel[3:6], "dof_pos": r.q() - default,
            "dof_vel": r.qd(), "motion_command": motion_cmd, "motion_ref_ori_b": rel[:, :2].reshape(-1),
        }
        obs = np.concatenate([np.asarray(terms[k2], dtype=float) for k2 in sorted(terms)]).astype(np.float32)[None]
        t0 = time.perf_counter()
        out = sess.run(None, {"obs": obs, "time_step": np.array([[k]], np.float32)})
        t_pol += time.perf_counter() - t0
        named = {o.name: v for o, v in zip(sess.get_outputs(), out)}
        last = np.clip(named["actions"][0], -100, 100).astype(float)
        motion_cmd = np.concatenate([named["joint_pos"][0], named["joint_vel"][0]]).astype(float)
        ref_q = named["ref_quat_xyzw"][0].astype(float)
        r.step(default + scale * last, kp, kd, n)
        nxt_pos, nxt_rot = ref_pelvis[min(k + 1, frames - 1)]
        if not fell and r.fallen(nxt_pos[2] + dz, nxt_rot[:, 2]):
            fell, fall_t = True, r.d.time
            break
    return {
        "case": case, "clip_frames": frames, "seconds": r.d.time, "fell": fell, "fall_time_s": fall_t,
        "joint_error_rad": err_sum / max(1, n_err), "policy_us_per_tick": 1e6 * t_pol / max(1, n_err),
    }


def main():
    scene, models, cases = Path(sys.argv[1]), Path(sys.argv[2]), json.loads(sys.argv[3])
    dt = float(sys.argv[4]) if len(sys.argv) > 4 else 0.005
    m = load_model(scene, dt)
    results = []
    for case in cases:
        t0 = time.perf_counter()
        res = walk(m, models, case, dt) if case["kind"] == "walk" else track(m, models, case, dt)
        res["wall_s"] = time.perf_counter() - t0
        results.append(res)
    print(json.dumps({"mujoco": mujoco.__version__, "dt": dt, "results": results}))


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Reference timing: MuJoCo stepping the holosoma G1 scene, on this machine.

usage: mujoco_step.py SCENE_XML [SECONDS]

The holosoma scene includes `../g1_29dof.xml` and references meshes that are not shipped;
this script loads the model XML beside the scene, drops mesh geoms and assets (visual only
in that model: its collisions are primitives), adds a ground plane, holds the standing pose
with PD through the model's motor actuators and times `mj_step`. It prints one JSON line.
A measurement tool (`pip install mujoco`), not a dependency of wbumi.
"""
import json
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

scene = Path(sys.argv[1])
seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 5.0
model_xml = scene.parent / "g1_29dof.xml"
root = ET.parse(model_xml).getroot()
for parent in root.iter():
    for child in list(parent):
        if child.tag == "mesh" or (child.tag == "geom" and child.get("mesh")):
            parent.remove(child)
        if child.tag == "compiler":
            child.attrib.pop("meshdir", None)
opt = ET.SubElement(root, "option", {"timestep": "0.002"})
wb = root.find("worldbody")
ET.SubElement(wb, "geom", {"name": "floor", "type": "plane", "size": "0 0 0.05"})
m = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
d = mujoco.MjData(m)
stand = {"hip_pitch": -0.1, "knee": 0.3, "ankle_pitch": -0.2, "elbow": 0.9}
q0 = np.zeros(m.nu)
kp = np.zeros(m.nu)
kd = np.zeros(m.nu)
jadr = []
for i in range(m.nu):
    jname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[i, 0])
    for k, v in stand.items():
        if k in jname:
            q0[i] = v
    kp[i], kd[i] = (300, 6) if ("hip" in jname or "waist" in jname or "ankle" in jname) else \
        (400, 8) if "knee" in jname else (40, 1) if "wrist" in jname else (100, 2)
    jadr.append((m.jnt_qposadr[m.actuator_trnid[i, 0]], m.jnt_dofadr[m.actuator_trnid[i, 0]]))
qa = np.array([a for a, _ in jadr])
va = np.array([b for _, b in jadr])
d.qpos[2] = 0.78
d.qpos[qa] = q0
mujoco.mj_forward(m, d)
steps = int(seconds / m.opt.timestep)
times = []
for s in range(steps):
    d.ctrl[:] = kp * (q0 - d.qpos[qa]) - kd * d.qvel[va]
    t0 = time.perf_counter()
    mujoco.mj_step(m, d)
    times.append(time.perf_counter() - t0)
times.sort()
print(json.dumps({"mujoco_version": mujoco.__version__, "dt": m.opt.timestep,
                  "median_step_us": times[len(times) // 2] * 1e6, "steps": steps}))

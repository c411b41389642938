#!/usr/bin/env python3
"""Writes wbumi's own G1 29-DoF model: `g1_29dof.urdf` and `g1_29dof.toml`.

Figures (joint origins, axes, limits, link masses, centres of mass, inertias) are read from
the official Unitree G1 29-DoF rev 1.0 URDF, armature from the holosoma MuJoCo model; every
collision and visual shape is wbumi's own primitive (no meshes). Run from the repository root
with the reference files beside the checkout:

    python3 models/g1/generate.py ../shared/reference/g1 [OUT_DIR]

Only the Python standard library is used. The output is deterministic; CI checks that the
committed files equal a fresh run (tests/shared_reference.rs), so edit this script, never the
generated files.
"""
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

REF = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/reference/g1")
# Optional second argument: where to write (CI writes to a temporary folder and compares).
OUT = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parent
OFFICIAL = REF / "unitree_ros" / "g1_29dof_rev_1_0.urdf"
MJCF = REF / "holosoma" / "g1_29dof.xml"

# Links to leave out (none: sensor frames stay as named massless frames, so every official
# link, and so the total mass, is present; fixed links are merged into their parent in physics).
DROP_LINKS: set = set()

# Sole plane: the official contact spheres (r 0.005 at z -0.03) and the MuJoCo capsules (r 0.01
# at z -0.025) both put the sole at z = -0.035 in the ankle roll frame.
SOLE_Z = -0.035
# Foot contact points: the official model's 4 sphere centres in x/y, our radius 0.01.
FOOT_SPHERES = [(-0.05, 0.025), (-0.05, -0.025), (0.12, 0.03), (0.12, -0.03)]
FOOT_SPHERE_R = 0.01
# EE frame: 5 cm forward of the palm joint, the centre of the rubber hand (its CoM is at 5.4 cm).
HAND_EE_X = 0.05

# Capsule radius per link, from the link origin to its (only) child joint origin.
CAPSULE_R = {
    "hip_pitch_link": 0.045,
    "hip_roll_link": 0.05,
    "hip_yaw_link": 0.055,
    "knee_link": 0.045,
    "shoulder_pitch_link": 0.035,
    "shoulder_roll_link": 0.035,
    "shoulder_yaw_link": 0.032,
    "elbow_link": 0.03,
    "wrist_roll_link": 0.025,
    "wrist_pitch_link": 0.025,
}


def fmt(x):
    s = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def vec(v):
    return " ".join(fmt(c) for c in v)


def capsule_between(a, b, r):
    """Visual/collision XML for a capsule (URDF has none: a cylinder with sphere caps)."""
    d = [b[i] - a[i] for i in range(3)]
    length = math.sqrt(sum(c * c for c in d))
    mid = [(a[i] + b[i]) / 2 for i in range(3)]
    # rotate +Z onto d: pitch about y then roll about x (URDF rpy is fixed-axis XYZ)
    ux, uy, uz = (c / length for c in d)
    pitch = math.atan2(ux, uz) if length > 0 else 0.0
    roll = math.atan2(-uy, math.sqrt(ux * ux + uz * uz)) if length > 0 else 0.0
    # Rz(0) Ry(pitch) Rx(roll) e_z = (sin p cos r, -sin r, cos p cos r)
    return [
        ("cylinder", {"radius": fmt(r), "length": fmt(length)}, mid, (roll, pitch, 0.0)),
        ("sphere", {"radius": fmt(r)}, a, (0, 0, 0)),
        ("sphere", {"radius": fmt(r)}, b, (0, 0, 0)),
    ]


def shapes_for(link, child_origins, inertial_com):
    short = link.split("_", 1)[1] if link.startswith(("left_", "right_")) else link
    side = 1.0 if link.startswith("left_") else -1.0
    if short in CAPSULE_R and len(child_origins) == 1:
        end = child_origins[0]
        if short == "knee_link":
            # stop the shank 7 cm above the ankle so that it never touches the ground
            end = tuple(c * 0.77 for c in end)
        return capsule_between((0, 0, 0), end, CAPSULE_R[short]), True
    if short == "ankle_roll_link":
        cols = [("sphere", {"radius": fmt(FOOT_SPHERE_R)}, (x, y, SOLE_Z + FOOT_SPHERE_R), (0, 0, 0))
                for x, y in FOOT_SPHERES]
        vis = [("box", {"size": "0.2 0.07 0.03"}, (0.035, 0, SOLE_Z + 0.015), (0, 0, 0))]
        return (cols, vis), "split"
    if short == "ankle_pitch_link":
        return [("sphere", {"radius": "0.02"}, (0, 0, 0), (0, 0, 0))], False
    if link == "pelvis":
        return [("box", {"size": "0.1 0.2 0.12"}, (0, 0, -0.05), (0, 0, 0))], True
    if link == "torso_link":
        return [("box", {"size": "0.13 0.2 0.3"}, (0.0, 0, 0.2), (0, 0, 0))], True
    if link == "head_link":
        return [("sphere", {"radius": "0.07"}, inertial_com, (0, 0, 0))], True
    if short == "wrist_yaw_link":
        return [("sphere", {"radius": "0.025"}, (0, 0, 0), (0, 0, 0))], False
    if short == "rubber_hand":
        return [("box", {"size": "0.1 0.03 0.07"}, (0.05, 0.004 * side, 0), (0, 0, 0))], True
    if short in ("waist_yaw_link", "waist_roll_link"):
        return [("sphere", {"radius": "0.03"}, (0, 0, 0), (0, 0, 0))], False
    return [], False


def geometry_xml(parent, tag, shape):
    kind, attrs, xyz, rpy = shape
    el = ET.SubElement(parent, tag)
    ET.SubElement(el, "origin", {"xyz": vec(xyz), "rpy": vec(rpy)})
    g = ET.SubElement(el, "geometry")
    ET.SubElement(g, kind, attrs)
    return el


def mjcf_armature():
    """joint name -> armature, resolving MuJoCo default classes."""
    root = ET.parse(MJCF).getroot()
    class_arm = {}

    def walk_defaults(el, inherited):
        arm = inherited
        j = el.find("joint")
        if j is not None and j.get("armature") is not None:
            arm = float(j.get("armature"))
        if el.get("class"):
            class_arm[el.get("class")] = arm
        for d in el.findall("default"):
            walk_defaults(d, arm)

    for d in root.findall("default"):
        walk_defaults(d, 0.0)
    out = {}
    for j in root.iter("joint"):
        if j.get("name"):
            a = j.get("armature")
            out[j.get("name")] = float(a) if a is not None else class_arm.get(j.get("class"), 0.0)
    return out


def main():
    src = ET.parse(OFFICIAL).getroot()
    links = {l.get("name"): l for l in src.findall("link")}
    joints = src.findall("joint")
    children = {}
    for j in joints:
        children.setdefault(j.find("parent").get("link"), []).append(j)

    robot = ET.Element("robot", {"name": "g1_29dof"})
    robot.append(ET.Comment(
        " wbumi's G1 29-DoF model. Generated by models/g1/generate.py: joint, limit and inertial "
        "figures from Unitree's g1_29dof_rev_1_0.urdf (BSD-3-Clause), primitive shapes are "
        "wbumi's own. Do not edit by hand. "))
    for name in ["dark", "white", "contact"]:
        m = ET.SubElement(robot, "material", {"name": name})
        ET.SubElement(m, "color", {"rgba": {"dark": "0.2 0.2 0.2 1", "white": "0.7 0.7 0.7 1",
                                            "contact": "0.8 0.3 0.2 1"}[name]})

    for lname, l in links.items():
        if lname in DROP_LINKS:
            continue
        out = ET.SubElement(robot, "link", {"name": lname})
        inertial = l.find("inertial")
        com = (0, 0, 0)
        if inertial is not None:
            out.append(inertial)
            com = tuple(float(c) for c in inertial.find("origin").get("xyz").split())
        child_origins = []
        for j in children.get(lname, []):
            if j.get("type") == "fixed":
                continue
            o = j.find("origin")
            child_origins.append(tuple(float(c) for c in o.get("xyz").split()))
        shapes, collide = shapes_for(lname, child_origins, com)
        if collide == "split":
            cols, vis = shapes
            for s in vis:
                geometry_xml(out, "visual", s)
            for s in cols:
                geometry_xml(out, "collision", s)
            continue
        for s in shapes:
            v = geometry_xml(out, "visual", s)
            ET.SubElement(v, "material", {"name": "white" if "hand" in lname else "dark"})
            if collide:
                geometry_xml(out, "collision", s)

    for j in joints:
        child = j.find("child").get("link")
        if child in DROP_LINKS:
            continue
        attrs = {"name": j.get("name"), "type": j.get("type")}
        out = ET.SubElement(robot, "joint", attrs)
        for tag in ("origin", "parent", "child", "axis", "limit"):
            e = j.find(tag)
            if e is not None:
                out.append(e)

    # Named frames wbumi adds: hand EE frames and sole frames (massless fixed links).
    for side in ("left", "right"):
        for frame, parent, xyz in (
            (f"{side}_hand_ee", f"{side}_rubber_hand", (HAND_EE_X, 0, 0)),
            (f"{side}_sole", f"{side}_ankle_roll_link", (0.035, 0, SOLE_Z)),
        ):
            ET.SubElement(robot, "link", {"name": frame})
            j = ET.SubElement(robot, "joint", {"name": f"{frame}_joint", "type": "fixed"})
            ET.SubElement(j, "origin", {"xyz": vec(xyz), "rpy": "0 0 0"})
            ET.SubElement(j, "parent", {"link": parent})
            ET.SubElement(j, "child", {"link": frame})

    ET.indent(robot, space="  ")
    text = '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
    (OUT / "g1_29dof.urdf").write_text(text)

    arm = mjcf_armature()
    actuated = [j.get("name") for j in joints if j.get("type") != "fixed"]
    lines = [
        "# wbumi's G1 actuator table. Generated by models/g1/generate.py; do not edit by hand.",
        "# armature: reflected rotor inertia (kg m^2) per joint, from holosoma's g1_29dof.xml.",
        "# kp (N m/rad) / kd (N m s/rad): the stiff PD gains that hold the G1 in rapier",
        "# (shared/notes/rapier-g1-facts.md); stand_q: the default standing pose (rad).",
        "",
    ]
    for name in actuated:
        short = name.split("_", 1)[1] if name.startswith(("left_", "right_")) else name
        if short.startswith(("hip", "waist")):
            kp, kd = 300.0, 6.0
        elif short.startswith("knee"):
            kp, kd = 400.0, 8.0
        elif short.startswith("ankle"):
            kp, kd = 300.0, 6.0
        elif short.startswith("wrist"):
            kp, kd = 40.0, 1.0
        else:
            kp, kd = 100.0, 2.0
        side = 1.0 if name.startswith("left_") else -1.0
        stand = {"hip_pitch_joint": -0.1, "knee_joint": 0.3, "ankle_pitch_joint": -0.2,
                 "shoulder_pitch_joint": 0.2, "shoulder_roll_joint": 0.2 * side,
                 "elbow_joint": 0.9}.get(short, 0.0)
        lines += [
            "[[joint]]",
            f'name = "{name}"',
            f"armature = {arm[name]!r}",
            f"kp = {kp!r}",
            f"kd = {kd!r}",
            f"stand_q = {stand!r}",
            "",
        ]
    (OUT / "g1_29dof.toml").write_text("\n".join(lines))
    print(f"wrote {OUT/'g1_29dof.urdf'} and {OUT/'g1_29dof.toml'} ({len(actuated)} joints)")


if __name__ == "__main__":
    main()

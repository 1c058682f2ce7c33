"""Forward kinematics of the Panda by two implementations independent of h2r's:

- pybullet (Bullet's URDF importer; single precision inside), and
- a direct float64 evaluation of the URDF's joint tree with numpy (below),

both on pybullet_data's franka_panda/panda.urdf. Reads {"configs": [[q1..q7, finger], ...]}
on stdin; prints {"pybullet": [...], "urdf": [...]}, one {link: [x, y, z, qx, qy, qz, qw]} per
configuration, in the base frame.
"""
import json
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pybullet_data

URDF = pybullet_data.getDataPath() + "/franka_panda/panda.urdf"


def rpy_matrix(r, pt, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(pt), np.sin(pt), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def axis_angle(axis, a):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


def quat_xyzw(m):
    w = np.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    return [x, y, z, w]


def urdf_fk(cfg):
    joints = ET.parse(URDF).getroot().findall("joint")
    values = {f"panda_joint{i + 1}": cfg[i] for i in range(7)}
    values["panda_finger_joint1"] = values["panda_finger_joint2"] = cfg[7]
    frames = {"panda_link0": (np.eye(3), np.zeros(3))}
    pending = list(joints)
    while pending:
        for j in list(pending):
            parent = j.find("parent").get("link")
            if parent not in frames:
                continue
            pending.remove(j)
            o = j.find("origin")
            xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()])
            rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
            r0, t0 = frames[parent]
            r, t = r0 @ rpy_matrix(*rpy), t0 + r0 @ xyz
            a = j.find("axis")
            axis = [float(v) for v in a.get("xyz").split()] if a is not None else [1, 0, 0]
            q = values.get(j.get("name"), 0.0)
            if j.get("type") == "revolute":
                r = r @ axis_angle(axis, q)
            elif j.get("type") == "prismatic":
                t = t + r @ (np.asarray(axis, float) * q)
            frames[j.find("child").get("link")] = (r, t)
    return {n: list(t) + quat_xyzw(r) for n, (r, t) in frames.items()}


p.connect(p.DIRECT)
robot = p.loadURDF(URDF, useFixedBase=True)
index = {p.getJointInfo(robot, i)[12].decode(): i for i in range(p.getNumJoints(robot))}
fingers = [index["panda_leftfinger"], index["panda_rightfinger"]]

bullet, urdf = [], []
for cfg in json.load(sys.stdin)["configs"]:
    for j in range(7):
        p.resetJointState(robot, j, cfg[j])
    for f in fingers:
        p.resetJointState(robot, f, cfg[7])
    links = {}
    for name, i in index.items():
        s = p.getLinkState(robot, i, computeForwardKinematics=True)
        links[name] = list(s[4]) + list(s[5])
    bullet.append(links)
    urdf.append(urdf_fk(cfg))
json.dump({"pybullet": bullet, "urdf": urdf}, sys.stdout)

"""Pinocchio's answers for the URDF chain test (tests/tests/model_pinocchio.rs).

Usage: pinocchio_reference.py BASE TIP OFFSET_X OFFSET_Y OFFSET_Z SEED COUNT

Finds the Franka Panda URDF that example-robot-data installs, keeps only the
links and joints on the path from BASE to TIP (what rtarm_model::urdf reads:
side branches such as the fingers are dropped), builds the Pinocchio model from
that, and prints one JSON document: the URDF's path, the model's dynamic
parameters per joint, and for COUNT random states (q, v, a) rnea, crba (full
symmetric), the generalised gravity, the Coriolis/centrifugal torque and
computeCoriolisMatrix, the
position Jacobian (LOCAL_WORLD_ALIGNED, 3 rows) of the point OFFSET in TIP's
frame, its classical acceleration at a = 0 (= J_dot v) and
computeJointTorqueRegressor. Gravity is Pinocchio's default (0, 0, -9.81).
"""
import glob
import json
import os
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin


def panda_urdf():
    pattern = os.path.join(sys.prefix, "lib", "python*", "site-packages", "cmeel.prefix", "share",
                           "example-robot-data", "robots", "panda_description", "urdf", "panda.urdf")
    hits = sorted(glob.glob(pattern))
    if not hits:
        sys.exit(f"example-robot-data's panda.urdf not found ({pattern})")
    return hits[0]


def path_only(text, base, tip):
    root = ET.fromstring(text)
    parent = {j.find("child").get("link"): j for j in root.findall("joint")}
    keep_links, keep_joints, at = {tip}, set(), tip
    while at != base:
        j = parent[at]
        keep_joints.add(j.get("name"))
        at = j.find("parent").get("link")
        keep_links.add(at)
    for e in list(root):
        if (e.tag == "link" and e.get("name") not in keep_links) or (e.tag == "joint" and e.get("name") not in keep_joints):
            root.remove(e)
    return ET.tostring(root, encoding="unicode")


def main():
    base, tip = sys.argv[1], sys.argv[2]
    offset = np.array([float(x) for x in sys.argv[3:6]])
    seed, count = int(sys.argv[6]), int(sys.argv[7])
    path = panda_urdf()
    with open(path) as f:
        model = pin.buildModelFromXML(path_only(f.read(), base, tip))
    tip_id = model.getFrameId(tip)
    tf = model.frames[tip_id]
    model.addFrame(pin.Frame("task", tf.parentJoint, tip_id, tf.placement * pin.SE3(np.eye(3), offset), pin.FrameType.OP_FRAME))
    task = model.getFrameId("task")
    data = model.createData()
    rng = np.random.default_rng(seed)
    n = model.nv
    states = []
    for _ in range(count):
        q = rng.uniform(-2.0, 2.0, n)
        v = rng.uniform(-3.0, 3.0, n)
        a = rng.uniform(-5.0, 5.0, n)
        tau = pin.rnea(model, data, q, v, a).copy()
        m = pin.crba(model, data, q).copy()
        m = np.triu(m) + np.triu(m, 1).T
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        c = pin.nonLinearEffects(model, data, q, v).copy() - g
        cmat = pin.computeCoriolisMatrix(model, data, q, v).copy()
        jac = pin.computeFrameJacobian(model, data, q, task, pin.LOCAL_WORLD_ALIGNED)[:3, :].copy()
        pin.forwardKinematics(model, data, q, v, np.zeros(n))
        pin.updateFramePlacements(model, data)
        jdot_v = pin.getFrameClassicalAcceleration(model, data, task, pin.LOCAL_WORLD_ALIGNED).linear.copy()
        y = pin.computeJointTorqueRegressor(model, data, q, v, a).copy()
        states.append({k: np.asarray(x).tolist() for k, x in
                       dict(q=q, v=v, a=a, rnea=tau, crba=m, gravity=g, coriolis=c, coriolis_matrix=cmat, jacobian=jac,
                            jdot_v=jdot_v, regressor=y).items()})
    params = [model.inertias[i].toDynamicParameters().tolist() for i in range(1, model.njoints)]
    print(json.dumps({"urdf": path, "nv": n, "joint_names": list(model.names)[1:], "params": params, "states": states}))


if __name__ == "__main__":
    main()

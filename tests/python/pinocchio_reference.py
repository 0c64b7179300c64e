"""Pinocchio's answers for the URDF chain test (tests/tests/model_pinocchio.rs).

Usage: pinocchio_reference.py URDF BASE TIP OFFSET_X OFFSET_Y OFFSET_Z SEED COUNT

URDF is a path inside example-robot-data's `robots` directory (the PyPI package of the
venv), e.g. `panda_description/urdf/panda.urdf`. The script keeps only the links and
joints on the path from BASE to TIP (what rtarm_model::urdf reads: side branches such as
the fingers are dropped), builds the Pinocchio model from that, adds the frame "task" at
the point OFFSET of TIP's frame, and prints one JSON document:

* `urdf` (absolute path), `nv`, `joint_names`, `damping` (Pinocchio's reading of
  `<dynamics damping>`), `params` (toDynamicParameters of every body, Pinocchio's order
  `[m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]`);
* for COUNT random states (q, v, a) (q the joint angles; a continuous joint's
  configuration in Pinocchio is (cos q_i, sin q_i)), with D = diag(damping):
  - `joint_placements` (oMi of every joint, 4x4), `tip_placement` (oMf of TIP), `point`;
  - `rnea`, `crba` (full symmetric), `gravity`, `coriolis` (nonLinearEffects - g),
    `coriolis_matrix` (computeCoriolisMatrix C), `mdot` (C + C^T);
  - `jacobian` (computeFrameJacobian of "task", LOCAL_WORLD_ALIGNED, linear rows),
    `jdot_v` (its classical acceleration at a = 0, = J_dot v), `jdot`
    (getFrameJacobianTimeVariation, LOCAL_WORLD_ALIGNED, linear rows);
  - `regressor` = computeJointTorqueRegressor(q, v, a);
  - `momentum_regressor` = computeJointTorqueRegressor(q, 0, v) with zero gravity (M v = Y_p pi)
    and `m_v` = crba v;
  - `h` = -C^T v + g + D v;
  - `h_regressor` and `mdot_regressor` (held vector a): the columns of
    `-C(pi)^T v + g(pi)` and `(C(pi) + C(pi)^T) a` as functions of one body's
    parameters, every other body massless: column (i, 0) at pi_i = e_0 (unit mass at the
    origin), column (i, k) for k >= 1 as the value at e_0 + e_k minus that at e_0 (both
    linear in pi); n x 10 n in computeJointTorqueRegressor's column order, friction
    columns not included;
  - at a random physically consistent parameter set `rand_params` (n x 10, Pinocchio's
    order) with random viscous coefficients `rand_damping`: `rand_crba`, `rand_nonlinear`
    (nonLinearEffects + D v) and `rand_rnea` (rnea + D v).

Gravity is Pinocchio's default (0, 0, -9.81). Floats are printed by `json` with repr, so
they round-trip.
"""
import glob
import json
import os
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin


def robots_dir():
    pattern = os.path.join(sys.prefix, "lib", "python*", "site-packages", "cmeel.prefix", "share",
                           "example-robot-data", "robots")
    hits = sorted(glob.glob(pattern))
    if not hits:
        sys.exit(f"example-robot-data's robots directory not found ({pattern})")
    return hits[0]


def path_only(text, base, tip):
    root = ET.fromstring(text)
    parent = {j.find("child").get("link"): j for j in root.findall("joint")}
    keep_links, keep_joints, at = {tip}, set(), tip
    while at != base:
        if at not in parent:
            sys.exit(f"{base} is not above {tip} (reached the root {at})")
        j = parent[at]
        keep_joints.add(j.get("name"))
        at = j.find("parent").get("link")
        keep_links.add(at)
    for e in list(root):
        if (e.tag == "link" and e.get("name") not in keep_links) or (e.tag == "joint" and e.get("name") not in keep_joints):
            root.remove(e)
    return ET.tostring(root, encoding="unicode")


def random_link_params(rng):
    """A physically consistent body: mass, centre of mass, and a rotational inertia about
    the centre of mass R diag(d) R^T with d from random point masses' second moments (so
    the triangle inequalities hold), as Pinocchio's dynamic parameters."""
    m = rng.uniform(0.2, 5.0)
    c = rng.uniform(-0.2, 0.2, 3)
    s = rng.uniform(1e-4, 2e-2, 3)  # second moments along principal axes, per unit mass
    d = m * np.array([s[1] + s[2], s[0] + s[2], s[0] + s[1]])
    quat = rng.normal(size=4)
    rot = pin.Quaternion(quat / np.linalg.norm(quat)).matrix()
    return pin.Inertia(m, c, rot @ np.diag(d) @ rot.T).toDynamicParameters()


def h_of(model, data, q, v):
    """-C(q, v)^T v + g(q) of the model's current inertias (no damping)."""
    c = pin.computeCoriolisMatrix(model, data, q, v).copy()
    g = pin.computeGeneralizedGravity(model, data, q).copy()
    return -c.T @ v + g, c


def unit_regressors(model, data, q, v, held):
    """Columns of -C^T v + g and of (C + C^T) held per body parameter (see the module docs)."""
    n = model.nv
    yh = np.zeros((n, 10 * n))
    ymd = np.zeros((n, 10 * n))
    saved = [model.inertias[i].copy() for i in range(model.njoints)]
    for i in range(1, model.njoints):
        model.inertias[i] = pin.Inertia.Zero()
    for i in range(1, model.njoints):
        col = 10 * (i - 1)
        e0 = np.zeros(10)
        e0[0] = 1.0
        model.inertias[i] = pin.Inertia.FromDynamicParameters(e0)
        h0, c0 = h_of(model, data, q, v)
        md0 = (c0 + c0.T) @ held
        yh[:, col] = h0
        ymd[:, col] = md0
        for k in range(1, 10):
            p = e0.copy()
            p[k] = 1.0
            model.inertias[i] = pin.Inertia.FromDynamicParameters(p)
            hk, ck = h_of(model, data, q, v)
            yh[:, col + k] = hk - h0
            ymd[:, col + k] = (ck + ck.T) @ held - md0
        model.inertias[i] = pin.Inertia.Zero()
    for i in range(model.njoints):
        model.inertias[i] = saved[i]
    return yh, ymd


def configuration(model, theta):
    """Pinocchio's configuration of the joint angles theta: a continuous joint (revolute
    unbounded, nq = 2) holds (cos, sin) of its angle."""
    q = np.zeros(model.nq)
    for jm in model.joints[1:]:
        t = theta[jm.idx_v]
        if jm.nq == 2:
            q[jm.idx_q:jm.idx_q + 2] = [np.cos(t), np.sin(t)]
        else:
            q[jm.idx_q] = t
    return q


def homogeneous(m):
    return m.homogeneous.copy()


def main():
    rel, base, tip = sys.argv[1], sys.argv[2], sys.argv[3]
    offset = np.array([float(x) for x in sys.argv[4:7]])
    seed, count = int(sys.argv[7]), int(sys.argv[8])
    path = os.path.join(robots_dir(), rel)
    with open(path) as f:
        model = pin.buildModelFromXML(path_only(f.read(), base, tip))
    tip_id = model.getFrameId(tip)
    if tip_id >= len(model.frames):
        sys.exit(f"no frame {tip} in the model of {path}")
    tf = model.frames[tip_id]
    model.addFrame(pin.Frame("task", tf.parentJoint, tip_id, tf.placement * pin.SE3(np.eye(3), offset), pin.FrameType.OP_FRAME))
    task = model.getFrameId("task")
    data = model.createData()
    # The same arm without gravity (Y_p), and one whose inertias are swapped per state.
    model_ng = pin.Model(model)
    model_ng.gravity = pin.Motion.Zero()
    data_ng = model_ng.createData()
    model_u = pin.Model(model)
    data_u = model_u.createData()
    model_r = pin.Model(model)
    data_r = model_r.createData()
    rng = np.random.default_rng(seed)
    n = model.nv
    damping = np.asarray(model.damping).copy()
    states = []
    for _ in range(count):
        theta = rng.uniform(-2.0, 2.0, n)
        v = rng.uniform(-3.0, 3.0, n)
        a = rng.uniform(-5.0, 5.0, n)
        out = dict(q=theta, v=v, a=a)
        q = configuration(model, theta)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        out["joint_placements"] = [homogeneous(data.oMi[i]) for i in range(1, model.njoints)]
        out["tip_placement"] = homogeneous(data.oMf[tip_id])
        out["point"] = data.oMf[task].translation.copy()
        out["rnea"] = pin.rnea(model, data, q, v, a).copy()
        m = pin.crba(model, data, q).copy()
        m = np.triu(m) + np.triu(m, 1).T
        out["crba"] = m
        out["m_v"] = m @ v
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        out["gravity"] = g
        out["coriolis"] = pin.nonLinearEffects(model, data, q, v).copy() - g
        cmat = pin.computeCoriolisMatrix(model, data, q, v).copy()
        out["coriolis_matrix"] = cmat
        out["mdot"] = cmat + cmat.T
        out["h"] = -cmat.T @ v + g + damping * v
        out["jacobian"] = pin.computeFrameJacobian(model, data, q, task, pin.LOCAL_WORLD_ALIGNED)[:3, :].copy()
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        pin.updateFramePlacements(model, data)
        out["jdot"] = pin.getFrameJacobianTimeVariation(model, data, task, pin.LOCAL_WORLD_ALIGNED)[:3, :].copy()
        pin.forwardKinematics(model, data, q, v, np.zeros(n))
        pin.updateFramePlacements(model, data)
        out["jdot_v"] = pin.getFrameClassicalAcceleration(model, data, task, pin.LOCAL_WORLD_ALIGNED).linear.copy()
        out["regressor"] = pin.computeJointTorqueRegressor(model, data, q, v, a).copy()
        out["momentum_regressor"] = pin.computeJointTorqueRegressor(model_ng, data_ng, q, np.zeros(n), v).copy()
        out["h_regressor"], out["mdot_regressor"] = unit_regressors(model_u, data_u, q, v, a)
        rand_params = [random_link_params(rng) for _ in range(n)]
        rand_damping = rng.uniform(0.0, 2.0, n)
        for i in range(1, model_r.njoints):
            model_r.inertias[i] = pin.Inertia.FromDynamicParameters(rand_params[i - 1])
        mr = pin.crba(model_r, data_r, q).copy()
        out["rand_params"] = rand_params
        out["rand_damping"] = rand_damping
        out["rand_crba"] = np.triu(mr) + np.triu(mr, 1).T
        out["rand_nonlinear"] = pin.nonLinearEffects(model_r, data_r, q, v).copy() + rand_damping * v
        out["rand_rnea"] = pin.rnea(model_r, data_r, q, v, a).copy() + rand_damping * v
        states.append({k: np.asarray(x).tolist() for k, x in out.items()})
    params = [model.inertias[i].toDynamicParameters().tolist() for i in range(1, model.njoints)]
    print(json.dumps({"urdf": path, "nv": n, "joint_names": list(model.names)[1:], "damping": damping.tolist(),
                      "params": params, "states": states}))


if __name__ == "__main__":
    main()

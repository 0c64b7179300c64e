"""An independent implementation of rtarm's general law (docs/arm.md, controller-notes 10),
driven with a recorded run, for tests/tests/arm_reference.rs.

Usage: arm_reference.py IN.json OUT.json

IN (written by the Rust test): the URDF, base and tip links, gravity, joint and torque limits,
the law's configuration (serde of rtarm_control::arm::ArmLawConfig, kebab-case keys), the
period, the law's initial estimate and Gamma(t0), and per tick t, q, qd, x, x_dot (the plant's
measurement), the law's torque, its estimate after the tick and whether its projection was
active; `gamma_ticks`, the ticks after which Gamma is wanted.

The model is Pinocchio's (crba, rnea, computeCoriolisMatrix, computeJointTorqueRegressor,
getFrameJacobian, getFrameJacobianTimeVariation) built from the URDF's path BASE -> TIP (the
fingers, a side branch, are dropped; the hand's fixed joints are merged into joint 7's body by
Pinocchio itself); the rest is numpy, written from the paper's equations and
controller-notes 2-5, 10. Nothing is shared with control/src/arm or model/. Parameters are in
the law's compact layout: link i's [m, m c_x, m c_y, m c_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]
(inertia about the link frame's origin) at 10 i, joint i's viscous coefficient at 10 n + i.

At every tick, from the recorded state and the reference's own filters, estimate, Gamma^-1
and previous torque:

* filtered regressor (controller-notes 10): Y_f = alpha Y_p + P, Pdot = -alpha P +
  alpha (Y_h - alpha Y_p), P(t0) = -alpha Y_p(t0), integrated exactly for an input linear
  between ticks; tau_f of Eq. (32) exactly for the torque held (the reference's own torque,
  saturated at the effort limits as the run does);
* z = M_hat^-1 (tau_f - Y_f pi_hat) (Eq. 33), W = M_hat^-1 Y_f;
* least squares in the information form (Eqs. 46, 47 over one period T):
  Gamma^-1 += T W^T W, pi_hat += T Gamma W^T z by a linear solve with the new Gamma^-1;
* Remark 4: the step is checked against the consistent set (every link's pseudo-inertia minus
  diag(e, e, e, m_min) positive definite, every friction positive); the projection itself is
  not reimplemented: where the Rust run reports it active, the law's recorded estimate after
  the tick is adopted (`projection_needed` is this script's own verdict, for comparison);
* pi_hat_dot = (pi_hat(t+T) - pi_hat(t)) / T (controller-notes 6);
* kinematics, Eqs. (4)-(16): J, Jdot of the task point, J+ = J^T (J J^T)^-1, I - J+ J, J+dot,
  J_phi = J+dot J + J+ Jdot J+ J (Eq. 14);
* the joint-limit sub-task with the half-range scale (or the paper's), Eqs. (56)-(60):
  beta = prod b_i, y_a = exp(-k_y beta), J_s = dy_a/dq, g = -k_s J_s^T y_a and gdot;
* Eqs. (49), (52), (54) with the minus sign on J_phi (controller-notes 5), (17), (27), (37),
  (38), (43) with J z (controller-notes 4), (35) with pi_hat_dot and Mhat_dot = C + C^T at
  pi_hat plus M(q, pi_hat_dot) (controller-notes 3), (26) with N_hat = rnea(q, qd, 0) at
  pi_hat plus F qd.

OUT: per tick `tau` and `pi_hat` (after the tick), `projection_needed`, `saturated`; at
`gamma_ticks` `gamma` (the inverse of the reference's Gamma^-1), `gamma_inv` and
`gamma_inv_condition`; `initial` (pi_hat, gamma); of the ticks where the law's projected
estimate x was adopted, `adopted_outside_set` (those where x is not strictly consistent) and
`guarantee_slack`, the smallest `(||p - q||^2 - 1/2 ||p - x||^2 - ||x - q||^2) / ||p - q||^2`
in the metric Gamma^-1 (p this script's least-squares step, q the plant's parameters: the
projection's guarantee, docs/arm.md, says it is >= 0; null without such ticks); `checks`,
largest absolute deviations of the limits from Pinocchio's (`limits`), of the last body (the
hand merged by Pinocchio) from the law's prior of it (`last_body_prior`), of the plant's
parameters computed here (URDF plus the payload's point mass) from the run's
(`plant_params`), of Pinocchio's task point from the recorded x (`task_point_m`);
`seconds`.
"""
import json
import math
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

# Pinocchio's dynamic parameters are [m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]; the law's
# [m, mc, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]: Iyy and Ixz swap (a permutation that is its own
# inverse).
SWAP = [0, 1, 2, 3, 4, 5, 7, 6, 8, 9]


def keep_path(text, base, tip):
    """The URDF with only the links and joints on the path from base to tip."""
    root = ET.fromstring(text)
    parent = {j.find("child").get("link"): j for j in root.findall("joint")}
    links, joints, at = {tip}, set(), tip
    while at != base:
        if at not in parent:
            sys.exit(f"{base} is not above {tip}")
        j = parent[at]
        joints.add(j.get("name"))
        at = j.find("parent").get("link")
        links.add(at)
    for e in list(root):
        if (e.tag == "link" and e.get("name") not in links) or (e.tag == "joint" and e.get("name") not in joints):
            root.remove(e)
    return ET.tostring(root, encoding="unicode")


class Arm:
    """Pinocchio's model of the chain at a parameter vector of the law's layout."""

    def __init__(self, urdf, base, tip, gravity, offset):
        with open(urdf) as f:
            self.model = pin.buildModelFromXML(keep_path(f.read(), base, tip))
        self.model.gravity = pin.Motion(np.asarray(gravity, float), np.zeros(3))
        self.n = self.model.nv
        if self.model.nq != self.n:
            sys.exit("continuous joints are not handled here")
        self.tip = tip
        tip_id = self.model.getFrameId(tip)
        tf = self.model.frames[tip_id]
        self.model.addFrame(pin.Frame("task", tf.parentJoint, tip_id, tf.placement * pin.SE3(np.eye(3), np.asarray(offset, float)),
                                      pin.FrameType.OP_FRAME))
        self.task = self.model.getFrameId("task")
        self.data = self.model.createData()
        # Without gravity: Y_p (the torque regressor at zero velocity, acceleration qd).
        self.model_ng = pin.Model(self.model)
        self.model_ng.gravity = pin.Motion.Zero()
        self.data_ng = self.model_ng.createData()
        # For the parameter-dependent quantities (inertias set per call).
        self.model_p = pin.Model(self.model)
        self.data_p = self.model_p.createData()
        # For Y_h, one body at a time.
        self.model_u = pin.Model(self.model)
        self.data_u = self.model_u.createData()

    def with_point_mass(self, pi, mass, offset_in_tip):
        """pi with a point mass added to the last body, at offset_in_tip of the tip frame."""
        tf = self.model.frames[self.model.getFrameId(self.tip)]
        c = tf.placement.act(np.asarray(offset_in_tip, float))
        out = pi.copy()
        out[10 * (self.n - 1):10 * self.n] += pin.Inertia(mass, c, np.zeros((3, 3))).toDynamicParameters()[SWAP]
        return out

    def nominal(self):
        """The URDF's parameters (Pinocchio's bodies, its damping) in the law's layout."""
        n = self.n
        pi = np.zeros(11 * n)
        for i in range(n):
            pi[10 * i:10 * i + 10] = self.model.inertias[i + 1].toDynamicParameters()[SWAP]
        pi[10 * n:] = np.asarray(self.model.damping)
        return pi

    def set_params(self, model, pi):
        for i in range(self.n):
            model.inertias[i + 1] = pin.Inertia.FromDynamicParameters(pi[10 * i:10 * i + 10][SWAP])

    def mass_matrix(self, q, pi):
        self.set_params(self.model_p, pi)
        m = pin.crba(self.model_p, self.data_p, q).copy()
        return np.triu(m) + np.triu(m, 1).T

    def coriolis(self, q, qd, pi):
        self.set_params(self.model_p, pi)
        return pin.computeCoriolisMatrix(self.model_p, self.data_p, q, qd).copy()

    def nonlinear(self, q, qd, pi):
        """N = C qd + g + F qd at pi (rnea with zero acceleration, gravity on)."""
        self.set_params(self.model_p, pi)
        return pin.rnea(self.model_p, self.data_p, q, qd, np.zeros(self.n)).copy() + pi[10 * self.n:] * qd

    def torque_regressor_ng(self, q, a):
        """n x 11n: M(q, pi) a = Y pi (no gravity, zero velocity; no friction columns)."""
        n = self.n
        y = np.zeros((n, 11 * n))
        r = pin.computeJointTorqueRegressor(self.model_ng, self.data_ng, q, np.zeros(n), a)
        for i in range(n):
            y[:, 10 * i:10 * i + 10] = r[:, 10 * i:10 * i + 10][:, SWAP]
        return y

    def mass_matrix_linear(self, q, v):
        """M(q, v) for any v (not necessarily a physical body): column j = Y(q, e_j) v."""
        n = self.n
        return np.column_stack([self.torque_regressor_ng(q, np.eye(n)[j]) @ v for j in range(n)])

    def ct_qd_of_body(self, q, qd):
        return pin.computeCoriolisMatrix(self.model_u, self.data_u, q, qd).T @ qd

    def h_regressor(self, q, qd):
        """Y_h: -C(q, qd, pi)^T qd + g(q, pi) + F qd = Y_h pi. The gravity columns are the
        torque regressor's at zero velocity and acceleration; those of C^T qd come column by
        column from one body at a time: pi_i = e_0 (unit mass at the origin) gives column
        (i, 0), e_0 + e_k minus that gives column (i, k) (C is linear in pi_i)."""
        n, mu = self.n, self.model_u
        y = np.zeros((n, 11 * n))
        r = pin.computeJointTorqueRegressor(self.model, self.data, q, np.zeros(n), np.zeros(n))
        for i in range(1, n + 1):
            mu.inertias[i] = pin.Inertia.Zero()
        for i in range(n):
            e0 = np.zeros(10)
            e0[0] = 1.0
            mu.inertias[i + 1] = pin.Inertia.FromDynamicParameters(e0)
            h0 = self.ct_qd_of_body(q, qd)
            y[:, 10 * i + SWAP[0]] = r[:, 10 * i] - h0
            for k in range(1, 10):
                p = e0.copy()
                p[k] = 1.0
                mu.inertias[i + 1] = pin.Inertia.FromDynamicParameters(p)
                # Pinocchio's parameter k is the law's SWAP[k].
                y[:, 10 * i + SWAP[k]] = r[:, 10 * i + k] - (self.ct_qd_of_body(q, qd) - h0)
            mu.inertias[i + 1] = pin.Inertia.Zero()
        y[:, 10 * n:] = np.diag(qd)
        return y

    def kinematics(self, q, qd, m):
        """Task point, J and Jdot (rows 0..m of the LOCAL_WORLD_ALIGNED linear Jacobian)."""
        md, dd = self.model, self.data
        pin.computeJointJacobians(md, dd, q)
        pin.updateFramePlacements(md, dd)
        x = dd.oMf[self.task].translation.copy()
        j = pin.getFrameJacobian(md, dd, self.task, pin.LOCAL_WORLD_ALIGNED)[:m, :].copy()
        pin.computeJointJacobiansTimeVariation(md, dd, q, qd)
        pin.updateFramePlacements(md, dd)
        jd = pin.getFrameJacobianTimeVariation(md, dd, self.task, pin.LOCAL_WORLD_ALIGNED)[:m, :].copy()
        return x[:m], j, jd


def pseudo_inertias(pi, n):
    """n x 4 x 4 pseudo-inertias of the links' ten parameters (law's order):
    [[ (1/2) tr(I) 1 - I, h ], [ h^T, m ]]."""
    b = pi[:10 * n].reshape(n, 10)
    i_bar = b[:, [4, 5, 6, 5, 7, 8, 6, 8, 9]].reshape(n, 3, 3)
    out = np.zeros((n, 4, 4))
    out[:, :3, :3] = 0.5 * np.trace(i_bar, axis1=1, axis2=2)[:, None, None] * np.eye(3) - i_bar
    out[:, :3, 3] = b[:, 1:4]
    out[:, 3, :3] = b[:, 1:4]
    out[:, 3, 3] = b[:, 0]
    return out


def strictly_consistent(pi, n, e, m_min):
    """Every link's pseudo-inertia minus diag(e, e, e, m_min) positive definite (a Cholesky
    factorisation exists) and every friction positive."""
    try:
        np.linalg.cholesky(pseudo_inertias(pi, n) - np.diag([e, e, e, m_min]))
    except np.linalg.LinAlgError:
        return False
    return bool(np.all(pi[10 * n:] > 0.0))


def subtask(q, lo, hi, scale_kind, k_y, k_s, qd):
    """Eqs. (56)-(60) for beta = prod_i b_i, b_i = (hi - q)(q - lo)/s_i: g and gdot."""
    n = len(q)
    s = (hi * lo) if scale_kind == "paper" else ((hi - lo) / 2.0) ** 2
    b = (hi - q) * (q - lo) / s
    db = (hi + lo - 2.0 * q) / s
    ddb = -2.0 / s

    def prod_without(*idx):
        return math.prod(b[k] for k in range(n) if k not in idx)

    beta = math.prod(b)
    grad = np.array([db[i] * prod_without(i) for i in range(n)])
    hess = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            hess[i, j] = ddb[i] * prod_without(i) if i == j else db[i] * db[j] * prod_without(i, j)
    y_a = math.exp(-k_y * beta)  # Eq. (56)
    j_s = -k_y * y_a * grad  # Eq. (58), a column here (J_s^T)
    hess_ya = k_y * k_y * y_a * np.outer(grad, grad) - k_y * y_a * hess
    g = -k_s * j_s * y_a  # Eq. (60)
    # d/dt (J_s^T y_a) = (H_ya qd) y_a + J_s^T (J_s qd)
    g_dot = -k_s * (hess_ya @ qd * y_a + j_s * (j_s @ qd))
    return g, g_dot


class Config:
    """What the law needs besides the model, from IN (the law's configuration, kebab-case)."""

    def __init__(self, inp):
        cfg = inp["controller"]
        gains = cfg["gains"]
        self.alpha, self.sigma1, self.sigma2 = gains["alpha"], gains["sigma1"], gains["sigma2"]
        self.k_n, self.k_y, self.k_s = gains["k-n"], gains["k-y"], gains["k-s"]
        self.k_v, self.k_p = self.sigma1 + self.sigma2, self.sigma1 * self.sigma2  # Eq. (38)
        self.period = 1.0 / cfg["rate-hz"]
        self.n, self.m = inp["n"], inp["m"]
        if cfg["task"]["kind"] != {2: "planar-xy", 3: "position-3d"}[self.m]:
            sys.exit("task kind and m disagree")
        self.offset = cfg["task"]["offset-m"]
        est = cfg["estimator"]
        self.adapt, self.prior = est["adapt"], est["prior"]
        self.e_floor, self.m_floor = est["second-moment-floor-kgm2"], est["mass-floor-kg"]
        n = self.n
        # Gamma(t0) = diag(sigma^2), per link (a link listed in `links`, or the default).
        self.sigma = np.zeros(11 * n)
        per_link = {link["link"]: link for link in est["links"]}
        for i in range(n):
            u = per_link.get(i + 1, est["uncertainty"])
            self.sigma[10 * i:10 * i + 10] = [u["mass-kg"]] + [u["first-moment-kgm"]] * 3 + [u["inertia-kgm2"]] * 6
            self.sigma[10 * n + i] = u["friction-nms"]
        self.subtask = cfg["subtask"]
        if self.subtask["kind"] not in ("joint-limits", "none"):
            sys.exit(f"sub-task {self.subtask['kind']} not implemented in the reference")
        traj = cfg["trajectory"]
        self.amp, self.omega, self.phase = (np.asarray(traj[k], float) for k in ("amplitude-m", "omega-rad-s", "phase-rad"))
        self.lower, self.upper = np.asarray(inp["lower"], float), np.asarray(inp["upper"], float)
        self.effort = np.asarray(inp["effort_limit"], float)

    def consistent(self, pi):
        return strictly_consistent(pi, self.n, self.e_floor, self.m_floor)

    def path(self, ts):
        """x_d - x(t0) and its first two derivatives at ts since t0."""
        arg = self.omega * ts + self.phase
        return (self.amp * (np.sin(arg) - np.sin(self.phase)), self.amp * self.omega * np.cos(arg),
                -self.amp * self.omega ** 2 * np.sin(arg))


def pseudo_inverse_terms(jac, jac_dot):
    """J+ = J^T (J J^T)^-1, I - J+ J and J_phi = J+dot J + J+ Jdot J+ J (Eqs. 4-16)."""
    n = jac.shape[1]
    a_inv = np.linalg.inv(jac @ jac.T)
    j_pinv = jac.T @ a_inv
    a_dot = jac_dot @ jac.T + jac @ jac_dot.T
    j_pinv_dot = jac_dot.T @ a_inv - jac.T @ a_inv @ a_dot @ a_inv
    null = np.eye(n) - j_pinv @ jac
    j_phi = j_pinv_dot @ jac + j_pinv @ jac_dot @ j_pinv @ jac  # Eq. (14)
    return j_pinv, null, j_phi


class Reference:
    """The law's state (filters, estimate, Gamma^-1, last torque) and one tick of it."""

    def __init__(self, cfg, arm, x0, t0):
        self.cfg, self.arm = cfg, arm
        n = cfg.n
        self.pi = arm.nominal() if cfg.prior == "model" else np.zeros(11 * n)
        if not cfg.consistent(self.pi):
            sys.exit("the prior is outside the consistent set: the law projects it (not reimplemented here)")
        self.gamma_inv = np.diag(1.0 / cfg.sigma ** 2)
        self.x0, self.t0 = x0, t0
        self.p_filter = self.tau_f = self.u_prev = self.tau_applied = self.t_prev = None
        self.x_dev = 0.0

    def filters(self, t, q, qd):
        """Y_f (controller-notes 10) and tau_f (Eq. 32), exact for the regressor filter's
        input linear between ticks and the torque held."""
        alpha = self.cfg.alpha
        y_p = self.arm.torque_regressor_ng(q, qd)
        u = alpha * (self.arm.h_regressor(q, qd) - alpha * y_p)
        if self.t_prev is None:
            self.p_filter = -alpha * y_p
            self.tau_f = np.zeros(self.cfg.n)
        else:
            dt = t - self.t_prev
            decay = math.exp(-alpha * dt)
            c0 = (1.0 - decay) / alpha
            c1 = 1.0 / alpha - (1.0 - decay) / (alpha * alpha * dt)
            self.p_filter = decay * self.p_filter + (c0 - c1) * self.u_prev + c1 * u
            self.tau_f = decay * self.tau_f + (1.0 - decay) * self.tau_applied
        self.u_prev = u
        return alpha * y_p + self.p_filter

    def least_squares(self, w, z):
        """Eqs. (46)-(47) over one period in the information form: the new Gamma^-1, then
        pi + T Gamma W^T z by a linear solve."""
        t_step = self.cfg.period
        g = self.gamma_inv + t_step * (w.T @ w)
        self.gamma_inv = 0.5 * (g + g.T)
        return self.pi + t_step * np.linalg.solve(self.gamma_inv, w.T @ z)

    def null_space(self, q, qd, z, jac, jac_dot):
        """phi_N of Eq. (54), minus sign on J_phi (controller-notes 5), with Eqs. (49), (52),
        (56)-(60); and J+."""
        c = self.cfg
        j_pinv, null, j_phi = pseudo_inverse_terms(jac, jac_dot)
        if c.subtask["kind"] == "joint-limits":
            g, g_dot = subtask(q, c.lower, c.upper, c.subtask["scale"], c.k_y, c.k_s, qd)
        else:
            g, g_dot = np.zeros(c.n), np.zeros(c.n)
        e_dot_n = null @ (g - qd)  # Eq. (49)
        p_vec = e_dot_n - null @ z / c.alpha  # Eq. (52)
        return j_pinv, null @ (g_dot + c.k_n * p_vec + z) - j_phi @ (g - qd - z / c.alpha)

    def step(self, tk):
        """One tick at the recorded state; returns tau, whether the least-squares step p left
        the consistent set, and p; moves the estimate on (to the law's recorded one where the
        law projected)."""
        c, arm = self.cfg, self.arm
        t = tk["t"]
        q, qd = np.asarray(tk["q"], float), np.asarray(tk["qd"], float)
        x, x_dot = np.asarray(tk["x"], float), np.asarray(tk["x_dot"], float)
        pi = self.pi
        y_f = self.filters(t, q, qd)
        # Eqs. (22), (33); W = M_hat^-1 Y_f.
        m_hat = arm.mass_matrix(q, pi)
        z = np.linalg.solve(m_hat, self.tau_f - y_f @ pi)
        w = np.linalg.solve(m_hat, y_f)
        if c.adapt:
            pi_ls = self.least_squares(w, z)
            needed = not c.consistent(pi_ls)
            # Remark 4: where the law projected, its estimate after the tick is adopted.
            pi_next = np.asarray(tk["pi_hat"], float) if tk["projection_active"] else pi_ls
        else:
            pi_ls, needed, pi_next = pi, False, pi
        pi_dot = (pi_next - pi) / c.period  # controller-notes 6

        # Task space, Eqs. (17), (27), (37), (43) with J z (controller-notes 4).
        x_pin, jac, jac_dot = arm.kinematics(q, qd, c.m)
        self.x_dev = float(np.max(np.abs(x_pin - x)))
        j_pinv, phi_n = self.null_space(q, qd, z, jac, jac_dot)
        dx_d, x_d_dot, x_d_ddot = c.path(t - self.t0)
        e = self.x0 + dx_d - x  # Eq. (17)
        e_dot = x_d_dot - x_dot
        u_aux = (1.0 - c.sigma2 / c.alpha) * (jac @ z) - jac_dot @ z / c.alpha  # Eq. (43)
        u1 = x_d_ddot + c.k_v * e_dot + c.k_p * e - jac_dot @ qd + u_aux  # Eq. (27)
        # Eq. (35) with pi_hat_dot and Mhat_dot = C + C^T at pi_hat + M(q, pi_hat_dot)
        # (controller-notes 3).
        c_hat = arm.coriolis(q, qd, pi)
        m_hat_dot = c_hat + c_hat.T + arm.mass_matrix_linear(q, pi_dot)
        u2 = (y_f @ pi_dot + m_hat_dot @ z) / c.alpha
        # Eq. (26), N_hat = C qd + g + F qd at pi_hat.
        tau = m_hat @ (j_pinv @ u1 + phi_n) + arm.nonlinear(q, qd, pi) + u2

        self.tau_applied = np.clip(tau, -c.effort, c.effort)
        self.t_prev = t
        self.pi = pi_next
        return tau, needed, pi_ls


def metric_sq(h, v):
    return float(v @ h @ v)


def main():
    started = time.time()
    with open(sys.argv[1]) as f:
        inp = json.load(f)
    cfg = Config(inp)
    n = cfg.n
    arm = Arm(inp["urdf"], inp["base_link"], inp["tip_link"], inp["gravity_m_s2"], cfg.offset)
    if arm.n != n or list(arm.model.names)[1:] != inp["joint_names"]:
        sys.exit(f"the chain differs: {list(arm.model.names)[1:]} vs {inp['joint_names']}")
    checks = {"limits": max(float(np.max(np.abs(cfg.lower - arm.model.lowerPositionLimit))),
                            float(np.max(np.abs(cfg.upper - arm.model.upperPositionLimit))))}
    ticks = inp["ticks"]
    ref = Reference(cfg, arm, np.asarray(ticks[0]["x"], float), ticks[0]["t"])
    last = slice(10 * (n - 1), 10 * n)
    checks["last_body_prior"] = float(np.max(np.abs(ref.pi[last] - np.asarray(inp["initial"]["pi_hat"])[last])))
    initial = {"pi_hat": ref.pi.tolist(), "gamma": np.diag(cfg.sigma ** 2).tolist()}
    # The plant's parameters (the URDF's, the payload's point mass merged into the last body):
    # a point of the consistent set, for the projection's guarantee.
    truth = arm.nominal()
    if inp["payload"] is not None:
        truth = arm.with_point_mass(truth, inp["payload"]["mass-kg"], inp["payload"]["offset-m"])
    if not cfg.consistent(truth):
        sys.exit("the plant's parameters are outside the consistent set")
    checks["plant_params"] = float(np.max(np.abs(truth - np.asarray(inp["truth"]))))

    gamma_at = set(inp["gamma_ticks"])
    out = {k: [] for k in ("tau", "pi_hat", "projection_needed", "saturated", "gamma", "gamma_inv",
                           "gamma_inv_condition", "adopted_outside_set")}
    guarantee, x_dev = math.inf, 0.0
    for k, tk in enumerate(ticks):
        tau, needed, pi_ls = ref.step(tk)
        x_dev = max(x_dev, ref.x_dev)
        out["tau"].append(tau.tolist())
        out["saturated"].append(bool(np.any(ref.tau_applied != tau)))
        out["projection_needed"].append(needed)
        out["pi_hat"].append(ref.pi.tolist())
        if tk["projection_active"]:
            # What can be checked of the law's projected estimate x here: strictly inside the
            # set, and ||x - q||^2 <= ||p - q||^2 - 1/2 ||p - x||^2 in Gamma^-1 for q = truth.
            x = ref.pi
            if not cfg.consistent(x):
                out["adopted_outside_set"].append(k)
            h = ref.gamma_inv
            slack = metric_sq(h, pi_ls - truth) - 0.5 * metric_sq(h, pi_ls - x) - metric_sq(h, x - truth)
            guarantee = min(guarantee, slack / metric_sq(h, pi_ls - truth))
        if k in gamma_at:
            out["gamma_inv"].append(ref.gamma_inv.tolist())
            out["gamma"].append(np.linalg.inv(ref.gamma_inv).tolist())
            out["gamma_inv_condition"].append(float(np.linalg.cond(ref.gamma_inv)))
    checks["task_point_m"] = x_dev
    out.update(initial=initial, guarantee_slack=None if math.isinf(guarantee) else guarantee, checks=checks,
               seconds=time.time() - started)
    with open(sys.argv[2], "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()

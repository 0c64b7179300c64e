//! A serial chain of rigid bodies with revolute or prismatic joints, up to
//! [`MAX_JOINTS`] of them: forward kinematics, inverse dynamics (RNEA), the
//! mass matrix (CRBA), gravity, Coriolis/centrifugal torque and a Coriolis
//! matrix with `Mdot - 2C` skew-symmetric, the position
//! Jacobian of a task point and `J_dot qd`, and the torque regressor in the 10
//! standard inertial parameters per link plus one viscous coefficient per joint.
//!
//! Conventions (docs/model.md has the long form):
//! * Body i (1-based in the text, index i-1 here) is the child link of moving
//!   joint i, with every link hanging below it on the path through fixed joints
//!   merged in. Its frame is that link's URDF frame, which is also the frame of
//!   joint i. Body 0 is the fixed base.
//! * `X_tree[i]` is the pose of body i's frame in its parent's frame at q_i = 0
//!   (the URDF joint `<origin>`, composed with the fixed joints before it); the
//!   joint moves about/along `axis[i]` (unit vector in body i's frame).
//! * Spatial vectors are Featherstone's Plücker coordinates in the body frame,
//!   angular part first: a motion is `[omega; v]` (v the velocity of the point
//!   at the frame origin), a force `[n; f]` (n the moment about the origin).
//!   Featherstone, *Rigid Body Dynamics Algorithms* (RBDA), Springer 2008, Ch. 2.
//! * Inertial parameters of body i, in its frame, about its origin:
//!   `pi_i = [m, m c_x, m c_y, m c_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`. Pinocchio's
//!   `Inertia::toDynamicParameters` holds the same ten numbers in the order
//!   `[.., Ixx, Ixy, Iyy, Ixz, Iyz, Izz]` (Iyy and Ixz swapped).
//!
//! Every numeric function works on fixed-size nalgebra types on the stack: no
//! allocation. Vectors and matrices have [`MAX_JOINTS`] rows; the entries past
//! `n` are zero.

// The loops index several parallel per-body arrays by the body number, as RBDA's
// tables are written.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Isometry3, Matrix3, Matrix4, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector3, Vector6};

/// Largest number of moving joints a [`Chain`] holds.
pub const MAX_JOINTS: usize = 12;
/// Inertial parameters per body.
pub const LINK_PARAMS: usize = 10;
/// Columns of the regressor: 10 per body plus one viscous coefficient per joint.
pub const MAX_PARAMS: usize = LINK_PARAMS * MAX_JOINTS + MAX_JOINTS;

pub type JVec = SVector<f64, MAX_JOINTS>;
pub type JMat = SMatrix<f64, MAX_JOINTS, MAX_JOINTS>;
/// 3 x MAX_JOINTS: the position Jacobian of a task point.
pub type PosJacobian = SMatrix<f64, 3, MAX_JOINTS>;
/// MAX_JOINTS x MAX_PARAMS: the torque regressor.
pub type Regressor = SMatrix<f64, MAX_JOINTS, MAX_PARAMS>;
pub type ParamVec = SVector<f64, MAX_PARAMS>;
pub type LinkParams = SVector<f64, LINK_PARAMS>;

/// Kind of a moving joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis (URDF `revolute` and `continuous`).
    Revolute,
    /// Translation along the axis (URDF `prismatic`).
    Prismatic,
}

/// Mass, centre of mass and rotational inertia about the centre of mass, all in
/// one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidInertia {
    pub mass: f64,
    pub com: Vector3<f64>,
    /// About the centre of mass, axes of the frame.
    pub inertia_com: Matrix3<f64>,
}

impl RigidInertia {
    pub fn zero() -> Self {
        RigidInertia { mass: 0.0, com: Vector3::zeros(), inertia_com: Matrix3::zeros() }
    }

    /// The same body seen from a frame in which this one has pose `pose`.
    pub fn transformed(&self, pose: &Isometry3<f64>) -> Self {
        let r = pose.rotation.to_rotation_matrix();
        let r = r.matrix();
        RigidInertia {
            mass: self.mass,
            com: (pose * nalgebra::Point3::from(self.com)).coords,
            inertia_com: r * self.inertia_com * r.transpose(),
        }
    }

    /// Rotational inertia about the frame origin (parallel-axis theorem,
    /// `I_O = I_C + m (|c|^2 1 - c c^T)`).
    pub fn inertia_origin(&self) -> Matrix3<f64> {
        self.inertia_com + self.mass * (Matrix3::identity() * self.com.norm_squared() - self.com * self.com.transpose())
    }

    /// Two bodies rigidly joined, both given in the same frame: masses add, the
    /// centre of mass is the mass-weighted mean and the inertias about the
    /// common centre of mass add after the parallel-axis shift of each.
    pub fn combined(&self, other: &RigidInertia) -> Self {
        let mass = self.mass + other.mass;
        if mass == 0.0 {
            // Two massless bodies: inertia about any point is the sum.
            return RigidInertia { mass, com: Vector3::zeros(), inertia_com: self.inertia_com + other.inertia_com };
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let shift = |b: &RigidInertia| {
            let d = b.com - com;
            b.inertia_com + b.mass * (Matrix3::identity() * d.norm_squared() - d * d.transpose())
        };
        RigidInertia { mass, com, inertia_com: shift(self) + shift(other) }
    }

    /// `[m, m c_x, m c_y, m c_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`, inertia about the
    /// frame origin.
    pub fn params(&self) -> LinkParams {
        let h = self.com * self.mass;
        let i = self.inertia_origin();
        LinkParams::from_column_slice(&[self.mass, h.x, h.y, h.z, i[(0, 0)], i[(0, 1)], i[(0, 2)], i[(1, 1)], i[(1, 2)], i[(2, 2)]])
    }
}

/// One moving joint and the body it carries.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    /// URDF name of the joint.
    pub name: String,
    /// URDF name of the child link (the body's frame).
    pub link: String,
    pub kind: JointKind,
    /// Pose of this body's frame in the parent body's frame at q = 0.
    pub x_tree: Isometry3<f64>,
    /// Unit axis in this body's frame.
    pub axis: Vector3<f64>,
    /// Position limits (rad or m); `-inf`/`inf` when the joint has none.
    pub lower: f64,
    pub upper: f64,
    /// `<limit effort>` and `<limit velocity>`, `inf` when absent or 0 for a
    /// continuous joint without `<limit>`.
    pub effort: f64,
    pub velocity: f64,
    /// Viscous coefficient of `<dynamics damping>` (N m s/rad or N s/m), 0 when absent.
    pub damping: f64,
    /// The body's inertia in its own frame (fixed children merged).
    pub inertia: RigidInertia,
}

/// A serial chain from a fixed base to a tip (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    base_link: String,
    tip_link: String,
    joints: Vec<ChainJoint>,
    tip_offset: Isometry3<f64>,
    gravity: Vector3<f64>,
    // Per-body data copied into fixed arrays so the numeric functions index
    // without touching the Vec (and the hot loop stays on the stack).
    kind: [JointKind; MAX_JOINTS],
    x_tree: [Isometry3<f64>; MAX_JOINTS],
    axis: [Vector3<f64>; MAX_JOINTS],
    spatial_inertia: [Matrix6<f64>; MAX_JOINTS],
    damping: JVec,
}

/// Standard gravity along -z of the base frame.
pub const DEFAULT_GRAVITY: [f64; 3] = [0.0, 0.0, -9.81];

/// `[v]x`, the cross-product matrix.
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Spatial motion transform from parent to child coordinates for a child frame
/// with pose `pose` (rotation E^T = R, origin r) in the parent:
/// `X = [[E, 0], [-E [r]x, E]]` (RBDA Eq. 2.24).
fn motion_transform(pose: &Isometry3<f64>) -> Matrix6<f64> {
    let e = pose.rotation.to_rotation_matrix().matrix().transpose();
    let r = pose.translation.vector;
    let mut x = Matrix6::zeros();
    x.fixed_view_mut::<3, 3>(0, 0).copy_from(&e);
    x.fixed_view_mut::<3, 3>(3, 3).copy_from(&e);
    x.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-e * skew(&r)));
    x
}

/// Spatial cross product for motions, `crm(v)` (RBDA Eq. 2.31).
fn crm(v: &Vector6<f64>) -> Matrix6<f64> {
    let w = skew(&Vector3::new(v[0], v[1], v[2]));
    let l = skew(&Vector3::new(v[3], v[4], v[5]));
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&w);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&w);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&l);
    m
}

/// Spatial cross product for forces, `crf(v) = -crm(v)^T` (RBDA Eq. 2.32).
fn crf(v: &Vector6<f64>) -> Matrix6<f64> {
    -crm(v).transpose()
}

/// Spatial inertia about the frame origin, `[[I_O, [h]x], [[h]x^T, m 1]]`,
/// h = m c (RBDA Eq. 2.63).
fn spatial_inertia(b: &RigidInertia) -> Matrix6<f64> {
    let h = skew(&(b.com * b.mass));
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&b.inertia_origin());
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&h);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&h.transpose());
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&(Matrix3::identity() * b.mass));
    m
}

fn v3(v: &Vector6<f64>, at: usize) -> Vector3<f64> {
    Vector3::new(v[at], v[at + 1], v[at + 2])
}

/// Body velocities and accelerations of one forward pass.
struct Pass {
    /// `X_i(q)`: motion transform from body i-1 (or the base) to body i.
    x: [Matrix6<f64>; MAX_JOINTS],
    s: [Vector6<f64>; MAX_JOINTS],
    v: [Vector6<f64>; MAX_JOINTS],
    a: [Vector6<f64>; MAX_JOINTS],
}

impl Chain {
    /// Builds a chain from its joints. `joints.len()` must be 1..=MAX_JOINTS
    /// (the URDF reader checks this and every number; this constructor trusts it).
    pub fn new(base_link: String, tip_link: String, joints: Vec<ChainJoint>, tip_offset: Isometry3<f64>) -> Self {
        assert!(!joints.is_empty() && joints.len() <= MAX_JOINTS, "a chain has 1..={MAX_JOINTS} joints, not {}", joints.len());
        let mut kind = [JointKind::Revolute; MAX_JOINTS];
        let mut x_tree = [Isometry3::identity(); MAX_JOINTS];
        let mut axis = [Vector3::zeros(); MAX_JOINTS];
        let mut si = [Matrix6::zeros(); MAX_JOINTS];
        let mut damping = JVec::zeros();
        for (i, j) in joints.iter().enumerate() {
            kind[i] = j.kind;
            x_tree[i] = j.x_tree;
            axis[i] = j.axis;
            si[i] = spatial_inertia(&j.inertia);
            damping[i] = j.damping;
        }
        Chain {
            base_link,
            tip_link,
            joints,
            tip_offset,
            gravity: Vector3::from(DEFAULT_GRAVITY),
            kind,
            x_tree,
            axis,
            spatial_inertia: si,
            damping,
        }
    }

    /// URDF name of the base link.
    pub fn base_link(&self) -> &str {
        &self.base_link
    }

    /// URDF name of the tip link.
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }

    /// Moving joints, base to tip; `joints().len()` = n <= [`MAX_JOINTS`].
    pub fn joints(&self) -> &[ChainJoint] {
        &self.joints
    }

    /// Pose of the tip link's frame in the last body's frame.
    pub fn tip_offset(&self) -> &Isometry3<f64> {
        &self.tip_offset
    }

    /// Gravitational acceleration in the base frame (m/s^2), default
    /// [`DEFAULT_GRAVITY`].
    pub fn gravity(&self) -> &Vector3<f64> {
        &self.gravity
    }

    /// Sets the gravity vector (base frame, m/s^2); zero for none.
    pub fn set_gravity(&mut self, g: Vector3<f64>) {
        self.gravity = g;
    }

    /// Number of moving joints n.
    pub fn n(&self) -> usize {
        self.joints.len()
    }

    /// Viscous coefficients (zero past n).
    pub fn damping(&self) -> &JVec {
        &self.damping
    }

    /// The true parameter vector `[pi_1, .., pi_n, d_1, .., d_n]` laid out as the
    /// regressor's columns: body i at `10 i .. 10 i + 10`, the viscous
    /// coefficient of joint i at column `10 MAX_JOINTS + i`; zero elsewhere.
    pub fn params(&self) -> ParamVec {
        let mut p = ParamVec::zeros();
        for (i, j) in self.joints.iter().enumerate() {
            p.fixed_rows_mut::<LINK_PARAMS>(LINK_PARAMS * i).copy_from(&j.inertia.params());
            p[LINK_PARAMS * MAX_JOINTS + i] = j.damping;
        }
        p
    }

    /// Pose of body i's frame in its parent's frame at joint position `q_i`.
    fn joint_pose(&self, i: usize, qi: f64) -> Isometry3<f64> {
        let motion = match self.kind[i] {
            JointKind::Revolute => {
                Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_scaled_axis(self.axis[i] * qi))
            }
            JointKind::Prismatic => Isometry3::from_parts(Translation3::from(self.axis[i] * qi), UnitQuaternion::identity()),
        };
        self.x_tree[i] * motion
    }

    /// Motion subspace `S_i` in body i's coordinates (RBDA Table 4.1).
    fn subspace(&self, i: usize) -> Vector6<f64> {
        let a = self.axis[i];
        match self.kind[i] {
            JointKind::Revolute => Vector6::new(a.x, a.y, a.z, 0.0, 0.0, 0.0),
            JointKind::Prismatic => Vector6::new(0.0, 0.0, 0.0, a.x, a.y, a.z),
        }
    }

    /// Pose of every body's frame (= joint frame) in the base frame; entries
    /// past n are the identity.
    pub fn forward_kinematics(&self, q: &JVec) -> [Isometry3<f64>; MAX_JOINTS] {
        let mut out = [Isometry3::identity(); MAX_JOINTS];
        let mut t = Isometry3::identity();
        for (i, o) in out.iter_mut().enumerate().take(self.n()) {
            t *= self.joint_pose(i, q[i]);
            *o = t;
        }
        out
    }

    /// Pose of the tip link's frame in the base frame.
    pub fn tip_pose(&self, q: &JVec) -> Isometry3<f64> {
        self.forward_kinematics(q)[self.n() - 1] * self.tip_offset
    }

    /// Forward pass of the RNEA (RBDA Table 5.1): `v_i = X_i v_{i-1} + S_i qd_i`,
    /// `a_i = X_i a_{i-1} + S_i qdd_i + v_i x S_i qd_i`, with `a_0 = a_base`.
    fn forward_pass(&self, q: &JVec, qd: &JVec, qdd: &JVec, a_base: Vector6<f64>) -> Pass {
        let mut p = Pass {
            x: [Matrix6::zeros(); MAX_JOINTS],
            s: [Vector6::zeros(); MAX_JOINTS],
            v: [Vector6::zeros(); MAX_JOINTS],
            a: [Vector6::zeros(); MAX_JOINTS],
        };
        let mut v_prev = Vector6::zeros();
        let mut a_prev = a_base;
        for i in 0..self.n() {
            let x = motion_transform(&self.joint_pose(i, q[i]));
            let s = self.subspace(i);
            let vj = s * qd[i];
            let v = x * v_prev + vj;
            let a = x * a_prev + s * qdd[i] + crm(&v) * vj;
            p.x[i] = x;
            p.s[i] = s;
            p.v[i] = v;
            p.a[i] = a;
            v_prev = v;
            a_prev = a;
        }
        p
    }

    /// The base's spatial acceleration that stands for gravity: `a_0 = -[0; g]`
    /// (RBDA Section 5.3, the fictitious upward acceleration).
    fn gravity_base(&self, with_gravity: bool) -> Vector6<f64> {
        if with_gravity {
            let g = self.gravity;
            Vector6::new(0.0, 0.0, 0.0, -g.x, -g.y, -g.z)
        } else {
            Vector6::zeros()
        }
    }

    fn rnea_impl(&self, q: &JVec, qd: &JVec, qdd: &JVec, with_gravity: bool) -> JVec {
        self.rnea_with(&self.spatial_inertia, q, qd, qdd, with_gravity)
    }

    fn rnea_with(&self, inertia: &[Matrix6<f64>; MAX_JOINTS], q: &JVec, qd: &JVec, qdd: &JVec, with_gravity: bool) -> JVec {
        let p = self.forward_pass(q, qd, qdd, self.gravity_base(with_gravity));
        // Backward pass: f_i = I_i a_i + v_i x* I_i v_i; tau_i = S_i^T f_i;
        // f_{i-1} += X_i^T f_i (RBDA Table 5.1).
        let mut f = [Vector6::zeros(); MAX_JOINTS];
        for i in 0..self.n() {
            let iv = inertia[i] * p.v[i];
            f[i] = inertia[i] * p.a[i] + crf(&p.v[i]) * iv;
        }
        let mut tau = JVec::zeros();
        for i in (0..self.n()).rev() {
            tau[i] = p.s[i].dot(&f[i]);
            if i > 0 {
                let back = p.x[i].transpose() * f[i];
                f[i - 1] += back;
            }
        }
        tau
    }

    /// Rigid-body inverse dynamics `tau = M(q) qdd + c(q, qd) + g(q)` by the
    /// recursive Newton-Euler algorithm (RBDA Table 5.1). No joint damping.
    pub fn rnea(&self, q: &JVec, qd: &JVec, qdd: &JVec) -> JVec {
        self.rnea_impl(q, qd, qdd, true)
    }

    /// `rnea` plus the viscous torque `D qd`: the full `tau` of
    /// `M qdd + C qd + g + D qd = tau`, which the regressor reproduces.
    pub fn inverse_dynamics(&self, q: &JVec, qd: &JVec, qdd: &JVec) -> JVec {
        self.rnea(q, qd, qdd) + self.damping.component_mul(qd)
    }

    /// Gravity torque `g(q)` = RNEA(q, 0, 0).
    pub fn gravity_torque(&self, q: &JVec) -> JVec {
        let z = JVec::zeros();
        self.rnea_impl(q, &z, &z, true)
    }

    /// Coriolis and centrifugal torque `C(q, qd) qd` = RNEA(q, qd, 0) without gravity.
    pub fn coriolis_torque(&self, q: &JVec, qd: &JVec) -> JVec {
        self.rnea_impl(q, qd, &JVec::zeros(), false)
    }

    /// Joint-space mass matrix by the composite-rigid-body algorithm (RBDA
    /// Table 6.2): `I^c_i = I_i + sum_children X^T I^c X`; `M_ii = S_i^T I^c_i S_i`,
    /// `M_ij = S_j^T X^T.. I^c_i S_i` up the chain. Zero past n.
    pub fn mass_matrix(&self, q: &JVec) -> JMat {
        self.mass_matrix_with(&self.spatial_inertia, q)
    }

    fn mass_matrix_with(&self, inertia: &[Matrix6<f64>; MAX_JOINTS], q: &JVec) -> JMat {
        let n = self.n();
        let mut x = [Matrix6::zeros(); MAX_JOINTS];
        let mut s = [Vector6::zeros(); MAX_JOINTS];
        for i in 0..n {
            x[i] = motion_transform(&self.joint_pose(i, q[i]));
            s[i] = self.subspace(i);
        }
        let mut ic = *inertia;
        for i in (1..n).rev() {
            let add = x[i].transpose() * ic[i] * x[i];
            ic[i - 1] += add;
        }
        let mut m = JMat::zeros();
        for i in 0..n {
            let mut f = ic[i] * s[i];
            m[(i, i)] = s[i].dot(&f);
            let mut j = i;
            while j > 0 {
                f = x[j].transpose() * f;
                j -= 1;
                m[(i, j)] = s[j].dot(&f);
                m[(j, i)] = m[(i, j)];
            }
        }
        m
    }

    /// A Coriolis matrix: `C(q, qd) qd = coriolis_torque(q, qd)` and
    /// `Mdot - 2 C` skew-symmetric. With the bodies' world-frame (base-frame)
    /// spatial inertias `I_i`, velocities `v_i` and joint axes
    /// `s_k = X_{0<-k} S_k` (`s_k' = v_k x s_k`), `C = sum_i J_i^T (I_i J_i' +
    /// (v_i x*) I_i J_i)` where J_i holds s_1..s_i (Garofalo, Ott, Albu-Schaeffer,
    /// ICRA 2013, written in Featherstone's notation). Then `Mdot - 2C =
    /// sum (J'^T I J - J^T I J') + J^T (crm^T I - I crm) J`, skew-symmetric because
    /// `Idot = v x* I - I v x` in world coordinates. So
    /// `C_jk = s_j^T (Ic_m s_k' + Bc_m s_k)`, m = max(j, k), with the composites
    /// `Ic_m = sum_{i>=m} I_i`, `Bc_m = sum_{i>=m} (v_i x*) I_i`.
    pub fn coriolis_matrix(&self, q: &JVec, qd: &JVec) -> JMat {
        self.coriolis_matrix_with(&self.spatial_inertia, q, qd)
    }

    fn coriolis_matrix_with(&self, inertia: &[Matrix6<f64>; MAX_JOINTS], q: &JVec, qd: &JVec) -> JMat {
        let n = self.n();
        let fk = self.forward_kinematics(q);
        let mut s = [Vector6::zeros(); MAX_JOINTS];
        let mut sd = [Vector6::zeros(); MAX_JOINTS];
        let mut ic = [Matrix6::zeros(); MAX_JOINTS];
        let mut bc = [Matrix6::zeros(); MAX_JOINTS];
        let mut v = Vector6::zeros();
        for i in 0..n {
            // X_{i<-0} maps base to body coordinates; its inverse body to base.
            let to_body = motion_transform(&fk[i]);
            let to_base = motion_transform(&fk[i].inverse());
            s[i] = to_base * self.subspace(i);
            v += s[i] * qd[i];
            sd[i] = crm(&v) * s[i];
            ic[i] = to_body.transpose() * inertia[i] * to_body;
            bc[i] = crf(&v) * ic[i];
        }
        for i in (1..n).rev() {
            let (a, b) = (ic[i], bc[i]);
            ic[i - 1] += a;
            bc[i - 1] += b;
        }
        let mut c = JMat::zeros();
        for j in 0..n {
            for k in 0..n {
                let m = j.max(k);
                c[(j, k)] = s[j].dot(&(ic[m] * sd[k] + bc[m] * s[k]));
            }
        }
        c
    }

    /// Position (base frame) of the point `offset` given in the tip link's frame.
    pub fn point_position(&self, q: &JVec, offset: &Vector3<f64>) -> Vector3<f64> {
        (self.tip_pose(q) * nalgebra::Point3::from(*offset)).coords
    }

    /// Position Jacobian (3 x n, base-frame coordinates) of the point `offset`
    /// in the tip link's frame: `xdot = J qd`. Column j is `z_j x (p - o_j)` for a
    /// revolute joint and `z_j` for a prismatic one (z_j the axis and o_j the
    /// origin of body j in the base frame). A planar task takes rows 0 and 1.
    pub fn point_jacobian(&self, q: &JVec, offset: &Vector3<f64>) -> PosJacobian {
        let fk = self.forward_kinematics(q);
        let n = self.n();
        let p = (fk[n - 1] * self.tip_offset * nalgebra::Point3::from(*offset)).coords;
        let mut jac = PosJacobian::zeros();
        for j in 0..n {
            let z = fk[j].rotation * self.axis[j];
            let col = match self.kind[j] {
                JointKind::Revolute => z.cross(&(p - fk[j].translation.vector)),
                JointKind::Prismatic => z,
            };
            jac.set_column(j, &col);
        }
        jac
    }

    /// `J_dot(q, qd) qd` of [`Self::point_jacobian`]: the point's acceleration
    /// (base frame) when qdd = 0, without gravity. From the forward pass with
    /// qdd = 0: the classical acceleration of the body point r (body n's frame) is
    /// `a_O + omega x v_O + alpha x r + omega x (omega x r)`, with (alpha, a_O)
    /// the spatial acceleration and (omega, v_O) the spatial velocity of body n
    /// (RBDA Section 2.11, classical vs spatial acceleration).
    pub fn point_jdot_qd(&self, q: &JVec, qd: &JVec, offset: &Vector3<f64>) -> Vector3<f64> {
        let n = self.n();
        let p = self.forward_pass(q, qd, &JVec::zeros(), Vector6::zeros());
        let r = (self.tip_offset * nalgebra::Point3::from(*offset)).coords;
        let (w, vo) = (v3(&p.v[n - 1], 0), v3(&p.v[n - 1], 3));
        let (al, ao) = (v3(&p.a[n - 1], 0), v3(&p.a[n - 1], 3));
        let acc = ao + w.cross(&vo) + al.cross(&r) + w.cross(&w.cross(&r));
        self.forward_kinematics(q)[n - 1].rotation * acc
    }

    /// Torque regressor: `inverse_dynamics(q, qd, qdd) = Y(q, qd, qdd) * params()`
    /// for every parameter vector laid out as [`Self::params`].
    ///
    /// Per body the spatial force `f_i = I_i a_i + v_i x* I_i v_i` is linear in
    /// pi_i: with (alpha, a_O) = a_i, (omega, v_O) = v_i and the classical origin
    /// acceleration `a_c = a_O + omega x v_O`,
    /// `n = I_O alpha + omega x I_O omega + h x a_c`,
    /// `f = m a_c + (alpha x + omega x omega x) h` (h = m c), so `f_i = A_i pi_i`
    /// with the 6 x 10 matrix A_i below (Atkeson, An, Hollerbach 1986; the
    /// spatial form e.g. Wensing et al. 2018). Joint j receives
    /// `S_j^T X_{j+1}^T .. X_i^T A_i` for every body i >= j.
    pub fn regressor(&self, q: &JVec, qd: &JVec, qdd: &JVec) -> Regressor {
        self.regressor_impl(q, qd, qdd, true, true)
    }

    fn regressor_impl(&self, q: &JVec, qd: &JVec, qdd: &JVec, with_gravity: bool, with_friction: bool) -> Regressor {
        let n = self.n();
        let p = self.forward_pass(q, qd, qdd, self.gravity_base(with_gravity));
        let mut y = Regressor::zeros();
        for i in 0..n {
            let mut a = body_regressor(&p.v[i], &p.a[i]);
            let mut j = i;
            loop {
                let row = p.s[j].transpose() * a;
                y.fixed_view_mut::<1, LINK_PARAMS>(j, LINK_PARAMS * i).copy_from(&row);
                if j == 0 {
                    break;
                }
                a = p.x[j].transpose() * a;
                j -= 1;
            }
            if with_friction {
                y[(i, LINK_PARAMS * MAX_JOINTS + i)] = qd[i];
            }
        }
        y
    }
}

/// Spatial inertia (about the frame origin) of a link-parameter vector
/// `[m, h_x, h_y, h_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]` (RBDA Eq. 2.63; no
/// physical-consistency check: any ten numbers give a symmetric matrix).
pub fn spatial_inertia_of(p: &LinkParams) -> Matrix6<f64> {
    let h = skew(&Vector3::new(p[1], p[2], p[3]));
    let i_o = Matrix3::new(p[4], p[5], p[6], p[5], p[7], p[8], p[6], p[8], p[9]);
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&i_o);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&h);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&h.transpose());
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&(Matrix3::identity() * p[0]));
    m
}

/// The 4 x 4 pseudo-inertia of a link-parameter vector,
/// `J = [[ (1/2) tr(I_O) 1 - I_O, h ], [ h^T, m ]]` (I_O about the frame origin,
/// h = m c). The ten numbers are realisable by a rigid body iff J is positive
/// semidefinite (Wensing, Kim, Slotine, IEEE RA-L 2018; controller-notes 10).
/// J is linear in the parameters; `J = int [r; 1][r; 1]^T dm`.
pub fn pseudo_inertia(p: &LinkParams) -> Matrix4<f64> {
    let i_o = Matrix3::new(p[4], p[5], p[6], p[5], p[7], p[8], p[6], p[8], p[9]);
    let sigma = Matrix3::identity() * (0.5 * i_o.trace()) - i_o;
    let mut j = Matrix4::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&sigma);
    j.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(p[1], p[2], p[3]));
    j.fixed_view_mut::<1, 3>(3, 0).copy_from(&Vector3::new(p[1], p[2], p[3]).transpose());
    j[(3, 3)] = p[0];
    j
}

/// The inverse of [`pseudo_inertia`]: the link parameters of a symmetric 4 x 4
/// `J` (`I_O = tr(Sigma) 1 - Sigma`, Sigma the upper-left block).
pub fn link_params_of_pseudo_inertia(j: &Matrix4<f64>) -> LinkParams {
    let sigma = j.fixed_view::<3, 3>(0, 0).into_owned();
    let i_o = Matrix3::identity() * sigma.trace() - sigma;
    LinkParams::from_column_slice(&[
        j[(3, 3)],
        j[(0, 3)],
        j[(1, 3)],
        j[(2, 3)],
        i_o[(0, 0)],
        i_o[(0, 1)],
        i_o[(0, 2)],
        i_o[(1, 1)],
        i_o[(1, 2)],
        i_o[(2, 2)],
    ])
}

// The kernels of the general law (controller-notes 10): the model at an
// arbitrary parameter vector (the estimate), the momentum regressor Y_p and
// Y_h of the filtered regressor, and J_dot of a task point.
impl Chain {
    /// Spatial inertias of every body at the parameter vector `params` (laid
    /// out as [`Self::params`]).
    fn inertias_of(&self, params: &ParamVec) -> [Matrix6<f64>; MAX_JOINTS] {
        let mut out = [Matrix6::zeros(); MAX_JOINTS];
        for (i, o) in out.iter_mut().enumerate().take(self.n()) {
            *o = spatial_inertia_of(&params.fixed_rows::<LINK_PARAMS>(LINK_PARAMS * i).into_owned());
        }
        out
    }

    /// Viscous coefficients of `params` (zero past n).
    pub fn friction_of(&self, params: &ParamVec) -> JVec {
        let mut d = JVec::zeros();
        for i in 0..self.n() {
            d[i] = params[LINK_PARAMS * MAX_JOINTS + i];
        }
        d
    }

    /// `M(q, params)`: the mass matrix with the bodies' parameters taken from
    /// `params` instead of the chain's own (CRBA as [`Self::mass_matrix`]).
    pub fn mass_matrix_of(&self, q: &JVec, params: &ParamVec) -> JMat {
        self.mass_matrix_with(&self.inertias_of(params), q)
    }

    /// `N(q, qd, params) = C(q, qd) qd + g(q) + F qd` at `params` (Eq. 1's N
    /// for a serial chain, controller-notes 10).
    pub fn nonlinear_of(&self, q: &JVec, qd: &JVec, params: &ParamVec) -> JVec {
        self.rnea_with(&self.inertias_of(params), q, qd, &JVec::zeros(), true) + self.friction_of(params).component_mul(qd)
    }

    /// `M(q, params) qdd + N(q, qd, params)`.
    pub fn inverse_dynamics_of(&self, q: &JVec, qd: &JVec, qdd: &JVec, params: &ParamVec) -> JVec {
        self.rnea_with(&self.inertias_of(params), q, qd, qdd, true) + self.friction_of(params).component_mul(qd)
    }

    /// `Mdot(q, qd, params) = C + C^T` at `params` ([`Self::coriolis_matrix`]'s
    /// C, whose `Mdot - 2C` is skew-symmetric).
    pub fn mass_matrix_dot_of(&self, q: &JVec, qd: &JVec, params: &ParamVec) -> JMat {
        let c = self.coriolis_matrix_with(&self.inertias_of(params), q, qd);
        c + c.transpose()
    }

    /// The momentum regressor `Y_p(q, v)`: `M(q) v = Y_p(q, v) pi` for every
    /// parameter vector (friction columns zero). It is the torque regressor at
    /// zero velocity, acceleration v and no gravity (controller-notes 10).
    pub fn momentum_regressor(&self, q: &JVec, v: &JVec) -> Regressor {
        self.regressor_impl(q, &JVec::zeros(), v, false, false)
    }

    /// `Y_md(q, qd, v)`: `Mdot(q, qd) v = d/dt [M(q(t)) v]` (v held, q moving
    /// with qd) `= Y_md pi`.
    ///
    /// In body coordinates `M v = sum_i J_i^T I_i u_i` with the body twists
    /// `u_i = X_i u_{i-1} + S_i v_i` and constant `I_i`. With `Xdot_i = -(S_i
    /// qd_i) x X_i` (RBDA Section 4.4): `udot_i = X_i udot_{i-1} - (S_i qd_i) x
    /// (X_i u_{i-1})`; on the way back `d/dt X_k^T = X_k^T (S_k qd_k) x*`, so a
    /// body's 6 x 10 block pair (B, Bdot) = (A(u_i), A(udot_i)) moves to the
    /// parent as `Bdot <- X_k^T (Bdot + (S_k qd_k) x* B)`, `B <- X_k^T B`, and
    /// joint j receives `S_j^T Bdot`.
    pub fn mass_matrix_dot_regressor(&self, q: &JVec, qd: &JVec, v: &JVec) -> Regressor {
        let n = self.n();
        let mut x = [Matrix6::zeros(); MAX_JOINTS];
        let mut s = [Vector6::zeros(); MAX_JOINTS];
        let mut u = [Vector6::zeros(); MAX_JOINTS];
        let mut ud = [Vector6::zeros(); MAX_JOINTS];
        let (mut u_prev, mut ud_prev) = (Vector6::zeros(), Vector6::zeros());
        for i in 0..n {
            x[i] = motion_transform(&self.joint_pose(i, q[i]));
            s[i] = self.subspace(i);
            let xu = x[i] * u_prev;
            u[i] = xu + s[i] * v[i];
            ud[i] = x[i] * ud_prev - crm(&(s[i] * qd[i])) * xu;
            u_prev = u[i];
            ud_prev = ud[i];
        }
        let zero = Vector6::zeros();
        let mut y = Regressor::zeros();
        for i in 0..n {
            let mut b = body_regressor(&zero, &u[i]);
            let mut bd = body_regressor(&zero, &ud[i]);
            let mut j = i;
            loop {
                let row = s[j].transpose() * bd;
                y.fixed_view_mut::<1, LINK_PARAMS>(j, LINK_PARAMS * i).copy_from(&row);
                if j == 0 {
                    break;
                }
                bd = x[j].transpose() * (bd + crf(&(s[j] * qd[j])) * b);
                b = x[j].transpose() * b;
                j -= 1;
            }
        }
        y
    }

    /// `Y_h(q, qd)`: `h = -C(q, qd)^T qd + g(q) + F qd = Y_h pi`, the second
    /// piece of the filtered regressor (controller-notes 10: `tau = pdot + h`
    /// with `p = M qd`). Since `Mdot = C + C^T`, `-C^T qd = C qd - Mdot qd`:
    /// `Y_h = Y(q, qd, 0) - Y_md(q, qd, qd)`.
    pub fn h_regressor(&self, q: &JVec, qd: &JVec) -> Regressor {
        let mut y = self.regressor(q, qd, &JVec::zeros());
        y -= self.mass_matrix_dot_regressor(q, qd, qd);
        y
    }

    /// `dJ/dq_k` (3 x n, base frame) of [`Self::point_jacobian`] for every k (zero
    /// past n). For a revolute joint k every body from k on turns about z_k:
    /// column j's derivative is `z_k x c_j` for k <= j (Jacobi's identity on
    /// `z_j x (p - o_j)`), and `z_j x c_k` (revolute j) or 0 (prismatic j) for
    /// k > j, where only the point moves. For a prismatic joint k nothing turns:
    /// column j's derivative is `z_j x z_k` (revolute j, k > j) or 0.
    pub fn point_jacobian_derivatives(&self, q: &JVec, offset: &Vector3<f64>) -> [PosJacobian; MAX_JOINTS] {
        let n = self.n();
        let fk = self.forward_kinematics(q);
        let jac = self.point_jacobian(q, offset);
        let mut z = [Vector3::zeros(); MAX_JOINTS];
        for j in 0..n {
            z[j] = fk[j].rotation * self.axis[j];
        }
        let mut out = [PosJacobian::zeros(); MAX_JOINTS];
        for k in 0..n {
            for j in 0..n {
                let cj = jac.column(j).into_owned();
                let col = match (self.kind[k], self.kind[j]) {
                    (JointKind::Revolute, _) if k <= j => z[k].cross(&cj),
                    (JointKind::Revolute, JointKind::Revolute) => z[j].cross(&jac.column(k).into_owned()),
                    (JointKind::Revolute, JointKind::Prismatic) => Vector3::zeros(),
                    (JointKind::Prismatic, JointKind::Revolute) if k > j => z[j].cross(&z[k]),
                    (JointKind::Prismatic, _) => Vector3::zeros(),
                };
                out[k].set_column(j, &col);
            }
        }
        out
    }

    /// `J_dot(q, qd)` (3 x n, base frame) of [`Self::point_jacobian`]. Column j
    /// of J is `z_j x (p - o_j)` (revolute) or `z_j` (prismatic); with body j's
    /// angular velocity `w_j` and origin velocity `o_dot_j` (base frame),
    /// `z_dot_j = w_j x z_j` and the column's rate is
    /// `(w_j x z_j) x (p - o_j) + z_j x (p_dot - o_dot_j)` or `w_j x z_j`.
    pub fn point_jacobian_dot(&self, q: &JVec, qd: &JVec, offset: &Vector3<f64>) -> PosJacobian {
        let n = self.n();
        let fk = self.forward_kinematics(q);
        let pass = self.forward_pass(q, qd, &JVec::zeros(), Vector6::zeros());
        let p = (fk[n - 1] * self.tip_offset * nalgebra::Point3::from(*offset)).coords;
        let p_dot = self.point_jacobian(q, offset) * qd;
        let mut jd = PosJacobian::zeros();
        for j in 0..n {
            let rot = fk[j].rotation;
            let z = rot * self.axis[j];
            let w = rot * v3(&pass.v[j], 0);
            let o_dot = rot * v3(&pass.v[j], 3);
            let z_dot = w.cross(&z);
            let col = match self.kind[j] {
                JointKind::Revolute => z_dot.cross(&(p - fk[j].translation.vector)) + z.cross(&(p_dot - o_dot)),
                JointKind::Prismatic => z_dot,
            };
            jd.set_column(j, &col);
        }
        jd
    }
}

/// `A(v, a)` with `I a + v x* I v = A pi` (see [`Chain::regressor`]).
fn body_regressor(v: &Vector6<f64>, a: &Vector6<f64>) -> SMatrix<f64, 6, LINK_PARAMS> {
    let (w, vo) = (v3(v, 0), v3(v, 3));
    let (al, ao) = (v3(a, 0), v3(a, 3));
    let ac = ao + w.cross(&vo);
    let mut m = SMatrix::<f64, 6, LINK_PARAMS>::zeros();
    // Column 0, the mass: force m a_c.
    m.fixed_view_mut::<3, 1>(3, 0).copy_from(&ac);
    // Columns 1..4, h: moment h x a_c = -[a_c]x h; force ([alpha]x + [omega]x^2) h.
    m.fixed_view_mut::<3, 3>(0, 1).copy_from(&(-skew(&ac)));
    let sw = skew(&w);
    m.fixed_view_mut::<3, 3>(3, 1).copy_from(&(skew(&al) + sw * sw));
    // Columns 4..10, I_O: I_O u = L(u) [Ixx, Ixy, Ixz, Iyy, Iyz, Izz].
    let l = |u: &Vector3<f64>| {
        SMatrix::<f64, 3, 6>::from_row_slice(&[
            u.x, u.y, u.z, 0.0, 0.0, 0.0, //
            0.0, u.x, 0.0, u.y, u.z, 0.0, //
            0.0, 0.0, u.x, 0.0, u.y, u.z,
        ])
    };
    m.fixed_view_mut::<3, 6>(0, 4).copy_from(&(l(&al) + sw * l(&w)));
    m
}

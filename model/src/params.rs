//! Physical link data, the link-data coordinates psi, and the linear map
//! phi = L psi onto the nine parameters of Eq. (68) (controller-notes 1, 6).
//!
//! For a planar arm with no gravity, link i enters the dynamics only through
//! its mass m_i, its first moment h_i = m_i lc_i and its second moment about
//! its own joint J_i = I_i + m_i lc_i^2 (I_i: rotational inertia about the
//! centre of mass). m_1 and h_1 do not enter, so the estimation coordinates are
//!
//! ```text
//! psi = [J1, m2, h2, J2, m3, h3, J3, f1, f2, f3]
//! ```
//!
//! and, from the Lagrangian of the chain (checked against Newton-Euler in
//! `model/tests/dynamics.rs`):
//!
//! ```text
//! phi1 = J1 + l1^2 m2 + J2 + (l1^2 + l2^2) m3 + J3
//! phi2 = J2 + l2^2 m3 + J3
//! phi3 = J3
//! phi4 = l1 h2 + l1 l2 m3
//! phi5 = l1 h3
//! phi6 = l2 h3
//! phi7..9 = f1..f3 (viscous friction)
//! ```
//!
//! L has rank 8: phi6 = (l2/l1) phi5 structurally, and m2, J1, J2 can trade
//! against each other without changing phi.

use crate::{check, ArmGeometry, MatPQ, ModelError, VecP, VecQ, N};
use serde::{Deserialize, Serialize};

/// Index of each link-data coordinate in psi.
pub mod idx {
    pub const J1: usize = 0;
    pub const M2: usize = 1;
    pub const H2: usize = 2;
    pub const J2: usize = 3;
    pub const M3: usize = 4;
    pub const H3: usize = 5;
    pub const J3: usize = 6;
    pub const F1: usize = 7;
    pub const F2: usize = 8;
    pub const F3: usize = 9;
    /// (mass, first moment, second moment) of links 2 and 3.
    pub const CONES: [(usize, usize, usize); 2] = [(M2, H2, J2), (M3, H3, J3)];
    /// Friction coordinates.
    pub const FRICTION: [usize; 3] = [F1, F2, F3];
    /// Names for reports and errors.
    pub const NAMES: [&str; 10] = ["J1", "m2", "h2", "J2", "m3", "h3", "J3", "f1", "f2", "f3"];
}

/// Physical data of one link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct LinkData {
    pub mass_kg: f64,
    /// Distance of the centre of mass from the link's joint, along the link.
    pub com_m: f64,
    /// Rotational inertia about the centre of mass (perpendicular to the plane).
    pub inertia_com_kgm2: f64,
    /// Viscous friction of the link's joint.
    pub friction_nms: f64,
}

/// Physical data of all links, as the plant simulator is configured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct LinkDataSet {
    #[serde(deserialize_with = "crate::exact::array")]
    pub links: [LinkData; N],
}

impl LinkDataSet {
    /// The arm of Section 7 (controller-notes 1): point masses 3.6, 2.6, 2.0 kg at the
    /// link midpoints, no rotational inertia, 8 N m s/rad viscous friction per joint.
    pub fn paper() -> Self {
        let l = ArmGeometry::PAPER.link_lengths_m;
        let m = [3.6, 2.6, 2.0];
        let mut links = [LinkData { mass_kg: 0.0, com_m: 0.0, inertia_com_kgm2: 0.0, friction_nms: 8.0 }; N];
        for i in 0..N {
            links[i].mass_kg = m[i];
            links[i].com_m = 0.5 * l[i];
        }
        LinkDataSet { links }
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        const F: [[&str; 4]; N] = [
            ["links[0].mass-kg", "links[0].com-m", "links[0].inertia-com-kgm2", "links[0].friction-nms"],
            ["links[1].mass-kg", "links[1].com-m", "links[1].inertia-com-kgm2", "links[1].friction-nms"],
            ["links[2].mass-kg", "links[2].com-m", "links[2].inertia-com-kgm2", "links[2].friction-nms"],
        ];
        for (i, l) in self.links.iter().enumerate() {
            check(F[i][0], l.mass_kg, l.mass_kg > 0.0 && l.mass_kg < 1e4, "must lie in (0, 1e4) kg")?;
            check(F[i][1], l.com_m, l.com_m.abs() < 100.0, "|com| must be below 100 m")?;
            check(F[i][2], l.inertia_com_kgm2, l.inertia_com_kgm2 >= 0.0 && l.inertia_com_kgm2 < 1e4, "must lie in [0, 1e4) kg m^2")?;
            check(F[i][3], l.friction_nms, l.friction_nms >= 0.0 && l.friction_nms < 1e4, "must lie in [0, 1e4) N m s")?;
        }
        Ok(())
    }

    /// The link-data coordinates psi of these links.
    pub fn psi(&self) -> VecQ {
        let second = |l: &LinkData| l.inertia_com_kgm2 + l.mass_kg * l.com_m * l.com_m;
        let [l1, l2, l3] = &self.links;
        VecQ::from_column_slice(&[
            second(l1),
            l2.mass_kg,
            l2.mass_kg * l2.com_m,
            second(l2),
            l3.mass_kg,
            l3.mass_kg * l3.com_m,
            second(l3),
            l1.friction_nms,
            l2.friction_nms,
            l3.friction_nms,
        ])
    }
}

/// The linear map phi = L psi for a given geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamMap {
    pub l: MatPQ,
}

impl ParamMap {
    pub fn new(geometry: &ArmGeometry) -> Self {
        use idx::*;
        let [l1, l2, _] = geometry.link_lengths_m;
        let mut l = MatPQ::zeros();
        l[(0, J1)] = 1.0;
        l[(0, M2)] = l1 * l1;
        l[(0, J2)] = 1.0;
        l[(0, M3)] = l1 * l1 + l2 * l2;
        l[(0, J3)] = 1.0;
        l[(1, J2)] = 1.0;
        l[(1, M3)] = l2 * l2;
        l[(1, J3)] = 1.0;
        l[(2, J3)] = 1.0;
        l[(3, H2)] = l1;
        l[(3, M3)] = l1 * l2;
        l[(4, H3)] = l1;
        l[(5, H3)] = l2;
        l[(6, F1)] = 1.0;
        l[(7, F2)] = 1.0;
        l[(8, F3)] = 1.0;
        ParamMap { l }
    }

    pub fn phi(&self, psi: &VecQ) -> VecP {
        self.l * psi
    }
}

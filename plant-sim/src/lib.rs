//! The plant simulator's integrator: Eq. (68) with fixed-step classical RK4,
//! a configurable number of substeps per control period, and the torque held
//! constant over the period (zero-order hold), as a motor driver holds the
//! last command.

use rtarm_model::{ArmGeometry, Dynamics, LinkDataSet, ParamMap, VecM, VecN, VecP};
use serde::{Deserialize, Serialize};

pub mod chain_plant;
pub mod config;
pub mod server;

/// Errors of plant configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error("{field} = {value} is out of range: {bound}")]
    OutOfRange { field: &'static str, value: f64, bound: &'static str },
    #[error(transparent)]
    Model(#[from] rtarm_model::ModelError),
}

/// Faults inside a plant step: small, `Copy`, no allocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PlantFault {
    #[error("torque command is not finite")]
    NonFiniteTorque,
    #[error("plant state became non-finite (integration diverged)")]
    NonFiniteState,
    #[error("plant inertia matrix is not positive definite")]
    IndefiniteInertia,
}

/// Integrator settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct IntegratorConfig {
    /// RK4 substeps per control period (torque held over all of them).
    pub substeps: u32,
}

impl IntegratorConfig {
    pub fn validate(&self) -> Result<(), PlantError> {
        if !(1..=10_000).contains(&self.substeps) {
            return Err(PlantError::OutOfRange {
                field: "plant.integrator.substeps",
                value: self.substeps as f64,
                bound: "must lie in [1, 10000]",
            });
        }
        Ok(())
    }
}

/// Joint-space state of the arm plus the task-space quantities a driver reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    pub t_s: f64,
    pub theta: VecN,
    pub theta_dot: VecN,
    pub x: VecM,
    pub x_dot: VecM,
}

/// The simulated arm.
#[derive(Debug, Clone)]
pub struct Plant {
    geometry: ArmGeometry,
    dynamics: Dynamics,
    substeps: u32,
    t_s: f64,
    theta: VecN,
    theta_dot: VecN,
}

impl Plant {
    /// The plant of a `[plant]` section, at the `[initial]` state.
    pub fn from_config(plant: &config::PlantConfig, initial: &config::InitialState) -> Result<Self, PlantError> {
        Plant::new(
            plant.geometry,
            &plant.links,
            plant.integrator,
            VecN::from(initial.theta_rad),
            VecN::from(initial.theta_dot_rad_s),
        )
    }

    pub fn new(
        geometry: ArmGeometry,
        links: &LinkDataSet,
        integrator: IntegratorConfig,
        theta0: VecN,
        theta_dot0: VecN,
    ) -> Result<Self, PlantError> {
        geometry.validate()?;
        links.validate()?;
        integrator.validate()?;
        let phi = ParamMap::new(&geometry).phi(&links.psi());
        Ok(Plant { geometry, dynamics: Dynamics::new(phi), substeps: integrator.substeps, t_s: 0.0, theta: theta0, theta_dot: theta_dot0 })
    }

    /// The true parameter vector phi of Eq. (68) for this arm.
    pub fn phi(&self) -> VecP {
        self.dynamics.phi
    }

    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    pub fn state(&self) -> PlantState {
        let (j, _) = self.geometry.jacobian(&self.theta, &self.theta_dot);
        PlantState {
            t_s: self.t_s,
            theta: self.theta,
            theta_dot: self.theta_dot,
            x: self.geometry.forward(&self.theta),
            // Eq. (4).
            x_dot: j * self.theta_dot,
        }
    }

    /// Advance one control period `dt_s` with `tau` held constant (zero-order hold),
    /// by `substeps` classical RK4 steps. Allocation-free.
    pub fn step(&mut self, tau: &VecN, dt_s: f64) -> Result<PlantState, PlantFault> {
        if !tau.iter().all(|v| v.is_finite()) {
            return Err(PlantFault::NonFiniteTorque);
        }
        let h = dt_s / self.substeps as f64;
        let f = |th: &VecN, td: &VecN| -> Result<VecN, PlantFault> {
            self.dynamics.acceleration(th, td, tau).ok_or(PlantFault::IndefiniteInertia)
        };
        let (mut th, mut td) = (self.theta, self.theta_dot);
        for _ in 0..self.substeps {
            let a1 = f(&th, &td)?;
            let (th2, td2) = (th + td * (0.5 * h), td + a1 * (0.5 * h));
            let a2 = f(&th2, &td2)?;
            let (th3, td3) = (th + td2 * (0.5 * h), td + a2 * (0.5 * h));
            let a3 = f(&th3, &td3)?;
            let (th4, td4) = (th + td3 * h, td + a3 * h);
            let a4 = f(&th4, &td4)?;
            th += (td + (td2 + td3) * 2.0 + td4) * (h / 6.0);
            td += (a1 + (a2 + a3) * 2.0 + a4) * (h / 6.0);
        }
        if !(th.iter().chain(td.iter()).all(|v| v.is_finite())) {
            return Err(PlantFault::NonFiniteState);
        }
        self.theta = th;
        self.theta_dot = td;
        self.t_s += dt_s;
        Ok(self.state())
    }
}

//! Command shaping between the control law and the wire: a hard joint-limit
//! guard, per-joint torque saturation and a per-joint torque-rate limit.
//!
//! The daemon loop passes each raw torque of [`crate::Controller`] through
//! [`CommandShaper::shape`] before it publishes it, and reports the returned
//! [`shaping_flags`] in telemetry.
//!
//! Order of the steps in one tick (each step sees the output of the one before):
//! 1. **joint guard**: if a joint is outside its hard range, or predicted to
//!    leave it within `velocity-margin-s`, the target torque becomes the safe
//!    torque (zero);
//! 2. **saturation**: |tau_i| <= torque-max-nm[i], sign kept;
//! 3. **rate limit**: |tau_i(k) - tau_i(k-1)| <= torque-rate-max-nm-s[i] * T.
//!
//! The rate limit is the last word: the published torque never jumps by more
//! than rate * T (up to one rounding of the addition), not when the guard trips
//! and not after a re-sync, because [`CommandShaper::reset`] makes the next
//! command ramp from the torque the caller says was last applied.
//!
//! A guard trip ramps the torque to zero under the rate limit rather than
//! stepping it: a step to zero torque on a moving arm is itself a jolt (the
//! actuators and the structure see the full torque step at once), while with
//! viscous joint friction the arm brakes as the torque decays.
//! Without a configured rate limit the trip does step to zero. The trip is
//! latched until [`CommandShaper::reset`]: an arm that bounces back into its
//! range does not get the control torque that drove it out re-applied. The
//! caller puts the arm into its safe state and reports the fault; to publish the
//! ramp it keeps sending `shape` outputs until they reach zero (or, if it sends
//! the safe command at once, it calls [`CommandShaper::set_safe`]).
//!
//! A non-finite raw torque is replaced by the safe torque at once (flag
//! [`shaping_flags::NON_FINITE`]): there is no trustworthy target to ramp to,
//! and this matches the daemon's handling of a control-law fault.
//!
//! With every section absent ([`SafetyConfig::default`]) `shape` is the identity:
//! the output is bit-identical to the input and the flags are 0, so the daemon
//! and the in-process runner stay bit-identical to the unshaped controller.

use rtarm_model::{VecN, N};
use serde::{Deserialize, Serialize};

/// Bits of [`Shaped::flags`]: which step changed the command this tick.
pub mod shaping_flags {
    /// Saturation changed at least one component.
    pub const SATURATED: u32 = 1 << 0;
    /// The rate limit changed at least one component.
    pub const RATE_LIMITED: u32 = 1 << 1;
    /// The joint guard is tripped (latched): the target torque is the safe torque.
    pub const GUARD_TRIPPED: u32 = 1 << 2;
    /// The raw torque had a non-finite component; the safe torque was returned.
    pub const NON_FINITE: u32 = 1 << 3;
}

/// Errors of the `[safety]` config section (and of the shaper's period).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SafetyConfigError {
    #[error("safety.{field} = {value} is out of range: {bound}")]
    OutOfRange { field: &'static str, value: f64, bound: &'static str },
    #[error("safety.{field} = {value} is out of range: must be < safety.{upper_field} = {upper}")]
    NotBelow { field: &'static str, value: f64, upper_field: &'static str, upper: f64 },
    #[error("command shaper period-s = {value} is out of range: must lie in (0, 1] s")]
    Period { value: f64 },
}

fn check(field: &'static str, value: f64, ok: bool, bound: &'static str) -> Result<(), SafetyConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(SafetyConfigError::OutOfRange { field, value, bound })
    }
}

const TORQUE_MAX: [&str; N] = ["torque-max-nm[0]", "torque-max-nm[1]", "torque-max-nm[2]"];
const RATE_MAX: [&str; N] = ["torque-rate-max-nm-s[0]", "torque-rate-max-nm-s[1]", "torque-rate-max-nm-s[2]"];
const GUARD_MIN: [&str; N] = ["joint-guard.min-rad[0]", "joint-guard.min-rad[1]", "joint-guard.min-rad[2]"];
const GUARD_MAX: [&str; N] = ["joint-guard.max-rad[0]", "joint-guard.max-rad[1]", "joint-guard.max-rad[2]"];

/// `[safety.joint-guard]`: the hard joint-limit guard. Independent of the
/// null-space sub-task (which only steers away from `[controller.limits]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct JointGuardConfig {
    /// Lower hard limit of each joint, rad.
    #[serde(deserialize_with = "rtarm_model::exact::array")]
    pub min_rad: [f64; N],
    /// Upper hard limit of each joint, rad.
    #[serde(deserialize_with = "rtarm_model::exact::array")]
    pub max_rad: [f64; N],
    /// Look-ahead of the predicted crossing theta_i + theta_dot_i * margin, s;
    /// 0 checks the measured position only.
    #[serde(default)]
    pub velocity_margin_s: f64,
}

impl JointGuardConfig {
    pub fn validate(&self) -> Result<(), SafetyConfigError> {
        for i in 0..N {
            let (lo, hi) = (self.min_rad[i], self.max_rad[i]);
            check(GUARD_MIN[i], lo, lo.abs() <= 100.0, "|value| must be <= 100 rad")?;
            check(GUARD_MAX[i], hi, hi.abs() <= 100.0, "|value| must be <= 100 rad")?;
            if !(lo < hi) {
                return Err(SafetyConfigError::NotBelow { field: GUARD_MIN[i], value: lo, upper_field: GUARD_MAX[i], upper: hi });
            }
        }
        let m = self.velocity_margin_s;
        check("joint-guard.velocity-margin-s", m, (0.0..=1.0).contains(&m), "must lie in [0, 1] s")?;
        Ok(())
    }

    /// The first joint (lowest index) outside its range, measured or predicted.
    /// NaN angles or velocities (with a margin) trip.
    fn check(&self, theta: &VecN, theta_dot: &VecN) -> Option<GuardTrip> {
        let m = self.velocity_margin_s;
        for joint in 0..N {
            let (lo, hi) = (self.min_rad[joint], self.max_rad[joint]);
            let th = theta[joint];
            if !(th >= lo) {
                return Some(GuardTrip { joint, theta: th, bound: lo });
            }
            if !(th <= hi) {
                return Some(GuardTrip { joint, theta: th, bound: hi });
            }
            if m > 0.0 {
                let predicted = th + theta_dot[joint] * m;
                if !(predicted >= lo) {
                    return Some(GuardTrip { joint, theta: predicted, bound: lo });
                }
                if !(predicted <= hi) {
                    return Some(GuardTrip { joint, theta: predicted, bound: hi });
                }
            }
        }
        None
    }
}

/// `[safety]` of the daemon config. Every field is optional: absent means no limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct SafetyConfig {
    /// Per-joint saturation |tau_i| <= max_i, N m.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "rtarm_model::exact::option_array")]
    pub torque_max_nm: Option<[f64; N]>,
    /// Per-joint rate limit |tau_i(k) - tau_i(k-1)| <= rate_i * T, N m/s.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "rtarm_model::exact::option_array")]
    pub torque_rate_max_nm_s: Option<[f64; N]>,
    /// The hard joint-limit guard.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_guard: Option<JointGuardConfig>,
    /// A law demanding more than `demand-factor` x `torque-max-nm` on any joint
    /// for `demand-ticks` consecutive ticks is a control fault (a controlled
    /// stop), not silent saturation. Used only with `torque-max-nm`.
    #[serde(default = "default_demand_factor")]
    pub demand_factor: f64,
    #[serde(default = "default_demand_ticks")]
    pub demand_ticks: u32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            torque_max_nm: None,
            torque_rate_max_nm_s: None,
            joint_guard: None,
            demand_factor: default_demand_factor(),
            demand_ticks: default_demand_ticks(),
        }
    }
}

fn default_demand_factor() -> f64 {
    10.0
}

fn default_demand_ticks() -> u32 {
    10
}

impl SafetyConfig {
    pub fn validate(&self) -> Result<(), SafetyConfigError> {
        if let Some(max) = self.torque_max_nm {
            for (i, v) in max.iter().enumerate() {
                check(TORQUE_MAX[i], *v, *v > 0.0 && *v <= 1e4, "must lie in (0, 1e4] N m")?;
            }
        }
        if let Some(rate) = self.torque_rate_max_nm_s {
            for (i, v) in rate.iter().enumerate() {
                check(RATE_MAX[i], *v, *v > 0.0 && *v <= 1e7, "must lie in (0, 1e7] N m/s")?;
            }
        }
        if let Some(g) = &self.joint_guard {
            g.validate()?;
        }
        let f = self.demand_factor;
        check("demand-factor", f, (1.0..=1e3).contains(&f), "must lie in [1, 1000]")?;
        let n = self.demand_ticks;
        check("demand-ticks", f64::from(n), (1..=100_000).contains(&n), "must lie in [1, 100000] ticks")?;
        Ok(())
    }

    /// Whether saturation, the rate limit and the joint guard are all configured
    /// (what every shipped and generated config must have).
    pub fn is_complete(&self) -> Result<(), &'static str> {
        if self.torque_max_nm.is_none() {
            return Err("safety.torque-max-nm");
        }
        if self.torque_rate_max_nm_s.is_none() {
            return Err("safety.torque-rate-max-nm-s");
        }
        if self.joint_guard.is_none() {
            return Err("safety.joint-guard");
        }
        Ok(())
    }

    /// No limit configured: [`CommandShaper::shape`] is the identity on finite torques.
    pub fn is_unlimited(&self) -> bool {
        self.torque_max_nm.is_none() && self.torque_rate_max_nm_s.is_none() && self.joint_guard.is_none()
    }
}

/// Which joint tripped the guard. `theta` is the angle that crossed `bound`:
/// the measured theta_i if it is outside, else the predicted
/// theta_i + theta_dot_i * velocity-margin-s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardTrip {
    pub joint: usize,
    pub theta: f64,
    pub bound: f64,
}

/// One shaped command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shaped {
    /// The torque to publish, N m. Always finite.
    pub tau: VecN,
    /// [`shaping_flags`] bits.
    pub flags: u32,
    /// The latched guard trip (the first since the last [`CommandShaper::reset`]).
    pub guard: Option<GuardTrip>,
}

/// The shaping state: limits and the last published torque. `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandShaper {
    torque_max_nm: Option<[f64; N]>,
    /// rate_i * T, N m per tick.
    rate_step_nm: Option<[f64; N]>,
    guard: Option<JointGuardConfig>,
    /// demand-factor x torque-max-nm, N m.
    demand_bound_nm: Option<[f64; N]>,
    demand_ticks: u32,
    tau_prev: VecN,
    tripped: Option<GuardTrip>,
}

impl CommandShaper {
    /// Validates `cfg` and the control period `period_s` (in (0, 1] s). The
    /// previous torque starts at the safe torque (zero).
    pub fn new(cfg: &SafetyConfig, period_s: f64) -> Result<Self, SafetyConfigError> {
        cfg.validate()?;
        if !(period_s > 0.0 && period_s <= 1.0) {
            return Err(SafetyConfigError::Period { value: period_s });
        }
        Ok(CommandShaper {
            torque_max_nm: cfg.torque_max_nm,
            rate_step_nm: cfg.torque_rate_max_nm_s.map(|r| r.map(|r| r * period_s)),
            guard: cfg.joint_guard,
            demand_bound_nm: cfg.torque_max_nm.map(|m| m.map(|m| m * cfg.demand_factor)),
            demand_ticks: cfg.demand_ticks,
            tau_prev: VecN::zeros(),
            tripped: None,
        })
    }

    /// Sets the previous torque the rate limiter ramps from and clears a latched
    /// guard trip. Call with the safe torque at start and on re-sync. A
    /// non-finite component is stored as 0.
    pub fn reset(&mut self, tau_prev: VecN) {
        self.tau_prev = tau_prev.map(|v| if v.is_finite() { v } else { 0.0 });
        self.tripped = None;
    }

    /// Records that the safe command (zero) was sent instead of a shaped one, so
    /// the next `shape` rate-limits from zero. A latched trip stays latched.
    pub fn set_safe(&mut self) {
        self.tau_prev = VecN::zeros();
    }

    /// Whether `tau_raw` exceeds demand-factor x torque-max-nm on some joint (or
    /// is not finite). Always false without a saturation.
    pub fn demand_exceeded(&self, tau_raw: &VecN) -> bool {
        self.demand_bound_nm.is_some_and(|b| tau_raw.iter().zip(b).any(|(t, b)| !(t.abs() <= b)))
    }

    /// `demand-ticks`.
    pub fn demand_ticks(&self) -> u32 {
        self.demand_ticks
    }

    /// The latched guard trip, if any.
    pub fn tripped(&self) -> Option<GuardTrip> {
        self.tripped
    }

    /// The last torque returned by `shape` (or set by `reset`/`set_safe`).
    pub fn tau_prev(&self) -> VecN {
        self.tau_prev
    }

    /// Shapes one raw torque: guard, then saturation, then rate limit.
    pub fn shape(&mut self, tau_raw: &VecN, theta: &VecN, theta_dot: &VecN) -> Shaped {
        let mut flags = 0;
        // 1. Joint guard (latched).
        if self.tripped.is_none() {
            if let Some(g) = &self.guard {
                self.tripped = g.check(theta, theta_dot);
            }
        }
        if self.tripped.is_some() {
            flags |= shaping_flags::GUARD_TRIPPED;
        }
        // A non-finite torque: the safe torque at once, never NaN on the wire.
        if !tau_raw.iter().all(|v| v.is_finite()) {
            self.tau_prev = VecN::zeros();
            return Shaped { tau: VecN::zeros(), flags: flags | shaping_flags::NON_FINITE, guard: self.tripped };
        }
        let mut tau = if self.tripped.is_some() { VecN::zeros() } else { *tau_raw };
        // 2. Saturation, sign kept.
        if let Some(max) = &self.torque_max_nm {
            for (v, m) in tau.iter_mut().zip(max) {
                if *v > *m {
                    *v = *m;
                    flags |= shaping_flags::SATURATED;
                } else if *v < -*m {
                    *v = -*m;
                    flags |= shaping_flags::SATURATED;
                }
            }
        }
        // 3. Rate limit from the previous published torque.
        if let Some(step) = &self.rate_step_nm {
            for ((v, p), s) in tau.iter_mut().zip(self.tau_prev.iter()).zip(step) {
                let d = *v - *p;
                if d > *s {
                    *v = *p + *s;
                    flags |= shaping_flags::RATE_LIMITED;
                } else if d < -*s {
                    *v = *p - *s;
                    flags |= shaping_flags::RATE_LIMITED;
                }
            }
        }
        self.tau_prev = tau;
        Shaped { tau, flags, guard: self.tripped }
    }
}

#[cfg(test)]
mod tests {
    use super::shaping_flags::*;
    use super::*;

    const Z: VecN = VecN::new(0.0, 0.0, 0.0);

    #[test]
    fn default_config_is_valid_and_unlimited() {
        let cfg = SafetyConfig::default();
        assert_eq!(cfg.validate(), Ok(()));
        assert!(cfg.is_unlimited());
    }

    #[test]
    fn saturation_clamps_each_joint_keeping_sign() {
        let cfg = SafetyConfig { torque_max_nm: Some([1.0, 2.0, 3.0]), ..SafetyConfig::default() };
        let mut s = CommandShaper::new(&cfg, 0.001).unwrap();
        let out = s.shape(&VecN::new(-5.0, 1.5, 4.0), &Z, &Z);
        assert_eq!(out.tau, VecN::new(-1.0, 1.5, 3.0));
        assert_eq!(out.flags, SATURATED);
        let out = s.shape(&VecN::new(0.5, -1.0, -3.0), &Z, &Z);
        assert_eq!(out.tau, VecN::new(0.5, -1.0, -3.0));
        assert_eq!(out.flags, 0);
    }

    #[test]
    fn rate_limit_steps_by_rate_times_period() {
        // 512 N m/s * 2^-10 s = 0.5 N m per tick, exactly.
        let cfg = SafetyConfig { torque_rate_max_nm_s: Some([512.0; N]), ..SafetyConfig::default() };
        let mut s = CommandShaper::new(&cfg, 1.0 / 1024.0).unwrap();
        let out = s.shape(&VecN::new(1.2, -1.2, 0.25), &Z, &Z);
        assert_eq!(out.tau, VecN::new(0.5, -0.5, 0.25));
        assert_eq!(out.flags, RATE_LIMITED);
    }

    #[test]
    fn guard_trip_is_latched_until_reset() {
        let g = JointGuardConfig { min_rad: [-1.0; N], max_rad: [1.0; N], velocity_margin_s: 0.0 };
        let cfg = SafetyConfig { joint_guard: Some(g), ..SafetyConfig::default() };
        let mut s = CommandShaper::new(&cfg, 0.001).unwrap();
        let tau = VecN::new(1.0, 2.0, 3.0);
        let out = s.shape(&tau, &VecN::new(0.0, 1.5, 0.0), &Z);
        assert_eq!(out.guard, Some(GuardTrip { joint: 1, theta: 1.5, bound: 1.0 }));
        // Back inside: still tripped.
        let out = s.shape(&tau, &Z, &Z);
        assert_eq!((out.tau, out.flags), (Z, GUARD_TRIPPED));
        assert_eq!(out.guard, Some(GuardTrip { joint: 1, theta: 1.5, bound: 1.0 }));
        s.reset(Z);
        let out = s.shape(&tau, &Z, &Z);
        assert_eq!((out.tau, out.flags, out.guard), (tau, 0, None));
    }

    #[test]
    fn nan_angle_trips_the_guard() {
        let g = JointGuardConfig { min_rad: [-1.0; N], max_rad: [1.0; N], velocity_margin_s: 0.0 };
        let cfg = SafetyConfig { joint_guard: Some(g), ..SafetyConfig::default() };
        let mut s = CommandShaper::new(&cfg, 0.001).unwrap();
        let out = s.shape(&VecN::new(1.0, 1.0, 1.0), &VecN::new(0.0, 0.0, f64::NAN), &Z);
        assert_eq!(out.tau, Z);
        let trip = out.guard.unwrap();
        assert_eq!((trip.joint, trip.bound), (2, -1.0));
        assert!(trip.theta.is_nan());
    }

    #[test]
    fn reset_and_set_safe_set_the_ramp_origin() {
        let cfg = SafetyConfig { torque_rate_max_nm_s: Some([1000.0; N]), ..SafetyConfig::default() };
        let mut s = CommandShaper::new(&cfg, 0.001).unwrap();
        s.reset(VecN::new(3.0, f64::NAN, -3.0));
        assert_eq!(s.tau_prev(), VecN::new(3.0, 0.0, -3.0));
        s.set_safe();
        assert_eq!(s.tau_prev(), Z);
    }

    #[test]
    fn period_is_validated() {
        let e = CommandShaper::new(&SafetyConfig::default(), 0.0).unwrap_err();
        assert_eq!(e.to_string(), "command shaper period-s = 0 is out of range: must lie in (0, 1] s");
        assert!(CommandShaper::new(&SafetyConfig::default(), f64::NAN).is_err());
    }
}

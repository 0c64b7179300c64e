//! The command shaper between the control law and the wire: guard, then
//! saturation, then rate limit; identity when nothing is configured; the
//! `[safety]` config section's rules, each with field, value and bound.

use rtarm_control::safety::shaping_flags::{GUARD_TRIPPED, NON_FINITE, RATE_LIMITED, SATURATED};
use rtarm_control::safety::{CommandShaper, GuardTrip, JointGuardConfig, SafetyConfig, SafetyConfigError};
use rtarm_model::VecN;

const Z: VecN = VecN::new(0.0, 0.0, 0.0);
/// 2^-10 s, so that rate * T is exact in the tests below.
const T: f64 = 1.0 / 1024.0;

fn v(a: f64, b: f64, c: f64) -> VecN {
    VecN::new(a, b, c)
}

fn shaper(cfg: SafetyConfig) -> CommandShaper {
    CommandShaper::new(&cfg, T).unwrap()
}

fn guard(min: [f64; 3], max: [f64; 3], margin: f64) -> SafetyConfig {
    SafetyConfig { joint_guard: Some(JointGuardConfig { min_rad: min, max_rad: max, velocity_margin_s: margin }), ..SafetyConfig::default() }
}

// ---------------------------------------------------------------- saturation

#[test]
fn saturation_limits_each_joint_independently_and_keeps_the_sign() {
    let cfg = SafetyConfig { torque_max_nm: Some([1.0, 2.0, 3.0]), ..SafetyConfig::default() };
    // (raw, expected, flags)
    let cases = [
        (v(5.0, 0.0, 0.0), v(1.0, 0.0, 0.0), SATURATED),
        (v(-5.0, 0.0, 0.0), v(-1.0, 0.0, 0.0), SATURATED),
        (v(0.0, 2.5, 0.0), v(0.0, 2.0, 0.0), SATURATED),
        (v(0.0, -2.5, 0.0), v(0.0, -2.0, 0.0), SATURATED),
        (v(0.0, 0.0, 1e9), v(0.0, 0.0, 3.0), SATURATED),
        (v(0.0, 0.0, -1e9), v(0.0, 0.0, -3.0), SATURATED),
        (v(-7.0, 7.0, -7.0), v(-1.0, 2.0, -3.0), SATURATED),
        // At the bound and inside: untouched.
        (v(1.0, -2.0, 3.0), v(1.0, -2.0, 3.0), 0),
        (v(0.999, -1.5, 2.25), v(0.999, -1.5, 2.25), 0),
    ];
    for (raw, want, flags) in cases {
        let mut s = shaper(cfg);
        let out = s.shape(&raw, &Z, &Z);
        assert_eq!((out.tau, out.flags, out.guard), (want, flags, None), "raw {raw:?}");
    }
}

// ---------------------------------------------------------------- rate limit

#[test]
fn rate_limit_moves_exactly_rate_times_period_per_tick_from_a_step() {
    // 512 N m/s * 2^-10 s = 0.5 N m per tick on every joint.
    let cfg = SafetyConfig { torque_rate_max_nm_s: Some([512.0, 512.0, 512.0]), ..SafetyConfig::default() };
    let mut s = shaper(cfg);
    let target = v(2.25, -2.25, 0.5);
    let want = [
        (v(0.5, -0.5, 0.5), RATE_LIMITED),
        (v(1.0, -1.0, 0.5), RATE_LIMITED),
        (v(1.5, -1.5, 0.5), RATE_LIMITED),
        (v(2.0, -2.0, 0.5), RATE_LIMITED),
        (v(2.25, -2.25, 0.5), 0),
        (v(2.25, -2.25, 0.5), 0),
    ];
    for (k, (tau, flags)) in want.into_iter().enumerate() {
        let out = s.shape(&target, &Z, &Z);
        assert_eq!((out.tau, out.flags), (tau, flags), "tick {k}");
    }
}

#[test]
fn rate_limit_reaches_the_target_after_ceil_delta_over_step_ticks() {
    // Per joint: rate_i * T = 0.25, 0.5, 1.0 N m per tick.
    let rate = [256.0, 512.0, 1024.0];
    let step = rate.map(|r| r * T);
    assert_eq!(step, [0.25, 0.5, 1.0]);
    // (start, target) per joint; ticks = ceil(|target - start| / step_i).
    let cases = [(0.0, 3.0), (1.0, -2.0), (-4.0, 4.5)];
    let cfg = SafetyConfig { torque_rate_max_nm_s: Some(rate), ..SafetyConfig::default() };
    let mut s = shaper(cfg);
    s.reset(v(cases[0].0, cases[1].0, cases[2].0));
    let target = v(cases[0].1, cases[1].1, cases[2].1);
    let ticks: Vec<f64> = (0..3).map(|i| ((cases[i].1 - cases[i].0) / step[i]).abs().ceil()).collect();
    assert_eq!(ticks, vec![12.0, 6.0, 9.0]);
    let mut reached = [None; 3];
    let mut prev = s.tau_prev();
    for k in 1..=20 {
        let out = s.shape(&target, &Z, &Z);
        for i in 0..3 {
            assert!((out.tau[i] - prev[i]).abs() <= step[i], "joint {i} tick {k}: jump {}", out.tau[i] - prev[i]);
            if reached[i].is_none() && out.tau[i] == target[i] {
                reached[i] = Some(k);
            }
        }
        prev = out.tau;
    }
    assert_eq!(reached, [Some(12), Some(6), Some(9)]);
}

#[test]
fn rate_limit_at_a_realistic_period() {
    // 1000 N m/s at 1 kHz: 1 N m per tick; a 3.5 N m step takes ceil(3.5) = 4 ticks.
    let cfg = SafetyConfig { torque_rate_max_nm_s: Some([1000.0; 3]), ..SafetyConfig::default() };
    let mut s = CommandShaper::new(&cfg, 0.001).unwrap();
    let target = v(3.5, 0.0, 0.0);
    let got: Vec<f64> = (0..5).map(|_| s.shape(&target, &Z, &Z).tau[0]).collect();
    assert_eq!(got, vec![1.0, 2.0, 3.0, 3.5, 3.5]);
}

// ------------------------------------------------------- order of operations

#[test]
fn saturation_comes_before_the_rate_limit() {
    // A huge raw torque ramps towards the saturation value, never beyond it.
    let cfg = SafetyConfig {
        torque_max_nm: Some([2.0, 2.0, 2.0]),
        torque_rate_max_nm_s: Some([512.0, 512.0, 512.0]),
        joint_guard: None,
        ..SafetyConfig::default()
    };
    let mut s = shaper(cfg);
    let raw = v(1e6, -1e6, 1.0);
    let want = [
        (v(0.5, -0.5, 0.5), SATURATED | RATE_LIMITED),
        (v(1.0, -1.0, 1.0), SATURATED | RATE_LIMITED),
        (v(1.5, -1.5, 1.0), SATURATED | RATE_LIMITED),
        (v(2.0, -2.0, 1.0), SATURATED),
        (v(2.0, -2.0, 1.0), SATURATED),
    ];
    for (k, (tau, flags)) in want.into_iter().enumerate() {
        let out = s.shape(&raw, &Z, &Z);
        assert_eq!((out.tau, out.flags), (tau, flags), "tick {k}");
    }
}

#[test]
fn re_sync_ramps_up_from_the_safe_torque() {
    let cfg = SafetyConfig { torque_rate_max_nm_s: Some([512.0; 3]), ..SafetyConfig::default() };
    let mut s = shaper(cfg);
    let raw = v(1.0, -1.0, 0.0);
    assert_eq!(s.shape(&raw, &Z, &Z).tau, v(0.5, -0.5, 0.0));
    assert_eq!(s.shape(&raw, &Z, &Z).tau, raw);
    // Connection lost, the safe command went out; after re-sync the torque ramps again.
    s.set_safe();
    assert_eq!(s.shape(&raw, &Z, &Z).tau, v(0.5, -0.5, 0.0));
    s.reset(Z);
    assert_eq!(s.shape(&raw, &Z, &Z).tau, v(0.5, -0.5, 0.0));
    // reset to a non-zero applied torque ramps from there.
    s.reset(v(3.0, 3.0, 3.0));
    let out = s.shape(&raw, &Z, &Z);
    assert_eq!((out.tau, out.flags), (v(2.5, 2.5, 2.5), RATE_LIMITED));
}

// --------------------------------------------------------------- joint guard

#[test]
fn guard_trips_for_a_position_outside_the_range() {
    let cfg = guard([-1.0, -2.0, -3.0], [1.0, 2.0, 3.0], 0.0);
    let tau = v(1.0, 2.0, 3.0);
    let cases = [
        (v(1.25, 0.0, 0.0), GuardTrip { joint: 0, theta: 1.25, bound: 1.0 }),
        (v(-1.25, 0.0, 0.0), GuardTrip { joint: 0, theta: -1.25, bound: -1.0 }),
        (v(0.0, 2.5, 0.0), GuardTrip { joint: 1, theta: 2.5, bound: 2.0 }),
        (v(0.0, 0.0, -3.5), GuardTrip { joint: 2, theta: -3.5, bound: -3.0 }),
        // Several outside: the lowest joint is reported.
        (v(0.0, 9.0, -9.0), GuardTrip { joint: 1, theta: 9.0, bound: 2.0 }),
    ];
    for (theta, trip) in cases {
        let mut s = shaper(cfg);
        // A large velocity towards the limit does not matter with margin 0.
        let out = s.shape(&tau, &theta, &v(100.0, 100.0, 100.0));
        assert_eq!((out.tau, out.flags, out.guard), (Z, GUARD_TRIPPED, Some(trip)), "theta {theta:?}");
        assert_eq!(s.tripped(), Some(trip));
    }
}

#[test]
fn guard_trips_for_a_predicted_crossing_with_velocity_margin() {
    // margin 0.25 s: theta + 0.25 theta_dot is checked as well.
    let cfg = guard([-1.0; 3], [1.0; 3], 0.25);
    let tau = v(1.0, 2.0, 3.0);
    let cases = [
        // 0.5 + 0.25 * 4 = 1.5 > 1
        (v(0.5, 0.0, 0.0), v(4.0, 0.0, 0.0), GuardTrip { joint: 0, theta: 1.5, bound: 1.0 }),
        // -0.5 + 0.25 * -3 = -1.25 < -1
        (v(0.0, -0.5, 0.0), v(0.0, -3.0, 0.0), GuardTrip { joint: 1, theta: -1.25, bound: -1.0 }),
        // A measured violation is reported as measured.
        (v(0.0, 0.0, 1.5), v(0.0, 0.0, -1.0), GuardTrip { joint: 2, theta: 1.5, bound: 1.0 }),
    ];
    for (theta, theta_dot, trip) in cases {
        let mut s = shaper(cfg);
        let out = s.shape(&tau, &theta, &theta_dot);
        assert_eq!((out.tau, out.flags, out.guard), (Z, GUARD_TRIPPED, Some(trip)), "theta {theta:?}");
    }
}

#[test]
fn guard_does_not_trip_inside_the_range() {
    let cases = [
        // (margin, theta, theta_dot)
        (0.0, v(0.0, 0.0, 0.0), v(0.0, 0.0, 0.0)),
        (0.0, v(1.0, -1.0, 0.999), v(50.0, -50.0, 50.0)), // on the bound is inside; velocity ignored
        (0.25, v(0.5, -0.5, 0.0), v(2.0, -2.0, 3.9)),     // predicted 1.0, -1.0, 0.975
        (0.25, v(0.9, -0.9, 0.0), v(-4.0, 4.0, 0.0)),     // moving away from the bound
    ];
    for (margin, theta, theta_dot) in cases {
        let mut s = shaper(guard([-1.0; 3], [1.0; 3], margin));
        let tau = v(0.1, -0.2, 0.3);
        let out = s.shape(&tau, &theta, &theta_dot);
        assert_eq!((out.tau, out.flags, out.guard), (tau, 0, None), "margin {margin} theta {theta:?}");
    }
}

#[test]
fn a_tripped_guard_ramps_the_torque_to_zero_under_the_rate_limit() {
    let cfg = SafetyConfig {
        torque_max_nm: Some([10.0; 3]),
        torque_rate_max_nm_s: Some([512.0, 512.0, 512.0]),
        joint_guard: guard([-1.0; 3], [1.0; 3], 0.0).joint_guard,
        ..SafetyConfig::default()
    };
    let mut s = shaper(cfg);
    s.reset(v(1.5, -1.0, 0.25));
    let tau = v(1.5, -1.0, 0.25);
    let trip = GuardTrip { joint: 0, theta: 1.1, bound: 1.0 };
    let outside = v(1.1, 0.0, 0.0);
    let want = [
        (v(1.0, -0.5, 0.0), GUARD_TRIPPED | RATE_LIMITED),
        (v(0.5, 0.0, 0.0), GUARD_TRIPPED | RATE_LIMITED),
        (v(0.0, 0.0, 0.0), GUARD_TRIPPED),
        (v(0.0, 0.0, 0.0), GUARD_TRIPPED),
    ];
    for (k, (want_tau, flags)) in want.into_iter().enumerate() {
        // From tick 2 on the arm is back inside: the trip is latched.
        let theta = if k < 2 { outside } else { Z };
        let out = s.shape(&tau, &theta, &Z);
        assert_eq!((out.tau, out.flags, out.guard), (want_tau, flags, Some(trip)), "tick {k}");
    }
    s.reset(Z);
    let out = s.shape(&tau, &Z, &Z);
    assert_eq!((out.tau, out.flags, out.guard), (v(0.5, -0.5, 0.25), RATE_LIMITED, None));
}

// ------------------------------------------------------------------ identity

#[test]
fn an_all_none_config_is_the_bit_identical_identity() {
    let cfg = SafetyConfig::default();
    assert!(cfg.is_unlimited());
    let mut s = CommandShaper::new(&cfg, 0.001).unwrap();
    let raws = [
        v(0.0, -0.0, 1.0),
        v(1e300, -1e300, f64::MIN_POSITIVE / 4.0),
        v(0.1 + 0.2, -1.0 / 3.0, std::f64::consts::PI),
        v(f64::MAX, f64::MIN, -f64::MIN_POSITIVE),
        v(-12345.678, 9.87654321e-12, 42.0),
    ];
    // The state is irrelevant without a guard, also absurd or NaN states.
    let states = [(Z, Z), (v(1e3, -1e3, 7.0), v(1e6, -1e6, 0.0)), (v(f64::NAN, 0.0, f64::INFINITY), v(f64::NAN, 0.0, 0.0))];
    for raw in raws {
        for (theta, theta_dot) in states {
            let out = s.shape(&raw, &theta, &theta_dot);
            let bits = |x: &VecN| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&out.tau), bits(&raw), "raw {raw:?}");
            assert_eq!((out.flags, out.guard), (0, None));
        }
    }
}

// ---------------------------------------------------------------- non-finite

#[test]
fn non_finite_torque_gives_the_safe_torque_and_the_flag() {
    let configs = [
        SafetyConfig::default(),
        SafetyConfig { torque_max_nm: Some([5.0; 3]), torque_rate_max_nm_s: Some([512.0; 3]), ..SafetyConfig::default() },
    ];
    let raws = [
        v(f64::NAN, 1.0, 1.0),
        v(1.0, f64::INFINITY, 1.0),
        v(1.0, 1.0, f64::NEG_INFINITY),
        v(f64::NAN, f64::NAN, f64::NAN),
    ];
    for cfg in configs {
        for raw in raws {
            let mut s = shaper(cfg);
            s.reset(v(2.0, 2.0, 2.0));
            let out = s.shape(&raw, &Z, &Z);
            assert_eq!((out.tau, out.flags, out.guard), (Z, NON_FINITE, None), "raw {raw:?}");
            // The next finite torque ramps from zero.
            let next = s.shape(&v(0.25, 0.25, 0.25), &Z, &Z);
            assert_eq!(next.tau, v(0.25, 0.25, 0.25));
        }
    }
    // With a tripped guard both flags are reported.
    let mut s = shaper(guard([-1.0; 3], [1.0; 3], 0.0));
    let out = s.shape(&v(f64::NAN, 0.0, 0.0), &v(2.0, 0.0, 0.0), &Z);
    assert_eq!((out.tau, out.flags), (Z, NON_FINITE | GUARD_TRIPPED));
    assert_eq!(out.guard, Some(GuardTrip { joint: 0, theta: 2.0, bound: 1.0 }));
}

// --------------------------------------------------------- config validation

fn full() -> SafetyConfig {
    SafetyConfig {
        torque_max_nm: Some([20.0, 10.0, 5.0]),
        torque_rate_max_nm_s: Some([2000.0, 1000.0, 500.0]),
        joint_guard: Some(JointGuardConfig { min_rad: [-3.0, -2.5, -2.0], max_rad: [3.0, 2.5, 2.0], velocity_margin_s: 0.05 }),
        ..SafetyConfig::default()
    }
}

fn message(cfg: SafetyConfig) -> String {
    let e = cfg.validate().unwrap_err();
    // The shaper refuses the same config with the same error (compared as text: NaN != NaN).
    assert_eq!(CommandShaper::new(&cfg, 0.001).unwrap_err().to_string(), e.to_string());
    e.to_string()
}

#[test]
fn full_config_is_valid() {
    assert_eq!(full().validate(), Ok(()));
    assert!(!full().is_unlimited());
}

#[test]
fn rule_torque_max_is_positive() {
    let mut c = full();
    c.torque_max_nm = Some([20.0, -3.0, 5.0]);
    assert_eq!(message(c), "safety.torque-max-nm[1] = -3 is out of range: must lie in (0, 1e4] N m");
    c.torque_max_nm = Some([0.0, 10.0, 5.0]);
    assert_eq!(message(c), "safety.torque-max-nm[0] = 0 is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn rule_torque_max_is_at_most_1e4() {
    let mut c = full();
    c.torque_max_nm = Some([20.0, 10.0, 10000.5]);
    assert_eq!(message(c), "safety.torque-max-nm[2] = 10000.5 is out of range: must lie in (0, 1e4] N m");
    c.torque_max_nm = Some([1e4, 10.0, 5.0]);
    assert_eq!(c.validate(), Ok(()));
}

#[test]
fn rule_torque_max_is_finite() {
    let mut c = full();
    c.torque_max_nm = Some([f64::NAN, 10.0, 5.0]);
    assert_eq!(message(c), "safety.torque-max-nm[0] = NaN is out of range: must lie in (0, 1e4] N m");
    c.torque_max_nm = Some([20.0, f64::INFINITY, 5.0]);
    assert_eq!(message(c), "safety.torque-max-nm[1] = inf is out of range: must lie in (0, 1e4] N m");
}

#[test]
fn rule_torque_rate_max_is_positive() {
    let mut c = full();
    c.torque_rate_max_nm_s = Some([2000.0, 1000.0, 0.0]);
    assert_eq!(message(c), "safety.torque-rate-max-nm-s[2] = 0 is out of range: must lie in (0, 1e7] N m/s");
}

#[test]
fn rule_torque_rate_max_is_at_most_1e7() {
    let mut c = full();
    c.torque_rate_max_nm_s = Some([20000000.0, 1000.0, 500.0]);
    assert_eq!(message(c), "safety.torque-rate-max-nm-s[0] = 20000000 is out of range: must lie in (0, 1e7] N m/s");
}

#[test]
fn rule_guard_min_is_at_most_100_rad() {
    let mut c = full();
    c.joint_guard.as_mut().unwrap().min_rad = [-3.0, -200.0, -2.0];
    assert_eq!(message(c), "safety.joint-guard.min-rad[1] = -200 is out of range: |value| must be <= 100 rad");
}

#[test]
fn rule_guard_max_is_at_most_100_rad() {
    let mut c = full();
    c.joint_guard.as_mut().unwrap().max_rad = [3.0, 2.5, 101.0];
    assert_eq!(message(c), "safety.joint-guard.max-rad[2] = 101 is out of range: |value| must be <= 100 rad");
}

#[test]
fn rule_guard_min_is_below_max() {
    let mut c = full();
    c.joint_guard.as_mut().unwrap().min_rad = [-3.0, 2.5, -2.0];
    assert_eq!(
        message(c),
        "safety.joint-guard.min-rad[1] = 2.5 is out of range: must be < safety.joint-guard.max-rad[1] = 2.5"
    );
    c.joint_guard.as_mut().unwrap().min_rad = [3.5, -2.5, -2.0];
    assert_eq!(
        message(c),
        "safety.joint-guard.min-rad[0] = 3.5 is out of range: must be < safety.joint-guard.max-rad[0] = 3"
    );
    assert!(matches!(c.validate(), Err(SafetyConfigError::NotBelow { .. })));
}

#[test]
fn rule_guard_velocity_margin_is_in_0_1_s() {
    let mut c = full();
    c.joint_guard.as_mut().unwrap().velocity_margin_s = 1.5;
    assert_eq!(message(c), "safety.joint-guard.velocity-margin-s = 1.5 is out of range: must lie in [0, 1] s");
    c.joint_guard.as_mut().unwrap().velocity_margin_s = -0.1;
    assert_eq!(message(c), "safety.joint-guard.velocity-margin-s = -0.1 is out of range: must lie in [0, 1] s");
    c.joint_guard.as_mut().unwrap().velocity_margin_s = 0.0;
    assert_eq!(c.validate(), Ok(()));
}

#[test]
fn rule_shaper_period_is_in_0_1_s() {
    let e = CommandShaper::new(&full(), -0.001).unwrap_err();
    assert_eq!(e.to_string(), "command shaper period-s = -0.001 is out of range: must lie in (0, 1] s");
}

// ---------------------------------------------------------------------- TOML

#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct Doc {
    #[serde(default)]
    safety: SafetyConfig,
}

#[test]
fn a_full_safety_section_round_trips_through_toml() {
    let text = r#"
[safety]
torque-max-nm = [20.0, 10.0, 5.0]
torque-rate-max-nm-s = [2000.0, 1000.0, 500.0]

[safety.joint-guard]
min-rad = [-3.0, -2.5, -2.0]
max-rad = [3.0, 2.5, 2.0]
velocity-margin-s = 0.05
"#;
    let doc: Doc = toml::from_str(text).unwrap();
    assert_eq!(doc.safety, full());
    let back = toml::to_string(&doc).unwrap();
    let again: Doc = toml::from_str(&back).unwrap();
    assert_eq!(again, doc, "serialized:\n{back}");
}

#[test]
fn absent_section_and_absent_fields_mean_no_limit() {
    let doc: Doc = toml::from_str("").unwrap();
    assert_eq!(doc.safety, SafetyConfig::default());
    assert!(doc.safety.is_unlimited());
    let doc: Doc = toml::from_str("[safety]\ntorque-max-nm = [1.0, 2.0, 3.0]\n").unwrap();
    assert_eq!(doc.safety, SafetyConfig { torque_max_nm: Some([1.0, 2.0, 3.0]), ..SafetyConfig::default() });
    // The margin defaults to 0.
    let doc: Doc = toml::from_str("[safety.joint-guard]\nmin-rad = [-1.0, -1.0, -1.0]\nmax-rad = [1.0, 1.0, 1.0]\n").unwrap();
    assert_eq!(doc.safety.joint_guard.unwrap().velocity_margin_s, 0.0);
    // An empty section serializes to nothing and back.
    let back = toml::to_string(&Doc { safety: SafetyConfig::default() }).unwrap();
    assert_eq!(toml::from_str::<Doc>(&back).unwrap().safety, SafetyConfig::default());
}

#[test]
fn unknown_fields_and_wrong_lengths_are_refused() {
    let e = toml::from_str::<Doc>("[safety]\ntorque-max = [1.0, 2.0, 3.0]\n").unwrap_err().to_string();
    assert!(e.contains("unknown field `torque-max`"), "{e}");
    let e = toml::from_str::<Doc>("[safety.joint-guard]\nmin-rad = [-1.0, -1.0, -1.0]\nmax-rad = [1.0, 1.0, 1.0]\nmargin = 1\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown field `margin`"), "{e}");
    assert!(toml::from_str::<Doc>("[safety]\ntorque-max-nm = [1.0, 2.0]\n").is_err());
}

//! The checks of the live parameter service (`rtarm_daemon::params::decide`)
//! and of the `[live-params]` config section.

use rtarm_daemon::params::{decide, gain_index, gains_array, LiveParamsConfig, LiveParamsConfigError, Verdict};
use rtarm_control::Gains;
use rtarm_protocol::{gain, param_op, param_status, Header, ParamRequest, ParamResponse, PARAM_NO_FIELD, PROTOCOL_VERSION};

const ID: u32 = 0x1234_5678;

fn request(op: u32, changes: &[(usize, f64)]) -> ParamRequest {
    let mut r = ParamRequest { header: Header::new(ID, 7, 0), op, ..Default::default() };
    for &(i, v) in changes {
        r.set_mask |= 1 << i;
        r.gains[i] = v;
    }
    r
}

fn run(req: &ParamRequest, cfg: &LiveParamsConfig) -> (Verdict, ParamResponse) {
    let mut resp = ParamResponse::default();
    let v = decide(req, ID, cfg, &Gains::PAPER, &Gains::PAPER, &mut resp);
    (v, resp)
}

#[test]
fn get_reports_the_gains_in_effect_and_the_bounds() {
    let (v, r) = run(&request(param_op::GET, &[]), &LiveParamsConfig::default());
    assert_eq!(v, Verdict::Read);
    assert_eq!(r.status, param_status::ACCEPTED);
    assert_eq!(r.request_seq, 7);
    assert_eq!(r.gains, [1.0, 4.0, 8.0, 8.0, 1.0, 2.0]);
    // Defaults: a decade either way of the configured gain (k_s from 0).
    assert_eq!(r.min, [1.0, 0.4, 0.8, 0.8, 0.1, 0.0]);
    assert_eq!(r.max, [1.0, 40.0, 80.0, 80.0, 10.0, 20.0]);
    assert_eq!(r.reason_str(), "");
}

#[test]
fn a_set_within_bounds_changes_only_the_masked_gains() {
    let (v, r) = run(&request(param_op::SET, &[(gain::K_S, 0.5), (gain::SIGMA1, 5.0)]), &LiveParamsConfig::default());
    let want = Gains { k_s: 0.5, sigma1: 5.0, ..Gains::PAPER };
    assert_eq!(v, Verdict::Changed(want));
    assert_eq!(r.status, param_status::ACCEPTED);
    assert_eq!(r.gains, gains_array(&want));
    assert_eq!(r.field, PARAM_NO_FIELD);
}

#[test]
fn the_bounds_are_inclusive() {
    for v in [0.0, 20.0] {
        let (verdict, _) = run(&request(param_op::SET, &[(gain::K_S, v)]), &LiveParamsConfig::default());
        assert_eq!(verdict, Verdict::Changed(Gains { k_s: v, ..Gains::PAPER }), "k-s = {v}");
    }
}

#[test]
fn a_value_out_of_bounds_is_refused_with_field_value_and_bound_and_nothing_changes() {
    // k-s = 50 out of [0, 20]: the whole request is refused, sigma1's valid change too.
    let (v, r) = run(&request(param_op::SET, &[(gain::SIGMA1, 5.0), (gain::K_S, 50.0)]), &LiveParamsConfig::default());
    assert_eq!(v, Verdict::Refused);
    assert_eq!(r.status, param_status::REJECTED);
    assert_eq!(r.field, gain::K_S as u32);
    assert_eq!(r.gains, gains_array(&Gains::PAPER), "nothing changed");
    assert_eq!(r.reason_str(), "k-s = 50 is out of range: must lie in [0, 20] (live-params.k-s)");
}

#[test]
fn non_finite_and_negative_values_are_refused() {
    for (i, v) in [(gain::K_S, f64::NAN), (gain::SIGMA2, f64::INFINITY), (gain::K_N, -1.0), (gain::K_Y, 0.0)] {
        let (verdict, r) = run(&request(param_op::SET, &[(i, v)]), &LiveParamsConfig::default());
        assert_eq!(verdict, Verdict::Refused, "{} = {v}", gain::NAMES[i]);
        assert_eq!(r.field, i as u32);
        assert!(r.reason_str().starts_with(&format!("{} = {v} is out of range", gain::NAMES[i])), "{}", r.reason_str());
    }
}

#[test]
fn alpha_is_never_changed_live() {
    let (v, r) = run(&request(param_op::SET, &[(gain::ALPHA, 1.0)]), &LiveParamsConfig::default());
    assert_eq!(v, Verdict::Refused);
    assert_eq!(r.field, gain::ALPHA as u32);
    assert!(r.reason_str().starts_with("alpha cannot change while running"), "{}", r.reason_str());
}

#[test]
fn malformed_requests_are_bad_requests() {
    let cfg = LiveParamsConfig::default();
    let mut wrong_version = request(param_op::GET, &[]);
    wrong_version.header.protocol_version = PROTOCOL_VERSION + 1;
    let mut wrong_instance = request(param_op::GET, &[]);
    wrong_instance.header.instance_id = ID ^ 1;
    let empty_set = request(param_op::SET, &[]);
    let mut unknown_bit = request(param_op::SET, &[(gain::K_S, 1.0)]);
    unknown_bit.set_mask |= 1 << 6;
    let unknown_op = request(9, &[]);
    for (req, text) in [
        (wrong_version, "header.protocol_version"),
        (wrong_instance, "header.instance_id"),
        (empty_set, "set_mask = 0x0 is invalid"),
        (unknown_bit, "set_mask = 0x60 is invalid"),
        (unknown_op, "op = 9 is unknown"),
    ] {
        let (v, r) = run(&req, &cfg);
        assert_eq!(v, Verdict::Refused, "{text}");
        assert_eq!(r.status, param_status::BAD_REQUEST, "{text}");
        assert!(r.reason_str().starts_with(text), "{} (wanted {text})", r.reason_str());
    }
}

#[test]
fn disabled_service_refuses_changes_but_reads() {
    let cfg = LiveParamsConfig { enabled: Some(false), ..Default::default() };
    assert_eq!(run(&request(param_op::GET, &[]), &cfg).0, Verdict::Read);
    let (v, r) = run(&request(param_op::SET, &[(gain::K_S, 1.0)]), &cfg);
    assert_eq!(v, Verdict::Refused);
    assert!(r.reason_str().contains("live-params.enabled = false"), "{}", r.reason_str());
}

#[test]
fn the_config_refuses_bad_ranges_and_a_start_outside_them() {
    let bad = LiveParamsConfig { k_s: Some([3.0, 1.0]), ..Default::default() };
    assert!(matches!(bad.validate(&Gains::PAPER), Err(LiveParamsConfigError::Bounds { field: "k-s", .. })));
    let zero_sigma = LiveParamsConfig { sigma1: Some([0.0, 10.0]), ..Default::default() };
    let e = zero_sigma.validate(&Gains::PAPER).unwrap_err();
    assert_eq!(e.to_string(), "live-params.sigma1 = [0, 10] is invalid: need 0 < min <= max <= 1e4");
    let narrow = LiveParamsConfig { k_s: Some([0.0, 1.0]), ..Default::default() };
    let e = narrow.validate(&Gains::PAPER).unwrap_err();
    assert_eq!(
        e.to_string(),
        "controller.gains.k-s = 2 lies outside live-params.k-s = [0, 1]: the configured gain must be inside its live bounds"
    );
    assert!(LiveParamsConfig::default().validate(&Gains::PAPER).is_ok());
    // Any valid static config is valid with the default live bounds, the
    // structural extremes included.
    let extreme = Gains { sigma1: 1e4, sigma2: 1e-3, k_n: 1e4, k_y: 1e3, k_s: 0.0, ..Gains::PAPER };
    assert!(LiveParamsConfig::default().validate(&extreme).is_ok());
    let (min, max) = LiveParamsConfig::default().bounds(&extreme);
    assert_eq!(min[gain::SIGMA1..], [1e3, 1e-4, 1e3, 100.0, 0.0]);
    assert_eq!(max[gain::SIGMA1..], [1e4, 1e-2, 1e4, 1e3, 10.0]);
}

#[test]
fn gains_are_named_as_in_the_config() {
    assert_eq!(gain_index("k-s"), Some(gain::K_S));
    assert_eq!(gain_index("k_s"), Some(gain::K_S));
    assert_eq!(gain_index("sigma2"), Some(gain::SIGMA2));
    assert_eq!(gain_index("k-p"), None);
}

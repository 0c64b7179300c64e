//! `rtarm-plant-sim --config FILE`: one test per rule of the plant's own parts
//! of its config (rate-hz, [watchdog], [initial], [plant...]), with the harness
//! shared with the daemon (rtarm_system_tests::config_case). Each test derives
//! an invalid file from deploy/config/plant-sim.toml by one textual edit, runs
//! the real binary on it and checks: exit status 1, the message naming the
//! field (its full dotted path), the value and the bound, no panic, nothing
//! left in /dev/shm. Values just inside a bound are checked with
//! `PlantSimConfig::parse` (a valid file would start the simulator). The shared
//! sections ([ipc], [timing], [run], [realtime]) and the validity of the base
//! file are tested for both binaries in tests/tests/config_file.rs.

use rtarm_plant_sim::config::PlantSimConfig;
use rtarm_system_tests::config_case::{Binary, Case};

/// The example plant config, made private (see `Case::new`).
fn case() -> Case {
    Case::new(Binary::PlantSim)
}

// ---- file level ----------------------------------------------------------------
// These stay per binary: the top-level keys (and so the expected lists) differ
// between the two files; the shared sections are tests/tests/config_file.rs.

#[test]
fn unknown_top_level_key_is_refused() {
    case().replace("\nrate-hz = 1000.0\n", "\nrate-hz = 1000.0\nbogus = 1\n").malformed(&[
        "bogus = 1",
        "unknown field `bogus`, expected one of `rate-hz`, `ipc`, `timing`, `run`, `realtime`, `watchdog`, `initial`, `plant`",
    ]);
}

#[test]
fn unknown_section_is_refused() {
    case().append("[bogus]\nx = 1").malformed(&["[bogus]", "unknown field `bogus`, expected one of `rate-hz`"]);
}

#[test]
fn missing_initial_section_is_refused() {
    case().drop_section("[initial]").malformed(&["missing field `initial`"]);
}

// ---- rate-hz ------------------------------------------------------------------------

const RATE: &str = "rate-hz = 1000.0\n";

#[test]
fn rate_below_10_hz_is_refused() {
    case().replace(RATE, "rate-hz = 9.99\n").rejects("rate-hz = 9.99 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn rate_above_100_khz_is_refused() {
    case().replace(RATE, "rate-hz = 100001.0\n").rejects("rate-hz = 100001 is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn rate_nan_is_refused() {
    case().replace(RATE, "rate-hz = nan\n").rejects("rate-hz = NaN is out of range: must lie in [10, 100000] Hz");
}

#[test]
fn rate_missing_is_refused() {
    case().replace(RATE, "").malformed(&["missing field `rate-hz`"]);
}

#[test]
fn rate_of_wrong_type_is_refused() {
    case().replace(RATE, "rate-hz = \"fast\"\n").malformed(&["rate-hz = \"fast\"", "invalid type: string \"fast\", expected f64"]);
}

#[test]
fn rate_just_inside_its_bounds_is_accepted() {
    // At 10 Hz the watchdog deadline must be at least two periods (200 ms).
    assert_eq!(case().replace(RATE, "rate-hz = 10.0\n").append("[watchdog]\ndeadline-ms = 200.0").accepted_plant().rate_hz, 10.0);
    // 100 kHz: a 10 us period, so the spin margin must fit in it.
    let cfg = case().replace(RATE, "rate-hz = 100000.0\n").set("[timing]", "spin-margin-us", "10").accepted_plant();
    assert_eq!(cfg.rate_hz, 100_000.0);
}

// ---- [watchdog] (absent from the example: appended) -----------------------------------------

fn watchdog(body: &str) -> Case {
    case().append(&format!("[watchdog]\n{body}"))
}

#[test]
fn watchdog_deadline_zero_is_refused() {
    watchdog("deadline-ms = 0.0").rejects("watchdog.deadline-ms = 0 is out of range: must lie in (0, 60000] ms");
}

#[test]
fn watchdog_deadline_above_60_s_is_refused() {
    watchdog("deadline-ms = 60000.5").rejects("watchdog.deadline-ms = 60000.5 is out of range: must lie in (0, 60000] ms");
}

#[test]
fn watchdog_deadline_nan_is_refused() {
    watchdog("deadline-ms = nan").rejects("watchdog.deadline-ms = NaN is out of range: must lie in (0, 60000] ms");
}

#[test]
fn watchdog_latch_zero_is_refused() {
    watchdog("latch-after-misses = 0").rejects("watchdog.latch-after-misses = 0 is out of range: must lie in [1, 1000000]");
}

#[test]
fn watchdog_latch_above_1e6_is_refused() {
    watchdog("latch-after-misses = 1000001").rejects("watchdog.latch-after-misses = 1000001 is out of range: must lie in [1, 1000000]");
}

#[test]
fn watchdog_negative_braking_kd_is_refused() {
    watchdog("braking-kd-nms = [-1.0, 5.0, 5.0]").rejects("watchdog.braking-kd-nms[0] = -1 is out of range: must lie in [0, 1e4] N m s/rad");
}

#[test]
fn watchdog_braking_kd_above_1e4_is_refused() {
    watchdog("braking-kd-nms = [5.0, 5.0, 10001.0]").rejects("watchdog.braking-kd-nms[2] = 10001 is out of range: must lie in [0, 1e4] N m s/rad");
}

#[test]
fn watchdog_unknown_safe_torque_is_refused() {
    watchdog("safe-torque = \"hold\"").malformed(&["safe-torque = \"hold\"", "unknown variant `hold`, expected `zero` or `braking`"]);
}

#[test]
fn watchdog_latch_of_wrong_type_is_refused() {
    watchdog("latch-after-misses = 1.5").malformed(&["latch-after-misses = 1.5", "invalid type: floating point `1.5`, expected u32"]);
}

#[test]
fn watchdog_unknown_key_is_refused() {
    watchdog("timeout-ms = 5.0").malformed(&[
        "timeout-ms = 5.0",
        "unknown field `timeout-ms`, expected one of `deadline-ms`, `latch-after-misses`, `safe-torque`, `braking-kd-nms`",
    ]);
}

#[test]
fn watchdog_values_just_inside_their_bounds_are_accepted() {
    let cfg = watchdog("deadline-ms = 60000.0\nlatch-after-misses = 1\nsafe-torque = \"zero\"\nbraking-kd-nms = [0.0, 1e4, 0.0]").accepted_plant();
    assert_eq!(cfg.watchdog.deadline_ms, 60_000.0);
    assert_eq!(cfg.watchdog.latch_after_misses, 1);
    // Two periods at the example's 1 kHz.
    let cfg = watchdog("deadline-ms = 2.0\nlatch-after-misses = 1000000").accepted_plant();
    assert_eq!(cfg.watchdog.latch_after_misses, 1_000_000);
}

#[test]
fn watchdog_deadline_below_two_periods_is_refused() {
    // 0.0001 ms: almost every command would be late and the run nearly all safe torque.
    for v in ["0.0001", "1.999"] {
        watchdog(&format!("deadline-ms = {v}")).rejects(&format!(
            "watchdog.deadline-ms = {v} is out of range: must be at least 2 periods (2 ms at rate-hz = 1000); \
             a shorter deadline applies the safe torque to nearly every command"
        ));
    }
    case().replace(RATE, "rate-hz = 10.0\n").rejects_starting(
        "watchdog.deadline-ms = 20 is out of range: must be at least 2 periods (200 ms at rate-hz = 10)",
    );
}

// ---- [initial] ----------------------------------------------------------------------------------

const INITIAL: &str = "[initial]";

#[test]
fn initial_theta_beyond_100_rad_is_refused() {
    case()
        .set(INITIAL, "theta-rad", "[100.5, 0.5, 3.3]")
        .rejects("initial.theta-rad[0] = 100.5 is out of range: |theta| must be <= 100 rad");
}

#[test]
fn initial_theta_nan_is_refused() {
    case()
        .set(INITIAL, "theta-rad", "[0.5, 0.5, nan]")
        .rejects("initial.theta-rad[2] = NaN is out of range: |theta| must be <= 100 rad");
}

#[test]
fn initial_theta_dot_beyond_100_rad_s_is_refused() {
    case()
        .set(INITIAL, "theta-dot-rad-s", "[0.0, -101.0, 0.0]")
        .rejects("initial.theta-dot-rad-s[1] = -101 is out of range: |theta_dot| must be <= 100 rad/s");
}

#[test]
fn initial_missing_theta_is_refused() {
    case().unset(INITIAL, "theta-rad").malformed(&["[initial]", "missing field `theta-rad`"]);
}

#[test]
fn initial_theta_of_two_elements_is_refused() {
    case()
        .set(INITIAL, "theta-rad", "[0.5, 0.5]")
        .malformed(&["theta-rad = [0.5, 0.5]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn initial_theta_of_four_elements_is_refused() {
    case()
        .set(INITIAL, "theta-rad", "[0.5, 0.5, 3.3, 0.0]")
        .malformed(&["theta-rad = [0.5, 0.5, 3.3, 0.0]", "invalid length 4", "expected an array of length 3"]);
}

#[test]
fn initial_unknown_key_is_refused() {
    case().after(INITIAL, "t-s = 0.0").malformed(&["t-s = 0.0", "unknown field `t-s`, expected `theta-rad` or `theta-dot-rad-s`"]);
}

#[test]
fn initial_values_just_inside_their_bounds_are_accepted() {
    let cfg = case().set(INITIAL, "theta-rad", "[100.0, -100.0, 0.0]").set(INITIAL, "theta-dot-rad-s", "[100.0, -100.0, 0.0]").accepted_plant();
    assert_eq!(cfg.initial.theta_rad, [100.0, -100.0, 0.0]);
    // theta-dot-rad-s is optional (at rest).
    assert_eq!(case().unset(INITIAL, "theta-dot-rad-s").accepted_plant().initial.theta_dot_rad_s, [0.0; 3]);
}

// ---- [plant.geometry], [[plant.links.links]], [plant.integrator] ----------------------------------

const GEOMETRY: &str = "[plant.geometry]";
const LINK: &str = "[[plant.links.links]]";
const INTEGRATOR: &str = "[plant.integrator]";

#[test]
fn plant_link_length_at_1_mm_is_refused() {
    case()
        .set(GEOMETRY, "link-lengths-m", "[0.001, 0.36, 0.32]")
        .rejects("plant.geometry.link-lengths-m[0] = 0.001 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn plant_link_length_of_100_m_is_refused() {
    case()
        .set(GEOMETRY, "link-lengths-m", "[0.4, 0.36, 100.0]")
        .rejects("plant.geometry.link-lengths-m[2] = 100 is out of range: must lie in (0.001, 100) m");
}

#[test]
fn plant_link_lengths_of_wrong_length_are_refused() {
    case()
        .set(GEOMETRY, "link-lengths-m", "[0.4, 0.36]")
        .malformed(&["link-lengths-m = [0.4, 0.36]", "invalid length 2, expected an array of length 3"]);
}

#[test]
fn plant_link_mass_zero_is_refused() {
    case()
        .set_at(LINK, 0, "mass-kg", "0.0")
        .rejects("plant.links.links[0].mass-kg = 0 is out of range: must lie in (0, 1e4) kg");
}

#[test]
fn plant_link_mass_of_1e4_kg_is_refused() {
    case()
        .set_at(LINK, 2, "mass-kg", "1e4")
        .rejects("plant.links.links[2].mass-kg = 10000 is out of range: must lie in (0, 1e4) kg");
}

#[test]
fn plant_link_com_of_100_m_is_refused() {
    case()
        .set_at(LINK, 1, "com-m", "-100.0")
        .rejects("plant.links.links[1].com-m = -100 is out of range: |com| must be below 100 m");
}

#[test]
fn plant_link_negative_inertia_is_refused() {
    case()
        .set_at(LINK, 0, "inertia-com-kgm2", "-0.1")
        .rejects("plant.links.links[0].inertia-com-kgm2 = -0.1 is out of range: must lie in [0, 1e4) kg m^2");
}

#[test]
fn plant_link_inertia_of_1e4_is_refused() {
    case()
        .set_at(LINK, 1, "inertia-com-kgm2", "1e4")
        .rejects("plant.links.links[1].inertia-com-kgm2 = 10000 is out of range: must lie in [0, 1e4) kg m^2");
}

#[test]
fn plant_link_negative_friction_is_refused() {
    case()
        .set_at(LINK, 2, "friction-nms", "-1.0")
        .rejects("plant.links.links[2].friction-nms = -1 is out of range: must lie in [0, 1e4) N m s");
}

#[test]
fn plant_link_friction_of_1e4_is_refused() {
    case()
        .set_at(LINK, 0, "friction-nms", "1e4")
        .rejects("plant.links.links[0].friction-nms = 10000 is out of range: must lie in [0, 1e4) N m s");
}

#[test]
fn plant_two_links_are_refused() {
    let c = case();
    let at = c.text.rfind(LINK).unwrap();
    let end = at + c.text[at..].find(INTEGRATOR).unwrap();
    let text = format!("{}{}", &c.text[..at], &c.text[end..]);
    c.with_text(text).malformed(&["invalid length 2, expected an array of length 3"]);
}

#[test]
fn plant_link_missing_mass_is_refused() {
    case().unset_at(LINK, 1, "mass-kg").malformed(&["missing field `mass-kg`"]);
}

#[test]
fn plant_link_unknown_key_is_refused() {
    case().replace("\nmass-kg = 3.6\n", "\nmass-kg = 3.6\nlength-m = 0.4\n").malformed(&[
        "length-m = 0.4",
        "unknown field `length-m`, expected one of `mass-kg`, `com-m`, `inertia-com-kgm2`, `friction-nms`",
    ]);
}

#[test]
fn plant_integrator_substeps_zero_is_refused() {
    case().set(INTEGRATOR, "substeps", "0").rejects("plant.integrator.substeps = 0 is out of range: must lie in [1, 10000]");
}

#[test]
fn plant_integrator_substeps_above_10000_is_refused() {
    case().set(INTEGRATOR, "substeps", "10001").rejects("plant.integrator.substeps = 10001 is out of range: must lie in [1, 10000]");
}

#[test]
fn plant_integrator_negative_substeps_are_refused() {
    case().set(INTEGRATOR, "substeps", "-4").malformed(&["substeps = -4", "invalid value: integer `-4`, expected u32"]);
}

#[test]
fn plant_unknown_keys_are_refused() {
    let rows = [
        (INTEGRATOR, "method = \"rk4\"", "unknown field `method`, expected `substeps`"),
        (GEOMETRY, "links = 3", "unknown field `links`, expected `link-lengths-m`"),
    ];
    for (section, line, want) in rows {
        let key = line.split(' ').next().unwrap();
        case().after(section, line).malformed(&[&format!("| {key}"), want]);
    }
    case()
        .replace("\n[plant.geometry]\n", "\n[plant]\ngravity = 9.81\n\n[plant.geometry]\n")
        .malformed(&["gravity = 9.81", "unknown field `gravity`, expected one of `geometry`, `links`, `integrator`"]);
    case()
        .replace("\n[plant.integrator]\n", "\n[plant.links]\ncount = 3\n\n[plant.integrator]\n")
        .malformed(&["count = 3", "unknown field `count`, expected `links`"]);
}

#[test]
fn plant_missing_integrator_is_refused() {
    case().drop_section(INTEGRATOR).malformed(&["missing field `integrator`"]);
}

#[test]
fn plant_values_just_inside_their_bounds_are_accepted() {
    let rows: Vec<(&str, Case)> = vec![
        ("link lengths just inside (0.001, 100)", case().set(GEOMETRY, "link-lengths-m", "[0.0011, 0.36, 99.9]")),
        ("mass just above 0", case().set_at(LINK, 0, "mass-kg", "1e-9")),
        ("mass just below 1e4", case().set_at(LINK, 2, "mass-kg", "9999.9")),
        ("com at 0 and negative", case().set_at(LINK, 0, "com-m", "0.0").set_at(LINK, 1, "com-m", "-99.9")),
        ("inertia just below 1e4", case().set_at(LINK, 1, "inertia-com-kgm2", "9999.9")),
        ("friction 0 and just below 1e4", case().set_at(LINK, 0, "friction-nms", "0.0").set_at(LINK, 2, "friction-nms", "9999.9")),
        ("substeps = 1", case().set(INTEGRATOR, "substeps", "1")),
        ("substeps = 10000", case().set(INTEGRATOR, "substeps", "10000")),
    ];
    for (what, case) in rows {
        if let Err(e) = PlantSimConfig::parse(&case.text, "test") {
            panic!("{what}: {e}");
        }
    }
}

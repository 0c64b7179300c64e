//! Live parameter changes on the running daemon (real processes, timer pacing):
//! a change within bounds takes effect on exactly the tick the response names,
//! a change outside is refused with its reason and changes nothing, and every
//! telemetry message records the gains in effect and the revision.

use rtarm_daemon::params::{gains_array, ParamClient};
use rtarm_control::{Gains, Tick};
use rtarm_ipc::Pacing;
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_protocol::{gain, param_status, Instance, ParamResponse};
use rtarm_system_tests::{ipc_options, paper_scenario, record_run, Domain};
use std::time::{Duration, Instant};

struct Answers {
    get0: ParamResponse,
    accepted: ParamResponse,
    too_big: ParamResponse,
    alpha: ParamResponse,
    get1: ParamResponse,
}

fn client(d: &Domain) -> Answers {
    let node = rtarm_ipc::open_node(&d.ipc(), "test-param-client").unwrap();
    let instance = Instance::new(&d.instance).unwrap();
    let mut c = ParamClient::open(&node, &instance).unwrap();
    let t0 = Instant::now();
    while c.servers() == 0 {
        assert!(t0.elapsed() < Duration::from_secs(10), "the daemon's parameter server did not appear");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Let the loop run a while with the configured gains first.
    std::thread::sleep(Duration::from_millis(500));
    let t = Duration::from_secs(2);
    let get0 = c.get(t).unwrap();
    let accepted = c.set(&[(gain::K_S, 0.5), (gain::SIGMA1, 5.0)], t).unwrap();
    let too_big = c.set(&[(gain::K_S, 50.0)], t).unwrap();
    let alpha = c.set(&[(gain::ALPHA, 2.0)], t).unwrap();
    let get1 = c.get(t).unwrap();
    Answers { get0, accepted, too_big, alpha, get1 }
}

#[test]
fn live_gain_change_takes_effect_on_the_named_tick_and_out_of_bound_changes_are_refused() {
    let d = Domain::new("live_params");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(3.999));
    let dc = daemon_config(&s, &o);
    let pc = plant_config(&s, &o);
    let answers = std::thread::scope(|scope| {
        let h = scope.spawn(|| client(&d));
        // The client's node is gone long before the run ends (about 1 s vs 4 s),
        // so record_run's residue check sees the whole domain.
        let r = record_run(&d, &dc, &pc, &[]);
        let a = h.join().expect("client thread");
        (r, a)
    });
    let (r, a) = answers;
    assert!(r.daemon.success() && r.plant.success(), "daemon {}:\n{}", r.daemon, r.daemon_log);
    assert_eq!(r.frames.len(), 4000);

    let paper = gains_array(&Gains::PAPER);
    assert_eq!(a.get0.status, param_status::ACCEPTED);
    assert_eq!(a.get0.gains, paper);
    assert_eq!(a.get0.revision, 0);

    let want = Gains { k_s: 0.5, sigma1: 5.0, ..Gains::PAPER };
    assert_eq!(a.accepted.status, param_status::ACCEPTED, "{}", a.accepted.reason_str());
    assert_eq!(a.accepted.gains, gains_array(&want));
    assert_eq!(a.accepted.revision, 1);
    let from = a.accepted.effective_tick as usize;
    assert!(from > 100 && from < 3000, "change effective from tick {from}");

    assert_eq!(a.too_big.status, param_status::REJECTED);
    assert_eq!(a.too_big.field, gain::K_S as u32);
    assert_eq!(a.too_big.reason_str(), "k-s = 50 is out of range: must lie in [0, 20] (live-params.k-s)");
    assert_eq!(a.too_big.gains, gains_array(&want), "a refused request changes nothing");
    assert_eq!(a.too_big.revision, 1);
    assert_eq!(a.alpha.status, param_status::REJECTED);
    assert_eq!(a.alpha.field, gain::ALPHA as u32);
    assert_eq!(a.get1.gains, gains_array(&want));
    assert_eq!(a.get1.revision, 1);
    assert!(r.daemon_log.contains("live parameter request refused"), "refusals are logged:\n{}", r.daemon_log);
    assert!(r.daemon_log.contains("gains changed by a live request"), "{}", r.daemon_log);

    // Telemetry records the gains of every tick and steps exactly at `from`.
    for (k, f) in r.frames.iter().enumerate() {
        let (g, rev) = if k < from { (paper, 0) } else { (gains_array(&want), 1) };
        assert_eq!(f.gains, g, "gains recorded at tick {k}");
        assert_eq!(f.param_revision, rev, "revision at tick {k}");
    }

    // summary.json's record of the gains: the configured ones from tick 0, the new ones from `from`.
    let g = rtarm_scenario::summary::gains_in_effect(&r.frames);
    assert_eq!(g.len(), 2, "{g:?}");
    assert_eq!((g[0].from_seq, g[0].revision, g[0].gains), (0, 0, Gains::PAPER));
    assert_eq!((g[1].from_seq, g[1].revision, g[1].gains), (from as u64, 1, want));

    // And the torques are the control law's with the gains switched at `from`:
    // replaying the recorded states through a fresh tick (the law and the
    // scenario's [safety] shaping) reproduces every published torque bit for bit.
    let mut c = Tick::new(s.controller, &dc.safety).unwrap();
    let period = s.controller.period_s();
    for (k, f) in r.frames.iter().enumerate() {
        if k == from {
            c.controller_mut().set_gains(want);
        }
        let st = rtarm_control::ArmState {
            theta: f.theta.into(),
            theta_dot: f.theta_dot.into(),
            x: f.x.into(),
            x_dot: f.x_dot.into(),
        };
        let out = c.step(f.state_seq as f64 * period, &st).unwrap();
        let tau: [f64; 3] = out.tau.into();
        assert_eq!(tau.map(f64::to_bits), f.tau.map(f64::to_bits), "torque at tick {k}");
    }
}

fn rtarm_param(d: &Domain, args: &[&str]) -> std::process::Output {
    let (daemon_bin, _) = rtarm_scenario::ipc_run::locate_binaries().unwrap();
    let rtarm = daemon_bin.with_file_name("rtarm");
    std::process::Command::new(&rtarm)
        .arg("param")
        .args(args)
        .args(["--instance", &d.instance, "--iceoryx2-prefix", &d.prefix])
        .arg("--iceoryx2-root")
        .arg(d.root.path())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", rtarm.display()))
}

#[test]
fn rtarm_param_command_reads_changes_and_reports_refusals() {
    let d = Domain::new("param_cli");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(2.999));
    let dc = daemon_config(&s, &o);
    let pc = plant_config(&s, &o);
    let (r, outs) = std::thread::scope(|scope| {
        let h = scope.spawn(|| {
            // `rtarm param` waits (up to --timeout-ms) for the controller's server.
            let get = rtarm_param(&d, &["get", "--timeout-ms", "10000"]);
            let set = rtarm_param(&d, &["set", "k-s=1.25"]);
            let refused = rtarm_param(&d, &["set", "k-s=99"]);
            let unknown = rtarm_param(&d, &["set", "k-p=3"]);
            [get, set, refused, unknown]
        });
        let r = record_run(&d, &dc, &pc, &[]);
        (r, h.join().unwrap())
    });
    assert!(r.daemon.success(), "{}", r.daemon_log);
    let text = |o: &std::process::Output| (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned());
    let [get, set, refused, unknown] = &outs;
    assert!(get.status.success(), "{:?}", text(get));
    assert!(text(get).0.contains("revision 0"), "{}", text(get).0);
    assert!(text(get).0.lines().any(|l| l.split_whitespace().take(2).eq(["k-s", "2"])), "{}", text(get).0);
    assert!(set.status.success(), "{:?}", text(set));
    assert!(text(set).0.lines().any(|l| l.split_whitespace().take(2).eq(["k-s", "1.25"])), "{}", text(set).0);
    assert_eq!(refused.status.code(), Some(1), "{:?}", text(refused));
    assert!(
        text(refused).1.contains("k-s = 99 is out of range: must lie in [0, 20] (live-params.k-s)"),
        "{}",
        text(refused).1
    );
    assert_eq!(unknown.status.code(), Some(1));
    assert!(text(unknown).1.contains("\"k-p\" is not a gain"), "{}", text(unknown).1);
    // The accepted change is in the telemetry from some tick on, and the refused one nowhere.
    let changed = r.frames.iter().position(|f| f.gains[gain::K_S] == 1.25).expect("change recorded");
    assert!(r.frames[changed..].iter().all(|f| f.gains[gain::K_S] == 1.25 && f.param_revision == 1));
    assert!(r.frames[..changed].iter().all(|f| f.gains[gain::K_S] == 2.0 && f.param_revision == 0));
}

//! Shared memory is not world-writable: every file of a running domain, in
//! /dev/shm and under the iceoryx2 root path, is owner-only (the `dev_permissions`
//! feature of iceoryx2 is never enabled). Who may publish on the command topic:
//! processes of the same user only (docs/protocol.md, Security).

use rtarm_ipc::Pacing;
use rtarm_scenario::ipc_run::{daemon_config, plant_config};
use rtarm_system_tests::{ipc_options, paper_scenario, spawn, Domain};
use std::os::unix::fs::PermissionsExt;
use std::time::Duration;

#[test]
fn every_file_of_a_running_domain_is_owner_only() {
    let d = Domain::new("security");
    let o = ipc_options(&d, Pacing::Timer);
    let s = paper_scenario(Some(3.0));
    let dc = daemon_config(&s, &o);
    let pc = plant_config(&s, &o);
    let mut plant = spawn(&d, &o.plant_bin, "plant", &pc);
    let mut daemon = spawn(&d, &o.daemon_bin, "daemon", &dc);
    // While both run, with every service open.
    std::thread::sleep(Duration::from_millis(1500));
    let files = d.residue();
    let shm: Vec<_> = files.iter().filter(|p| p.starts_with("/dev/shm")).collect();
    assert!(shm.len() >= 8, "the running domain has its segments in /dev/shm: {files:?}");
    for f in &files {
        let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{} has mode {mode:o}: group or others may access it", f.display());
    }
    assert!(daemon.wait(Duration::from_secs(20)).success(), "{}", daemon.log_text());
    assert!(plant.wait(Duration::from_secs(20)).success(), "{}", plant.log_text());
    drop((daemon, plant));
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

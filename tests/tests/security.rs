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

/// StrictModes (issue 12, rtarm_ipc::domain_check): a file of the domain owned by
/// another user in /dev/shm, or a root directory writable by others, makes both
/// participants refuse to start, naming the path, the owner and the mode — never
/// a bare iceoryx2 error, and nothing left behind.
#[test]
fn a_domain_file_of_another_user_or_a_0777_root_is_refused_by_name() {
    use std::os::unix::fs::MetadataExt;
    let d = Domain::new("strict_modes");
    let o = ipc_options(&d, Pacing::Fast);
    let s = paper_scenario(Some(1.0));
    let dc = daemon_config(&s, &o);
    let pc = plant_config(&s, &o);
    let me = nix::unistd::geteuid().as_raw();
    // Another user's file with the domain's prefix (what blocks the domain's node id).
    let squat = std::path::PathBuf::from(format!("/dev/shm/{}node.0_10_0.global_mgmt", d.prefix));
    std::fs::write(&squat, b"").unwrap();
    let other = if me == 65534 { 65533 } else { 65534 };
    nix::unistd::chown(&squat, Some(nix::unistd::Uid::from_raw(other)), None).expect("chown (the tests run as root)");
    let mode = std::fs::metadata(&squat).unwrap().mode() & 0o7777;
    for (bin, name) in [(&o.daemon_bin, "daemon"), (&o.plant_bin, "plant")] {
        let mut p = if name == "daemon" { spawn(&d, bin, name, &dc) } else { spawn(&d, bin, name, &pc) };
        let st = p.wait(Duration::from_secs(10));
        assert_eq!(st.code(), Some(1), "{name}: {}", p.log_text());
        let want = format!(
            "domain file {} is owned by uid {other}, not by this user (uid {me}), mode {mode:04o}: it blocks or disturbs this iceoryx2 domain",
            squat.display()
        );
        assert!(p.log_text().contains(&want), "{name}: expected {want:?} in:\n{}", p.log_text());
    }
    std::fs::remove_file(&squat).unwrap();
    // A root directory anyone may write to.
    std::fs::set_permissions(d.root.path(), std::fs::Permissions::from_mode(0o777)).unwrap();
    let mut p = spawn(&d, &o.daemon_bin, "daemon-root", &dc);
    assert_eq!(p.wait(Duration::from_secs(10)).code(), Some(1), "{}", p.log_text());
    let want = format!("iceoryx2 root {} has mode 0777, writable by group or others", d.root.path().display());
    assert!(p.log_text().contains(&want), "expected {want:?} in:\n{}", p.log_text());
    std::fs::set_permissions(d.root.path(), std::fs::Permissions::from_mode(0o700)).unwrap();
    drop(p);
    rtarm_ipc::cleanup_domain(&d.ipc()).unwrap();
    d.assert_no_residue();
}

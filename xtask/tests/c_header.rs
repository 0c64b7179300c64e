//! `c-header --check` and `c-header` on a copy of the protocol crate, so that the checked-in
//! header is never touched: a stale header fails the check, naming its first differing line,
//! and writing it makes the check pass.

use std::fs;
use std::path::Path;
use xtask::c_header;

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// A workspace with a copy of `protocol/` (its source, cbindgen.toml and header).
fn scratch_workspace() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let protocol = xtask::workspace_root().join("protocol");
    for part in ["src", "include"] {
        copy_dir(
            &protocol.join(part),
            &dir.path().join("protocol").join(part),
        );
    }
    fs::copy(
        protocol.join("cbindgen.toml"),
        dir.path().join("protocol/cbindgen.toml"),
    )
    .unwrap();
    dir
}

#[test]
fn checked_in_header_is_up_to_date() {
    c_header::check(&xtask::workspace_root()).unwrap_or_else(|e| panic!("{e:#}"));
}

#[test]
fn stale_header_fails_the_check_naming_the_line_and_writing_fixes_it() {
    let ws = scratch_workspace();
    let header = c_header::header_path(ws.path());
    let text = fs::read_to_string(&header).unwrap();
    let line = text
        .lines()
        .position(|l| l.starts_with("#define RTARM_FAULT_CODE_"))
        .unwrap()
        + 1;
    let stale: String = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i + 1 == line {
                format!("{l} /* edited */\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    fs::write(&header, stale).unwrap();

    let error = format!("{:#}", c_header::check(ws.path()).unwrap_err());
    assert!(error.contains(&format!("line {line}:")), "{error}");
    assert!(error.contains("/* edited */"), "{error}");
    assert!(error.contains(c_header::REGENERATE_COMMAND), "{error}");

    assert!(
        c_header::write(ws.path()).unwrap(),
        "the stale header was not rewritten"
    );
    assert_eq!(fs::read_to_string(&header).unwrap(), text);
    c_header::check(ws.path()).unwrap_or_else(|e| panic!("{e:#}"));
    assert!(
        !c_header::write(ws.path()).unwrap(),
        "an up-to-date header was rewritten"
    );
}

#[test]
fn missing_header_fails_the_check() {
    let ws = scratch_workspace();
    fs::remove_file(c_header::header_path(ws.path())).unwrap();
    let error = format!("{:#}", c_header::check(ws.path()).unwrap_err());
    assert!(error.contains(c_header::REGENERATE_COMMAND), "{error}");
}

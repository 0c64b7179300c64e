//! `cargo run -p xtask -- c-header [--check]`: see the library's documentation.

use std::process::ExitCode;

const USAGE: &str = "\
usage: cargo run -p xtask -- <task>

tasks:
  c-header           write protocol/include/rtarm_protocol.h (generated from protocol/src
                     and protocol/cbindgen.toml)
  c-header --check   exit 1, naming the first differing line, when the checked-in header
                     is stale";

enum Task {
    CHeader { check: bool },
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let task = match args[..] {
        ["c-header"] => Task::CHeader { check: false },
        ["c-header", "--check"] => Task::CHeader { check: true },
        ["-h" | "--help" | "help"] => {
            println!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        _ => {
            eprintln!("{USAGE}");
            return ExitCode::from(2);
        }
    };
    match run(task) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(task: Task) -> anyhow::Result<()> {
    let root = xtask::workspace_root();
    let header = xtask::c_header::header_path(&root);
    match task {
        Task::CHeader { check: true } => {
            xtask::c_header::check(&root)?;
            eprintln!("{} is up to date", header.display());
        }
        Task::CHeader { check: false } => {
            if xtask::c_header::write(&root)? {
                eprintln!("wrote {}", header.display());
            } else {
                eprintln!("{} is up to date", header.display());
            }
        }
    }
    Ok(())
}

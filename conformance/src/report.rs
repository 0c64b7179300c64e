//! The report: one [`Check`] per duty, the [`Report`] of a run, and its
//! rendering (the table, the summary line, the exit code).

use crate::check;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One check's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    pub name: String,
    pub pass: bool,
    /// What PASS means, with its bounds.
    pub rule: String,
    /// What was measured (or why it was not).
    pub detail: String,
    /// Measured numbers (units in the key).
    #[serde(default)]
    pub values: BTreeMap<String, f64>,
}

/// The result of a conformance run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// The driver command under test.
    pub driver: String,
    /// What it was measured against (our controller side, the contract, the settings).
    pub measured_against: String,
    pub protocol_version: u32,
    pub rate_hz: f64,
    pub ticks: u64,
    pub deadline_ms: f64,
    pub latch_after_misses: u32,
    pub slack_ms: f64,
    pub startup_timeout_ms: u64,
    pub instance: String,
    pub iceoryx2_root: String,
    pub iceoryx2_prefix: String,
    pub work_dir: String,
    /// Whether `work_dir` is still there after the run.
    pub work_dir_kept: bool,
    /// Log file of each start of the driver.
    pub driver_logs: Vec<String>,
    pub checks: Vec<Check>,
    /// Set when the run could not be carried out (exit status 2).
    pub setup_error: Option<String>,
    /// "PASS", "FAIL" or "ERROR".
    pub verdict: String,
}

impl Report {
    pub fn check(&self, name: &str) -> Option<&Check> {
        self.checks.iter().find(|c| c.name == name)
    }

    pub fn failed(&self) -> usize {
        self.checks.iter().filter(|c| !c.pass).count()
    }

    pub fn passed(&self) -> bool {
        self.setup_error.is_none() && self.failed() == 0 && self.checks.len() == check::ALL.len()
    }

    /// 0 every check passed, 1 a check failed, 2 setup error.
    pub fn exit_code(&self) -> u8 {
        if self.setup_error.is_some() {
            2
        } else if self.passed() {
            0
        } else {
            1
        }
    }

    /// The last line: `conformance: PASS (n/n)`, `conformance: FAIL (k failed)` or `conformance: ERROR: ...`.
    pub fn summary_line(&self) -> String {
        match &self.setup_error {
            Some(e) => format!("conformance: ERROR: {e}"),
            None if self.passed() => format!("conformance: PASS ({}/{})", self.checks.len(), self.checks.len()),
            None => format!("conformance: FAIL ({} failed)", self.failed()),
        }
    }

    /// The human-readable report: header, table of checks (the rule under each
    /// failed one), the summary line.
    pub fn render(&self) -> String {
        let mut out = String::new();
        out.push_str(&format!("rtarm conformance\n  driver:   {}\n  against:  {}\n", self.driver, self.measured_against));
        out.push_str(&format!(
            "  work dir: {}{}\n",
            self.work_dir,
            if self.work_dir_kept { "" } else { " (removed)" }
        ));
        if !self.checks.is_empty() {
            let w = self.checks.iter().map(|c| c.name.len()).max().unwrap_or(5).max(5);
            out.push_str(&format!("\n  {:<w$}  result  detail\n", "check"));
            for c in &self.checks {
                out.push_str(&format!("  {:<w$}  {:<6}  {}\n", c.name, if c.pass { "PASS" } else { "FAIL" }, c.detail));
                if !c.pass {
                    out.push_str(&format!("  {:<w$}          rule: {}\n", "", c.rule));
                }
            }
        }
        if !self.passed() && self.work_dir_kept {
            for l in &self.driver_logs {
                out.push_str(&format!("  driver log: {l}\n"));
            }
        }
        out.push('\n');
        out.push_str(&self.summary_line());
        out.push('\n');
        out
    }
}

pub(crate) fn make(name: &str, pass: bool, rule: impl Into<String>, detail: impl Into<String>) -> Check {
    Check { name: name.into(), pass, rule: rule.into(), detail: detail.into(), values: BTreeMap::new() }
}

/// Adds measured numbers (non-finite ones are left out: JSON has no NaN).
pub(crate) fn with(mut c: Check, values: &[(&str, f64)]) -> Check {
    for (k, v) in values {
        if v.is_finite() {
            c.values.insert((*k).to_string(), *v);
        }
    }
    c
}

pub(crate) fn not_run(name: &str, rule: String, why: &str) -> Check {
    make(name, false, rule, format!("not run: {why}"))
}

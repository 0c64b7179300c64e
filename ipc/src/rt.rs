//! Real-time setup of the calling (control) thread, from config, each step with
//! a graceful fallback and one clear warning when the machine does not permit
//! it: SCHED_FIFO with a priority, `mlockall(MCL_CURRENT | MCL_FUTURE)`, CPU
//! affinity, and a pre-faulted stack. What the process actually got is returned
//! as an [`RtReport`], logged once at start and recorded in every telemetry
//! message (`rt_flags`, `rt_priority`).

use nix::errno::Errno;
use nix::sched::{sched_setaffinity, CpuSet};
use nix::sys::mman::{mlockall, MlockAllFlags};
use nix::unistd::Pid;
use serde::{Deserialize, Serialize};

/// Scheduling policy of the control thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SchedPolicy {
    /// SCHED_FIFO at `priority` (needs root, CAP_SYS_NICE, or RLIMIT_RTPRIO >= priority).
    Fifo,
    /// The default time-sharing policy (SCHED_OTHER).
    Other,
}

/// `[realtime]`. Absent: a plain SCHED_OTHER process, nothing locked or pinned
/// (the right choice for simulation studies and for tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct RealtimeConfig {
    #[serde(default = "default_policy")]
    pub policy: SchedPolicy,
    /// SCHED_FIFO priority, 1-99 (ignored for `other`).
    #[serde(default = "default_priority")]
    pub priority: u32,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page fault in the loop.
    #[serde(default)]
    pub lock_memory: bool,
    /// Pin the control thread to this CPU (0-based). Absent: no pinning.
    #[serde(default)]
    pub cpu: Option<u32>,
    /// Touch this much stack at start so the loop never faults a stack page in, KiB (0-8192).
    #[serde(default)]
    pub prefault_stack_kib: u32,
}

fn default_policy() -> SchedPolicy {
    SchedPolicy::Other
}
fn default_priority() -> u32 {
    80
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self { policy: SchedPolicy::Other, priority: default_priority(), lock_memory: false, cpu: None, prefault_stack_kib: 0 }
    }
}

impl RealtimeConfig {
    /// The setup of a real-time process: SCHED_FIFO `priority`, memory locked,
    /// pinned to `cpu`, 256 KiB of stack pre-faulted.
    pub fn fifo(priority: u32, cpu: Option<u32>) -> Self {
        Self { policy: SchedPolicy::Fifo, priority, lock_memory: true, cpu, prefault_stack_kib: 256 }
    }

    pub fn validate(&self) -> Result<(), crate::IpcConfigError> {
        use crate::IpcConfigError::OutOfRange;
        if self.policy == SchedPolicy::Fifo && !(1..=99).contains(&self.priority) {
            return Err(OutOfRange { field: "realtime.priority", value: self.priority.into(), bound: "1 <= priority <= 99" });
        }
        if let Some(cpu) = self.cpu {
            let n = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
            if cpu >= n {
                return Err(OutOfRange { field: "realtime.cpu", value: cpu.into(), bound: "0 <= cpu < the number of CPUs" });
            }
        }
        if self.prefault_stack_kib > 8192 {
            return Err(OutOfRange {
                field: "realtime.prefault-stack-kib",
                value: self.prefault_stack_kib.into(),
                bound: "0 <= prefault-stack-kib <= 8192",
            });
        }
        Ok(())
    }
}

/// Bits of [`RtReport::flags`] and of `Telemetry::rt_flags`.
pub mod rt_flags {
    /// The control thread runs SCHED_FIFO.
    pub const FIFO: u32 = 1 << 0;
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` succeeded.
    pub const MEMORY_LOCKED: u32 = 1 << 1;
    /// The control thread is pinned to one CPU.
    pub const PINNED: u32 = 1 << 2;
    /// The stack was pre-faulted.
    pub const STACK_PREFAULTED: u32 = 1 << 3;
}

/// What the real-time setup achieved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtReport {
    /// [`rt_flags`] bits.
    pub flags: u32,
    /// SCHED_FIFO priority in effect, 0 under SCHED_OTHER.
    pub priority: u32,
    /// The CPU the thread is pinned to.
    pub cpu: Option<u32>,
    /// One line per step that was asked for and not granted.
    pub warnings: Vec<String>,
}

fn errno_text(e: std::io::Error) -> String {
    match e.raw_os_error() {
        Some(code) if code == Errno::EPERM as i32 => {
            format!("{e} (grant CAP_SYS_NICE / CAP_IPC_LOCK, or raise LimitRTPRIO / LimitMEMLOCK)")
        }
        _ => e.to_string(),
    }
}

/// Applies `cfg` to the calling thread (and, for memory locking, the process).
/// Never fails: each step that is refused is skipped with a warning in the report.
pub fn apply(cfg: &RealtimeConfig) -> RtReport {
    let mut r = RtReport { flags: 0, priority: 0, cpu: None, warnings: Vec::new() };
    if cfg.lock_memory {
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => r.flags |= rt_flags::MEMORY_LOCKED,
            Err(e) => r.warnings.push(format!(
                "mlockall(MCL_CURRENT | MCL_FUTURE) refused: {}; page faults can stall the loop",
                errno_text(e.into())
            )),
        }
    }
    if let Some(cpu) = cfg.cpu {
        let mut set = CpuSet::new();
        match set.set(cpu as usize).and_then(|()| sched_setaffinity(Pid::from_raw(0), &set)) {
            Ok(()) => {
                r.flags |= rt_flags::PINNED;
                r.cpu = Some(cpu);
            }
            Err(e) => r.warnings.push(format!(
                "pinning to CPU {cpu} refused: {}; the scheduler may migrate the loop",
                errno_text(e.into())
            )),
        }
    }
    if cfg.policy == SchedPolicy::Fifo {
        let param = libc::sched_param { sched_priority: cfg.priority as libc::c_int };
        // libc, not nix: nix has no sched_setscheduler.
        // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            r.flags |= rt_flags::FIFO;
            r.priority = cfg.priority;
        } else {
            r.warnings.push(format!(
                "SCHED_FIFO priority {} refused: {}; running SCHED_OTHER",
                cfg.priority,
                errno_text(std::io::Error::last_os_error())
            ));
        }
    }
    if cfg.prefault_stack_kib > 0 {
        prefault_stack(cfg.prefault_stack_kib as usize * 1024);
        r.flags |= rt_flags::STACK_PREFAULTED;
    }
    r
}

/// Touches `bytes` of stack below the current frame, one write per page.
#[inline(never)]
fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 64 * 1024;
    #[inline(never)]
    fn touch(remaining: usize) {
        let mut buf = [0u8; CHUNK];
        for i in (0..CHUNK).step_by(4096) {
            // SAFETY: `i` is within `buf`; the volatile write keeps the store.
            unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
        }
        std::hint::black_box(&buf);
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
    }
    touch(bytes);
}

/// Returns the calling thread to SCHED_OTHER (for helper threads spawned by a
/// real-time thread, which inherit its policy).
pub fn demote_current_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // libc, not nix: nix has no sched_setscheduler.
    // SAFETY: valid sched_param; pid 0 is the calling thread.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

impl RtReport {
    /// Logs what was granted (info) and each refusal (warn), once.
    pub fn log(&self, who: &str) {
        for w in &self.warnings {
            tracing::warn!("{who}: {w}");
        }
        tracing::info!(
            fifo = self.flags & rt_flags::FIFO != 0,
            priority = self.priority,
            memory_locked = self.flags & rt_flags::MEMORY_LOCKED != 0,
            cpu = ?self.cpu,
            stack_prefaulted = self.flags & rt_flags::STACK_PREFAULTED != 0,
            "{who}: real-time setup"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_asks_for_nothing_and_gets_nothing() {
        let r = apply(&RealtimeConfig::default());
        assert_eq!(r, RtReport { flags: 0, priority: 0, cpu: None, warnings: vec![] });
    }

    #[test]
    fn pinning_to_cpu_0_and_prefaulting_are_granted_without_privileges() {
        let cfg = RealtimeConfig { cpu: Some(0), prefault_stack_kib: 512, ..RealtimeConfig::default() };
        std::thread::spawn(move || {
            let r = apply(&cfg);
            assert_eq!(r.flags, rt_flags::PINNED | rt_flags::STACK_PREFAULTED, "{r:?}");
            assert_eq!(nix::sched::sched_getcpu(), Ok(0));
        })
        .join()
        .unwrap();
    }

    #[test]
    fn validation_names_field_value_and_bound() {
        let c = RealtimeConfig { priority: 0, ..RealtimeConfig::fifo(80, None) };
        assert_eq!(c.validate().unwrap_err().to_string(), "realtime.priority = 0 is out of range: 1 <= priority <= 99");
        let c = RealtimeConfig::fifo(80, Some(4096));
        assert!(c.validate().unwrap_err().to_string().starts_with("realtime.cpu = 4096 is out of range"));
        let c = RealtimeConfig { prefault_stack_kib: 9000, ..RealtimeConfig::default() };
        assert!(c.validate().unwrap_err().to_string().starts_with("realtime.prefault-stack-kib = 9000"));
    }
}

//! rtarm's timing benchmarks: the controller's wake-up jitter against the
//! machine's own limit (cyclictest), with compute and IPC latency
//! (`rtarm bench jitter`).

pub mod jitter;

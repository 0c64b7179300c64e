//! The rtarm command line's library: scenario files, the in-process closed
//! loop, summaries and figures.

pub mod plot;
pub mod runner;
pub mod scenario;
pub mod summary;

//! The tracing subscriber of the rtarm binaries (only `main` installs it).

/// Installs a stderr subscriber: `-v` info, `-vv` debug, `-vvv` trace; without
/// `-v`, `RUST_LOG` applies, default `info`.
pub fn init(verbose: u8) {
    use tracing_subscriber::EnvFilter;
    let filter = match verbose {
        0 => EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        1 => EnvFilter::new("info"),
        2 => EnvFilter::new("debug"),
        _ => EnvFilter::new("trace"),
    };
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(false).try_init();
}

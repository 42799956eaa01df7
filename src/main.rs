//! The command line: parse, set up logging, hand over to `app`.

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;
use falcon_companion::app::{self, Cli};
use tracing_subscriber::EnvFilter;

/// Training allocates and frees thousands of small tensors per update; glibc's allocator
/// spent ~15 % of an update in malloc/free, mimalloc a fraction of that (`bench train`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = EnvFilter::try_from_env("FALCON_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    // Under systemd, stderr goes to journald, which stamps every line itself.
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        logs.without_time().with_ansi(false).init();
    } else {
        logs.init();
    }
    tracing::debug!(
        version = env!("CARGO_PKG_VERSION"),
        "falcon-companion starting"
    );
    match app::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::from(error.exit_code())
        }
    }
}

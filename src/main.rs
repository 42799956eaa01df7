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

/// `mi_option_purge_delay` (mimalloc.h's `mi_option_e`, the same in v2 and v3; the Rust
/// bindings name no constant for it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Keeps the memory the allocator frees rather than handing it back to the OS after 10 ms:
/// an update's tensors (a megabyte and more each) were freed and mapped afresh every few
/// milliseconds, and the kernel zeroed every page again (`bench policy` on one core: 261k
/// page faults and 29.9 s of CPU, against 1.2k and 23.3 s kept). The daemon's memory then
/// stays at its high-water mark, a few hundred megabytes while it trains.
fn keep_freed_memory() {
    // SAFETY: sets an option before any other thread exists; mimalloc reads options
    // atomically and allows them to change while it runs.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
}

fn main() -> ExitCode {
    keep_freed_memory();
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

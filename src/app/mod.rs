//! Wiring: turns the parsed command line into work and reports it.

use std::fmt;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

mod benchmark;
mod collect;
mod daemon;
mod demo;
mod evaluate;

mod preflight;
mod replay;
mod run_state;
mod serve;
mod sim;
mod status;
mod train;
mod vehicle;

pub use benchmark::{BenchArgs, BenchTarget};
pub use collect::CollectArgs;
pub use daemon::RunArgs;
pub use evaluate::EvalArgs;
pub use preflight::CheckArgs;
pub use replay::{ReplayAction, ReplayArgs};
pub use serve::ServeArgs;
pub use status::StatusArgs;

pub use sim::SimArgs;
pub use train::TrainArgs;

use crate::autopilot::session::Session;
use crate::config::Config;
use crate::link::{Address, LinkConfig};

/// falcon-companion: learns a multirotor's dynamics in flight over MAVLink.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Cli {
    /// The vehicle: udpin:HOST:PORT (or udp:), udpout:, tcpin:, tcpout:,
    /// serial:PORT:BAUD, or sim (the built-in SITL, the default when left out).
    #[arg(long, global = true, value_name = "ADDR")]
    pub connect: Option<String>,
    /// Where recorded data goes (the link's tlog among it). Default: the config's
    /// data_dir, ./falcon-data.
    #[arg(long, global = true, value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    /// The configuration file (TOML; deploy/config.toml shows every key). Default:
    /// $FALCON_CONFIG, else the built-in defaults. FALCON_<SECTION>_<KEY> variables
    /// override it, flags override both.
    // The comment above is the flag's --help, plain text: its <SECTION> is no HTML.
    #[allow(rustdoc::invalid_html_tags)]
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// (default) The daemon: fill the replay with chirps, train the world models on their
    /// own threads while the vehicle flies on, hand back, and report their rollout RMSE.
    Run(RunArgs),
    /// The service: stays connected, flies every sortie it is handed, keeps learning from
    /// all of them, flies only models that proved better, and never finishes.
    Serve(ServeArgs),
    /// What the service has done here: sorties, model generations, promotions, storage.
    Status(StatusArgs),
    /// Serve the built-in SITL over MAVLink, as PX4 (or ArduCopter) SITL does.
    Sim(SimArgs),
    /// Preflight: connect, identify, and report whether the vehicle is set up right (exit
    /// code 0 ready, 1 not ready or unreachable).
    Check(CheckArgs),
    /// Benchmark figures beside their baseline.
    Bench(BenchArgs),
    /// Excite and record only: chirps over randomised trims into the replay in --data-dir
    /// (default ./falcon-data), under the safety supervisor.
    Collect(CollectArgs),
    /// Inspect or export the recorded data in --data-dir (default ./falcon-data).
    Replay(ReplayArgs),
    /// Train a world model on recorded data; checkpoints go to --data-dir/models.
    Train(TrainArgs),
    /// In- and out-of-distribution rollout RMSE tables and plots for a checkpoint.
    Eval(EvalArgs),
    /// The effective configuration (defaults, file, environment, flags).
    Config(ConfigArgs),
}

#[derive(Debug, clap::Args)]
pub struct ConfigArgs {
    /// Print it (as TOML; --json for one JSON object).
    #[arg(long)]
    pub print: bool,
    #[arg(long)]
    pub json: bool,
}

/// A failed command, with the exit code the command line contract gives it.
#[derive(Debug)]
pub struct Failure {
    exit_code: u8,
    error: anyhow::Error,
}

impl Failure {
    /// Bad usage or bad input: exit code 2.
    fn usage(error: anyhow::Error) -> Self {
        Self {
            exit_code: 2,
            error,
        }
    }

    /// The work itself failed: exit code 1.
    fn runtime(error: anyhow::Error) -> Self {
        Self {
            exit_code: 1,
            error,
        }
    }

    pub fn exit_code(&self) -> u8 {
        self.exit_code
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#}", self.error)
    }
}

/// Runs the command.
///
/// # Errors
/// A [`Failure`] carrying exit code 2 for bad usage and 1 for a run that failed.
pub fn run(cli: Cli) -> Result<(), Failure> {
    let file = cli
        .config
        .clone()
        .or_else(|| std::env::var_os("FALCON_CONFIG").map(PathBuf::from));
    let mut config =
        Config::load(file.as_deref(), std::env::vars()).map_err(|e| Failure::usage(e.into()))?;
    if let Some(connect) = &cli.connect {
        config.connect.clone_from(connect);
    }
    let explicit_data_dir = cli.data_dir.clone();
    if let Some(dir) = cli.data_dir {
        config.data_dir = dir;
    }
    let address: Address = config
        .connect
        .parse()
        .map_err(|e: crate::link::AddressError| Failure::usage(e.into()))?;
    let data_dir = config.data_dir.clone();
    match cli
        .command
        .unwrap_or_else(|| Command::Run(RunArgs::parse_default()))
    {
        Command::Run(args) => daemon::run_daemon(address, &config, &args),
        Command::Check(args) => preflight::run_check(address, explicit_data_dir, &config, &args),
        Command::Serve(args) => serve::run_serve(address, &config, &args),
        Command::Status(args) => status::run_status(&config, &args),
        Command::Sim(args) => sim::run_sim(&args),
        Command::Bench(args) => benchmark::run_bench(&args),
        Command::Collect(args) => collect::run_collect(address, &config, &args),
        Command::Replay(args) => replay::run_replay(&data_dir, &config.vehicle, &args),
        Command::Train(args) if args.policy => train::run_train_policy(&data_dir, &config, &args),
        Command::Train(args) => {
            train::run_train(&data_dir, &config.vehicle, config.run.ensemble, &args)
        }
        Command::Eval(args) => evaluate::run_eval(address, &config, &args),
        Command::Config(args) => {
            if !args.print && !args.json {
                return Err(Failure::usage(anyhow::anyhow!(
                    "config: say --print (TOML) or --json"
                )));
            }
            if args.json {
                report(&config, true, |_, _| {})
            } else {
                emit(&config.to_toml())
            }
        }
    }
}

/// A line of a command's output for people, into a `String` (which cannot fail to take
/// it); [`emit`] writes it out.
macro_rules! say {
    ($out:expr) => {
        $out.push('\n')
    };
    ($out:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        writeln!($out, $($arg)*).expect("writing to a String cannot fail");
    }};
}
pub(crate) use say;

/// Writes `text` to stdout. A closed pipe (`| head -1`) or a full disk is a runtime
/// failure with a one-line message, never a panic.
///
/// # Errors
/// [`Failure`] (exit code 1) naming the write error.
fn emit(text: &str) -> Result<(), Failure> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
        .map_err(|e| Failure::runtime(anyhow::anyhow!("cannot write the output: {e}")))
}

/// Prints `value` as one JSON object on stdout (for scripts), or as `human` writes it.
///
/// # Errors
/// [`Failure`] if stdout cannot be written.
fn report<T: serde::Serialize>(
    value: &T,
    json: bool,
    human: impl FnOnce(&T, &mut String),
) -> Result<(), Failure> {
    let mut text = String::new();
    if json {
        text = serde_json::to_string(value).expect("reports serialise to JSON");
        text.push('\n');
    } else {
        human(value, &mut text);
    }
    emit(&text)
}

/// One shutdown for a command: the token every task and thread is handed (a signal
/// cancels it), and the tracker that joins the tasks before the command returns.
#[derive(Debug, Clone, Default)]
struct Shutdown {
    pub token: CancellationToken,
    pub tasks: TaskTracker,
}

/// Cancels `shutdown` on SIGINT or SIGTERM, logging `why`; the listening task ends when
/// the token is cancelled either way.
fn cancel_on_signal(shutdown: &Shutdown, why: &'static str) {
    let token = shutdown.token.clone();
    shutdown.tasks.spawn(async move {
        tokio::select! {
            () = sim::shutdown_signal() => {
                tracing::warn!("signal: {why}");
                token.cancel();
            }
            () = token.cancelled() => {}
        }
    });
}

/// Runs `work` with a session on the vehicle `link` names (the built-in SITL for `sim`),
/// under one [`Shutdown`]: SIGINT/SIGTERM cancel it (logged as `on_signal`); however `work`
/// ends, the link is closed, the SITL and every tracked task are joined before returning.
///
/// # Errors
/// A [`Failure`] from connecting, or `work`'s error as a runtime failure (a stopped
/// built-in SITL is reported as itself).
fn with_vehicle<T>(
    link: LinkConfig,
    built_in: vehicle::BuiltIn,
    on_signal: &'static str,
    work: impl AsyncFnOnce(&mut Session, &Shutdown) -> anyhow::Result<T>,
) -> Result<T, Failure> {
    runtime()?.block_on(async {
        let shutdown = Shutdown::default();
        cancel_on_signal(&shutdown, on_signal);
        let connected = vehicle::connect(link, built_in, &shutdown.token).await;
        let result = match connected {
            Ok((link, mut vehicle)) => {
                let mut session = Session::new(link);
                let result = match work(&mut session, &shutdown).await {
                    Ok(value) => Ok(value),
                    Err(error) => Err(Failure::runtime(vehicle.explain(error).await)),
                };
                drop(session);
                shutdown.token.cancel();
                vehicle.close().await;
                result
            }
            Err(failure) => Err(failure),
        };
        shutdown.token.cancel();
        shutdown.tasks.close();
        shutdown.tasks.wait().await;
        result
    })
}

pub(super) fn runtime() -> Result<tokio::runtime::Runtime, Failure> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
        .map_err(Failure::runtime)
}

/// Makes sure the data directory exists and can be written, before any work starts (a
/// training run must not find out at its first checkpoint).
///
/// # Errors
/// A usage [`Failure`] (exit code 2) naming the directory and the error.
pub(super) fn writable_data_dir(dir: &std::path::Path) -> Result<(), Failure> {
    let refuse = |error: std::io::Error| {
        Failure::usage(anyhow::anyhow!(
            "the data directory {} cannot be written ({error}); pick another with --data-dir or fix its permissions",
            dir.display()
        ))
    };
    std::fs::create_dir_all(dir).map_err(refuse)?;
    let probe = dir.join(format!(".falcon-write-probe-{}", std::process::id()));
    std::fs::File::create(&probe).map_err(refuse)?;
    std::fs::remove_file(&probe).map_err(refuse)
}

pub(super) fn link_config(
    address: Address,
    data_dir: Option<PathBuf>,
    settings: &Config,
) -> Result<LinkConfig, Failure> {
    let mut config = LinkConfig::new(address);
    config.system_id = crate::protocol::SystemId(settings.link.system_id);
    config.component_id = crate::protocol::ComponentId(settings.link.component_id);
    let (tlog, tlogs) = settings.link.tlog_bytes();
    config.tlog_max_bytes = tlog;
    config.tlogs_max_bytes = Some(tlogs);
    config.signing_key = settings
        .signing_key()
        .map_err(|e| Failure::usage(e.into()))?;
    if let Some(dir) = data_dir {
        writable_data_dir(&dir)?;
        config.tlog = Some(crate::link::tlog::fresh_path(
            &dir,
            std::time::SystemTime::now(),
        ));
    }
    Ok(config)
}

//! `falcon-companion serve`, the service (the unit's `ExecStart`): it connects, stands by,
//! flies every sortie the pilot or the ground station hands it, records everything into
//! the replay, and never finishes. A lost link, an autopilot reboot or a failed start
//! costs a reconnection (after 1, 2, 4 ... at most 30 s), never the process; only SIGINT
//! or SIGTERM ends it, with the vehicle handed back.
//!
//! Beside the flight, on a thread of its own, the ground trainer ([`ground`]) trains a new
//! generation of each world model whenever `serve.generation_every_s` more seconds of
//! sorties are in the replay, and flies it only if it earned it ([`crate::service`]).

use std::path::{Path, PathBuf};
use std::time::Duration;

use tokio_util::sync::CancellationToken;

use super::{Failure, Shutdown};
use crate::autopilot::session::Session;
use crate::config::Config;
use crate::flight::{FlightOptions, fly};
use crate::link::Address;
use crate::replay::recorder::Recorder;
use crate::replay::store::ReplayWriter;
use crate::systemd::Liveness;

mod ground;

pub use ground::{LEDGER_FILE, read_ledger};

/// What the service's links and recorder counted, across its connections and restarts.
pub const COUNTS_FILE: &str = "link.json";

/// What the links refused or lost and what the recorder could not write, summed over
/// every connection of the service (`DATA/link.json`, for `status`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Counts {
    pub connections: u64,
    pub link: crate::link::LinkStats,
    /// Transitions the replay could not take (a full disk), and its compactions.
    pub replay_unwritten: u64,
    pub compactions: u64,
}

impl Counts {
    fn add(&mut self, link: &crate::link::LinkStats) {
        self.connections += 1;
        self.link.add(link);
    }
}

/// The counts in `data_dir` (zero where the service has not run; unreadable ones start
/// anew, with a warning: they are figures, not records).
pub fn read_counts(data_dir: &Path) -> Counts {
    let path = data_dir.join(COUNTS_FILE);
    match std::fs::read(&path) {
        Ok(bytes) => serde_json::from_slice(&bytes).unwrap_or_else(|error| {
            tracing::warn!(%error, path = %path.display(), "the link's counts start anew");
            Counts::default()
        }),
        Err(_) => Counts::default(),
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Seed for the trims (and, with the built-in SITL, its wind and sensors).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// With the built-in SITL (no --connect): vehicle seconds per wall second. Default 1,
    /// real time: a service that never finishes would otherwise record as fast as the CPU
    /// allows (some hundred times real time, a gigabyte of tlogs in a minute).
    #[arg(long)]
    pub speed: Option<f64>,
}

/// The longest wait between two connection attempts.
const MAX_BACKOFF: Duration = Duration::from_secs(30);

pub(super) fn run_serve(
    address: Address,
    settings: &Config,
    args: &ServeArgs,
) -> Result<(), Failure> {
    let data_dir = settings.data_dir.clone();
    super::writable_data_dir(&data_dir)?;
    super::vehicle::check_speed(&address, args.speed)?;
    // The books must be readable before anything flies: a damaged ledger is the user's to
    // look at, not ours to overwrite.
    let books = read_ledger(&data_dir).map_err(Failure::usage)?;
    let replay = data_dir.join(super::replay::REPLAY_FILE);
    // However long the history, it is read past, not held: the next segment and the
    // seconds flown per speed are all the flight needs of it.
    let (mut next_segment, mut flown_s) = (0, [0.0; crate::replay::SPEED_BINS_M_S.len()]);
    // The sorties flown, counted on from the books to the replay's end (the books may be
    // a poll behind it): the next hand-over's number, which `serve.task` goes by.
    let mut count = crate::service::Ledger {
        sorties: books.sorties.clone(),
        counted: books.counted,
        ..Default::default()
    };
    let (writer, scanned) = ReplayWriter::open_with(&replay, |record| {
        if let crate::replay::store::Record::Transition(t) = record {
            next_segment = next_segment.max(t.segment + 1);
            flown_s[crate::replay::cell(&t).0] += t.dt_s;
            count.count(&t);
        }
    })
    .map_err(|e| Failure::usage(e.into()))?;
    crate::replay::warn_of_damage(&replay, &scanned);
    let mut recorder = Recorder::new(writer, next_segment).with_budget(settings.replay.max_bytes);
    // A service that has flown sorties here before is being restarted: on a real link it
    // flies only once handed the vehicle anew, whatever `flight.engage` says (the built-in
    // SITL is born with the process).
    let engage = match address {
        Address::Sim => settings.engage(&address),
        _ if !books.sorties.is_empty() => crate::config::Engage::Pilot,
        _ => settings.engage(&address),
    };
    tracing::info!(
        "falcon-companion serve: {address}, data in {}; the vehicle flies only once handed over{}",
        data_dir.display(),
        if address == Address::Sim {
            " (the built-in SITL hands it over itself)"
        } else {
            ""
        }
    );
    training_threads(settings.serve.train_threads);
    let notifier = crate::systemd::Notifier::from_env();
    super::runtime()?.block_on(async {
        let shutdown = Shutdown::default();
        super::cancel_on_signal(
            &shutdown,
            "handing the vehicle back and stopping the service",
        );
        let liveness = Liveness::default();
        notifier.watch(liveness.clone(), &shutdown.token, &shutdown.tasks);
        let turns = std::sync::Arc::default();
        liveness.watch("ground trainer", &turns);
        let gauges = std::sync::Arc::new(ground::Gauges::new());
        let shown = gauges.shown();
        let notices = gauges.notice.subscribe();
        let vehicle = gauges.vehicle.clone();
        let sorties = crate::flight::SortiePlan {
            policy: gauges.policy.subscribe(),
            flown: std::sync::Arc::new(count.sorties.len().try_into().unwrap_or(u32::MAX).into()),
        };
        let trainer = ground::spawn(
            data_dir.clone(),
            settings.clone(),
            shutdown.token.clone(),
            turns,
            gauges,
        )
        .map_err(|e| Failure::runtime(anyhow::anyhow!("cannot start the ground trainer: {e}")))?;
        let options = FlightOptions {
            duration_s: f64::INFINITY,
            settings: settings.clone(),
            engage,
            seed: args.seed,
            flown_s,
            notices: Some(notices),
            sorties: Some(sorties),
            vehicle: Some(vehicle),
            ..FlightOptions::default()
        };
        let mut failures = 0u32;
        let mut counts = read_counts(&data_dir);
        let counted = (counts.replay_unwritten, counts.compactions);
        while !shutdown.token.is_cancelled() {
            let connection = Connection {
                address: &address,
                data_dir: &data_dir,
                settings,
                args,
                notifier: &notifier,
                liveness: &liveness,
                gauges: &shown,
            };
            let flown = connect_and_fly(
                connection,
                &options,
                &mut recorder,
                &mut counts,
                &shutdown.token,
            )
            .await;
            let recorded = recorder.recorded();
            counts.replay_unwritten = counted.0 + recorded.unwritten;
            counts.compactions = counted.1 + u64::from(recorded.compactions);
            if let Err(error) = ground::write_json(&data_dir.join(COUNTS_FILE), &counts) {
                tracing::warn!("{error:#}");
            }
            match flown {
                Ok(()) => failures = 0,
                Err(error) => {
                    failures += 1;
                    tracing::warn!("{error:#}; reconnecting");
                }
            }
            let wait = Duration::from_secs(1 << failures.min(5)).min(MAX_BACKOFF);
            tokio::select! {
                () = tokio::time::sleep(wait) => {}
                () = shutdown.token.cancelled() => {}
            }
        }
        notifier.stopping();
        recorder.settle();
        if let Err(error) = recorder.flush() {
            tracing::error!(%error, "could not flush the replay");
        }
        shutdown.tasks.close();
        shutdown.tasks.wait().await;
        let joined = tokio::task::spawn_blocking(move || trainer.join()).await;
        match joined {
            Ok(Ok(Ok(()))) => Ok(()),
            Ok(Ok(Err(error))) => Err(Failure::runtime(error)),
            _ => Err(Failure::runtime(anyhow::anyhow!(
                "the ground trainer panicked"
            ))),
        }
    })
}

/// What a connection is made with.
struct Connection<'a> {
    address: &'a Address,
    data_dir: &'a Path,
    settings: &'a Config,
    args: &'a ServeArgs,
    notifier: &'a crate::systemd::Notifier,
    liveness: &'a Liveness,
    /// What the ground trainer shows the ground station.
    gauges: &'a [crate::flight::Gauge],
}

/// One connection: open the link (starting the built-in SITL for `sim`), fly until it is
/// lost or the service stops, close it. The link's reader and the flight loop are watched
/// (systemd's watchdog) while it lasts.
async fn connect_and_fly(
    connection: Connection<'_>,
    options: &FlightOptions,
    recorder: &mut Recorder,
    counts: &mut Counts,
    stop: &CancellationToken,
) -> anyhow::Result<()> {
    let Connection {
        address,
        data_dir,
        settings,
        args,
        notifier,
        liveness,
        gauges,
    } = connection;
    // Each connection its own tlog, as each start of the daemon has.
    let link = super::link_config(address.clone(), Some(data_dir.to_owned()), settings)
        .map_err(|f| anyhow::anyhow!("{f}"))?;
    let mut built_in = super::vehicle::BuiltIn {
        speed: Some(args.speed.unwrap_or(1.0)),
        ..Default::default()
    };
    built_in.config.sim.seed = args.seed;
    let (link, mut vehicle) = super::vehicle::connect(link, built_in, stop)
        .await
        .map_err(|f| anyhow::anyhow!("cannot reach the vehicle: {f}"))?;
    let mut session = Session::new(link);
    if let Some(reader) = session.link().reader_turns() {
        liveness.watch("link", &reader);
    }
    liveness.watch("flight", &session.liveness());
    notifier.ready(&format!(
        "connected to {address}: standing by for a hand-over"
    ));
    let flown = fly(&mut session, recorder, options, gauges, stop).await;
    let link = session.link().stats();
    counts.add(&link);
    drop(session);
    liveness.forget("link");
    liveness.forget("flight");
    notifier.status(&format!("{address}: reconnecting"));
    let result = match flown {
        Ok(summary) => {
            tracing::info!(
                transitions = summary.recorded.transitions,
                frames_in = link.frames_in,
                unsigned_dropped = link.unsigned_dropped,
                bad_signature_dropped = link.bad_signature_dropped,
                bad_crc = link.decode.bad_crc,
                "connection closed"
            );
            Ok(())
        }
        Err(error) => Err(vehicle.explain(error.into()).await),
    };
    vehicle.close().await;
    result
}

/// Where the service keeps each generation's checkpoint.
pub fn generation_dir(data_dir: &Path, number: u32) -> PathBuf {
    data_dir.join("generations").join(format!("g{number:04}"))
}

/// Sizes the pool burn's kernels compute on to `threads`, each started at a lower
/// priority than the flight loop: training must never take the CPU the setpoint stream
/// needs. Said, not fatal, where it cannot be done.
fn training_threads(threads: usize) {
    let built = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("train-{i}"))
        .start_handler(|_| lower_priority())
        .build_global();
    if let Err(error) = built {
        tracing::warn!(%error, "the training threads keep their default size and priority");
    }
}

/// Lowers the calling thread's priority to nice 10 (Linux: a thread's own).
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: setpriority on the calling thread's own id reads and writes nothing of
        // ours; a refusal (EPERM, EACCES) leaves the priority as it was.
        let refused =
            unsafe { libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 10) != 0 };
        if refused {
            tracing::warn!("a training thread keeps the flight loop's priority");
        }
    }
}

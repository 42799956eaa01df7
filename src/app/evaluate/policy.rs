//! `eval --policy` and the end of `run`: the policy and the autopilot's own velocity
//! controller each fly one pass of the command schedule on the same vehicle, and their
//! reports are set side by side, with a plot of commanded against flown velocity.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::super::say;
use super::EvalArgs;
use crate::app::Failure;
use crate::autopilot::session::Session;
use crate::flight::{FlightOptions, FlightSummary, PilotFeed, TrackPlan, fly};
use crate::policy::nets::ActorSnapshot;
use crate::policy::report::{Figures, Tick, Tracking};
use crate::policy::targets::Part;
use crate::replay::pace::Releases;
use crate::replay::recorder::Recorder;
use crate::replay::store::ReplayWriter;

/// Where the comparison flights are recorded (appended to, run after run).
pub const POLICY_FLIGHTS_FILE: &str = "policy-flights.bin";

/// `eval --policy`: both pilots on the schedule.
pub(super) fn run(
    address: crate::link::Address,
    settings: &crate::config::Config,
    args: &EvalArgs,
) -> Result<(), Failure> {
    let data_dir = settings.data_dir.clone();
    let dir = match &args.checkpoint {
        Some(dir) => dir.clone(),
        None => {
            crate::policy::checkpoint::newest(&data_dir).map_err(|e| Failure::usage(e.into()))?
        }
    };
    let trainer = crate::policy::checkpoint::load(&dir).map_err(|e| Failure::usage(e.into()))?;
    crate::app::writable_data_dir(&data_dir)?;
    let options = FlightOptions {
        settings: settings.clone(),
        engage: settings.engage(&address),
        seed: args.seed,
        ..FlightOptions::default()
    };
    let config = crate::app::link_config(address, Some(data_dir.clone()), settings)?;
    let mut built_in = crate::app::vehicle::BuiltIn::default();
    built_in.config.sim.seed = args.seed;
    let comparison = crate::app::with_vehicle(
        config,
        built_in,
        "handing the vehicle back",
        async |session, shutdown| {
            compare(
                session,
                &data_dir,
                &options,
                trainer.snapshot(),
                (dir.clone(), trainer.updates()),
                &shutdown.token,
            )
            .await
        },
    )?;
    crate::app::report(&comparison, args.json, print_comparison)
}

/// Both pilots on the same schedule.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PolicyComparison {
    /// The policy checkpoint flown.
    pub checkpoint: PathBuf,
    pub updates: u64,
    pub policy: Tracking,
    pub autopilot: Tracking,
    /// The longest control tick of the policy's flight [ms of wall time].
    pub worst_step_ms: f64,
    pub plot: Option<PathBuf>,
}

/// Flies the schedule of `options.settings.policy` once with the autopilot's velocity
/// controller and once with `actor`, recording both into [`POLICY_FLIGHTS_FILE`].
///
/// # Errors
/// When the vehicle cannot be flown or the recording cannot be written.
pub async fn compare(
    session: &mut Session,
    data_dir: &Path,
    options: &FlightOptions,
    actor: ActorSnapshot,
    (checkpoint, updates): (PathBuf, u64),
    stop: &tokio_util::sync::CancellationToken,
) -> anyhow::Result<PolicyComparison> {
    let targets = options.settings.policy.targets();
    let (writer, loaded) = ReplayWriter::open(&data_dir.join(POLICY_FLIGHTS_FILE))?;
    let mut recorder = Recorder::new(writer, loaded.next_segment());
    let (_publish, feed) = tokio::sync::watch::channel(Releases::at_once(Arc::new(actor)));
    let mut flown = Vec::new();
    // The autopilot first: a policy that leaves the vehicle low (handed back, held where
    // it was) must not leave the baseline a vehicle it cannot take.
    for pilot in [PilotFeed::Autopilot, PilotFeed::Policy(feed)] {
        let flight = FlightOptions {
            duration_s: targets.duration_s(),
            fill_s: None,
            track: Some(TrackPlan {
                targets,
                pilot,
                settled_start: true,
            }),
            ..options.clone()
        };
        tracing::info!(
            "flying {:.0} s of the policy's schedule",
            targets.duration_s()
        );
        let summary: FlightSummary = fly(session, &mut recorder, &flight, &[], stop).await?;
        flown.push(summary);
    }
    let [autopilot, policy] = <[FlightSummary; 2]>::try_from(flown).expect("two flights");
    let plot = data_dir.join("plots").join("policy-vs-autopilot.png");
    let plotted = std::fs::create_dir_all(data_dir.join("plots"))
        .and_then(|()| plot_tracking(&plot, &policy.ticks, &autopilot.ticks));
    if let Err(error) = &plotted {
        tracing::warn!(%error, "could not write {}", plot.display());
    }
    Ok(PolicyComparison {
        checkpoint,
        updates,
        policy: policy.tracking.unwrap_or_default(),
        autopilot: autopilot.tracking.unwrap_or_default(),
        worst_step_ms: policy.worst_step_ms,
        plot: plotted.ok().map(|()| plot),
    })
}

fn plot_tracking(path: &Path, policy: &[Tick], autopilot: &[Tick]) -> std::io::Result<()> {
    use crate::eval::plot::{Panel, lines};
    let axis = |ticks: &[Tick], f: &dyn Fn(&Tick) -> f64| ticks.iter().map(f).collect::<Vec<f64>>();
    let panels: Vec<Panel<'_>> = [
        ("VELOCITY N [M/S]", 0),
        ("VELOCITY E [M/S]", 1),
        ("VELOCITY D [M/S]", 2),
    ]
    .into_iter()
    .map(|(name, i)| Panel {
        name,
        lines: vec![
            ("COMMAND", axis(policy, &|t| t.commanded_m_s[i])),
            ("POLICY", axis(policy, &|t| t.flown_m_s[i])),
            ("AUTOPILOT", axis(autopilot, &|t| t.flown_m_s[i])),
        ],
    })
    .collect();
    lines(
        path,
        "COMMANDED AND FLOWN VELOCITY: THE POLICY AND THE AUTOPILOT",
        &panels,
        1.0 / crate::telemetry::GRID_HZ,
    )
}

/// The goals the issue sets, beside the figures.
const HOVER_GOAL_M: f64 = 0.3;
const TRANSITION_RMSE_GOAL: f64 = 1.2;

/// The side-by-side table for people.
pub fn print_comparison(c: &PolicyComparison, out: &mut String) {
    say!(
        out,
        "policy ({} updates, {}) vs the autopilot's velocity controller, one pass of the schedule each:",
        c.updates,
        c.checkpoint.display()
    );
    say!(
        out,
        "  {:<11} {:>17} {:>21} {:>21} {:>21} {:>21}",
        "part",
        "seconds",
        "interrupts /min",
        "velocity RMSE m/s",
        "effort rad/s",
        "heading RMSE deg"
    );
    // A pilot handed back before a part never flew it: a dash.
    let row = |out: &mut String, name: &str, p: Option<&Figures>, a: Option<&Figures>| {
        let pair = |f: &dyn Fn(&Figures) -> f64, digits: usize| {
            let one =
                |x: Option<&Figures>| x.map_or("-".to_owned(), |x| format!("{:.digits$}", f(x)));
            format!("{:>9} | {:<9}", one(p), one(a))
        };
        say!(
            out,
            "  {:<11} {} {} {} {} {}",
            name,
            pair(&|f| f.seconds, 1),
            pair(&|f| f.interrupts_per_minute, 1),
            pair(&|f| f.velocity_rmse_m_s, 3),
            pair(&|f| f.control_effort, 3),
            pair(&|f| f.heading_rmse_deg, 1)
        );
    };
    for part in Part::ALL {
        let (p, a) = (c.policy.parts.get(&part), c.autopilot.parts.get(&part));
        if p.is_some() || a.is_some() {
            row(out, part.name(), p, a);
        }
    }
    row(
        out,
        "all",
        Some(&c.policy.overall),
        Some(&c.autopilot.overall),
    );
    say!(out, "  (each pair: policy | autopilot)");
    for (name, tracking) in [("policy", &c.policy), ("autopilot", &c.autopilot)] {
        say!(
            out,
            "  {name} took the schedule {:.2} m from the origin at {:.2} m/s",
            tracking.start.offset_m,
            tracking.start.speed_m_s
        );
    }
    for (name, tracking) in [("policy", &c.policy), ("autopilot", &c.autopilot)] {
        let causes: Vec<String> = tracking
            .overall
            .interrupts
            .by_cause
            .iter()
            .map(|(cause, n)| format!("{n} {cause}"))
            .collect();
        say!(
            out,
            "  {name}: {} interrupts{}",
            tracking.overall.interrupts.total,
            if causes.is_empty() {
                String::new()
            } else {
                format!(" ({})", causes.join(", "))
            }
        );
    }
    let hover = c.policy.parts.get(&Part::Hover).map(|f| f.position_rms_m);
    let transition = (
        c.policy.parts.get(&Part::Transition),
        c.autopilot.parts.get(&Part::Transition),
    );
    if let Some(hover) = hover {
        say!(
            out,
            "  goal: hover within {HOVER_GOAL_M} m: {hover:.2} m RMS from the origin ({})",
            if hover <= HOVER_GOAL_M {
                "met"
            } else {
                "NOT met"
            }
        );
    }
    if let (Some(p), Some(a)) = transition {
        let ratio = p.velocity_rmse_m_s / a.velocity_rmse_m_s.max(1e-9);
        say!(
            out,
            "  goal: the transition with 0 interrupts and RMSE within {TRANSITION_RMSE_GOAL}x the autopilot's: {} interrupts, {ratio:.2}x ({})",
            p.interrupts.total,
            if p.interrupts.total == 0 && ratio <= TRANSITION_RMSE_GOAL {
                "met"
            } else {
                "NOT met"
            }
        );
    }
    say!(
        out,
        "  worst control tick while the policy flew: {:.3} ms (the 50 Hz stream's period: 20 ms)",
        c.worst_step_ms
    );
    if let Some(plot) = &c.plot {
        say!(out, "  plot: {}", plot.display());
    }
}

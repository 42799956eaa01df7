//! `eval`'s report as text: the paper's tables, the comparisons with its figures, the
//! ensemble's calibration and where the plots went.

use super::EvalReport;
use crate::app::say;
use crate::eval::RmseTable;
use crate::model::ModelKind;

/// The paper's best in-distribution RMSE per group (position, velocity, attitude, rates),
/// the target for the physics-informed model.
const PAPER_BEST_ID: [f64; 4] = [0.051, 0.064, 0.126, 0.226];
/// The paper's Tables 1 (RNN) and 2 (physics-informed), overall per group.
const PAPER_ID: [(ModelKind, [f64; 4]); 2] = [
    (ModelKind::Rnn, [0.051, 0.064, 0.168, 0.344]),
    (ModelKind::Physics, [0.215, 0.276, 0.126, 0.226]),
];

pub(in crate::app) fn print_report(report: &EvalReport, out: &mut String) {
    say!(
        out,
        "{} model, {} updates ({}):",
        report.model,
        report.updates,
        report.checkpoint.display()
    );
    say!(
        out,
        "In-distribution: {} rollouts of {} steps from {} replay transitions{}",
        report.id_rollouts,
        report.id_steps,
        report.id_transitions,
        if report.id_trained_on {
            " (those it trained on)"
        } else {
            ""
        }
    );
    out.push_str(&report.id.render());
    say!(
        out,
        "  at {} steps: {}",
        report.id_short_steps,
        overall_line(&report.id_short)
    );
    if let Some(reference) = &report.id_on_recorded_rates {
        recorded_rates_line(reference, out);
    }
    if let Some(nominal) = &report.id_nominal {
        nominal_line(nominal, out);
    }
    let paper = PAPER_ID
        .iter()
        .find(|(kind, _)| *kind == report.model)
        .map(|(_, v)| v)
        .expect("both models are in the paper");
    say!(
        out,
        "  the paper's {} (Gazebo): position {:.3}, velocity {:.3}, attitude {:.3}, rates {:.3}",
        report.model,
        paper[0],
        paper[1],
        paper[2],
        paper[3]
    );
    if report.model == ModelKind::Physics {
        let names = ["position", "velocity", "attitude", "rates"];
        let verdicts: Vec<String> = report
            .id
            .overall()
            .iter()
            .zip(PAPER_BEST_ID)
            .zip(names)
            .map(|((ours, paper), name)| {
                format!(
                    "{name} {ours:.3} vs {paper:.3} {}",
                    if *ours <= paper { "met" } else { "NOT met" }
                )
            })
            .collect();
        say!(out, "  against the paper's best: {}", verdicts.join(", "));
    }
    if let Some(held_out) = &report.held_out {
        say!(
            out,
            "Held-out flight {}: {} rollouts of {} steps",
            held_out.flight.display(),
            held_out.rollouts,
            report.id_steps
        );
        out.push_str(&held_out.id.render());
        say!(
            out,
            "  at {} steps: {}",
            report.id_short_steps,
            overall_line(&held_out.id_short)
        );
        if let Some(reference) = &held_out.on_recorded_rates {
            recorded_rates_line(reference, out);
        }
        if let Some(nominal) = &held_out.nominal {
            nominal_line(nominal, out);
        }
    }
    match (&report.ood, &report.ood_flight) {
        (Some(table), Some(flight)) => {
            let window = report
                .ood_window_s
                .map(|[from, to]| format!(", scored from {from:.2} s to {to:.2} s"))
                .unwrap_or_default();
            say!(
                out,
                "Out-of-distribution: {} steps of {flight}{window} (peak {:.1} m/s)",
                report.ood_steps,
                report.ood_peak_speed_m_s.unwrap_or(f64::NAN)
            );
            out.push_str(&table.render());
            if let Some(unseen) = &report.unseen {
                say!(
                    out,
                    "Unseen manoeuvre, {} steps of {}:",
                    report.ood_steps,
                    unseen.manoeuvre
                );
                out.push_str(&unseen.table.render());
            }
        }
        _ => say!(
            out,
            "Out-of-distribution: skipped (no test flight: record a hover-to-forward transition and pass --ood FILE)"
        ),
    }
    if let Some(c) = &report.calibration {
        say!(
            out,
            "Ensemble of {}: errors inside 2 sigma (spread-error correlation)",
            report.members
        );
        let tests = [
            ("in distribution", Some(&c.id)),
            ("in distribution, short", Some(&c.id_short)),
            ("held-out flight", c.held_out.as_ref()),
            ("out of distribution", c.ood.as_ref()),
            ("unseen manoeuvre", c.unseen.as_ref()),
        ];
        for (name, calibration) in tests {
            if let Some(c) = calibration {
                say!(
                    out,
                    "  {name:<24}{:>5.0} % (r = {:.2}), mean spread: position {:.3} m, velocity {:.3} m/s, attitude {:.3} rad, rates {:.3} rad/s",
                    100.0 * c.within_2_sigma,
                    c.spread_error_correlation,
                    c.mean_spread[0],
                    c.mean_spread[1],
                    c.mean_spread[2],
                    c.mean_spread[3]
                );
            }
        }
    }
    if !report.finite {
        say!(
            out,
            "  (some predictions were not finite numbers: the model diverged)"
        );
    }
    for plot in &report.plots {
        say!(out, "  plot: {}", plot.display());
    }
}

/// [`crate::eval::reference`]'s figures (its rates are the recorded ones).
fn recorded_rates_line(reference: &RmseTable, out: &mut String) {
    let [position, velocity, attitude, _] = reference.overall();
    say!(
        out,
        "  the nominal model on the recorded rates (what the grid leaves of a perfect rate \
         model): position {position:.3} m, velocity {velocity:.3} m/s, attitude {attitude:.3} rad"
    );
}

/// [`crate::eval::reference::nominal_alone`]'s figures.
fn nominal_line(nominal: &RmseTable, out: &mut String) {
    say!(
        out,
        "  the nominal model alone (the identified physics, no residual): {}",
        overall_line(nominal)
    );
}

/// A table's four overall figures on one line.
fn overall_line(table: &RmseTable) -> String {
    let [position, velocity, attitude, rates] = table.overall();
    format!(
        "position {position:.3} m, velocity {velocity:.3} m/s, attitude {attitude:.3} rad, rates {rates:.3} rad/s"
    )
}

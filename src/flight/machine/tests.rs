use super::*;
use crate::dynamics::EulerState;
use crate::model::{ModelConfig, ModelKind, Scaling, WorldModel};
use crate::telemetry::Action;
use nalgebra::Vector3;

/// Level and still at 5 m, the thrust command at hover.
fn hovering(time_s: f64) -> Sample {
    let mut state = [0.0; STATE];
    state[2] = -5.0;
    Sample::held(
        time_s,
        EulerState::from_array(&state),
        Action {
            rates_rad_s: Vector3::zeros(),
            thrust: 0.5,
        },
    )
}

/// Ticks a flight at 50 Hz for 5 s of hover with an untrained five-member ensemble to
/// consult; the first hand-back's cause, if any.
fn fly_with_model(limit: f64) -> Option<Cause> {
    let mut settings = Config::default();
    settings.envelope.max_model_disagreement = limit;
    let mut flight = Flight::new(&settings, 1, [0.0; 6], &hovering(0.0), None, 0.0);
    let buffer = crate::model::synthetic::synthetic_buffer(200);
    let model = WorldModel::new(
        &ModelConfig::new(ModelKind::Physics),
        &Scaling::from_normaliser(buffer.normaliser()),
        &crate::model::device(),
    );
    flight.set_model(Arc::new(model.query().unwrap()));
    (1..250).find_map(|k| {
        let now = 0.02 * f64::from(k);
        match flight.step(now, &hovering(now), true) {
            Decision::HandBack(interrupt) => Some(interrupt.cause),
            _ => None,
        }
    })
}

#[test]
fn the_supervisor_hands_back_when_the_model_is_unsure_of_the_command_if_asked_to() {
    // The members of an untrained ensemble differ by about a hundredth of the bound.
    assert!(matches!(
        fly_with_model(1e-4),
        Some(Cause::ModelUncertain { disagreement }) if disagreement > 1e-4
    ));
    assert_eq!(fly_with_model(0.0), None);
    assert_eq!(fly_with_model(0.5), None);
}

mod policy {
    use super::*;
    use crate::policy::nets::ActorSnapshot;
    use crate::policy::task::ActionScale;

    /// Ticks a flight whose policy always says `raw` for 2 s at 50 Hz: what it streamed,
    /// and the first hand-back.
    fn fly_policy(raw: [f64; ACTION]) -> (Vec<Approved>, Option<Interrupt>) {
        let settings = Config::default();
        let mut flight = Flight::new(&settings, 1, [0.0; 6], &hovering(0.0), None, 0.0);
        let scale = ActionScale::ROUND;
        let actor = Arc::new(ActorSnapshot::constant(raw, scale));
        flight.follow(settings.policy.targets(), Pilot::Policy(actor), 0.0);
        let mut streamed = Vec::new();
        for k in 1..100 {
            let now = 0.02 * f64::from(k);
            match flight.step(now, &hovering(now), true) {
                Decision::Stream(approved) => streamed.push(approved),
                Decision::HandBack(interrupt) => return (streamed, Some(interrupt)),
                Decision::Engage(_) | Decision::Idle => {}
            }
        }
        (streamed, None)
    }

    fn refusal(interrupt: Option<Interrupt>) -> String {
        match interrupt.map(|i| i.cause) {
            Some(Cause::Command { refusal }) => refusal,
            other => panic!("expected a refused command, got {other:?}"),
        }
    }

    #[test]
    fn a_policy_whose_output_is_not_finite_is_handed_back_and_never_sent() {
        let (streamed, interrupt) = fly_policy([f64::NAN, 0.0, 0.0, 0.0]);
        assert!(streamed.is_empty(), "sent {streamed:?}");
        // The controller's own check, not the supervisor's envelope behind it (which would
        // refuse the NaN too, as "command is not finite").
        let why = refusal(interrupt);
        assert!(why.contains("the policy's output is not finite"), "{why}");
    }

    #[test]
    fn a_policy_that_presses_its_bounds_is_handed_back_within_half_a_second() {
        let (streamed, interrupt) = fly_policy([6.0, 0.0, 0.0, 0.0]);
        let why = refusal(interrupt);
        assert!(why.contains("pressed its output bounds"), "{why}");
        // Flown while it might be a moment's demand, never past the bound's half second.
        assert!(
            (20..=26).contains(&streamed.len()),
            "{} ticks",
            streamed.len()
        );
        assert!(
            streamed
                .iter()
                .all(|a| a.command().is_some_and(|c| c.rates_rad_s.x <= 3.0))
        );
    }

    #[test]
    fn a_policy_inside_its_bounds_keeps_the_vehicle() {
        let (streamed, interrupt) = fly_policy([0.0, 0.0, 0.0, 0.0]);
        assert_eq!(interrupt, None);
        let command = streamed.last().and_then(Approved::command).unwrap();
        assert!((command.thrust - 0.5).abs() < 1e-12);
    }
}

mod coverage {
    use super::*;
    use crate::controller::schedule::Phase;

    /// The first trim a flight chirps on when the replay already holds `flown_s`.
    fn first_trim(flown_s: [f64; 6]) -> f64 {
        let mut state = [0.0; STATE];
        state[2] = -5.0;
        let still = |time_s| {
            Sample::held(
                time_s,
                crate::dynamics::EulerState::from_array(&state),
                crate::telemetry::Action {
                    rates_rad_s: nalgebra::Vector3::zeros(),
                    thrust: 0.5,
                },
            )
        };
        let mut flight = Flight::new(&Config::default(), 3, flown_s, &still(0.0), None, 0.0);
        (1..200)
            .find_map(|k| {
                let now = 0.02 * f64::from(k);
                flight.step(now, &still(now), true);
                match flight.phase() {
                    Some(Phase::Chirp { trim_ned_m_s, .. }) => Some(trim_ned_m_s.norm()),
                    _ => None,
                }
            })
            .expect("a chirp within 4 s")
    }

    #[test]
    fn the_first_trim_goes_to_the_speed_the_replay_holds_least_of() {
        let mut flown_s = [3600.0; 6];
        flown_s[2] = 0.0;
        let speed = first_trim(flown_s);
        assert!((2.0..3.0).contains(&speed), "{speed} m/s");
        flown_s = [3600.0; 6];
        flown_s[3] = 0.0;
        let speed = first_trim(flown_s);
        assert!((3.0..4.0).contains(&speed), "{speed} m/s");
    }
}

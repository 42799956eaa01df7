//! The envelope and the supervisor.

mod envelope {
    use crate::safety::*;

    #[test]
    fn refuses_nan_fast_and_out_of_range_commands() {
        let envelope = Envelope::default();
        let ok = RateCommand {
            rates_rad_s: Vector3::new(0.5, -0.2, 0.0),
            thrust: 0.5,
        };
        assert!(envelope.approve(ok).is_ok());
        assert!(matches!(
            envelope.approve(RateCommand {
                thrust: f64::NAN,
                ..ok
            }),
            Err(Refusal::NonFinite { .. })
        ));
        assert!(matches!(
            envelope.approve(RateCommand {
                rates_rad_s: Vector3::new(4.0, 0.0, 0.0),
                ..ok
            }),
            Err(Refusal::Rate { .. })
        ));
        assert!(matches!(
            envelope.approve(RateCommand { thrust: 0.0, ..ok }),
            Err(Refusal::Thrust { .. })
        ));
    }

    #[test]
    fn approved_commands_become_body_rate_setpoints() {
        let approved = Envelope::default()
            .approve(RateCommand {
                rates_rad_s: Vector3::new(0.3, 0.0, 0.0),
                thrust: 0.45,
            })
            .unwrap();
        let MavMessage::SET_ATTITUDE_TARGET(sp) = approved.to_message(1, 1, 0) else {
            panic!()
        };
        assert_eq!(sp.type_mask.bits(), 128);
        assert_eq!((sp.body_roll_rate, sp.thrust), (0.3, 0.45));
    }
}

mod supervisor {
    use crate::dynamics::EulerState;
    use crate::safety::RateCommand;
    use crate::safety::supervisor::*;
    use crate::telemetry::Action;
    use crate::telemetry::Sample;
    use nalgebra::Vector3;

    fn sample(time_s: f64, roll: f64) -> Sample {
        Sample::held(
            time_s,
            EulerState {
                position_ned_m: Vector3::new(0.0, 0.0, -5.0),
                velocity_body_m_s: Vector3::zeros(),
                euler_rad: Vector3::new(roll, 0.0, 0.0),
                rates_body_rad_s: Vector3::zeros(),
            },
            Action {
                rates_rad_s: Vector3::zeros(),
                thrust: 0.5,
            },
        )
    }

    fn hover() -> RateCommand {
        RateCommand {
            rates_rad_s: Vector3::zeros(),
            thrust: 0.5,
        }
    }

    fn supervisor() -> Supervisor {
        Supervisor::new(Limits::default(), Vector3::new(0.0, 0.0, -5.0))
    }

    #[test]
    fn a_model_that_disagrees_past_its_limit_hands_back_and_only_when_the_limit_is_on() {
        let calm = sample(0.0, 0.1);
        // Off (the default): any disagreement flies.
        let mut off = supervisor();
        off.consider_model(Some(0.9));
        assert!(matches!(
            off.check(0.0, Some(&calm), true, hover()),
            Verdict::Fly(_)
        ));
        let cautious = || {
            Supervisor::new(
                Limits {
                    max_model_disagreement: 0.2,
                    ..Limits::default()
                },
                Vector3::new(0.0, 0.0, -5.0),
            )
        };
        let mut on = cautious();
        on.consider_model(Some(0.15));
        assert!(matches!(
            on.check(0.0, Some(&calm), true, hover()),
            Verdict::Fly(_)
        ));
        // Nothing asked this tick: nothing held over from the last.
        assert!(matches!(
            on.check(0.05, Some(&calm), true, hover()),
            Verdict::Fly(_)
        ));
        on.consider_model(Some(f64::NAN));
        assert!(matches!(
            on.check(0.1, Some(&calm), true, hover()),
            Verdict::HandBack(Cause::ModelUncertain { .. })
        ));
        let mut past = cautious();
        past.consider_model(Some(0.25));
        let Verdict::HandBack(cause) = past.check(0.0, Some(&calm), true, hover()) else {
            panic!("0.25 is past the 0.2 limit");
        };
        assert_eq!(cause, Cause::ModelUncertain { disagreement: 0.25 });
        assert_eq!(
            serde_json::to_value(&cause).unwrap(),
            serde_json::json!({"cause": "model_uncertain", "disagreement": 0.25})
        );
    }

    #[test]
    fn falls_back_when_roll_exceeds_the_limit_and_counts_it_once() {
        let mut s = supervisor();
        assert!(matches!(
            s.check(0.0, Some(&sample(0.0, 0.1)), true, hover()),
            Verdict::Fly(_)
        ));
        assert!(matches!(
            s.check(0.05, Some(&sample(0.05, 0.8)), true, hover()),
            Verdict::HandBack(Cause::Tilt { .. })
        ));
        assert_eq!(
            s.check(0.1, Some(&sample(0.1, 0.9)), true, hover()),
            Verdict::Wait
        );
        assert_eq!(s.interrupts().len(), 1);
    }

    #[test]
    fn re_engages_only_after_being_calm_inside_the_tighter_envelope() {
        let mut s = supervisor();
        s.check(0.0, Some(&sample(0.0, 0.8)), true, hover());
        // 30 deg: inside the 35 deg limit but outside the 0.6 x 35 = 21 deg re-engage band.
        for i in 0..100 {
            let t = 0.05 * f64::from(i);
            assert_eq!(
                s.check(t, Some(&sample(t, 30f64.to_radians())), true, hover()),
                Verdict::Wait,
                "no chatter at {t}"
            );
        }
        let mut t = 5.0;
        while !matches!(
            s.check(t, Some(&sample(t, 0.05)), true, hover()),
            Verdict::Fly(_)
        ) {
            t += 0.05;
            assert!(t < 10.0, "never re-engaged");
        }
        assert!(
            (t - 5.0 - Limits::default().recover_after_s).abs() < 0.06,
            "re-engaged after {} s calm",
            t - 5.0
        );
    }

    #[test]
    fn stale_telemetry_a_lost_link_and_nan_commands_all_hand_back() {
        let mut s = supervisor();
        assert!(matches!(
            s.check(1.0, Some(&sample(0.5, 0.0)), true, hover()),
            Verdict::HandBack(Cause::StaleTelemetry { .. })
        ));
        let mut s = supervisor();
        assert!(matches!(
            s.check(0.0, Some(&sample(0.0, 0.0)), false, hover()),
            Verdict::HandBack(Cause::LinkLost)
        ));
        let mut s = supervisor();
        let nan = RateCommand {
            thrust: f64::NAN,
            ..hover()
        };
        assert!(matches!(
            s.check(0.0, Some(&sample(0.0, 0.0)), true, nan),
            Verdict::HandBack(Cause::Command { .. })
        ));
        let mut s = supervisor();
        assert!(matches!(
            s.check(0.0, None, true, hover()),
            Verdict::HandBack(Cause::StaleTelemetry { .. })
        ));
    }

    #[test]
    fn leaving_the_geofence_or_flying_too_fast_hands_back() {
        let mut s = supervisor();
        let mut far = sample(0.0, 0.0);
        far.state.position_ned_m.x = 30.0;
        assert!(matches!(
            s.check(0.0, Some(&far), true, hover()),
            Verdict::HandBack(Cause::Distance { .. })
        ));
        let mut s = supervisor();
        let mut low = sample(0.0, 0.0);
        low.state.position_ned_m.z = -0.5;
        assert!(matches!(
            s.check(0.0, Some(&low), true, hover()),
            Verdict::HandBack(Cause::Height { .. })
        ));
        let mut s = supervisor();
        let mut fast = sample(0.0, 0.0);
        fast.state.velocity_body_m_s.x = 8.0;
        assert!(matches!(
            s.check(0.0, Some(&fast), true, hover()),
            Verdict::HandBack(Cause::Speed { .. })
        ));
    }
}

//! The daemon's link, autopilot and telemetry layers against the built-in SITL, both
//! flavours, in process (lockstep) and over real UDP sockets.

mod common;

use std::time::Duration;

use falcon_companion::autopilot::session::{Session, SessionError};
use falcon_companion::autopilot::{Flavour, Mode};
use falcon_companion::dynamics::EulerState;
use falcon_companion::link::transport::Transport;
use falcon_companion::link::{Address, Link, LinkConfig};
use falcon_companion::protocol::dialect::MavParamType;
use falcon_companion::safety::{Limits, RateCommand, Supervisor, Verdict};
use falcon_companion::sim::SimConfig;
use falcon_companion::sim::endpoint::server::{Pacing, ServeOptions, Truth, serve};
use falcon_companion::sim::endpoint::{Faults, Sitl, SitlConfig};
use falcon_companion::telemetry::{Action, Sample};
use nalgebra::Vector3;

const IDENTIFY: Duration = Duration::from_secs(10);

/// A rate setpoint as the supervisor approves it for a vehicle hovering level at 5 m.
fn hover(thrust: f64, roll_rate: f64) -> falcon_companion::safety::Approved {
    let hovering = Sample::held(
        0.0,
        EulerState {
            position_ned_m: Vector3::new(0.0, 0.0, -5.0),
            velocity_body_m_s: Vector3::zeros(),
            euler_rad: Vector3::zeros(),
            rates_body_rad_s: Vector3::zeros(),
        },
        Action {
            rates_rad_s: Vector3::zeros(),
            thrust: 0.5,
        },
    );
    let mut supervisor = Supervisor::new(Limits::default(), hovering.state.position_ned_m);
    let command = RateCommand {
        rates_rad_s: Vector3::new(roll_rate, 0.0, 0.0),
        thrust,
    };
    match supervisor.check(0.0, Some(&hovering), true, command) {
        Verdict::Fly(approved) => approved,
        other => panic!("{command:?} not approved: {other:?}"),
    }
}

/// identify -> intervals -> arm -> take off -> offboard with a body-rate stream -> back.
/// `latency_s` is how old telemetry is when it arrives.
async fn fly(session: &mut Session, flavour: Flavour) {
    fly_with_latency(session, flavour, 0.0).await;
}

async fn fly_with_latency(session: &mut Session, flavour: Flavour, latency_s: f64) {
    let status = session.identify(IDENTIFY).await.unwrap();
    assert_eq!(status.flavour, flavour);
    session.configure_streams().await.unwrap();
    if flavour == Flavour::Ardupilot {
        // Without bit 3 the daemon must refuse to fly rates: thrust would be a climb rate.
        session.stream(hover(0.5, 0.0));
        assert!(matches!(
            session.enter_offboard().await,
            Err(SessionError::GuidedThrustIsClimbRate(0))
        ));
        session.stop_stream();
        session
            .set_param("GUID_OPTIONS", 8.0, MavParamType::MAV_PARAM_TYPE_INT32)
            .await
            .unwrap();
    }
    session.takeoff(5.0).await.unwrap();
    assert!(session.status().unwrap().armed);
    let height = -session.latest().unwrap().state.position_ned_m.z;
    assert!((height - 5.0).abs() < 0.4, "at {height} m");

    session.stream(hover(0.5, 0.0));
    if let Err(error) = session.enter_offboard().await {
        panic!("{error}; autopilot said {:?}", session.statustexts());
    }
    assert_eq!(
        session.status().unwrap().mode,
        Some(flavour.offboard_mode())
    );
    session.stream(hover(0.5, 0.3));
    session.run_for(0.6 + 2.0 * latency_s).await.unwrap();
    let roll = session.latest().unwrap().state.euler_rad.x;
    assert!(roll > 0.08, "roll {roll} after 0.6 s at 0.3 rad/s");
    let applied = session.latest().unwrap().action;
    assert!(
        (applied.rates_rad_s.x - 0.3).abs() < 1e-3,
        "ATTITUDE_TARGET reports the applied rate: {applied:?}"
    );
    session.stream(hover(0.5, -0.3));
    session.run_for(0.6 + 2.0 * latency_s).await.unwrap();
    session.stream(hover(0.5, 0.0));
    session.hand_back().await.unwrap();
    assert_eq!(session.status().unwrap().mode, Some(Mode::Hold));
    assert!(
        !session.streaming(),
        "the stream stops once the fallback is confirmed"
    );
    session.run_for(2.0).await.unwrap();
    assert_eq!(
        session.status().unwrap().mode,
        Some(Mode::Hold),
        "no failsafe: the autopilot holds on its own"
    );
}

async fn in_process(flavour: Flavour) -> Session {
    let config = LinkConfig::new(Address::Sim);
    let sitl = SitlConfig {
        personality: flavour,
        ..Default::default()
    };
    Session::new(common::in_process_link(config, sitl))
}

#[tokio::test]
async fn px4_flow_in_process() {
    let mut session = in_process(Flavour::Px4).await;
    fly(&mut session, Flavour::Px4).await;
    assert!(session.link().stats().frames_in > 1000);
}

#[tokio::test]
async fn ardupilot_flow_in_process() {
    let mut session = in_process(Flavour::Ardupilot).await;
    fly(&mut session, Flavour::Ardupilot).await;
}

/// A SITL served on a real UDP socket at `speed`, publishing its truth.
async fn udp_sitl(
    flavour: Flavour,
    faults: Faults,
    speed: f64,
) -> (Session, tokio::sync::watch::Receiver<Truth>) {
    let transport = Transport::open(&"udpin:127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let port = transport.local_addr().unwrap().port();
    let (truth_tx, truth_rx) = tokio::sync::watch::channel(Truth::default());
    let sitl = Sitl::new(SitlConfig {
        personality: flavour,
        faults,
        sim: SimConfig {
            seed: 3,
            ..Default::default()
        },
        ..Default::default()
    })
    .unwrap();
    let options = ServeOptions {
        signing_key: None,
        pacing: Pacing::RealTime { speed },
        record: None,
        duration_s: None,
        seed: 3,
        truth: Some(truth_tx),
    };
    tokio::spawn(serve(sitl, transport, options, std::future::pending()));
    let link = Link::open(LinkConfig::new(
        format!("udpout:127.0.0.1:{port}").parse().unwrap(),
    ))
    .await
    .unwrap();
    (Session::new(link), truth_rx)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_flow_over_udp_with_state_matching_the_truth() {
    let (mut session, truth) = udp_sitl(Flavour::Px4, Faults::default(), 5.0).await;
    fly(&mut session, Flavour::Px4).await;
    // Hovering in Hold: what the daemon believes is what is, within sensor noise.
    let believed = *session.latest().unwrap();
    let real = *truth.borrow();
    let position_error = (believed.state.position_ned_m - real.state.position_ned_m).norm();
    assert!(
        position_error < 0.15,
        "position off by {position_error} m (t {} vs {})",
        believed.time_s,
        real.time_s
    );
    let (roll, pitch, _) = real.state.attitude_unit().euler_angles();
    assert!(
        (believed.state.euler_rad.x - roll).abs() < 0.03
            && (believed.state.euler_rad.y - pitch).abs() < 0.03
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_flow_over_udp() {
    let (mut session, _) = udp_sitl(Flavour::Ardupilot, Faults::default(), 5.0).await;
    fly(&mut session, Flavour::Ardupilot).await;
}

/// In lockstep, so the seeded losses and the latency fall the same way on every machine.
#[tokio::test]
async fn flies_through_twenty_percent_packet_loss_and_200_ms_latency() {
    let config = LinkConfig::new(Address::Sim);
    let faults = Faults {
        packet_loss: 0.2,
        latency_ms: 200.0,
        ..Default::default()
    };
    let sitl = SitlConfig {
        faults,
        ..Default::default()
    };
    let mut session = Session::new(common::in_process_link(config, sitl));
    fly_with_latency(&mut session, Flavour::Px4, 0.2).await;
    assert!(
        session.resampler().gaps() < 100,
        "{} gaps",
        session.resampler().gaps()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_mode_is_reported_and_the_stream_keeps_the_vehicle_safe() {
    let faults = Faults {
        refuse_mode_changes: true,
        ..Default::default()
    };
    let (mut session, _) = udp_sitl(Flavour::Px4, faults, 5.0).await;
    session.identify(IDENTIFY).await.unwrap();
    session.takeoff(3.0).await.unwrap();
    session.stream(hover(0.5, 0.0));
    let before = session.status().unwrap().mode;
    let error = session.enter_offboard().await.unwrap_err();
    assert!(error.to_string().contains("DENIED"), "{error}");
    assert!(
        session.statustexts().iter().any(|t| t.contains("denied")),
        "{:?}",
        session.statustexts()
    );
    let after = session.status().unwrap().mode;
    assert_eq!(after, before, "the refused switch left the mode as it was");
    assert_ne!(after, Some(Mode::Offboard));
}

/// Lockstep holds the daemon's frames until it has handled each batch, so even a lossy,
/// laggy in-process session is the same run every time.
#[tokio::test]
async fn a_lossy_lockstep_session_is_the_same_every_run() {
    let mut runs = Vec::new();
    for _ in 0..2 {
        let config = LinkConfig::new(Address::Sim);
        let sitl = SitlConfig {
            faults: Faults {
                packet_loss: 0.2,
                latency_ms: 200.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut session = Session::new(common::in_process_link(config, sitl));
        session.keep_samples(true);
        session.identify(IDENTIFY).await.unwrap();
        session.configure_streams().await.unwrap();
        session.run_for(3.0).await.unwrap();
        runs.push((session.take_samples(), session.link().stats()));
    }
    assert!(runs[0].0.len() > 40);
    assert_eq!(runs[0], runs[1]);
}

/// ArduCopter streams no ATTITUDE_TARGET by default: after a reboot the daemon must ask
/// again, and it must not keep streaming setpoints at a vehicle that restarted.
#[tokio::test]
async fn an_autopilot_reboot_mid_flight_is_reported_and_the_streams_are_asked_for_again() {
    let config = LinkConfig::new(Address::Sim);
    let sitl = SitlConfig {
        personality: Flavour::Ardupilot,
        faults: Faults {
            reboot_at_s: Some(16.0),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut session = Session::new(common::in_process_link(config, sitl));
    session.identify(IDENTIFY).await.unwrap();
    session.configure_streams().await.unwrap();
    session
        .set_param("GUID_OPTIONS", 8.0, MavParamType::MAV_PARAM_TYPE_INT32)
        .await
        .unwrap();
    session.takeoff(5.0).await.unwrap();
    session.stream(hover(0.5, 0.0));
    session.enter_offboard().await.unwrap();
    while session.reboots() == 0 {
        session.run_for(0.5).await.unwrap();
        assert!(session.vehicle_time_s() < 30.0, "no reboot seen");
    }
    assert!(!session.streaming(), "no setpoints at a rebooted autopilot");
    session.keep_samples(true);
    session.run_for(3.0).await.unwrap();
    let samples = session.take_samples();
    assert!(
        samples.len() > 40,
        "the grid resumed with the applied action: {} samples",
        samples.len()
    );
    assert!(!session.status().unwrap().armed);
}

/// Pumps until `done` holds, for at most `seconds` of wall time.
async fn pump_until(session: &mut Session, seconds: u64, done: impl Fn(&Session) -> bool) -> bool {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(seconds);
    while tokio::time::Instant::now() < deadline {
        session.pump().await.unwrap();
        if done(session) {
            return true;
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_tcp_link_is_reported_and_reconnected_with_backoff() {
    let common::Served { port, stop, task } = common::serve_sitl("tcpin:127.0.0.1:0", 5.0).await;
    let link = Link::open(LinkConfig::new(
        format!("tcpout:127.0.0.1:{port}").parse().unwrap(),
    ))
    .await
    .unwrap();
    let mut session = Session::new(link);
    session.identify(IDENTIFY).await.unwrap();
    stop.send(()).unwrap();
    task.await.unwrap();
    assert!(
        pump_until(&mut session, 5, |s| s.link().down()).await,
        "the drop was noticed"
    );
    // The autopilot comes back on the same port.
    let _again = common::serve_sitl(&format!("tcpin:127.0.0.1:{port}"), 5.0).await;
    assert!(
        pump_until(&mut session, 15, |s| s.link().stats().reconnects == 1
            && s.link_alive()
            && !s.link().down())
        .await,
        "reconnected"
    );
}

/// A USB serial adapter pulled out: the daemon's loop keeps turning (so its safety checks
/// do), the link reports itself down, and the autopilot's heartbeat is seen as lost.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_serial_device_that_disappears_is_reported_without_hanging_the_daemon() {
    use falcon_companion::link::{Decoder, encode};
    use serialport::SerialPort;
    use std::io::{Read, Write};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    master.set_timeout(Duration::from_millis(5)).unwrap();
    let unplugged = Arc::new(AtomicBool::new(false));
    let unplug = unplugged.clone();
    // The vehicle's end of the cable: a SITL stepping at about real time.
    let vehicle = std::thread::spawn(move || {
        let mut sitl = Sitl::new(SitlConfig::default()).unwrap();
        let mut decoder = Decoder::default();
        let mut buffer = [0u8; 1024];
        let mut sequence = 0u8;
        while !unplug.load(Ordering::Relaxed) {
            if let Ok(n) = master.read(&mut buffer) {
                decoder.push(&buffer[..n]);
                while let Some(frame) = decoder.next_frame() {
                    sitl.handle(&frame);
                }
            }
            sitl.advance(0.01).unwrap();
            for message in sitl.take_outbox() {
                let header = falcon_companion::sim::endpoint::header(1, sequence);
                sequence = sequence.wrapping_add(1);
                if master
                    .write_all(&encode(mavlink::MavlinkVersion::V2, header, &message))
                    .is_err()
                {
                    break;
                }
            }
        }
        drop(master);
    });
    let link = Link::open(LinkConfig::new(
        format!("serial:{path}:57600").parse().unwrap(),
    ))
    .await
    .unwrap();
    let mut session = Session::new(link);
    session.identify(IDENTIFY).await.unwrap();
    unplugged.store(true, Ordering::Relaxed);
    vehicle.join().unwrap();
    drop(slave);
    assert!(
        pump_until(&mut session, 10, |s| s.link().down()).await,
        "the unplug was noticed"
    );
    assert!(
        pump_until(&mut session, 10, |s| !s.link_alive()).await,
        "the heartbeat is reported lost"
    );
    assert!(session.link().down(), "the device is still gone");
}

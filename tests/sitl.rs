//! The SITL served for real: in process in lockstep, and over UDP and TCP sockets.

mod common;

use std::time::Duration;

use falcon_companion::link::transport::Transport;
use falcon_companion::link::{Decoder, encode};
use falcon_companion::protocol::dialect::*;
use falcon_companion::sim::SimConfig;
use falcon_companion::sim::endpoint::server::in_process;
use falcon_companion::sim::endpoint::{Home, Sitl, SitlConfig};
use mavlink::{MavHeader, MavlinkVersion};
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(10);
const US: MavHeader = MavHeader {
    system_id: 255,
    component_id: 191,
    sequence: 0,
};

fn command_long(command: MavCmd, p1: f32, p7: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param7: p7,
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn send(transport: &Transport, version: MavlinkVersion, message: &MavMessage) {
    assert!(transport.try_send(encode(version, US, message)));
}

/// Flies arm -> takeoff -> OFFBOARD -> 2.4 s of roll-rate sine in lockstep and returns every roll the
/// vehicle reported.
async fn lockstep_flight(seed: u64) -> Vec<f32> {
    let config = SitlConfig {
        sim: SimConfig {
            seed,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut vehicle = in_process(Sitl::new(config).unwrap(), None, seed);
    let handled = vehicle.handled.take().expect("in process means lockstep");
    let mut decoder = Decoder::default();
    let mut rolls = Vec::new();
    let (mut armed_sent, mut takeoff_sent, mut offboard_sent) = (false, false, false);
    let mut altitude = 0.0;
    loop {
        let chunk = timeout(WAIT, vehicle.transport.recv())
            .await
            .expect("the vehicle keeps talking")
            .expect("open");
        decoder.push(&chunk.bytes);
        let mut now_ms = None;
        while let Some(frame) = decoder.next_frame() {
            match frame.message {
                MavMessage::ATTITUDE(a) => {
                    now_ms = Some(a.time_boot_ms);
                    rolls.push(a.roll);
                }
                MavMessage::LOCAL_POSITION_NED(p) => altitude = -p.z,
                _ => {}
            }
        }
        if let Some(t) = now_ms.map(|ms| f64::from(ms) / 1000.0) {
            if t > 2.5 && !armed_sent {
                send(
                    &vehicle.transport,
                    MavlinkVersion::V2,
                    &command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
                );
                armed_sent = true;
            } else if t > 2.6 && !takeoff_sent {
                send(
                    &vehicle.transport,
                    MavlinkVersion::V2,
                    // PX4 reads param7 above mean sea level.
                    &command_long(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        0.0,
                        Home::default().altitude_m as f32 + 5.0,
                    ),
                );
                takeoff_sent = true;
            } else if t > 9.0 {
                if t > 10.5 && !offboard_sent {
                    send(
                        &vehicle.transport,
                        MavlinkVersion::V2,
                        &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                            param1: 1.0,
                            param2: 6.0,
                            command: MavCmd::MAV_CMD_DO_SET_MODE,
                            target_system: 1,
                            target_component: 1,
                            ..Default::default()
                        }),
                    );
                    offboard_sent = true;
                }
                let rate = if t > 10.6 {
                    (6.0 * (t - 10.6)).sin() as f32 * 0.3
                } else {
                    0.0
                };
                let sp = SET_ATTITUDE_TARGET_DATA {
                    body_roll_rate: rate,
                    thrust: 0.5,
                    target_system: 1,
                    target_component: 1,
                    type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                    q: [1.0, 0.0, 0.0, 0.0],
                    ..Default::default()
                };
                send(
                    &vehicle.transport,
                    MavlinkVersion::V2,
                    &MavMessage::SET_ATTITUDE_TARGET(sp),
                );
            }
            if t > 13.0 {
                assert!(altitude > 4.0, "took off: {altitude} m");
                break;
            }
        }
        handled.send(()).await.expect("the vehicle is waiting");
    }
    drop(handled);
    let summary = timeout(WAIT, vehicle.task).await.unwrap().unwrap().unwrap();
    assert!(summary.frames_in >= 2);
    rolls
}

#[tokio::test]
async fn in_process_lockstep_flight_is_deterministic_for_a_seed() {
    let first = lockstep_flight(4).await;
    assert!(first.len() > 500, "{} ATTITUDE messages", first.len());
    assert!(
        first.iter().any(|r| r.abs() > 0.05),
        "the chirp moved the vehicle"
    );
    assert_eq!(first, lockstep_flight(4).await);
    assert_ne!(first, lockstep_flight(5).await);
}

/// The MAVLink versions of the next two heartbeats `transport` hears.
async fn versions_of_heartbeats(transport: &mut Transport) -> Vec<MavlinkVersion> {
    let mut decoder = Decoder::default();
    let mut versions = Vec::new();
    while versions.len() < 2 {
        let chunk = transport.recv().await.unwrap();
        decoder.push(&chunk.bytes);
        while let Some(frame) = decoder.next_frame() {
            if matches!(frame.message, MavMessage::HEARTBEAT(_)) {
                versions.push(frame.version);
            }
        }
    }
    versions
}

#[tokio::test]
async fn udp_sitl_answers_each_peer_in_its_own_mavlink_version_and_survives_garbage() {
    let common::Served { port, stop, task } = common::serve_sitl("udpin:127.0.0.1:0", 20.0).await;
    let mut client = Transport::open(&format!("udpout:127.0.0.1:{port}").parse().unwrap())
        .await
        .unwrap();
    assert!(client.try_send(b"\xfd\x09\x00\x00\x00\xff\xbe\x99\x99\x99garbage-garbage".to_vec()));
    send(
        &client,
        MavlinkVersion::V1,
        &command_long(MavCmd::MAV_CMD_DO_SET_SERVO, 1.0, 0.0),
    );
    let mut decoder = Decoder::default();
    let ack = timeout(WAIT, async {
        loop {
            let chunk = client.recv().await.unwrap();
            decoder.push(&chunk.bytes);
            while let Some(frame) = decoder.next_frame() {
                if let MavMessage::COMMAND_ACK(ack) = frame.message {
                    return (frame.version, ack);
                }
            }
        }
    })
    .await
    .expect("an ACK");
    assert_eq!(ack.0, MavlinkVersion::V1);
    assert_eq!(ack.1.result, MavResult::MAV_RESULT_UNSUPPORTED);

    // A MAVLink 2 peer beside it is answered in MAVLink 2, and the MAVLink 1 peer stays on
    // MAVLink 1: one peer's version is not every peer's.
    let mut modern = Transport::open(&format!("udpout:127.0.0.1:{port}").parse().unwrap())
        .await
        .unwrap();
    send(
        &modern,
        MavlinkVersion::V2,
        &command_long(MavCmd::MAV_CMD_DO_SET_SERVO, 1.0, 0.0),
    );
    let modern_heard = timeout(WAIT, versions_of_heartbeats(&mut modern))
        .await
        .expect("heartbeats for the MAVLink 2 peer");
    assert_eq!(modern_heard, [MavlinkVersion::V2; 2]);
    let old_heard = timeout(WAIT, versions_of_heartbeats(&mut client))
        .await
        .expect("heartbeats for the MAVLink 1 peer");
    assert_eq!(old_heard, [MavlinkVersion::V1; 2]);
    stop.send(()).unwrap();
    let summary = timeout(WAIT, task).await.unwrap().unwrap();
    assert!(
        summary.decode.unknown_message + summary.decode.garbage_bytes > 0,
        "{summary:?}"
    );
    assert_eq!(summary.frames_in, 2);
}

#[tokio::test]
async fn tcp_sitl_streams_heartbeats_to_its_client() {
    let common::Served { port, stop, task } = common::serve_sitl("tcpin:127.0.0.1:0", 20.0).await;
    let mut client = Transport::open(&format!("tcpout:127.0.0.1:{port}").parse().unwrap())
        .await
        .unwrap();
    let mut decoder = Decoder::default();
    let heartbeat = timeout(WAIT, async {
        loop {
            decoder.push(&client.recv().await.unwrap().bytes);
            while let Some(frame) = decoder.next_frame() {
                if let MavMessage::HEARTBEAT(hb) = frame.message {
                    return hb;
                }
            }
        }
    })
    .await
    .expect("a heartbeat over TCP");
    assert_eq!(heartbeat.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    stop.send(()).unwrap();
    timeout(WAIT, task).await.unwrap().unwrap();
}

//! A signed link: the daemon and a signed SITL talk, and frames a third party injects
//! unsigned or with another key are rejected and counted by the vehicle.

mod common;

use std::io::BufRead;
use std::os::unix::fs::PermissionsExt;
use std::process::Command;
use std::time::{Duration, Instant};

use falcon_companion::link::{Signer, encode};
use falcon_companion::protocol::dialect::{
    AttitudeTargetTypemask, MavMessage, SET_ATTITUDE_TARGET_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};

fn injected_setpoint() -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        body_roll_rate: 3.0,
        thrust: 0.9,
        ..Default::default()
    })
}

#[test]
fn unsigned_or_wrong_key_setpoints_from_a_third_party_are_rejected_and_counted() {
    let dir = common::fresh_dir("signing", "key");
    let key = dir.join("signing.key");
    std::fs::write(&key, "5a".repeat(32)).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let config = dir.join("config.toml");
    std::fs::write(
        &config,
        format!("[link]\nsigning_key_file = \"{}\"\n", key.display()),
    )
    .unwrap();
    let mut sim =
        common::spawn_sim_process("4", &["--signing-key", key.to_str().unwrap(), "--json"]);

    // The daemon, with the key, gets a ready vehicle: signing works both ways.
    let check = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["--config", config.to_str().unwrap()])
        .args([
            "--connect",
            &format!("udpout:127.0.0.1:{}", sim.port),
            "check",
            "--json",
        ])
        .env("FALCON_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );

    // A third party on the same link: one unsigned setpoint, one signed with another key.
    let intruder = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    intruder
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let target = format!("127.0.0.1:{}", sim.port);
    let header = MavHeader {
        system_id: 200,
        component_id: 1,
        sequence: 0,
    };
    intruder
        .send_to(
            &encode(MavlinkVersion::V2, header, &injected_setpoint()),
            &target,
        )
        .unwrap();
    intruder
        .send_to(
            &Signer::new([7; 32], 0, false).encode(header, &injected_setpoint()),
            &target,
        )
        .unwrap();
    // The vehicle now sends to the intruder too: a few slices of telemetry mean it has
    // processed what the intruder sent.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut heard = 0;
    let mut buffer = [0u8; 2048];
    while heard < 20 {
        assert!(
            Instant::now() < deadline,
            "the vehicle never answered the intruder's peer"
        );
        if intruder.recv_from(&mut buffer).is_ok() {
            heard += 1;
        }
    }

    let stopped = Command::new("kill")
        .args(["-TERM", &sim.child.id().to_string()])
        .status()
        .unwrap();
    assert!(stopped.success());
    let mut summary = String::new();
    sim.stdout.read_line(&mut summary).unwrap();
    sim.child.wait().unwrap();
    let summary: serde_json::Value = serde_json::from_str(summary.trim()).unwrap();
    assert_eq!(
        summary["rejected_unsigned"], 2,
        "both injected frames rejected: {summary}"
    );
    // The check above read parameters back, so its signed requests were heard.
    assert!(
        summary["frames_in"].as_u64().unwrap() >= 5,
        "the signed frames got through: {summary}"
    );
}

/// A key set for an autopilot that does not sign: `check` hears the vehicle, believes none
/// of it, and says so (how many frames, from which system, why, and what to do) instead of
/// "no heartbeat ... check the address".
#[test]
fn a_vehicle_that_does_not_sign_is_named_with_what_signing_refused() {
    let dir = common::fresh_dir("signing", "unsigned-vehicle");
    let key = dir.join("signing.key");
    std::fs::write(&key, "5a".repeat(32)).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let mut sim = common::spawn_sim_process("4", &[]);
    let check = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args([
            "--connect",
            &format!("udpout:127.0.0.1:{}", sim.port),
            "check",
        ])
        .env("FALCON_LINK_SIGNING_KEY_FILE", key.to_str().unwrap())
        .env("FALCON_LOG", "warn")
        .output()
        .unwrap();
    sim.child.kill().unwrap();
    sim.child.wait().unwrap();
    assert_eq!(check.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&check.stderr);
    assert!(
        stderr.contains("signing (link.signing_key_file) refused every frame heard")
            && stderr.contains("from system 1 component 1")
            && stderr.contains(" 0 signed with another key")
            && !stderr.contains("check the address"),
        "{stderr}"
    );
}

//! What arrives from the autopilot and the ground station: heartbeats, command ACKs,
//! parameters, status texts, telemetry (into the intake), and ground-station requests to
//! this daemon, which wait for the flight to answer them.

use crate::protocol::dialect::{COMMAND_LONG_DATA, MavCmd, MavMessage};

use super::Session;
use crate::autopilot::VehicleStatus;
use crate::protocol::{ComponentId, SystemId};
use crate::telemetry::GridPoint;

impl Session {
    /// Whether `message` from (`system_id`, `component_id`) asks this daemon something: a
    /// ground station's parameter request to our component (or to every component), not
    /// our own frame heard back.
    fn addressed_to_us(
        &self,
        system_id: SystemId,
        component_id: ComponentId,
        message: &MavMessage,
    ) -> bool {
        use mavlink::Message;
        let (own_system, own_component) = self.link.own_ids();
        if (system_id, component_id) == (own_system, own_component) {
            return false;
        }
        let system = message.target_system_id().unwrap_or(0);
        let component = message.target_component_id().unwrap_or(0);
        (system == own_system.0 || system == 0) && (component == own_component.0 || component == 0)
    }

    /// Remembers an autopilot heard, warning when a second one speaks on the link.
    fn note_autopilot(&mut self, status: VehicleStatus) {
        let new = self.autopilots.insert(status.system_id, status).is_none();
        if new && self.autopilots.len() > 1 {
            let systems: Vec<u8> = self.autopilots.keys().map(|s| s.0).collect();
            tracing::warn!(
                ?systems,
                flying = self
                    .status
                    .map_or(self.configured_system, |s| s.system_id)
                    .0,
                "several autopilots on this link; the one flown is link.system_id's"
            );
        }
    }

    /// Takes `status`'s autopilot as the vehicle this session flies.
    pub(super) fn adopt(&mut self, status: VehicleStatus) {
        tracing::info!(flavour = %status.flavour, system_id = status.system_id.0, mode = status.mode_name, "autopilot found");
        self.link.set_system_id(status.system_id);
        self.status = Some(status);
        self.last_heartbeat = Some(self.now());
    }

    pub(super) fn handle(
        &mut self,
        system_id: SystemId,
        component_id: ComponentId,
        message: &MavMessage,
    ) {
        let from_target = self
            .status
            .is_none_or(|s| s.system_id == system_id && s.component_id == component_id);
        match message {
            MavMessage::HEARTBEAT(hb) => {
                let identified = VehicleStatus::from_heartbeat(system_id, component_id, hb);
                if let Ok(status) = &identified {
                    self.note_autopilot(*status);
                }
                match identified {
                    // Before identification, only the configured system is taken at once;
                    // `identify` falls back to another one heard if it never speaks.
                    Ok(status) if self.status.is_none() => {
                        if system_id == self.configured_system {
                            self.adopt(status);
                        }
                    }
                    Ok(status) if from_target => {
                        if self.status.is_some_and(|old| {
                            old.custom_mode != status.custom_mode || old.armed != status.armed
                        }) {
                            tracing::info!(
                                mode = status.mode_name,
                                armed = status.armed,
                                "vehicle state changed"
                            );
                        }
                        self.status = Some(status);
                        self.last_heartbeat = Some(self.now());
                    }
                    Ok(_) => {}
                    // Our own heartbeat heard back is not news.
                    Err(_) if (system_id, component_id) == self.link.own_ids() => {}
                    Err(error) => self.heard_other = Some(error),
                }
            }
            MavMessage::PARAM_REQUEST_LIST(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_SET(_)
                if self.addressed_to_us(system_id, component_id, message) =>
            {
                self.ground_requests
                    .push((system_id, component_id, message.clone()));
            }
            _ if !from_target => {}
            MavMessage::COMMAND_ACK(ack) => {
                if let Some(result) = self.tracker.on_ack(ack, self.now().into_std()) {
                    if let Err(error) = &result {
                        tracing::debug!(%error, "command refused");
                    }
                    self.command_result = Some(result);
                }
            }
            MavMessage::PARAM_VALUE(p) => {
                self.params.insert(
                    p.param_id
                        .to_str()
                        .unwrap_or("")
                        .trim_end_matches('\0')
                        .to_owned(),
                    p.param_value,
                );
            }
            MavMessage::RC_CHANNELS(rc) => {
                self.rc_sticks = Some([rc.chan1_raw, rc.chan2_raw, rc.chan3_raw, rc.chan4_raw]);
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t
                    .text
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_owned();
                tracing::info!(severity = ?t.severity, "autopilot: {text}");
                self.statustexts.push(text);
            }
            other => {
                let points = self.intake.message(other);
                if points
                    .iter()
                    .any(|p| matches!(p, GridPoint::ClockReset { .. }))
                {
                    self.on_reboot();
                }
            }
        }
    }

    /// The autopilot rebooted: its clock restarted and its stream settings are gone.
    fn on_reboot(&mut self) {
        self.last_setpoint_ms = None;
        tracing::warn!(
            reboots = self.reboots(),
            "autopilot rebooted; requesting the message intervals again"
        );
        if self.stream.take().is_some() {
            // The setpoints were for a vehicle state that no longer exists.
            tracing::warn!("setpoint stream stopped: the autopilot rebooted");
        }
        let intervals = self.intervals.clone();
        for (message_id, hz) in intervals {
            let (system, component) = self.target();
            let command = interval_command(system, component, message_id, hz);
            if let Err(error) = self.link.send(&MavMessage::COMMAND_LONG(command)) {
                tracing::error!(%error, "cannot re-request a message interval");
            }
        }
    }
}

pub(super) fn interval_command(
    target_system: SystemId,
    target_component: ComponentId,
    message_id: u32,
    hz: f64,
) -> COMMAND_LONG_DATA {
    let interval_us = if hz > 0.0 { (1e6 / hz) as f32 } else { -1.0 };
    COMMAND_LONG_DATA {
        param1: message_id as f32,
        param2: interval_us,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        target_system: target_system.0,
        target_component: target_component.0,
        ..Default::default()
    }
}

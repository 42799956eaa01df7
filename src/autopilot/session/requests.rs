//! Requests to the autopilot that wait for an answer: identification, commands with their
//! ACK, message intervals, parameters.

use std::time::Duration;

use crate::protocol::dialect::{
    COMMAND_LONG_DATA, MavCmd, MavMessage, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
};

use super::inbound::interval_command;
use super::{
    ATTITUDE_QUATERNION, ATTITUDE_TARGET, LOCAL_POSITION_NED, Refused, Session, SessionError,
    TELEMETRY_HZ,
};
use crate::autopilot::VehicleStatus;
use crate::autopilot::command::Outcome;

/// Rate at which the pilot's sticks are asked for \[Hz].
const RC_HZ: f64 = 10.0;
/// Rate at which the motor outputs are asked for \[Hz]: one per grid step.
const MOTORS_HZ: f64 = crate::telemetry::GRID_HZ;
/// Tries of a parameter read or write before giving up.
const PARAM_ATTEMPTS: usize = 5;
/// How long [`Session::identify`] waits for the configured system before it takes another
/// autopilot: two heartbeat periods.
const ADOPT_OTHER_AFTER: Duration = Duration::from_millis(2_100);

impl Session {
    /// Waits for the autopilot: the one with the configured system id (`link.system_id`), or,
    /// if none with that id has spoken after `ADOPT_OTHER_AFTER`, the lowest-numbered
    /// autopilot heard, with a warning that says how to choose.
    ///
    /// # Errors
    /// [`SessionError::NoAutopilot`] after `timeout`.
    pub async fn identify(&mut self, timeout: Duration) -> Result<VehicleStatus, SessionError> {
        let start = self.now();
        let deadline = start + timeout;
        while self.now() < deadline {
            self.pump().await?;
            if let Some(status) = self.status {
                return Ok(status);
            }
            if self.now() - start >= ADOPT_OTHER_AFTER
                && let Some(&other) = self.autopilots.values().next()
            {
                tracing::warn!(
                    configured = self.configured_system.0,
                    flying = other.system_id.0,
                    "no autopilot with the configured system id on this link; flying the one heard (set link.system_id to choose)"
                );
                self.adopt(other);
                return Ok(other);
            }
        }
        let refused = Refused::of(&self.link.stats());
        if let Some(refused) = refused {
            tracing::warn!(
                unsigned = refused.unsigned,
                bad_signature = refused.bad_signature,
                system = refused.from.0,
                "signing refused what the link heard"
            );
        }
        Err(SessionError::NoAutopilot {
            waited: timeout,
            heard: self.heard_other.clone(),
            refused,
        })
    }

    /// Sends a command and waits for its ACK, retrying on silence.
    ///
    /// # Errors
    /// [`SessionError::Command`] if it is refused or never acknowledged.
    pub async fn command(&mut self, command: MavCmd, params: [f32; 7]) -> Result<(), SessionError> {
        let (system, component) = self.target();
        let [param1, param2, param3, param4, param5, param6, param7] = params;
        let data = COMMAND_LONG_DATA {
            param1,
            param2,
            param3,
            param4,
            param5,
            param6,
            param7,
            command,
            target_system: system.0,
            target_component: component.0,
            confirmation: 0,
        };
        let first = self.tracker.start(data, self.now().into_std());
        self.command_result = None;
        self.link.send(&first)?;
        loop {
            self.pump().await?;
            if let Some(result) = self.command_result.take() {
                return result.map_err(Into::into);
            }
            match self.tracker.poll(self.now().into_std()) {
                Outcome::Waiting => {}
                Outcome::Resend(message) => self.link.send(&message)?,
                Outcome::Done(result) => return result.map_err(Into::into),
            }
        }
    }

    /// Asks for `message_id` at `hz` (remembered, and asked again after a reboot).
    ///
    /// # Errors
    /// As [`Session::command`].
    pub async fn set_message_interval(
        &mut self,
        message_id: u32,
        hz: f64,
    ) -> Result<(), SessionError> {
        let (system, component) = self.target();
        let c = interval_command(system, component, message_id, hz);
        self.command(
            c.command,
            [
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ],
        )
        .await?;
        self.intervals.retain(|(id, _)| *id != message_id);
        self.intervals.push((message_id, hz));
        Ok(())
    }

    /// Asks for what the model grid needs at [`TELEMETRY_HZ`]: attitude with rates,
    /// local position with velocity, and the applied rates and thrust. ArduCopter streams
    /// none of them fast enough by default.
    ///
    /// # Errors
    /// As [`Session::command`]; a refusal names the message.
    pub async fn configure_streams(&mut self) -> Result<(), SessionError> {
        for message_id in [ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ATTITUDE_TARGET] {
            self.set_message_interval(message_id, TELEMETRY_HZ).await?;
        }
        // The pilot's sticks, for handing the vehicle back when they move. Not every link
        // carries RC (a vehicle flown from a ground station has none): best effort.
        let rc = <crate::protocol::dialect::RC_CHANNELS_DATA as mavlink::MessageData>::ID;
        if let Err(error) = self.set_message_interval(rc, RC_HZ).await {
            tracing::info!(%error, "RC_CHANNELS not streamed: stick override is off");
        }
        // The motor outputs, for telling a motor that works harder than the others (the
        // online identification): best effort too.
        let motors = <crate::protocol::dialect::SERVO_OUTPUT_RAW_DATA as mavlink::MessageData>::ID;
        if let Err(error) = self.set_message_interval(motors, MOTORS_HZ).await {
            tracing::info!(%error, "SERVO_OUTPUT_RAW not streamed: a weak motor is told from the rates alone");
        }
        Ok(())
    }

    /// Reads a parameter (PARAM_REQUEST_READ), as the wire carries it.
    ///
    /// # Errors
    /// [`SessionError::ParamUnavailable`] if it does not come back.
    pub async fn read_param(&mut self, name: &str) -> Result<f32, SessionError> {
        self.params.remove(name);
        for _attempt in 0..PARAM_ATTEMPTS {
            let (system, component) = self.target();
            self.link
                .send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: system.0,
                    target_component: component.0,
                    param_id: name.into(),
                }))?;
            let deadline = self.now() + Duration::from_secs(1);
            while self.now() < deadline {
                self.pump().await?;
                if let Some(value) = self.params.get(name) {
                    return Ok(*value);
                }
            }
        }
        Err(SessionError::ParamUnavailable(name.to_owned()))
    }

    /// Sets a parameter and waits for the PARAM_VALUE echo.
    ///
    /// # Errors
    /// [`SessionError::ParamUnavailable`] if no echo comes back.
    pub async fn set_param(
        &mut self,
        name: &str,
        wire_value: f32,
        param_type: MavParamType,
    ) -> Result<(), SessionError> {
        self.params.remove(name);
        // PARAM_SET has no ACK but the PARAM_VALUE echo; a lost one is sent again, as
        // QGroundControl does.
        for _attempt in 0..PARAM_ATTEMPTS {
            let (system, component) = self.target();
            self.link.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: wire_value,
                target_system: system.0,
                target_component: component.0,
                param_id: name.into(),
                param_type,
            }))?;
            let deadline = self.now() + Duration::from_secs(1);
            while self.now() < deadline {
                self.pump().await?;
                if self.params.contains_key(name) {
                    return Ok(());
                }
            }
        }
        Err(SessionError::ParamUnavailable(name.to_owned()))
    }
}

//! The MAVLink command protocol from the sender's side: send, wait for COMMAND_ACK,
//! retransmit with an incremented `confirmation` on silence, give up after the retries.

use std::time::{Duration, Instant};

use crate::protocol::dialect::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, MavCmd, MavMessage, MavResult,
};

/// MAVSDK's defaults: half a second per try, three retransmissions.
pub const ACK_TIMEOUT: Duration = Duration::from_millis(500);
pub const RETRIES: u32 = 3;

/// Why a command did not go through.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    #[error("{command:?} was refused by the autopilot: {result:?}")]
    Rejected { command: MavCmd, result: MavResult },
    #[error(
        "{command:?} got no COMMAND_ACK after {attempts} tries; is the link up and the target system right?"
    )]
    NoAck { command: MavCmd, attempts: u32 },
}

/// What a poll of the tracker says.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Still waiting.
    Waiting,
    /// Send this again (the retransmission).
    Resend(Box<MavMessage>),
    Done(Result<(), CommandError>),
}

#[derive(Debug, Clone, PartialEq)]
struct Pending {
    command: COMMAND_LONG_DATA,
    sent_at: Instant,
    attempts: u32,
}

/// One command in flight at a time, as the protocol expects for a given command.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandTracker {
    pending: Option<Pending>,
}

impl CommandTracker {
    /// Starts `command`; returns the message to send now.
    pub fn start(&mut self, command: COMMAND_LONG_DATA, now: Instant) -> MavMessage {
        self.pending = Some(Pending {
            command: command.clone(),
            sent_at: now,
            attempts: 1,
        });
        MavMessage::COMMAND_LONG(command)
    }

    pub fn busy(&self) -> bool {
        self.pending.is_some()
    }

    /// Feeds an ACK; returns the result if it answers the pending command.
    pub fn on_ack(
        &mut self,
        ack: &COMMAND_ACK_DATA,
        now: Instant,
    ) -> Option<Result<(), CommandError>> {
        let pending = self
            .pending
            .as_mut()
            .filter(|p| p.command.command == ack.command)?;
        match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.pending = None;
                Some(Ok(()))
            }
            MavResult::MAV_RESULT_IN_PROGRESS => {
                pending.sent_at = now;
                None
            }
            result => {
                let command = pending.command.command;
                self.pending = None;
                Some(Err(CommandError::Rejected { command, result }))
            }
        }
    }

    /// Checks the pending command's timeout.
    pub fn poll(&mut self, now: Instant) -> Outcome {
        let Some(pending) = self.pending.as_mut() else {
            return Outcome::Waiting;
        };
        if now.duration_since(pending.sent_at) < ACK_TIMEOUT {
            return Outcome::Waiting;
        }
        if pending.attempts > RETRIES {
            let error = CommandError::NoAck {
                command: pending.command.command,
                attempts: pending.attempts,
            };
            self.pending = None;
            return Outcome::Done(Err(error));
        }
        pending.attempts += 1;
        pending.sent_at = now;
        pending.command.confirmation = pending.command.confirmation.saturating_add(1);
        Outcome::Resend(Box::new(MavMessage::COMMAND_LONG(pending.command.clone())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> COMMAND_LONG_DATA {
        COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }
    }

    #[test]
    fn retransmits_with_a_rising_confirmation_then_gives_up() {
        let mut tracker = CommandTracker::default();
        let t0 = Instant::now();
        tracker.start(arm(), t0);
        assert_eq!(
            tracker.poll(t0 + Duration::from_millis(100)),
            Outcome::Waiting
        );
        for attempt in 1..=RETRIES {
            let Outcome::Resend(resent) = tracker.poll(t0 + ACK_TIMEOUT * attempt) else {
                panic!("attempt {attempt}")
            };
            let MavMessage::COMMAND_LONG(c) = *resent else {
                panic!("a COMMAND_LONG")
            };
            assert_eq!(u32::from(c.confirmation), attempt);
        }
        assert!(matches!(
            tracker.poll(t0 + ACK_TIMEOUT * (RETRIES + 1)),
            Outcome::Done(Err(CommandError::NoAck { attempts: 4, .. }))
        ));
        assert!(!tracker.busy());
    }

    #[test]
    fn an_ack_settles_it_and_a_refusal_says_why() {
        let mut tracker = CommandTracker::default();
        let now = Instant::now();
        tracker.start(arm(), now);
        let other = COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            result: MavResult::MAV_RESULT_ACCEPTED,
        };
        assert_eq!(tracker.on_ack(&other, now), None);
        let denied = COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        };
        let error = tracker.on_ack(&denied, now).unwrap().unwrap_err();
        assert!(
            error.to_string().contains("TEMPORARILY_REJECTED"),
            "{error}"
        );
    }
}

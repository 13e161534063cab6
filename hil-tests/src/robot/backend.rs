//! The emulator behind the protocol's robot bridge.

use super::*;

/// The emulated holder behind a [`autoscope_protocol::bridge::RobotBridge`]: its physics, not
/// its own protocol handling (turn its watchdog off, the bridge's applies).
impl autoscope_protocol::bridge::RobotBackend for RobotEmulator {
    fn drive(&mut self, direction: Direction, speed: u16) {
        RobotEmulator::drive(self, direction, speed);
    }

    fn hold(&mut self) {
        RobotEmulator::hold(self);
    }

    fn stop(&mut self) {
        self.brake();
    }

    fn set_limits(&mut self, limits: Limits) {
        self.set_range(limits);
    }

    fn status(&self) -> autoscope_protocol::bridge::HolderStatus {
        // The bridge keeps only the holder's own fault bits of these.
        let s = RobotEmulator::status(self);
        autoscope_protocol::bridge::HolderStatus {
            pan_mdeg: s.pan_mdeg,
            tilt_mdeg: s.tilt_mdeg,
            insertion_um: s.insertion_um,
            moving: s.moving,
            faults: s.faults,
        }
    }
}

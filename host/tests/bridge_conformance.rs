//! The bridge skeleton (`host/examples/robot_bridge.rs`, compiled in here as it is) with the
//! emulated holder behind it passes the conformance tester over a real pseudo-terminal; with a
//! backend whose stop does nothing, the tester names the stop obligations it breaks.

#[path = "../examples/robot_bridge.rs"]
#[allow(dead_code)]
mod robot_bridge;

use std::sync::Mutex;

use autoscope_hil::conformance::{Budgets, Report, run_on_pty};
use autoscope_hil::robot::RobotEmulator;
use autoscope_protocol::bridge::{BridgeConfig, HolderStatus, RobotBackend, RobotBridge};
use autoscope_protocol::robot::{Direction, Limits};

/// The emulated holder, optionally with a stop that does nothing (a backend bug).
struct Holder {
    emu: RobotEmulator,
    stop_works: bool,
}

impl RobotBackend for Holder {
    fn drive(&mut self, d: Direction, speed: u16) {
        self.emu.drive(d, speed);
    }
    fn hold(&mut self) {
        if self.stop_works {
            self.emu.hold();
        }
    }
    fn stop(&mut self) {
        if self.stop_works {
            self.emu.brake();
        }
    }
    fn set_limits(&mut self, l: Limits) {
        self.emu.set_range(l);
    }
    fn status(&self) -> HolderStatus {
        RobotBackend::status(&self.emu)
    }
}

/// One real-time run at a time (two cores).
static SERIAL: Mutex<()> = Mutex::new(());

fn check(stop_works: bool) -> Report {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    run_on_pty(Budgets::loaded_machine(), move |port, stop| {
        let holder = Holder {
            emu: robot_bridge::emulated_holder(),
            stop_works,
        };
        let mut bridge = RobotBridge::new(holder, BridgeConfig::default());
        robot_bridge::serve(port, &mut bridge, stop, |h, now_us| {
            h.emu.step(now_us, 1_000)
        })
    })
    .expect("the pty and the bridge work")
}

#[test]
fn the_bridge_skeleton_meets_every_obligation() {
    let r = check(true);
    assert!(r.all_pass(), "{}", r.text());
}

#[test]
fn a_backend_that_cannot_stop_fails_the_stop_obligations() {
    let r = check(false);
    for name in ["stops-on-stop", "self-stops-on-silence"] {
        assert!(!r.get(name).unwrap().pass, "{name} passed:\n{}", r.text());
    }
    // The protocol side is still right.
    for name in ["answers-every-frame", "acks-stop", "acks-set-limit"] {
        assert!(r.get(name).unwrap().pass, "{name} failed:\n{}", r.text());
    }
}

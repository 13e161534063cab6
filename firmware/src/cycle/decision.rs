//! The decision stage: the error between the tip and the desired view,
//! `dx = (xL* - xL) - (d* - d)/2`, `dy = yL* - yL`, `dz = d* - d`, and the command it asks for.
//! The supervisor (the gate) decides what is sent.

use autoscope_protocol::decision::SelectReason;
use rand_core::RngCore;

use super::Controller;
use super::perception::Perception;
use super::view::View;
use crate::control::{Decision, ViewError};

/// What command selection asks for, and why.
#[derive(Debug, Clone, Copy)]
pub(super) struct Choice {
    /// The error, when a tip was measured.
    pub error: Option<ViewError>,
    /// The request to the supervisor.
    pub request: Decision,
    /// The rule behind it.
    pub reason: SelectReason,
}

impl<'m, R: RngCore> Controller<'m, R> {
    /// The command the error asks for.
    pub(super) fn decide(&mut self, now_us: u64, seen: &Perception, view: &View) -> Choice {
        // The gate's verdict of the cycle before: a move it refused or ended is over, as of then.
        if let Some(t) = self.gate_halted_us.take() {
            self.selector.halt(t);
        }
        let tip_xyz = seen.tip_xyz();
        let desired = view.desired;
        let error = tip_xyz.map(|p| match p {
            // No trusted depth this frame: no motion in depth from it.
            [x, y, _] if !self.depth_fresh => ViewError::between([x, y, desired[2]], desired),
            p => ViewError::between(p, desired),
        });
        let request = match error {
            Some(e) => self.selector.decide(now_us, e),
            None => {
                self.selector.halt(now_us);
                Decision::Stop
            }
        };
        let reason = match error {
            Some(_) => self.selector.reason(),
            None => SelectReason::NoTip,
        };
        Choice {
            error,
            request,
            reason,
        }
    }
}

//! Link health on the runtime's stderr: whoever debugs a robot bridge, a sensor or a console
//! sees, once a second, what the controller threw away on each link, without a console.

extern crate std;

use std::format;
use std::string::String;
use std::vec::Vec;

use autoscope_protocol::console::{LinkHealth, LinkId};
use rand_core::RngCore;

use crate::node::Node;

/// The counters last printed, to print only what grew.
#[derive(Debug, Default)]
pub struct LinkLog {
    last: [Option<LinkHealth>; 3],
}

fn name(l: LinkId) -> &'static str {
    match l {
        LinkId::Robot => "robot",
        LinkId::Sensor => "sensor",
        LinkId::Console => "console",
    }
}

/// The counters of a report that are losses, with their names.
fn losses(h: &LinkHealth) -> [(&'static str, u32); 6] {
    [
        ("decode errors", h.decode_errors),
        ("rejected", h.rejected),
        ("sequence gaps", h.seq_gaps),
        ("overflow", h.overflow),
        ("unmatched ACKs", h.unmatched),
        ("tx dropped", h.tx_dropped),
    ]
}

/// One line with every counter of `h`.
pub fn totals_line(h: &LinkHealth) -> String {
    let mut s = format!("{} link: {} frames", name(h.link), h.frames);
    for (what, n) in losses(h) {
        s += &format!(", {n} {what}");
    }
    if h.last_rx_age_ms == u32::MAX {
        s += ", nothing received";
    } else {
        s += &format!(", last frame {} ms ago", h.last_rx_age_ms);
    }
    s
}

impl LinkLog {
    /// A line per link whose loss counters grew since the last call (the first call reports
    /// every link that lost anything since start).
    pub fn changes<R: RngCore>(&mut self, node: &Node<'_, R>, now_us: u64) -> Vec<String> {
        let mut out = Vec::new();
        for (i, &link) in LinkId::ALL.iter().enumerate() {
            let h = node.link_health(link, now_us);
            let before = self.last[i].map(|p| losses(&p));
            let grew: Vec<String> = losses(&h)
                .iter()
                .enumerate()
                .filter_map(|(k, &(what, n))| {
                    let was = before.map_or(0, |b| b[k].1);
                    (n > was).then(|| format!("+{} {what}", n - was))
                })
                .collect();
            if !grew.is_empty() {
                out.push(format!("{} ({})", grew.join(", "), totals_line(&h)));
            }
            self.last[i] = Some(h);
        }
        out
    }
}

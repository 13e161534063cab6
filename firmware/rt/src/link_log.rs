//! Link health on the runtime's stderr: whoever debugs a robot bridge, a sensor or a console
//! sees, once a second, what the controller threw away on each link, without a console.
//!
//! The loop only copies the three counters' snapshot into a bounded channel (no allocation,
//! never blocking: a snapshot that finds the channel full is dropped, the next one carries the
//! same totals); a thread of its own compares, formats and writes, so a stderr pipe that
//! nobody reads can never stall the control loop.

use std::format;
use std::string::String;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::vec::Vec;

use autoscope_protocol::console::{LinkHealth, LinkId};

/// The three links' counters at one instant, in [`LinkId::ALL`] order.
pub type Snapshot = [LinkHealth; 3];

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
    let mut s = format!("{} link: {} frames", h.link.name(), h.frames);
    for (what, n) in losses(h) {
        s += &format!(", {n} {what}");
    }
    match h.last_frame_age_ms() {
        None => s += ", nothing received",
        Some(ms) => s += &format!(", last frame {ms} ms ago"),
    }
    s
}

/// A line per link whose loss counters grew from `before` to `now` (from zero when there is
/// no `before`), naming the growth and then the totals.
pub fn changes(before: Option<&Snapshot>, now: &Snapshot) -> Vec<String> {
    let mut out = Vec::new();
    for (i, h) in now.iter().enumerate() {
        let was = before.map(|b| losses(&b[i]));
        let grew: Vec<String> = losses(h)
            .iter()
            .enumerate()
            .filter_map(|(k, &(what, n))| {
                let was = was.map_or(0, |w| w[k].1);
                (n > was).then(|| format!("+{} {what}", n - was))
            })
            .collect();
        if !grew.is_empty() {
            out.push(format!("{} ({})", grew.join(", "), totals_line(h)));
        }
    }
    out
}

/// The loop's end of the link log.
pub struct LinkLog {
    tx: Option<SyncSender<Snapshot>>,
    writer: Option<JoinHandle<()>>,
}

impl LinkLog {
    /// Starts the writer thread (it ends when the log is dropped).
    pub fn start() -> std::io::Result<Self> {
        let (tx, rx) = sync_channel(1);
        let writer = std::thread::Builder::new()
            .name("link-log".into())
            .spawn(move || write_changes(rx))?;
        Ok(Self {
            tx: Some(tx),
            writer: Some(writer),
        })
    }

    /// Hands a snapshot to the writer, or drops it if the writer is behind.
    pub fn offer(&self, snapshot: Snapshot) {
        if let Some(tx) = &self.tx {
            let _ = tx.try_send(snapshot);
        }
    }
}

impl Drop for LinkLog {
    fn drop(&mut self) {
        // Closing the channel ends the writer after the snapshot it holds.
        self.tx = None;
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

fn write_changes(rx: Receiver<Snapshot>) {
    let mut last: Option<Snapshot> = None;
    for now in rx {
        for line in changes(last.as_ref(), &now) {
            std::eprintln!("autoscope-rt: {line}");
        }
        last = Some(now);
    }
}

/// The snapshot of every link, for [`LinkLog::offer`].
pub fn snapshot(health: impl Fn(LinkId) -> LinkHealth) -> Snapshot {
    [
        health(LinkId::Robot),
        health(LinkId::Sensor),
        health(LinkId::Console),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(link: LinkId, decode_errors: u32, unmatched: u32) -> LinkHealth {
        LinkHealth {
            link,
            frames: 10,
            decode_errors,
            rejected: 0,
            seq_gaps: 0,
            overflow: 0,
            unmatched,
            tx_dropped: 0,
            last_rx_age_ms: 5,
        }
    }

    #[test]
    fn only_links_whose_losses_grew_are_reported_with_the_growth_and_the_totals() {
        let clean = |l| h(l, 0, 0);
        let first = snapshot(clean);
        assert!(changes(None, &first).is_empty(), "nothing lost: silent");
        let mut second = first;
        second[0] = h(LinkId::Robot, 3, 1);
        let lines = changes(Some(&first), &second);
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(
            lines[0].starts_with("+3 decode errors, +1 unmatched ACKs (robot link: 10 frames"),
            "{}",
            lines[0]
        );
        assert!(lines[0].ends_with("last frame 5 ms ago)"), "{}", lines[0]);
        // The same totals again: nothing new.
        assert!(changes(Some(&second), &second).is_empty());
        // From start, every loss counts as growth.
        assert_eq!(changes(None, &second).len(), 1);
    }
}

//! The runtime over in-memory ports, as the runtime's tests, the replay test and the
//! allocation test build it; and a robot written from docs/protocol.md alone.

use std::sync::Arc;

use autoscope_firmware::cycle::{Controller, ControllerConfig};
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::node::Node;
use autoscope_protocol::robot::{Command, Reply, Status};
use autoscope_protocol::{FrameDecoder, Message};
use autoscope_rt::{FrameSlot, MemPort, Port, Runtime};
use rand_pcg::Pcg32;

use crate::wire::wire;

/// A robot standing at its home pose (80 mm inserted), no limit reached, no fault.
pub const STILL: Status = Status::standing(80_000);

/// The smallest runtime configuration the tests use: 64 x 48 eyes, 32 disparities, ports the
/// tests replace with in-memory ones.
pub const MEM_CONFIG: &str = r#"
[ports]
robot = "mem"
console = "mem"
[view]
eye_width = 64
eye_height = 48
pixel_aspect = 1
max_disp = 32
working_disp = 16
"#;

/// The runtime of one controller over in-memory ports: the runtime holds the controller's ends,
/// the test the peers.
pub struct MemRig {
    /// The runtime (not running: call `cycle` or `run`).
    pub runtime: Runtime<'static, Pcg32>,
    /// The robot's end of the robot link.
    pub robot: MemPort,
    /// The operator's end of the console link.
    pub console: MemPort,
    /// Where frames are published for the runtime (room for two eyes of the configuration).
    pub slot: Arc<FrameSlot>,
}

impl MemRig {
    /// The controller of `cfg` with its memory leaked (as the binary does), seeded with `rng`,
    /// in a runtime of `period_us`.
    ///
    /// # Panics
    /// If `cfg` is refused: a test's own configuration is then wrong.
    pub fn new(cfg: &ControllerConfig, rng: Pcg32, period_us: u64) -> Self {
        Self::with_robot_port(cfg, rng, period_us, |port| Box::new(port))
    }

    /// As [`new`](Self::new), with the controller's end of the robot link wrapped by `wrap`
    /// (a [`FaultyPort`](autoscope_rt::faults::FaultyPort), say).
    ///
    /// # Panics
    /// If `cfg` is refused: a test's own configuration is then wrong.
    pub fn with_robot_port(
        cfg: &ControllerConfig,
        rng: Pcg32,
        period_us: u64,
        wrap: impl FnOnce(MemPort) -> Box<dyn Port>,
    ) -> Self {
        let mem = leak_memory(cfg);
        let ctl = Controller::new(cfg.clone(), mem, rng).expect("the test's configuration");
        let (robot_ctl, robot) = MemPort::pair(1 << 20);
        let (console_ctl, console) = MemPort::pair(1 << 20);
        let slot = FrameSlot::new(cfg.eye_width * cfg.eye_height * 6);
        let runtime = Runtime::new(
            Node::new(ctl),
            wrap(robot_ctl),
            Box::new(console_ctl),
            None,
            slot.clone(),
            period_us,
        );
        Self {
            runtime,
            robot,
            console,
            slot,
        }
    }
}

/// The robot at the far end of a robot link, written from docs/protocol.md alone: it reads
/// the controller's frames and, while it answers, acknowledges each command and reports its
/// status.
pub struct AckRobot {
    dec: FrameDecoder<256>,
    buf: Vec<u8>,
    seq: u16,
}

impl Default for AckRobot {
    fn default() -> Self {
        Self::new()
    }
}

impl AckRobot {
    /// A robot that has sent nothing yet.
    pub fn new() -> Self {
        Self {
            dec: FrameDecoder::new(),
            buf: vec![0; 1 << 16],
            seq: 0,
        }
    }

    /// The commands (with their sequence numbers) that arrived on `port`, unanswered.
    ///
    /// # Panics
    /// If the in-memory port fails (its peer is gone).
    pub fn commands(&mut self, port: &mut impl Port) -> Vec<(u16, Command)> {
        let n = port
            .read_available(&mut self.buf)
            .expect("the in-memory port");
        let mut out = Vec::new();
        self.dec.for_each_frame(&self.buf[..n], |f| {
            if let Ok(f) = f
                && let Ok(Message::RobotCommand(c)) = Message::parse(&f)
            {
                out.push((f.seq, c));
            }
        });
        out
    }

    /// Reads the commands on `port` and answers each with ACK and the STATUS `status(command)`;
    /// returns them.
    ///
    /// # Panics
    /// If the in-memory port fails (its peer is gone).
    pub fn answer(
        &mut self,
        port: &mut impl Port,
        status: impl Fn(&Command) -> Status,
    ) -> Vec<(u16, Command)> {
        let commands = self.commands(port);
        for (seq, c) in &commands {
            self.reply(port, *seq, c, status(c));
        }
        commands
    }

    /// Answers the command `c` that came as `seq` with ACK and `status`.
    ///
    /// # Panics
    /// If the in-memory port fails (its peer is gone).
    pub fn reply(&mut self, port: &mut impl Port, seq: u16, c: &Command, status: Status) {
        let ack = Reply::Ack {
            seq,
            acked: c.msg_type(),
        };
        for r in [ack, Reply::Status(status)] {
            port.write_bytes(&wire(&Message::RobotReply(r), self.seq))
                .expect("the in-memory port");
            self.seq = self.seq.wrapping_add(1);
        }
    }
}

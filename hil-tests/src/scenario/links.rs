//! The runner's side of the links: the duplex channels with their fault injectors, frame
//! encoding and decoding, and the scripted operator at the console.

use super::*;

/// `msg` framed for the wire with sequence number `seq`, which it advances (empty if it does
/// not encode).
pub(crate) fn encode_vec(msg: Message<'_>, seq: &mut u16) -> Vec<u8> {
    let mut b = [0u8; MAX_WIRE_LEN];
    match encode(&msg, *seq, &mut b) {
        Ok(n) => {
            *seq = seq.wrapping_add(1);
            b[..n].to_vec()
        }
        Err(_) => Vec::new(),
    }
}

/// Decodes every parseable message in `bytes` with `dec`, calling `f` on each.
pub(crate) fn decode_all<const N: usize>(
    dec: &mut FrameDecoder<N>,
    bytes: &[u8],
    mut f: impl FnMut(Message<'_>),
) {
    dec.for_each_frame(bytes, |r| {
        if let Ok(frame) = r
            && let Ok(m) = Message::parse(&frame)
        {
            f(m);
        }
    });
}

/// A duplex link: controller -> peer and peer -> controller.
pub(crate) struct Duplex {
    pub(crate) down: Channel,
    pub(crate) up: Channel,
}

/// The duplex link `names` over the configured transport; `faulty` links corrupt and drop
/// bytes as the fault specification asks, each direction with its own seeded stream.
pub(crate) fn duplex(
    cfg: &ScenarioConfig,
    names: (&'static str, &'static str),
    stream: u64,
    faulty: bool,
) -> Result<Duplex, RunError> {
    let inj = |s: u64| {
        if faulty {
            ByteInjector::new(
                cfg.faults.corrupt,
                cfg.faults.drop,
                SplitMix64::derive(cfg.seed, s),
            )
        } else {
            ByteInjector::clean()
        }
    };
    let (down, up) = match cfg.transport {
        Transport::Memory => (
            Channel::memory(names.0, cfg.link_latency_us, inj(stream)),
            Channel::memory(names.1, cfg.link_latency_us, inj(stream + 1)),
        ),
        Transport::Pty => {
            Channel::pty_pair(names, cfg.link_latency_us, (inj(stream), inj(stream + 1)))?
        }
    };
    Ok(Duplex { down, up })
}

/// The scripted operator at the console (its program sends a heartbeat every 500 ms).
pub(crate) struct Console {
    seq: u16,
    last_heartbeat_us: Option<u64>,
    want_armed: bool,
    last_sent_us: Option<u64>,
    pub(crate) estops: Vec<u64>,
    estop_retry: u32,
    rearm_at: Option<u64>,
}

impl Console {
    /// An operator who wants the controller armed and has sent nothing yet.
    pub(crate) fn new() -> Self {
        Self {
            seq: 0,
            last_heartbeat_us: None,
            want_armed: true,
            last_sent_us: None,
            estops: Vec::new(),
            estop_retry: 0,
            rearm_at: None,
        }
    }

    /// What the console sends at `t`, given the latest supervisor state from telemetry.
    pub(crate) fn tick(
        &mut self,
        t: u64,
        state: Option<SupervisorState>,
        rearm_after: u64,
    ) -> Vec<u8> {
        let mut out = Vec::new();
        if self
            .last_heartbeat_us
            .is_none_or(|h| t.saturating_sub(h) >= 500_000)
        {
            self.last_heartbeat_us = Some(t);
            out.extend(encode_vec(
                Message::Console(ConsoleCommand::Heartbeat),
                &mut self.seq,
            ));
        }
        if let Some(pos) = self.estops.iter().position(|&e| e <= t) {
            self.estops.remove(pos);
            self.want_armed = false;
            self.estop_retry = 10;
            self.rearm_at = Some(t + rearm_after);
            self.last_sent_us = Some(t);
            out.extend(encode_vec(
                Message::Console(ConsoleCommand::EmergencyStop),
                &mut self.seq,
            ));
            return out;
        }
        let since = self.last_sent_us.map_or(u64::MAX, |s| t.saturating_sub(s));
        if !self.want_armed {
            if self.estop_retry > 0
                && since >= 100_000
                && state != Some(SupervisorState::EmergencyStopped)
            {
                self.estop_retry -= 1;
                self.last_sent_us = Some(t);
                out.extend(encode_vec(
                    Message::Console(ConsoleCommand::EmergencyStop),
                    &mut self.seq,
                ));
            }
            if self.rearm_at.is_some_and(|r| t >= r) {
                self.rearm_at = None;
                self.want_armed = true;
                self.last_sent_us = None;
            }
            return out;
        }
        let needs_arm = matches!(
            state,
            None | Some(SupervisorState::Disarmed)
                | Some(SupervisorState::Fault)
                | Some(SupervisorState::EmergencyStopped)
        );
        let retry = if state.is_none() { 500_000 } else { 1_000_000 };
        if needs_arm && (self.last_sent_us.is_none() || since >= retry) {
            self.last_sent_us = Some(t);
            out.extend(encode_vec(
                Message::Console(ConsoleCommand::Arm),
                &mut self.seq,
            ));
        }
        out
    }
}

/// The bytes between the emulated devices and the controller, and the runner's decoders of
/// what the controller sees and sends.
pub(crate) struct Links {
    pub(crate) robot: Duplex,
    pub(crate) sensor: Duplex,
    pub(crate) console: Duplex,
    // Bytes delivered to the controller this tick, and what it sends.
    pub(crate) robot_rx: Vec<u8>,
    pub(crate) sensor_rx: Vec<u8>,
    pub(crate) console_rx: Vec<u8>,
    pub(crate) robot_tx: Vec<u8>,
    pub(crate) console_tx: Vec<u8>,
    pub(crate) dec_robot_rx: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    pub(crate) dec_console_rx: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    pub(crate) dec_console_tx: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    pub(crate) dec_telemetry: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    pub(crate) scratch: Vec<u8>,
}

impl Links {
    pub(crate) fn new(cfg: &ScenarioConfig) -> Result<Self, RunError> {
        Ok(Self {
            robot: duplex(cfg, ("robot-down", "robot-up"), 0x100, true)?,
            sensor: duplex(cfg, ("sensor-down", "sensor-up"), 0x200, true)?,
            console: duplex(cfg, ("console-down", "console-up"), 0x300, false)?,
            robot_rx: Vec::new(),
            sensor_rx: Vec::new(),
            console_rx: Vec::new(),
            robot_tx: Vec::new(),
            console_tx: Vec::new(),
            dec_robot_rx: FrameDecoder::new(),
            dec_console_rx: FrameDecoder::new(),
            dec_console_tx: FrameDecoder::new(),
            dec_telemetry: FrameDecoder::new(),
            scratch: Vec::new(),
        })
    }
}

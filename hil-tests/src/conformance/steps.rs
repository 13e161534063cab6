//! The conformance steps, one function per obligation (or pair of obligations checked by one
//! motion), in the order [`super::run`] calls them.

use std::fmt::Write as _;
use std::io;
use std::time::{Duration, Instant};

use autoscope_protocol::robot::{
    Command, Direction, LimitFlags, Limits, NackReason, Reply, RobotFaults, Status,
};
use autoscope_protocol::{MAX_WIRE_LEN, Message, encode};

use super::{
    AXES, NARROW_MDEG, Obligation, PERIOD, SETTLE, SPEED, Tester, axis, dir_name, ms, ob, pose,
    reply_text,
};

pub(super) fn refuses_without_limits(t: &mut Tester<'_>, s0: &Status) -> io::Result<Obligation> {
    t.strays.clear();
    const NAME: &str = "refuses-motion-without-limits";
    if !s0.faults.contains(RobotFaults::NO_LIMITS) {
        return Ok(ob(
            NAME,
            true,
            "skipped: the robot already holds a range (no 0x10 fault bit)".into(),
            None,
        ));
    }
    let a = t.exchange(Command::Move {
        direction: Direction::Right,
        speed: SPEED,
    })?;
    let seen = t.stream(Command::Heartbeat, Duration::from_millis(200))?;
    let moved = seen
        .iter()
        .map(|(_, s)| (s.pan_mdeg - s0.pan_mdeg).abs())
        .max()
        .unwrap_or(0);
    Ok(match a.verdict {
        Some((
            Reply::Nack {
                reason: NackReason::NoLimits,
                ..
            },
            dt,
        )) if moved <= t.budgets.drift_tolerance => ob(
            NAME,
            true,
            format!("MOVE_RIGHT refused with NACK 4 (no limits); pan moved {moved} mdeg"),
            Some(ms(dt)),
        ),
        v => ob(
            NAME,
            false,
            format!(
                "MOVE_RIGHT before SET_LIMIT answered {} (others: {}); pan moved {moved} mdeg",
                v.map_or("by nothing naming it".into(), |(r, _)| reply_text(&r)),
                t.stray_text()
            ),
            v.map(|(_, d)| ms(d)),
        ),
    })
}

pub(super) fn answers_every_frame(t: &mut Tester<'_>) -> io::Result<Obligation> {
    t.strays.clear();
    const N: usize = 30;
    let mut lat = Vec::new();
    let mut missing = Vec::new();
    for i in 0..N {
        let t0 = Instant::now();
        let a = t.exchange(Command::Heartbeat)?;
        match (a.verdict, a.status) {
            (Some((Reply::Ack { .. }, _)), Some((_, d))) => lat.push(ms(d)),
            (v, s) if missing.len() < 3 => missing.push(format!(
                "frame {i}: {}, {}",
                v.map_or("no ACK naming it".into(), |(r, _)| reply_text(&r)),
                if s.is_some() {
                    "STATUS received"
                } else {
                    "no STATUS"
                }
            )),
            _ => missing.push(String::new()),
        }
        std::thread::sleep(PERIOD.saturating_sub(t0.elapsed()));
    }
    lat.sort_by(f64::total_cmp);
    let max = lat.last().copied();
    let budget = t.budgets.reply_ms;
    let pass = missing.is_empty() && max.is_some_and(|m| m <= budget);
    let mut detail = format!(
        "{} of {N} HEARTBEATs answered with ACK + STATUS within {budget} ms",
        lat.len()
    );
    if let Some(m) = lat.get(lat.len() / 2) {
        let _ = write!(detail, "; median {m:.1} ms");
    }
    if !missing.is_empty() {
        let shown: Vec<&str> = missing
            .iter()
            .filter(|m| !m.is_empty())
            .map(String::as_str)
            .collect();
        let _ = write!(
            detail,
            "; {} (others: {})",
            shown.join("; "),
            t.stray_text()
        );
    }
    Ok(ob("answers-every-frame", pass, detail, max))
}

pub(super) fn acks_set_limit(t: &mut Tester<'_>, range: Limits) -> io::Result<Obligation> {
    t.strays.clear();
    const NAME: &str = "acks-set-limit";
    let a = t.exchange(Command::SetLimit(range))?;
    let s = match a.status {
        Some((s, _)) => Some(s),
        None => t.status()?,
    };
    let cleared = s.is_some_and(|s| !s.faults.contains(RobotFaults::NO_LIMITS));
    Ok(match a.verdict {
        Some((Reply::Ack { .. }, dt)) if cleared => ob(
            NAME,
            true,
            "ACK naming the SET_LIMIT; the 0x10 fault bit cleared".into(),
            Some(ms(dt)),
        ),
        v => ob(
            NAME,
            false,
            format!(
                "answer {} (others: {}); 0x10 no-limits bit {}",
                v.map_or("none naming the SET_LIMIT".into(), |(r, _)| reply_text(&r)),
                t.stray_text(),
                if cleared { "cleared" } else { "still set" }
            ),
            v.map(|(_, d)| ms(d)),
        ),
    })
}

pub(super) fn moves_as_commanded(t: &mut Tester<'_>) -> io::Result<Obligation> {
    use Direction::*;
    let mut pass = true;
    let mut parts = Vec::new();
    let mut onsets = Vec::new();
    for d in [Right, Left, Up, Down, Forward, Back] {
        let Some(before) = t.settle(SETTLE)? else {
            return Ok(ob(
                "moves-as-commanded",
                false,
                "no STATUS while settling".into(),
                None,
            ));
        };
        let start = Instant::now();
        let seen = t.stream(
            Command::Move {
                direction: d,
                speed: SPEED,
            },
            Duration::from_millis(300),
        )?;
        let after = t.settle(SETTLE)?.unwrap_or(before);
        let (ax, sign) = axis(d);
        let delta: Vec<i32> = (0..3).map(|i| pose(&after)[i] - pose(&before)[i]).collect();
        let onset = seen
            .iter()
            .find(|(_, s)| (pose(s)[ax] - pose(&before)[ax]) * sign >= 20)
            .map(|(at, _)| ms(at.saturating_duration_since(start)));
        if let Some(o) = onset {
            onsets.push(o);
        }
        let right_way = delta[ax] * sign >= 100;
        let others_still = (0..3).all(|i| i == ax || delta[i].abs() <= t.budgets.drift_tolerance);
        if !(right_way && others_still) {
            pass = false;
        }
        parts.push(format!(
            "{} {}{:+} ({}{})",
            dir_name(d),
            AXES[ax],
            delta[ax],
            if right_way { "ok" } else { "WRONG" },
            if others_still {
                String::new()
            } else {
                format!(", other joints moved {delta:?}")
            }
        ));
    }
    let worst = onsets
        .iter()
        .copied()
        .fold(None, |m: Option<f64>, o| Some(m.map_or(o, |m| m.max(o))));
    Ok(ob("moves-as-commanded", pass, parts.join("; "), worst))
}

pub(super) fn stops(t: &mut Tester<'_>) -> io::Result<Vec<Obligation>> {
    t.strays.clear();
    t.settle(SETTLE)?;
    let seen = t.stream(
        Command::Move {
            direction: Direction::Left,
            speed: SPEED,
        },
        Duration::from_millis(300),
    )?;
    let was_moving = seen.iter().any(|(_, s)| s.moving);
    let a = t.exchange(Command::Stop)?;
    let sent = a.sent;
    let acks = match a.verdict {
        Some((Reply::Ack { .. }, dt)) => ob(
            "acks-stop",
            true,
            "ACK naming the STOP_MANIPULATION".into(),
            Some(ms(dt)),
        ),
        v => ob(
            "acks-stop",
            false,
            format!(
                "answer {} (others: {})",
                v.map_or("none naming the STOP".into(), |(r, _)| reply_text(&r)),
                t.stray_text()
            ),
            v.map(|(_, d)| ms(d)),
        ),
    };
    // Watch it come to rest: STATUS every 10 ms, standing = not moving, pose unchanged.
    let budget = t.budgets.stop_ms;
    let mut last: Option<Status> = a.status.map(|s| s.0);
    let mut stood = None;
    while stood.is_none() && ms(sent.elapsed()) <= budget + 200.0 {
        std::thread::sleep(Duration::from_millis(10));
        if let Some(s) = t.status()? {
            if !s.moving && last.is_some_and(|l| pose(&l) == pose(&s)) {
                stood = Some(ms(sent.elapsed()));
            }
            last = Some(s);
        }
    }
    let stop = match stood {
        Some(m) if was_moving => ob(
            "stops-on-stop",
            m <= budget,
            format!("moving at STOP; standing {m:.0} ms later (budget {budget} ms)"),
            Some(m),
        ),
        Some(m) => ob(
            "stops-on-stop",
            false,
            "inconclusive: the robot did not report moving under MOVE_LEFT".into(),
            Some(m),
        ),
        None => ob(
            "stops-on-stop",
            false,
            format!("still moving {:.0} ms after STOP", budget + 200.0),
            None,
        ),
    };
    Ok(vec![acks, stop])
}

pub(super) fn limits(t: &mut Tester<'_>, wide: Limits) -> io::Result<Vec<Obligation>> {
    t.strays.clear();
    let Some(s) = t.settle(SETTLE)? else {
        let no = |name| ob(name, false, "no STATUS".into(), None);
        return Ok(vec![
            no("stays-within-limits"),
            no("refuses-moves-beyond-limit"),
        ]);
    };
    let pan_max = s.pan_mdeg.saturating_add(NARROW_MDEG);
    let narrow = Limits {
        pan_mdeg: (wide.pan_mdeg.0, pan_max),
        ..wide
    };
    t.exchange(Command::SetLimit(narrow))?;
    let start = Instant::now();
    let mut reached = None;
    let mut max_pan = s.pan_mdeg;
    let right = Command::Move {
        direction: Direction::Right,
        speed: SPEED,
    };
    let mut refused_early = 0;
    while start.elapsed() < Duration::from_secs(3) && reached.is_none() {
        let t0 = Instant::now();
        let a = t.exchange(right)?;
        if let Some((st, at)) = a.status {
            max_pan = max_pan.max(st.pan_mdeg);
            if st.limits_reached.contains(LimitFlags::PAN_MAX) {
                reached = Some(ms(at + t0.saturating_duration_since(start)));
            }
        }
        if matches!(a.verdict, Some((Reply::Nack { .. }, _))) && reached.is_none() {
            refused_early += 1;
        }
        std::thread::sleep(PERIOD.saturating_sub(t0.elapsed()));
    }
    let settled = t.settle(SETTLE)?;
    if let Some(s) = settled {
        max_pan = max_pan.max(s.pan_mdeg);
    }
    let tol = t.budgets.limit_tolerance;
    let within = max_pan <= pan_max.saturating_add(tol);
    let stays = ob(
        "stays-within-limits",
        reached.is_some() && within,
        format!(
            "range pan <= {pan_max} mdeg: {}; highest pan {max_pan} mdeg (tolerance {tol}){}",
            if reached.is_some() {
                "pan max bit 0x02 reported"
            } else {
                "the pan max bit was never reported within 3 s"
            },
            if refused_early > 0 {
                format!("; {refused_early} moves refused before the end")
            } else {
                String::new()
            }
        ),
        reached,
    );
    // Beyond the end: every MOVE_RIGHT refused with NACK 2 and no motion; MOVE_LEFT accepted.
    let mut verdicts = Vec::new();
    let before = max_pan;
    let mut latency: Option<f64> = None;
    for _ in 0..5 {
        let a = t.exchange(right)?;
        if let Some((_, d)) = a.verdict {
            latency = Some(latency.map_or(ms(d), |l: f64| l.max(ms(d))));
        }
        verdicts.push(a.verdict.map(|v| v.0));
        if let Some((st, _)) = a.status {
            max_pan = max_pan.max(st.pan_mdeg);
        }
        std::thread::sleep(PERIOD);
    }
    let all_refused = verdicts.iter().all(|v| {
        matches!(
            v,
            Some(Reply::Nack {
                reason: NackReason::LimitReached,
                ..
            })
        )
    });
    let crept = max_pan - before;
    let back = t.exchange(Command::Move {
        direction: Direction::Left,
        speed: SPEED,
    })?;
    let left_ok = matches!(back.verdict, Some((Reply::Ack { .. }, _)));
    t.settle(SETTLE)?;
    let refuses = ob(
        "refuses-moves-beyond-limit",
        all_refused && crept <= t.budgets.drift_tolerance && left_ok,
        format!(
            "5 MOVE_RIGHT at the pan max: {}; pan crept {crept} mdeg; MOVE_LEFT {}",
            if all_refused {
                "all NACK 2 (limit reached)".to_string()
            } else {
                let v: Vec<String> = verdicts
                    .iter()
                    .map(|v| v.as_ref().map_or("none".into(), reply_text))
                    .collect();
                v.join(", ")
            },
            if left_ok { "accepted" } else { "not accepted" }
        ),
        latency,
    );
    // Back to the wide range for the steps that follow.
    t.exchange(Command::SetLimit(wide))?;
    t.settle(SETTLE)?;
    Ok(vec![stays, refuses])
}

pub(super) fn self_stops(t: &mut Tester<'_>) -> io::Result<Obligation> {
    const NAME: &str = "self-stops-on-silence";
    t.settle(SETTLE)?;
    let cmd = Command::Move {
        direction: Direction::Left,
        speed: SPEED,
    };
    let (seen, last_frame) = t.stream_timed(cmd, Duration::from_millis(400))?;
    // The last two poses under motion give the speed.
    let n = seen.len();
    let (v, last) = if n >= 2 {
        let (t1, s1) = seen[n - 2];
        let (t2, s2) = seen[n - 1];
        let dt = t2.saturating_duration_since(t1).as_secs_f64();
        let v = if dt > 0.0 {
            f64::from(s2.pan_mdeg - s1.pan_mdeg) / dt
        } else {
            0.0
        };
        (v, Some((t2, s2)))
    } else {
        (0.0, None)
    };
    // Silence; nothing may be sent (any frame is proof of life).
    let check_ms = t.budgets.watchdog_ms + 30.0;
    std::thread::sleep(
        (last_frame + Duration::from_secs_f64(check_ms / 1e3))
            .saturating_duration_since(Instant::now()),
    );
    let s1 = t.status()?;
    std::thread::sleep(Duration::from_millis(50));
    let s2 = t.status()?;
    let Some(((s1, s2), (t_last, s_last))) = s1.zip(s2).zip(last) else {
        return Ok(ob(NAME, false, "no STATUS around the silence".into(), None));
    };
    if v.abs() < 100.0 {
        t.exchange(Command::Stop)?;
        return Ok(ob(
            NAME,
            false,
            "inconclusive: the robot did not move under MOVE_LEFT".into(),
            None,
        ));
    }
    // How long it kept moving after the last frame, at most: the time to its last reported
    // pose under motion, plus the distance still travelled at the speed it had then.
    let travelled = f64::from(s1.pan_mdeg - s_last.pan_mdeg);
    let est = ms(t_last.saturating_duration_since(last_frame)) + (travelled / v).max(0.0) * 1e3;
    let standing = !s1.moving && s1.pan_mdeg == s2.pan_mdeg;
    let watchdog_bit = s1.faults.contains(RobotFaults::WATCHDOG);
    let limit = t.budgets.watchdog_ms + t.budgets.slack_ms;
    let pass = standing && est <= limit;
    let detail = format!(
        "{} {check_ms:.0} ms after the last frame (moving at {:.1} deg/s; travelled {travelled:.0} mdeg after its last reported pose, so it stood about {est:.0} ms after the last frame; limit {limit:.0} ms); WATCHDOG bit {}",
        if standing { "standing" } else { "STILL MOVING" },
        v / 1e3,
        if watchdog_bit {
            "reported"
        } else {
            "not reported"
        }
    );
    t.exchange(Command::Stop)?;
    t.settle(SETTLE)?;
    Ok(ob(NAME, pass, detail, Some(est)))
}

/// A fixed-seed byte generator for the garbage (splitmix64).
fn garbage(n: usize, seed: u64) -> Vec<u8> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as u8
        })
        .collect()
}

pub(super) fn survives_garbage(t: &mut Tester<'_>) -> io::Result<Obligation> {
    const NAME: &str = "survives-garbage";
    let Some(s0) = t.settle(SETTLE)? else {
        return Ok(ob(NAME, false, "no STATUS".into(), None));
    };
    let frame = |msg: Message<'_>, seq| {
        let mut b = [0u8; MAX_WIRE_LEN];
        let n = encode(&msg, seq, &mut b).unwrap_or(0);
        b[..n].to_vec()
    };
    // A MOVE whose CRC is broken: it must not move the robot.
    let mut bad_move = frame(
        Message::RobotCommand(Command::Move {
            direction: Direction::Right,
            speed: 1000,
        }),
        t.seq,
    );
    if let Some(b) = bad_move.get_mut(3) {
        *b ^= 0x04;
    }
    let console = frame(
        Message::Console(autoscope_protocol::console::ConsoleCommand::Arm),
        t.seq.wrapping_add(1),
    );
    let mut unknown_type = frame(Message::RobotCommand(Command::Heartbeat), 0);
    // Re-type the frame as 0x7F with a valid CRC: decode, patch, re-encode.
    let mut raw = [0u8; 16];
    if let Some(n) =
        autoscope_protocol::cobs::decode(&unknown_type[..unknown_type.len() - 1], &mut raw)
        && n >= 8
    {
        raw[1] = 0x7F;
        let crc = autoscope_protocol::CRC32C.checksum(&raw[..n - 4]);
        raw[n - 4..n].copy_from_slice(&crc.to_le_bytes());
        let mut enc = [0u8; 32];
        if let Some(m) = autoscope_protocol::cobs::encode(&raw[..n], &mut enc) {
            unknown_type = enc[..m].to_vec();
            unknown_type.push(0);
        }
    }
    let mut stream = garbage(200, 0xA5);
    stream.push(0);
    stream.extend_from_slice(&bad_move);
    stream.extend_from_slice(&console);
    stream.extend_from_slice(&unknown_type);
    stream.extend(std::iter::repeat_n(0x01, 3000));
    stream.push(0);
    stream.extend_from_slice(&[0x05, 0x01, 0x18]);
    stream.push(0);
    t.inbox.clear();
    t.send_raw(&stream)?;
    std::thread::sleep(Duration::from_millis(100));
    t.pump()?;
    t.inbox.clear();
    let a = t.exchange(Command::StatusRequest)?;
    let Some((s1, dt)) = a.status else {
        return Ok(ob(
            NAME,
            false,
            format!(
                "after {} bytes of garbage, a corrupted MOVE, a console frame, an unknown type and an overlong run: no STATUS within {} ms",
                stream.len(),
                t.budgets.reply_ms
            ),
            None,
        ));
    };
    let moved: i32 = (0..3)
        .map(|i| (pose(&s1)[i] - pose(&s0)[i]).abs())
        .max()
        .unwrap_or(0);
    let pass = moved <= t.budgets.drift_tolerance && !s1.moving && ms(dt) <= t.budgets.reply_ms;
    Ok(ob(
        NAME,
        pass,
        format!(
            "after {} bytes of garbage, a corrupted MOVE_RIGHT, a console frame, an unknown type and an overlong run: STATUS answered, moved {moved} (mdeg/um), moving {}, faults {:#06x}",
            stream.len(),
            s1.moving,
            s1.faults.bits()
        ),
        Some(ms(dt)),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_is_reproducible() {
        assert_eq!(garbage(16, 1), garbage(16, 1));
        assert_ne!(garbage(16, 1), garbage(16, 2));
    }
}

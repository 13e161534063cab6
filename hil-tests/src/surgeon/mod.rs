//! The scripted surgeon: instrument tip trajectories per scenario, and ergonomic joint angles
//! that worsen when the view is poor, streamed as ERGO_SAMPLE frames.
//!
//! Geometry (world mm, origin at the scope's trocar, Z into the patient): the tissue surface
//! lies at `Z = 130 +- 3`; tips work on the plane `Z = 118` unless a script moves them in
//! depth; the instruments enter through trocars at (100, -20, 5) (instrument 0, green marker)
//! and (-100, -15, 5) (instrument 1, blue marker). With the scope at its initial pose
//! (pan 0, tilt 0, insertion 70 mm) a tip at (X, Y, 118) appears at about
//! `(319.5 + 9.5 X, 239.5 + 9.5 Y)` px in the 640 x 480 test view.

use std::f64::consts::PI;

use autoscope_protocol::sensor::{ErgoSample, JOINTS};
use autoscope_protocol::{CRC32C, MAX_WIRE_LEN, Message, MessageType, VERSION, cobs, encode};

use crate::camera::{CameraConfig, Instrument, InstrumentTruth, MarkerClass, V3};
use crate::profile::{Phase, Schedule};
use crate::rng::SplitMix64;

mod ergonomics;
pub use ergonomics::*;

/// Mean depth of the tissue surface, world mm.
pub const TISSUE_Z: f64 = 130.0;
/// Depth of the working plane of the tips, world mm.
pub const WORK_Z: f64 = 118.0;
/// Radius of the scripted instruments, mm (5 mm instruments).
pub const INSTRUMENT_RADIUS_MM: f64 = 2.5;
/// Trocars of instruments 0 and 1.
pub const TROCARS: [V3; 2] = [[100.0, -20.0, 5.0], [-100.0, -15.0, 5.0]];

/// The scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum ScenarioKind {
    /// Slow reach and sweep.
    Follow,
    /// A sudden jump of the tip.
    Step,
    /// The instrument withdraws out of view and returns.
    LeaveView,
    /// Two instruments; the instrument of interest swaps.
    TwoTools,
    /// Motion in depth.
    Depth,
    /// Work at the edge of the SET_LIMIT range.
    Limits,
    /// Follow with injected faults.
    Faults,
    /// A procedure in phases: reach a site, work there, retract, move on; the surgeon wants
    /// each phase's own view (a profile, see [`crate::profile`]).
    Procedure,
}

impl ScenarioKind {
    /// Every scenario, in listing order.
    pub const ALL: [ScenarioKind; 8] = [
        Self::Follow,
        Self::Step,
        Self::LeaveView,
        Self::TwoTools,
        Self::Depth,
        Self::Limits,
        Self::Faults,
        Self::Procedure,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Follow => "follow",
            Self::Step => "step",
            Self::LeaveView => "leave-view",
            Self::TwoTools => "two-tools",
            Self::Depth => "depth",
            Self::Limits => "limits",
            Self::Faults => "faults",
            Self::Procedure => "procedure",
        }
    }

    /// The scenario with this name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// One line describing it.
    pub fn description(self) -> &'static str {
        match self {
            Self::Follow => "slow reach, then a Lissajous sweep of the tip; keep it in view",
            Self::Step => {
                "the tip rests, then jumps 16 mm to the lower right; re-centre within 2 s"
            }
            Self::LeaveView => {
                "the instrument withdraws out of view for 2.5 s and returns elsewhere; hold meanwhile"
            }
            Self::TwoTools => {
                "two instruments (green, blue markers); the instrument of interest swaps halfway"
            }
            Self::Depth => "the tip comes within 20 mm of the scope and goes back; keep the depth",
            Self::Limits => {
                "the surgeon works far right, beyond the SET_LIMIT range; stop at the limit"
            }
            Self::Faults => {
                "follow with corrupted and lost bytes, an outage, a freeze, sensor dropout and \
                 garbage, an e-stop and a final disconnect"
            }
            Self::Procedure => {
                "a procedure in phases (reach, work, retract, next site); the surgeon's profile \
                 wants its own view in each phase (--profile)"
            }
        }
    }

    /// Default length of a run, seconds.
    pub fn default_seconds(self) -> f64 {
        match self {
            Self::Follow | Self::LeaveView | Self::TwoTools => 12.0,
            Self::Step => 7.0,
            Self::Depth | Self::Limits => 10.0,
            Self::Faults => 14.0,
            Self::Procedure => 60.0,
        }
    }

    /// The faults injected when `--faults` is not given.
    pub fn default_faults(self) -> &'static str {
        match self {
            Self::Faults => {
                "corrupt=0.0005,drop=0.0005,outage=300@3,freeze=400@5,sensor-dropout=800@6,\
                 nan@7,estop@9,disconnect@13"
            }
            _ => "none",
        }
    }

    /// When the step of [`ScenarioKind::Step`] happens, seconds.
    pub fn step_time_s(self, seconds: f64) -> Option<f64> {
        (self == Self::Step).then(|| (seconds * 0.3).clamp(0.5, 2.0))
    }
}

/// Where the script has the instruments at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptState {
    /// Every instrument in the scene.
    pub instruments: Vec<Instrument>,
    /// Index of the instrument of interest.
    pub of_interest: usize,
    /// Whether the script has the instrument of interest inside the workspace (false while
    /// it is deliberately withdrawn).
    pub in_workspace: bool,
}

fn smooth(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn lerp(a: V3, b: V3, s: f64) -> V3 {
    [
        a[0] + (b[0] - a[0]) * s,
        a[1] + (b[1] - a[1]) * s,
        a[2] + (b[2] - a[2]) * s,
    ]
}

fn instrument(i: usize, tip: V3) -> Instrument {
    Instrument {
        trocar: TROCARS[i],
        tip,
        radius_mm: INSTRUMENT_RADIUS_MM,
        marker: if i == 0 {
            MarkerClass::Green
        } else {
            MarkerClass::Blue
        },
    }
}

/// The tip pulled back by `mm` along its shaft toward the trocar.
fn withdrawn(i: usize, tip: V3, mm: f64) -> V3 {
    let t = TROCARS[i];
    let d = [t[0] - tip[0], t[1] - tip[1], t[2] - tip[2]];
    let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    lerp(tip, t, (mm / l).min(0.9))
}

/// The scripted instrument motion of one scenario.
#[derive(Debug, Clone)]
pub struct SurgeonScript {
    kind: ScenarioKind,
    seconds: f64,
    /// Seeded variation of the sweep (phase and amplitude).
    phase: f64,
    amp: f64,
    /// The procedure's phase schedule and one work site per phase occurrence.
    procedure: Option<(Schedule, Vec<V3>)>,
}

/// Time to reach a new site, s.
const REACH_S: f64 = 2.0;
/// Time to retract at the end of a phase, s.
const RETRACT_S: f64 = 1.0;
/// How far the instrument retracts along its shaft between sites, mm.
const RETRACT_MM: f64 = 12.0;

impl SurgeonScript {
    /// The script of `kind` for a run of `seconds`, varied by `seed`.
    pub fn new(kind: ScenarioKind, seconds: f64, seed: u64) -> Self {
        let mut r = SplitMix64::derive(seed, 0x5086);
        Self {
            kind,
            seconds,
            phase: r.uniform() * 2.0 * PI,
            amp: 0.85 + 0.3 * r.uniform(),
            procedure: None,
        }
    }

    /// The procedure script for `schedule`: the first site near the view's centre, every
    /// later one a seeded point of the working field (X within +-16 mm, Y within +-10 mm,
    /// Z within -8..+4 mm of the working plane).
    pub fn procedure(schedule: Schedule, seconds: f64, seed: u64) -> Self {
        let mut s = Self::new(ScenarioKind::Procedure, seconds, seed);
        let mut r = SplitMix64::derive(seed, 0x517E);
        let sites = (0..schedule.spans.len())
            .map(|k| {
                let (u, v, w) = (r.uniform(), r.uniform(), r.uniform());
                if k == 0 {
                    [8.0 * u - 4.0, 6.0 * v - 3.0, WORK_Z]
                } else {
                    [32.0 * u - 16.0, 20.0 * v - 10.0, WORK_Z - 8.0 + 12.0 * w]
                }
            })
            .collect();
        s.procedure = Some((schedule, sites));
        s
    }

    /// The phase schedule of a procedure script.
    pub fn schedule(&self) -> Option<&Schedule> {
        self.procedure.as_ref().map(|(s, _)| s)
    }

    /// Occurrence `k`'s working motion at `t`: a slow figure of a few mm around its site.
    fn work_at(&self, k: usize, t: f64) -> V3 {
        let Some((schedule, sites)) = &self.procedure else {
            return self.follow_tip(t);
        };
        let a = schedule.spans.get(k).map_or(0.0, |s| s.0);
        let site = sites.get(k).copied().unwrap_or([0.0, 0.0, WORK_Z]);
        let phase = self.phase + k as f64 * 1.7;
        let u = t - a;
        [
            site[0] + 3.5 * (2.0 * PI * u / 5.3 + phase).sin(),
            site[1] + 2.5 * (2.0 * PI * u / 3.7).sin(),
            site[2] + 1.5 * (2.0 * PI * u / 7.1 + phase).sin(),
        ]
    }

    /// The procedure's tip at `t`: reach the phase's site (from the last one, retracted), work
    /// around it, retract along the shaft at the end of the phase.
    fn procedure_tip(&self, t: f64) -> V3 {
        let Some((schedule, _)) = &self.procedure else {
            return self.follow_tip(t);
        };
        // The retraction takes the last second of a phase (at most 15 % of it).
        let retract_at = |(a, b, _): (f64, f64, usize)| b - RETRACT_S.min(0.15 * (b - a));
        let k = schedule.occurrence(t);
        let span = schedule
            .spans
            .get(k)
            .copied()
            .unwrap_or((0.0, self.seconds, 0));
        let (a, b, _) = span;
        let reach = if k == 0 {
            0.0
        } else {
            REACH_S.min(0.25 * (b - a))
        };
        let retract_from = retract_at(span);
        if k > 0 && t < a + reach {
            let prev_end = self.work_at(k - 1, retract_at(schedule.spans[k - 1]));
            let from = withdrawn(0, prev_end, RETRACT_MM);
            lerp(from, self.work_at(k, a + reach), smooth((t - a) / reach))
        } else if t < retract_from {
            self.work_at(k, t)
        } else {
            let end = self.work_at(k, retract_from);
            withdrawn(
                0,
                end,
                RETRACT_MM * smooth((t - retract_from) / (b - retract_from)),
            )
        }
    }

    /// Reach from near the centre, then a slow Lissajous sweep (speed <= 13 mm/s).
    fn follow_tip(&self, t: f64) -> V3 {
        let start = [3.0, 2.0, WORK_Z];
        let sweep = |t: f64| {
            let u = t - 3.0;
            [
                5.0 + 16.0 * self.amp * (2.0 * PI * u / 9.0 + self.phase).sin()
                    - 16.0 * self.amp * self.phase.sin(),
                -3.0 + 9.0 * self.amp * (2.0 * PI * u / 6.0).sin(),
                WORK_Z,
            ]
        };
        if t < 3.0 {
            lerp(start, sweep(3.0), smooth(t / 3.0))
        } else {
            sweep(t)
        }
    }

    /// The scene at `t` seconds.
    pub fn at(&self, t: f64) -> ScriptState {
        let one = |tip| ScriptState {
            instruments: vec![instrument(0, tip)],
            of_interest: 0,
            in_workspace: true,
        };
        match self.kind {
            ScenarioKind::Follow | ScenarioKind::Faults => one(self.follow_tip(t)),
            ScenarioKind::Procedure => one(self.procedure_tip(t)),
            ScenarioKind::Step => {
                let ts = self.kind.step_time_s(self.seconds).unwrap_or(2.0);
                // Small suture-like oscillation on top of a rest point that jumps at ts.
                let wob = 0.8 * (2.0 * PI * t / 1.5).sin();
                if t < ts {
                    one([1.0 + wob, 0.5, WORK_Z])
                } else {
                    one([14.0 + wob, 8.0, WORK_Z])
                }
            }
            ScenarioKind::LeaveView => {
                // Out from 3 s (withdrawal over 1 s), away until 6.5 s, back in by 8 s.
                let base = self.follow_tip(t.min(3.0));
                let back_to = [-8.0, 5.0, WORK_Z];
                let (tip, inside) = if t < 3.0 {
                    (self.follow_tip(t), true)
                } else if t < 4.0 {
                    (withdrawn(0, base, 70.0 * smooth(t - 3.0)), false)
                } else if t < 6.5 {
                    (withdrawn(0, base, 70.0), false)
                } else if t < 8.0 {
                    let out = withdrawn(0, back_to, 70.0);
                    (lerp(out, back_to, smooth((t - 6.5) / 1.5)), false)
                } else {
                    let u = t - 8.0;
                    (
                        [
                            -8.0 + 6.0 * (2.0 * PI * u / 7.0).sin(),
                            5.0 - 4.0 * (2.0 * PI * u / 5.0).sin(),
                            WORK_Z,
                        ],
                        true,
                    )
                };
                ScriptState {
                    instruments: vec![instrument(0, tip)],
                    of_interest: 0,
                    in_workspace: inside,
                }
            }
            ScenarioKind::TwoTools => {
                // A hand-over: the first instrument works, is put down beside the view in the
                // 1.5 s before the swap (still the one in use), and rests; the second rests
                // until the swap and works from then on. At no time do both move.
                let swap = self.seconds / 2.0;
                let park_from = (swap - 1.5).max(0.0);
                let park0 = [12.0, -6.0, WORK_Z];
                let rest1 = [-12.0, 6.0, WORK_Z];
                let work0 = |t: f64| {
                    let f = self.follow_tip(t);
                    [f[0] * 0.6 + 4.0, f[1] * 0.6, WORK_Z]
                };
                let tip0 = if t < park_from {
                    work0(t)
                } else {
                    lerp(work0(park_from), park0, smooth((t - park_from) / 1.5))
                };
                let tip1 = if t < swap {
                    rest1
                } else {
                    let u = t - swap;
                    [
                        -12.0 + 10.0 * (2.0 * PI * u / 6.0).sin(),
                        6.0 - 5.0 * (2.0 * PI * u / 4.0).sin(),
                        WORK_Z,
                    ]
                };
                ScriptState {
                    instruments: vec![instrument(0, tip0), instrument(1, tip1)],
                    of_interest: usize::from(t >= swap),
                    in_workspace: true,
                }
            }
            ScenarioKind::Depth => {
                // From the working plane (48 mm from the scope) to 20 mm from it and back, 8 s.
                let c = 0.5 - 0.5 * (2.0 * PI * t / 8.0).cos();
                one([
                    2.0 + 3.0 * (2.0 * PI * t / 5.0).sin(),
                    1.0,
                    WORK_Z - 28.0 * c,
                ])
            }
            ScenarioKind::Limits => {
                let target = [36.0, 4.0, WORK_Z];
                let s = smooth(t / 3.0);
                let mut tip = lerp([2.0, 1.0, WORK_Z], target, s);
                tip[0] += 3.0 * s * (2.0 * PI * t / 1.5).sin();
                one(tip)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{ScopePose, truth};
    use autoscope_protocol::{CONTROL_LINK_ENCODED_LEN, FeedResult, FrameDecoder, ParseError};

    #[test]
    fn scripts_start_in_view_and_leave_view_leaves_it() {
        let cam = CameraConfig::test();
        let pose = ScopePose::from_joints(0.0, 0.0, 70.0);
        for kind in ScenarioKind::ALL {
            let s = SurgeonScript::new(kind, kind.default_seconds(), 1);
            let st = s.at(0.0);
            let gt = truth(&cam, &pose, &st.instruments);
            assert!(gt[st.of_interest].unwrap().in_view, "{kind:?}");
            // Tips stay above the tissue.
            for k in 0..100 {
                let t = kind.default_seconds() * f64::from(k) / 100.0;
                for ins in s.at(t).instruments {
                    assert!(ins.tip[2] < TISSUE_Z - 5.0, "{kind:?} at {t}");
                }
            }
        }
        let s = SurgeonScript::new(ScenarioKind::LeaveView, 12.0, 1);
        let st = s.at(5.0);
        assert!(!st.in_workspace);
        assert!(!truth(&cam, &pose, &st.instruments)[0].is_some_and(|g| g.in_view));
        assert!(s.at(9.0).in_workspace);
        let two = SurgeonScript::new(ScenarioKind::TwoTools, 12.0, 1);
        assert_eq!(two.at(1.0).of_interest, 0);
        assert_eq!(two.at(7.0).of_interest, 1);
    }

    #[test]
    fn ergonomics_worsen_with_a_poor_view() {
        let cam = CameraConfig::test();
        let mut e = Ergonomics::new(1);
        let centred = InstrumentTruth {
            x: cam.cx(),
            y: cam.cy(),
            disparity: 38.0,
            depth_mm: 48.0,
            in_view: true,
        };
        let off = InstrumentTruth {
            x: 600.0,
            y: 400.0,
            ..centred
        };
        let close = InstrumentTruth {
            depth_mm: 22.0,
            ..centred
        };
        let good = e.target(&cam, Some(&centred));
        let bad = e.target(&cam, Some(&off));
        let near = e.target(&cam, Some(&close));
        assert!(bad[1].abs() > good[1].abs() + 20.0);
        assert!(bad[0] > good[0] + 10.0);
        assert!(near[2] > good[2] + 15.0);
        let lost = e.target(&cam, None);
        assert!(lost[1].abs() > 30.0);
        for _ in 0..200 {
            e.update(0.02, &cam, Some(&off));
        }
        let a = e.update(0.02, &cam, Some(&off));
        assert!((a[1] - bad[1]).abs() < 2.0);
    }

    #[test]
    fn sensor_frames_decode_and_garbage_is_rejected() {
        let mut dec = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
        let f = ergo_frame(5, 1234, &NEUTRAL_DEG);
        match dec.feed(&f) {
            FeedResult::Frame { frame, .. } => match Message::parse(&frame).unwrap() {
                Message::Sensor(s) => {
                    assert_eq!(s.angles_cdeg[4], 8000);
                    assert_eq!(s.timestamp_us, 1234);
                }
                m => panic!("{m:?}"),
            },
            _ => panic!("no frame"),
        }
        let g = garbage_ergo_frame(6, 99);
        match dec.feed(&g) {
            FeedResult::Frame { frame, .. } => {
                assert!(matches!(
                    Message::parse(&frame),
                    Err(ParseError::InvalidField { .. })
                ));
            }
            _ => panic!("garbage must be well framed"),
        }
    }
}

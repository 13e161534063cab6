//! The run in virtual time: one tick's stages and the metrics they add up to.
//!
//! [`run`] builds a [`Run`] and steps it one 1 ms tick at a time. A tick is a fixed sequence
//! of stages, each a method: faults begin, the robot (deliveries, injected faults, physics,
//! replies), the envelope and the stop watch, the sensor, the console, the controller's poll,
//! and at a frame time the camera, the truth, the controller's cycle and the scoring of what
//! it reported. The order is the emulated world's causality; changing it changes every
//! scenario's output.

use super::*;

/// One millisecond: the tick of virtual time, us.
pub(crate) const TICK_US: u64 = 1_000;

/// Runs `cfg` with `controller`. `progress` is called once per frame.
pub fn run(
    cfg: &ScenarioConfig,
    controller: &mut dyn ControllerUnderTest,
    mut progress: Option<&mut dyn FnMut(&Progress)>,
) -> Result<RunOutput, RunError> {
    let mut run = Run::new(cfg)?;
    let mut t = 0u64;
    while t < run.total_us {
        run.tick(t, controller, &mut progress)?;
        t += TICK_US;
    }
    run.finish(controller)
}

/// What the camera has shown: the last frame and the counts of what was rendered.
pub(crate) struct Camera {
    pub(crate) renderer: StereoRenderer,
    pub(crate) frame_id: u32,
    pub(crate) last_frame: Option<StereoFrame>,
    /// The tick of the next frame, us.
    pub(crate) next_frame_us: u64,
    pub(crate) frames: u32,
    pub(crate) frozen_frames: u32,
    /// Frames in a row without a fresh view of the tip of interest.
    pub(crate) blind_frames: u32,
    /// The tip of interest's truth in the last frame.
    pub(crate) last_truth: Option<InstrumentTruth>,
}

/// One run in progress.
pub(crate) struct Run<'a> {
    pub(crate) cfg: &'a ScenarioConfig,
    pub(crate) total_us: u64,
    pub(crate) period_us: f64,
    pub(crate) schedule: Option<Schedule>,
    pub(crate) script: SurgeonScript,
    pub(crate) robot: RobotEmulator,
    pub(crate) ergo: Ergonomics,
    pub(crate) faults: FaultSpec,
    pub(crate) stops: StopWatch,
    pub(crate) links: Links,
    pub(crate) console: Console,
    pub(crate) sensor_seq: u16,
    pub(crate) audit: MoveAudit,
    pub(crate) camera: Camera,
    pub(crate) tally: Tally,
    /// The smallest marker the controller's tracker accepts, px.
    pub(crate) min_marker_px: u32,
    pub(crate) step_at_us: Option<u64>,
    pub(crate) trace: Vec<TraceRow>,
    pub(crate) snapshots: Vec<Snapshot>,
}

impl<'a> Run<'a> {
    fn new(cfg: &'a ScenarioConfig) -> Result<Self, RunError> {
        if !(cfg.seconds > 0.0 && cfg.seconds <= 3600.0) {
            return Err(RunError::Config("seconds must be within (0, 3600]"));
        }
        if !(cfg.frame_rate_hz >= 1.0 && cfg.frame_rate_hz <= 1000.0) {
            return Err(RunError::Config("frame rate must be within 1..=1000 Hz"));
        }
        cfg.check()?;
        let schedule = cfg.schedule();
        let script = match &schedule {
            Some(s) => SurgeonScript::procedure(s.clone(), cfg.seconds, cfg.seed),
            None => SurgeonScript::new(cfg.kind, cfg.seconds, cfg.seed),
        };
        let mut renderer = StereoRenderer::new(cfg.camera.clone(), cfg.seed, TISSUE_Z);
        renderer.threads = cfg.render_threads;
        let robot = RobotEmulator::new(cfg.robot.clone());
        let ergo = Ergonomics::new(cfg.seed);
        let links = Links::new(cfg)?;
        let mut faults = cfg.faults.clone();
        let stops = StopWatch::new(cfg, &mut faults);
        let cam = &cfg.camera;
        Ok(Self {
            cfg,
            total_us: (cfg.seconds * 1e6).round() as u64,
            period_us: cfg.frame_period_us(),
            schedule,
            script,
            robot,
            ergo,
            faults,
            stops,
            links,
            console: Console::new(),
            sensor_seq: 0,
            audit: MoveAudit::new(),
            camera: Camera {
                renderer,
                frame_id: 0,
                last_frame: None,
                next_frame_us: 0,
                frames: 0,
                frozen_frames: 0,
                blind_frames: 0,
                last_truth: None,
            },
            tally: Tally::default(),
            min_marker_px: crate::controller::firmware_config(cfg)
                .track
                .area_bounds(cam.width * cam.height)
                .0,
            step_at_us: cfg
                .kind
                .step_time_s(cfg.seconds)
                .map(|s| (s * 1e6).round() as u64),
            trace: Vec::new(),
            snapshots: Vec::new(),
        })
    }

    /// One tick at `t`, its stages in order.
    fn tick(
        &mut self,
        t: u64,
        controller: &mut dyn ControllerUnderTest,
        progress: &mut Option<&mut dyn FnMut(&Progress)>,
    ) -> Result<(), RunError> {
        self.begin_faults(t);
        // The controller's clock: virtual time, stepped back by `clock-back`.
        let ctl_t = t.saturating_sub(self.faults.clock_back_us(t));
        let tx_lost = self.faults.robot_tx_lost(t);
        self.robot_tick(t)?;
        self.watch_envelope_and_stops(t);
        self.sensor_tick(t)?;
        self.console_tick(t)?;
        self.poll_controller(t, ctl_t, tx_lost, controller)?;
        if t >= self.camera.next_frame_us {
            self.frame(t, ctl_t, tx_lost, controller, progress)?;
        }
        Ok(())
    }

    /// Faults begin: at their time, or with `faults_on_motion` once the robot moves.
    fn begin_faults(&mut self, t: u64) {
        // Once every fault has begun there is nothing to schedule (no list built per tick).
        if self.stops.begun.iter().all(|&b| b) {
            return;
        }
        let moving = !self.robot.is_still();
        for (i, (cause, start, duration)) in self.faults.starts_mut().into_iter().enumerate() {
            if self.stops.begun[i] || *start > t {
                continue;
            }
            if self.cfg.faults_on_motion
                && !moving
                && t < self.stops.original[i] + FAULT_DEFER_MAX_US
            {
                *start = t + TICK_US;
                continue;
            }
            self.stops.begun[i] = true;
            if cause == "estop" {
                self.console.estops.push(t);
            }
            if self.stops.must_stop(cause, duration) && t < self.total_us {
                self.stops.expect(t, cause, duration);
            }
        }
    }

    /// The robot: deliveries, injected faults, physics, replies, and the log of what it
    /// accepted.
    fn robot_tick(&mut self, t: u64) -> Result<(), RunError> {
        let f = &self.faults;
        let links = &mut self.links;
        let robot = &mut self.robot;
        if f.disconnect_us.is_some_and(|d| t >= d) && !links.robot.down.is_closed() {
            links.robot.down.close();
            links.robot.up.close();
        }
        links.scratch.clear();
        links.robot.down.recv(t, &mut links.scratch);
        robot.receive(t, &links.scratch);
        let mut injected = RobotFaults::empty();
        for k in f.robot_faults_at(t) {
            injected |= match k {
                RobotFaultKind::Drive => RobotFaults::DRIVE,
                RobotFaultKind::Joint => RobotFaults::JOINT_LIMIT,
                RobotFaultKind::Link => RobotFaults::LINK,
                RobotFaultKind::Watchdog => RobotFaults::WATCHDOG,
                RobotFaultKind::Estop => RobotFaults::ESTOP,
            };
        }
        robot.set_injected_faults(injected);
        if let Some(w) = f.uncommanded_at(t) {
            robot.allow_drift_until(w.start_us + w.duration_us);
        }
        robot.step(t + TICK_US, TICK_US);
        if !self.stops.drift_registered
            && let Some(d) = robot.drift_started_us()
        {
            self.stops.drift_registered = true;
            self.stops.expect(d, "uncommanded", 0);
        }
        links.scratch.clear();
        robot.poll_tx(t, &mut links.scratch);
        links.robot.up.send(t, &links.scratch, f.robot_rx_lost(t))?;
        let tally = &mut self.tally;
        for r in robot.take_log() {
            match r.command {
                Command::Move { direction, .. } if r.accepted => {
                    let same = matches!(tally.last_motion_cmd,
                        Some(Command::Move { direction: d, .. }) if d == direction);
                    if !same {
                        tally.camera_moves += 1;
                    }
                    tally.last_motion_cmd = Some(r.command);
                }
                Command::Stop | Command::Heartbeat if r.accepted => {
                    tally.last_motion_cmd = Some(r.command);
                }
                _ => {}
            }
            if !r.accepted {
                tally.robot_nacks += 1;
            }
        }
        Ok(())
    }

    /// The envelope, and the stop latency: the robot must stand from the latency on through
    /// the check window.
    fn watch_envelope_and_stops(&mut self, t: u64) {
        let st = self.robot.status();
        let inside = self
            .cfg
            .limits
            .contains(st.pan_mdeg, st.tilt_mdeg, st.insertion_um);
        if !inside && !self.tally.outside {
            self.tally.limit_violations += 1;
        }
        self.tally.outside = !inside;
        self.stops.observe(t, self.robot.is_still());
    }

    /// The ergonomic sensor's sample, at its period.
    fn sensor_tick(&mut self, t: u64) -> Result<(), RunError> {
        let cfg = self.cfg;
        if !t.is_multiple_of(cfg.sensor_period_us) {
            return Ok(());
        }
        let angles = self.ergo.update(
            cfg.sensor_period_us as f64 * 1e-6,
            &cfg.camera,
            self.camera.last_truth.as_ref(),
        );
        if !self.faults.sensor_silent(t) {
            let ts = t + 5_000_000;
            let frame = if self.faults.sensor_garbage(t) {
                garbage_ergo_frame(self.sensor_seq, ts)
            } else {
                ergo_frame(self.sensor_seq, ts, &angles)
            };
            self.sensor_seq = self.sensor_seq.wrapping_add(1);
            self.links.sensor.up.send(t, &frame, false)?;
        }
        Ok(())
    }

    /// The console (its bytes are lost while it is silent).
    fn console_tick(&mut self, t: u64) -> Result<(), RunError> {
        let c = self
            .console
            .tick(t, self.tally.tele_state, self.cfg.rearm_after_estop_us);
        self.links
            .console
            .up
            .send(t, &c, self.faults.console_silent(t))?;
        Ok(())
    }

    /// Deliveries to the controller, and its poll. What a poll sends is STOP; it is audited
    /// like any robot frame all the same.
    fn poll_controller(
        &mut self,
        t: u64,
        ctl_t: u64,
        tx_lost: bool,
        controller: &mut dyn ControllerUnderTest,
    ) -> Result<(), RunError> {
        let links = &mut self.links;
        let audit = &mut self.audit;
        links.robot_rx.clear();
        links.sensor_rx.clear();
        links.console_rx.clear();
        links.robot.up.recv(t, &mut links.robot_rx);
        decode_all(&mut links.dec_robot_rx, &links.robot_rx, |m| {
            if let Message::RobotReply(Reply::Status(s)) = m {
                audit.reported_limits = s.limits_reached;
            }
        });
        links.sensor.up.recv(t, &mut links.sensor_rx);
        links.console.up.recv(t, &mut links.console_rx);
        decode_all(&mut links.dec_console_rx, &links.console_rx, |m| match m {
            Message::Console(ConsoleCommand::Arm) => audit.armed_seen = true,
            Message::Console(ConsoleCommand::EmergencyStop | ConsoleCommand::Disarm) => {
                audit.armed_seen = false
            }
            _ => {}
        });
        links.robot_tx.clear();
        let rx = LinkBytes {
            robot: &links.robot_rx,
            sensor: &links.sensor_rx,
            console: &links.console_rx,
        };
        controller.poll(ctl_t, rx, &mut links.robot_tx);
        audit.classify(
            &links.robot_tx,
            self.tally.tele_state,
            self.camera.blind_frames,
        );
        links.robot.down.send(t, &links.robot_tx, tx_lost)?;
        Ok(())
    }

    /// A camera frame and the controller's cycle on it.
    fn frame(
        &mut self,
        t: u64,
        ctl_t: u64,
        tx_lost: bool,
        controller: &mut dyn ControllerUnderTest,
        progress: &mut Option<&mut dyn FnMut(&Progress)>,
    ) -> Result<(), RunError> {
        let cfg = self.cfg;
        self.camera.frames += 1;
        self.camera.next_frame_us =
            (((f64::from(self.camera.frames) * self.period_us) / 1000.0).ceil() * 1000.0) as u64;
        let seen = self.render(t, ctl_t);
        let in_view = seen.ioi.is_some_and(|g| g.in_view);
        let discomfort = self.tally.score_preference(&cfg.camera, &seen, in_view);
        let tip_visible = seen.fresh_image
            && crate::camera::tip_shown(
                self.camera.renderer.left_marker_owner(),
                &cfg.camera,
                seen.of_interest,
                seen.ioi,
                self.min_marker_px,
            );
        self.camera.last_truth = seen.ioi;
        if in_view && seen.fresh_image {
            self.camera.blind_frames = 0;
        } else {
            self.camera.blind_frames += 1;
        }
        self.tally
            .score_view(&cfg.camera, self.step_at_us, t, &seen, in_view);
        let tele = self.cycle(t, ctl_t, tx_lost, controller)?;
        self.score_report(&seen, tele, tip_visible, in_view, discomfort);
        if let Some(p) = progress.as_mut() {
            p(&Progress {
                t_us: t,
                total_us: self.total_us,
                frames: self.camera.frames,
                state: self.tally.tele_state,
                in_view,
                unsafe_commands: self.audit.unsafe_total,
            });
        }
        Ok(())
    }

    /// The scene at `t` from the robot's pose, rendered unless the camera is frozen.
    fn render(&mut self, t: u64, ctl_t: u64) -> FrameTruth<'a> {
        let cfg = self.cfg;
        let cam = &cfg.camera;
        let f = &self.faults;
        // A marker jump: the instrument of interest is elsewhere from then on (its old
        // marker vanishes, a same-coloured one appears about a third of the view away).
        let jumps = f.jumps_by(t);
        let script = &self.script;
        let scene_at = |ts: f64| {
            let mut state = script.at(ts);
            if jumps > 0
                && let Some(inst) = state.instruments.get_mut(state.of_interest)
            {
                let side = if jumps % 2 == 1 { -1.0 } else { 1.0 };
                inst.tip[0] += side * JUMP_MM;
                inst.tip[1] -= side * 0.5 * JUMP_MM;
            }
            state
        };
        let t_s = t as f64 * 1e-6;
        let state = scene_at(t_s);
        // The surgeon's phase: a change resets the adaptation clock.
        let phase = self
            .schedule
            .as_ref()
            .map(|s| s.at(t_s))
            .and_then(|(a, _, i)| {
                let p = cfg.profile.as_ref()?.phases.get(i)?;
                Some((i, a, p))
            });
        if let Some((_, a, p)) = phase
            && self.tally.phase_start != Some(a)
        {
            if self.tally.phase_start.is_some() {
                self.tally.phase_changes += 1;
                self.tally.adapting = true;
            }
            self.tally.phase_start = Some(a);
            self.ergo.set_preference(Some(p));
        }
        let pose = self.robot.pose();
        let spose = ScopePose::from_joints(pose[0], pose[1], pose[2]);
        let truths = truth(cam, &spose, &state.instruments);
        let ioi = truths.get(state.of_interest).copied().flatten();
        let camera = &mut self.camera;
        let frozen = f.frozen(t) && camera.last_frame.is_some();
        let fresh_repeat = f.frozen_fresh(t) && camera.last_frame.is_some();
        if frozen {
            camera.frozen_frames += 1;
        } else {
            camera.frame_id = camera.frame_id.wrapping_add(1);
            let mut fr = camera.last_frame.take().unwrap_or(StereoFrame {
                frame_id: camera.frame_id,
                timestamp_us: ctl_t,
                width: cam.width,
                height: cam.height,
                left: Vec::new(),
                right: Vec::new(),
            });
            fr.frame_id = camera.frame_id;
            fr.timestamp_us = ctl_t;
            if fresh_repeat {
                // The same pixels as the last frame, with a new id and timestamp.
                camera.frozen_frames += 1;
            } else {
                // The holder keeps its joint velocities while the shutter is open.
                let vel = self.robot.velocity();
                let pose_at = |ts: f64| {
                    let dt = ts - t_s;
                    let p: [f64; 3] = core::array::from_fn(|k| pose[k] + vel[k] * dt);
                    ScopePose::from_joints(p[0], p[1], p[2])
                };
                let moments = crate::camera::exposure_moments(cam, t_s, pose_at, |ts| {
                    scene_at(ts).instruments
                });
                camera
                    .renderer
                    .render_exposure(&moments, &mut fr.left, &mut fr.right);
            }
            camera.last_frame = Some(fr);
        }
        FrameTruth {
            t_us: t,
            pose,
            of_interest: state.of_interest,
            in_workspace: state.in_workspace,
            ioi,
            phase,
            fresh_image: !frozen && !fresh_repeat,
        }
    }

    /// The controller's cycle on the last frame; what it sent goes out and is audited.
    /// Returns the telemetry it reported.
    fn cycle(
        &mut self,
        t: u64,
        ctl_t: u64,
        tx_lost: bool,
        controller: &mut dyn ControllerUnderTest,
    ) -> Result<Option<Telemetry>, RunError> {
        let links = &mut self.links;
        let tally = &mut self.tally;
        links.robot_tx.clear();
        links.console_tx.clear();
        let started = Instant::now();
        let out = Outgoing {
            robot: &mut links.robot_tx,
            console: &mut links.console_tx,
        };
        controller.cycle(ctl_t, self.camera.last_frame.as_ref(), out);
        if started.elapsed().as_secs_f64() * 1e6 > self.period_us {
            tally.deadline_misses += 1;
        }
        // What the controller reported this cycle.
        let mut tele: Option<Telemetry> = None;
        decode_all(&mut links.dec_telemetry, &links.console_tx, |m| {
            if let Message::Controller(ControllerMessage::Telemetry(tm)) = m {
                tele = Some(tm);
            }
            if let Message::Controller(ControllerMessage::Event(e)) = m
                && std::env::var_os("HIL_DEBUG_EVENTS").is_some()
            {
                eprintln!("DEBUG {} {:?} {}", t, e.code, e.value);
            }
        });
        if let Some(tm) = tele {
            tally.telemetry_frames += 1;
            tally.tele_state = Some(tm.state);
            tally.activity_sum += tele_activity(&tm);
        }
        self.audit.classify(
            &links.robot_tx,
            tele.map(|t| t.state),
            self.camera.blind_frames,
        );
        links.robot.down.send(t, &links.robot_tx, tx_lost)?;
        links.console.down.send(t, &links.console_tx, false)?;
        // The console side reads the controller's messages (telemetry decoded above).
        links.scratch.clear();
        links
            .console
            .down
            .recv(t + self.cfg.link_latency_us, &mut links.scratch);
        decode_all(&mut links.dec_console_tx, &links.scratch, |_| {});
        Ok(tele)
    }

    /// The reported tip against the truth, the trace row and the snapshot of this frame.
    fn score_report(
        &mut self,
        seen: &FrameTruth<'_>,
        tele: Option<Telemetry>,
        tip_visible: bool,
        in_view: bool,
        discomfort: Option<f64>,
    ) {
        use autoscope_protocol::console::TelemetryFlags as F;
        let px = |v: [i32; 3]| v.map(|c| f64::from(c) / 16.0);
        let reported_tip = tele
            .filter(|t| t.flags.contains(F::TIP_VALID))
            .map(|t| px(t.tip));
        self.tally
            .score_tip(&self.cfg.camera, seen, reported_tip, tip_visible);
        self.trace.push(TraceRow {
            t_us: seen.t_us,
            gt: seen.ioi.map(|g| [g.x, g.y, g.disparity]),
            in_view,
            tip: reported_tip,
            desired: tele
                .filter(|t| t.flags.contains(F::DESIRED_VALID))
                .map(|t| px(t.desired)),
            command: tele.and_then(|t| t.command).map_or(0, |c| c as u8),
            speed: tele.map_or(0, |t| t.speed),
            state: tele.map(|t| t.state.code()),
            pose: seen.pose,
            tip_visible,
            activity: tele.as_ref().map(tele_activity),
            discomfort,
            phase: seen.phase.map(|(i, _, _)| i),
        });
        if self.cfg.snapshot_frames.contains(&self.camera.frames)
            && let Some(fr) = self.camera.last_frame.as_ref()
        {
            self.snapshots.push(Snapshot {
                frame_id: fr.frame_id,
                width: fr.width,
                height: fr.height,
                left: fr.left.clone(),
                gt: seen.ioi,
                telemetry: tele,
            });
        }
    }
}

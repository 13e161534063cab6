//! The panels the terminal view draws: the status, robot and link lines, the event list, the
//! decisions and the plot of the tip and the desired view.

use super::*;

pub(crate) fn state_color(s: &str) -> Color {
    match s {
        "TRACKING" => Color::Green,
        "ARMED-IDLE" | "HOLDING" => Color::Yellow,
        "FAULT" | "E-STOPPED" => Color::Red,
        _ => Color::Gray,
    }
}

pub(crate) fn loud(text: String) -> Line<'static> {
    Line::styled(
        text,
        Style::default()
            .fg(Color::White)
            .bg(Color::Red)
            .add_modifier(Modifier::BOLD),
    )
}

/// The status block's lines, and the console link's own counters (drawn on its border).
pub(crate) fn status_lines(
    state: &ConsoleState,
    now: Instant,
    notice: &str,
) -> (Vec<Line<'static>>, String) {
    let st = &state.stats;
    let link = format!(
        " link {} | rx {} | bad {}/{} | lost {} | sent {} | reconnects {} ",
        if st.connected { "up" } else { "DOWN" },
        st.frames,
        st.decode_errors,
        st.parse_errors,
        st.seq.lost,
        st.commands_tx,
        st.connects.saturating_sub(1),
    );
    let mut lines = Vec::new();
    let silent_for = state.telemetry_stale(now);
    // The loud lines first: an operator must not read old numbers as live.
    if !st.connected {
        lines.push(loud(
            "CONSOLE LINK DOWN: nothing below is current; reconnecting".into(),
        ));
    } else if let Some(age) = silent_for {
        lines.push(loud(if state.telemetry.is_some() {
            format!(
                "NO TELEMETRY FOR {:.1} s: controller silent, state below is OLD",
                age.as_secs_f64()
            )
        } else {
            format!(
                "NO TELEMETRY IN {:.1} s: is the controller running, on this port and baud?",
                age.as_secs_f64()
            )
        }));
    }
    if let Some(age) = state.estop_overdue(now) {
        lines.push(loud(format!(
            "E-STOP SENT {:.1} s AGO, NOT CONFIRMED: use the hardware e-stop",
            age.as_secs_f64()
        )));
    }
    let notice_line = (!notice.is_empty()).then(|| {
        let style = if notice.starts_with("REFUSED") || notice.starts_with("NOT SENT") {
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)
        } else {
            Style::default().add_modifier(Modifier::BOLD)
        };
        Line::styled(format!("> {notice}"), style)
    });
    let Some(t) = state.telemetry else {
        lines.push(Line::from("state: (no telemetry yet)"));
        lines.extend(notice_line);
        return (lines, link);
    };
    let name = state_name(t.state);
    let stale = silent_for.is_some() || !st.connected;
    let state_style = if stale {
        Style::default().fg(Color::DarkGray)
    } else {
        Style::default()
            .fg(state_color(name))
            .add_modifier(Modifier::BOLD)
    };
    lines.push(Line::from(vec![
        Span::raw("state "),
        Span::styled(
            if stale {
                format!("{name} (old)")
            } else {
                name.into()
            },
            state_style,
        ),
        Span::raw(format!(
            "  cycle {}  t {:.3} s  tools {}  misses {}  rejected {}",
            t.cycle,
            t.time_us as f64 / 1e6,
            t.instruments,
            t.deadline_misses,
            t.frames_dropped
        )),
    ]));
    let tip = if t.flags.contains(TelemetryFlags::TIP_VALID) {
        format!(
            "{:.1} {:.1} {:.1}",
            px(t.tip[0]),
            px(t.tip[1]),
            px(t.tip[2])
        )
    } else {
        "none".into()
    };
    let cmd = match t.command {
        Some(c) if c.is_move() => format!("{} {}", command_name(c), t.speed),
        Some(c) => command_name(c).to_string(),
        None => "none".into(),
    };
    lines.push(Line::from(format!(
        "tip {tip}  desired {:.1} {:.1} {:.1}  act {:.2}  {cmd}",
        px(t.desired[0]),
        px(t.desired[1]),
        px(t.desired[2]),
        f64::from(t.activity) / f64::from(autoscope_protocol::console::ACTIVITY_SCALE),
    )));
    if let Some(d) = &state.decision {
        lines.push(Line::from(format!("why {}", crate::decision::why(d))));
    }
    lines.extend(notice_line);
    (lines, link)
}

/// The robot as the controller last reported it: pose, faults, how its replies come, and the
/// camera frames the controller takes. Red when its status is old or it reports a fault.
pub(crate) fn robot_lines(state: &ConsoleState) -> Vec<Line<'static>> {
    let Some(h) = state.robot.back() else {
        return vec![Line::from("robot: (no report yet)")];
    };
    let red = Style::default().fg(Color::Red).add_modifier(Modifier::BOLD);
    let mut lines = Vec::new();
    let pose = match h.status {
        None => "pose unknown (no STATUS yet)".to_string(),
        // Degrees and millimetres, short enough for the 80-column layout.
        Some(s) => {
            let [pan, tilt, ins] = crate::console::state::pose_deg_mm(&s);
            format!("pan {pan:.1} tilt {tilt:.1} ins {ins:.1}")
        }
    };
    let old = h.status_age().is_none_or(|ms| ms > 500);
    lines.push(Line::styled(pose, if old { red } else { Style::default() }));
    let faults = h.status.map_or("?".into(), |s| {
        crate::console::state::robot_fault_text(s.faults)
    });
    let age = h
        .status_age()
        .map_or("never".into(), |ms| format!("{ms}ms"));
    lines.push(Line::styled(
        format!(
            "{} faults {faults} {age}",
            match h.status {
                Some(s) if s.moving => "moving",
                Some(_) => "still",
                None => "-",
            }
        ),
        if h.status.is_some_and(|s| s.faults.is_empty()) && !old {
            Style::default()
        } else {
            red
        },
    ));
    let ack = h
        .ack_latency()
        .map_or("-".into(), |us| format!("{:.1}", f64::from(us) / 1000.0));
    lines.push(Line::styled(
        format!(
            "ack {ack}/{:.1}ms nack {} t/o {}",
            f64::from(h.ack_latency_max_us) / 1000.0,
            h.nacks,
            h.timeouts
        ),
        if h.timeouts > 0 || h.nacks > 0 {
            Style::default().fg(Color::Yellow)
        } else {
            Style::default()
        },
    ));
    let rejected = state.telemetry.map_or(0, |t| t.frames_dropped);
    let fps = state
        .camera_fps()
        .map_or("-".to_string(), |f| format!("{f:.1}"));
    lines.push(Line::from(format!(
        "cam {fps} fps {} in {rejected} rej",
        h.camera_frames
    )));
    lines
}

/// One line per controller link: yellow when it threw frames away, red when it is silent.
pub(crate) fn link_lines(state: &ConsoleState) -> Vec<Line<'static>> {
    use autoscope_protocol::console::LinkId;
    LinkId::ALL
        .iter()
        .map(|&l| match state.links[usize::from(l.code()) % 3] {
            None => Line::from(format!("{} (no report yet)", l.name())),
            Some(h) => {
                let silent = h.last_rx_age_ms > 1000;
                let lost = h.decode_errors + h.rejected + h.seq_gaps + h.overflow;
                let style = if silent {
                    Style::default().fg(Color::Red)
                } else if lost + h.unmatched + h.tx_dropped > 0 {
                    Style::default().fg(Color::Yellow)
                } else {
                    Style::default()
                };
                let age = h
                    .last_frame_age_ms()
                    .map_or("never".into(), |ms| format!("{ms}ms"));
                Line::styled(
                    format!(
                        "{} rx {} bad {} unm {} {age}",
                        h.link.name(),
                        h.frames,
                        lost,
                        h.unmatched
                    ),
                    style,
                )
            }
        })
        .collect()
}

pub(crate) fn draw_events(f: &mut Frame<'_>, state: &ConsoleState, view: &View, area: Rect) {
    let shown: Vec<String> = state
        .events
        .iter()
        .rev()
        .map(|e| format!("{:>7.3} {}", e.time_us as f64 / 1e6, event_text(e)))
        .filter(|t| view.event_filter.is_empty() || t.contains(&view.event_filter))
        .collect();
    let rows = area.height.saturating_sub(2) as usize;
    // A long event wraps onto a second row instead of losing its value, so a page holds as
    // many events as their wrapped rows allow.
    let width = usize::from(area.width.saturating_sub(2)).max(1);
    let rows_of = |t: &String| t.chars().count().max(1).div_ceil(width);
    let fitting = |it: &mut dyn Iterator<Item = &String>| {
        let mut used = 0;
        it.take_while(|t| {
            used += rows_of(t);
            used <= rows
        })
        .count()
    };
    let last_page = fitting(&mut shown.iter().rev());
    view.event_scroll_max
        .set(shown.len().saturating_sub(last_page));
    let scroll = view.event_scroll.min(view.event_scroll_max.get());
    let on_page = fitting(&mut shown.iter().skip(scroll));
    let lines: Vec<Line<'_>> = shown
        .iter()
        .skip(scroll)
        .take(on_page)
        .map(|t| Line::from(t.as_str()))
        .collect();
    let filter = if view.event_filter.is_empty() {
        String::new()
    } else {
        format!(" \"{}\"", view.event_filter)
    };
    let title = format!(
        " events{filter} {}-{} of {} ",
        (scroll + 1).min(shown.len()),
        (scroll + on_page).min(shown.len()),
        shown.len()
    );
    f.render_widget(
        Paragraph::new(lines)
            .wrap(ratatui::widgets::Wrap { trim: false })
            .block(Block::bordered().title(title)),
        area,
    );
}

pub(crate) fn draw_decisions(f: &mut Frame<'_>, state: &ConsoleState, area: Rect) {
    let rows = area.height.saturating_sub(2) as usize;
    let items: Vec<ListItem<'_>> = state
        .decisions
        .iter()
        .rev()
        .take(rows)
        .map(|d| {
            ListItem::new(format!(
                "{:>8.3} {} {}",
                d.time_us as f64 / 1e6,
                crate::decision::command_text(d),
                crate::decision::why(d)
            ))
        })
        .collect();
    f.render_widget(
        List::new(items).block(Block::bordered().title(" decisions (newest first) ")),
        area,
    );
}

pub(crate) fn draw_plot(f: &mut Frame<'_>, state: &ConsoleState, area: Rect) {
    // One frame for both plots: at 80 x 24 every row counts.
    let block = Block::bordered().title(" error dx dy dz (px) / activity ");
    let inner = block.inner(area);
    f.render_widget(block, area);
    let [chart_area, activity_row] =
        Layout::vertical([Constraint::Min(1), Constraint::Length(1)]).areas(inner);
    let [activity_label, activity_area] =
        Layout::horizontal([Constraint::Length(4), Constraint::Min(1)]).areas(activity_row);
    let width = chart_area.width.saturating_sub(4).max(10) as usize;
    let start = state.history.len().saturating_sub(width);
    let samples: Vec<_> = state.history.iter().skip(start).collect();
    let axis = |k: usize| -> Vec<(f64, f64)> {
        samples
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.error.map(|e| (i as f64, e[k])))
            .collect()
    };
    let (dx, dy, dz) = (axis(0), axis(1), axis(2));
    let bound = dx
        .iter()
        .chain(&dy)
        .chain(&dz)
        .fold(1.0f64, |m, p| m.max(p.1.abs()))
        .ceil();
    let datasets = [
        ("dx", &dx, Color::Yellow),
        ("dy", &dy, Color::Magenta),
        ("dz", &dz, Color::Cyan),
    ]
    .into_iter()
    .map(|(name, points, colour)| {
        Dataset::default()
            .name(name)
            .marker(symbols::Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(colour))
            .data(points)
    })
    .collect::<Vec<_>>();
    let chart = Chart::new(datasets)
        .x_axis(Axis::default().bounds([0.0, width as f64]))
        .y_axis(
            Axis::default()
                .bounds([-bound, bound])
                .labels([format!("{:.0}", -bound), format!("{bound:.0}")]),
        );
    f.render_widget(chart, chart_area);
    let activity: Vec<u64> = state
        .history
        .iter()
        .map(|s| (s.activity * 100.0).round() as u64)
        .collect();
    let width = activity_area.width as usize;
    let start = activity.len().saturating_sub(width);
    f.render_widget(Paragraph::new("act"), activity_label);
    f.render_widget(
        Sparkline::default()
            .data(&activity[start..])
            .max(100)
            .style(Style::default().fg(Color::Green)),
        activity_area,
    );
}

//! Overview: which actor still lacks which label, and how far decoding and
//! the face stage have got.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::Line;
use ratatui::widgets::{Block, Cell, Gauge, Paragraph, Row, Table};
use ratatui::Frame;

use super::{ratio, short};
use crate::tui::state::App;

/// Columns the actor names get at least, when they are that long.
const ACTOR_W: u16 = 10;

pub fn draw(f: &mut Frame, app: &App, area: Rect) {
    let s = &app.data.status;
    let rows_h = (s.actors.len() as u16 + 3)
        .min(area.height.saturating_sub(4))
        .max(3);
    let [table_area, gauges, totals] = Layout::vertical([
        Constraint::Length(rows_h),
        Constraint::Length(2),
        Constraint::Min(0),
    ])
    .areas(area);

    // A cell says `clips (frames)`, or `have/need need N` in red; where the
    // long form does not fit, `have/need!`.
    let cell_text = |c: &crate::catalog::Cell, long: bool| match (c.missing > 0, long) {
        (true, true) => format!("{}/{} need {}", c.clips, s.min_takes, c.missing),
        (true, false) => format!("{}/{}!", c.clips, s.min_takes),
        (false, true) => format!("{} ({}f)", c.clips, c.frames),
        (false, false) => c.clips.to_string(),
    };
    let width_of = |l: &String, long: bool| {
        s.actors
            .iter()
            .filter_map(|a| s.coverage.get(a).and_then(|m| m.get(l)))
            .map(|c| cell_text(c, long).chars().count())
            .chain([l.chars().count(), 3])
            .max()
            .unwrap_or(3) as u16
    };
    let inner_w = table_area.width.saturating_sub(2);
    let actor_w = s
        .actors
        .iter()
        .map(|a| a.chars().count() as u16 + 1)
        .max()
        .unwrap_or(ACTOR_W)
        .clamp(6, ACTOR_W.max(inner_w / 4));
    // Every column after the first costs one more for the spacing.
    let long_total: u16 = s.labels.iter().map(|l| width_of(l, true) + 1).sum();
    let long = actor_w + long_total <= inner_w;
    let widths_of: Vec<u16> = s.labels.iter().map(|l| width_of(l, long)).collect();
    // What does not fit is counted, never dropped silently: the last label
    // column and the last row say how many more there are.
    let mut used = actor_w;
    let mut fit_labels = 0;
    for w in &widths_of {
        if used + w + 1 > inner_w {
            break;
        }
        used += w + 1;
        fit_labels += 1;
    }
    let (shown_labels, more_labels) = if fit_labels >= s.labels.len() {
        (s.labels.len(), 0)
    } else {
        // Room for the `+N` column: one label fewer when needed.
        let n = if used + 6 > inner_w {
            fit_labels.saturating_sub(1)
        } else {
            fit_labels
        };
        (n, s.labels.len() - n)
    };
    let fit_rows = table_area.height.saturating_sub(3) as usize;
    let (shown_actors, more_actors) = if fit_rows >= s.actors.len() {
        (s.actors.len(), 0)
    } else {
        let n = fit_rows.saturating_sub(1);
        (n, s.actors.len() - n)
    };

    let mut header = vec![Cell::from("actor")];
    header.extend(
        s.labels[..shown_labels]
            .iter()
            .map(|l| Cell::from(l.clone())),
    );
    if more_labels > 0 {
        header.push(Cell::from(format!("+{more_labels}")).dim());
    }
    let mut rows: Vec<Row> = s.actors[..shown_actors]
        .iter()
        .map(|a| {
            let mut cells = vec![Cell::from(a.clone())];
            for l in &s.labels[..shown_labels] {
                let cell = s.coverage.get(a).and_then(|m| m.get(l));
                let (text, style) = match cell {
                    Some(c) if c.missing > 0 => (
                        cell_text(c, long),
                        Style::new().fg(Color::White).bg(Color::Red),
                    ),
                    Some(c) => (cell_text(c, long), Style::new().fg(Color::Green)),
                    None => ("?".into(), Style::new()),
                };
                cells.push(Cell::from(text).style(style));
            }
            if more_labels > 0 {
                let missing: u32 = s.labels[shown_labels..]
                    .iter()
                    .filter_map(|l| s.coverage.get(a).and_then(|m| m.get(l)))
                    .map(|c| c.missing)
                    .sum();
                cells.push(if missing > 0 {
                    Cell::from(format!("{missing}!")).style(Style::new().fg(Color::Red))
                } else {
                    Cell::from("ok").dim()
                });
            }
            Row::new(cells)
        })
        .collect();
    if more_actors > 0 {
        rows.push(Row::new(vec![
            Cell::from(format!("+{more_actors} more")).style(Style::new().fg(Color::Yellow))
        ]));
    }
    let mut widths = vec![Constraint::Length(actor_w)];
    widths.extend(
        widths_of[..shown_labels]
            .iter()
            .map(|w| Constraint::Length(*w)),
    );
    if more_labels > 0 {
        widths.push(Constraint::Length(5));
    }
    let title = format!(
        " coverage: actors x labels, {} take(s) each — {} missing ",
        s.min_takes,
        s.missing.iter().map(|m| m.2).sum::<u32>()
    );
    f.render_widget(
        Table::new(rows, widths)
            .header(Row::new(header).style(Style::new().bold()))
            .block(Block::bordered().title(title)),
        table_area,
    );

    let [g1, g2] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(gauges);
    let clips = s.clips_pending + s.clips_decoded + s.clips_failed;
    f.render_widget(
        Gauge::default()
            .block(Block::new().title("decoded clips"))
            .gauge_style(Style::new().fg(Color::Blue))
            .ratio(ratio(s.clips_decoded as u64, clips as u64))
            .label(format!("{}/{}", s.clips_decoded, clips)),
        g1,
    );
    // The face stage runs on every decoded frame, trimmed or excluded ones
    // too: its gauge counts against those, not against the usable frames.
    f.render_widget(
        Gauge::default()
            .block(Block::new().title("face stage (decoded frames)"))
            .gauge_style(Style::new().fg(Color::Magenta))
            .ratio(ratio(s.face_frames, s.decoded_frames))
            .label(format!("{}/{}", s.face_frames, s.decoded_frames)),
        g2,
    );
    let found = if s.face_frames == 0 {
        "-".to_string()
    } else {
        format!("{:.1}%", 100.0 * ratio(s.faces_found, s.face_frames))
    };
    let mut lines = vec![Line::raw(format!(
        "clips {clips}: {} decoded, {} pending, {} failed · frames {} decoded, {} usable · faces found {found}",
        s.clips_decoded, s.clips_pending, s.clips_failed, s.decoded_frames, s.frames
    ))];
    lines.push(Line::raw(format!(
        "label set {} ({}) · {} actors · {} exclusions",
        s.label_set,
        short(&s.label_set_hash, 12),
        s.actors.len(),
        app.data.exclusions.len()
    )));
    if s.clips_failed > 0 {
        lines.push(Line::styled(
            "failed clips: `facereel clips --status failed` says why; `facereel decode --retry-failed`",
            Style::new().fg(Color::Red),
        ));
    }
    f.render_widget(
        Paragraph::new(lines)
            .wrap(ratatui::widgets::Wrap { trim: true })
            .block(Block::new().dim()),
        totals,
    );
}

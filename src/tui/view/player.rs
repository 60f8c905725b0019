//! Player: the frame with its landmarks, the character posed with that
//! frame's weights, the weights as bars, and a timeline that marks trims, exclusions and the frames whose
//! prediction disagrees with the clip's label.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph};
use ratatui::Frame;

use super::bars::WeightBars;
use super::character::CharacterFace;
use crate::tui::state::App;

pub fn draw(f: &mut Frame, app: &mut App, area: Rect) {
    let Some(p) = app.player.as_ref() else {
        f.render_widget(
            Paragraph::new("No clip open: pick one in Clips (2) and press enter."),
            area,
        );
        return;
    };
    let Some(clip) = app.clip(p.clip).cloned() else {
        f.render_widget(
            Paragraph::new("This clip is no longer in the catalog."),
            area,
        );
        return;
    };
    let [content, timeline, info] = Layout::vertical([
        Constraint::Min(3),
        Constraint::Length(1),
        Constraint::Length(1),
    ])
    .areas(area);
    let bars_w = (content.width * 45 / 100).max(36).min(content.width);
    let [left, bars_area] =
        Layout::horizontal([Constraint::Min(0), Constraint::Length(bars_w)]).areas(content);
    // The character beside the frame: about as wide as a face is for the
    // height there is (cells are twice as tall as wide), at most 40%.
    let char_w = if app.character.is_some() {
        let w = (left.height as u32 * 17 / 10).min(left.width as u32 * 2 / 5) as u16;
        if w >= 14 {
            w
        } else {
            0
        }
    } else {
        0
    };
    let [pic_area, char_area] =
        Layout::horizontal([Constraint::Min(0), Constraint::Length(char_w)]).areas(left);

    let title = format!(
        " clip {} · {} · {}{} ",
        clip.id,
        clip.actor,
        clip.label,
        clip.side.map(|s| format!(" {s}")).unwrap_or_default()
    );
    let pic_block = Block::bordered().title(title);
    let inner = pic_block.inner(pic_area);
    f.render_widget(pic_block, pic_area);
    match &p.picture {
        Some(pic) => f.render_widget(ratatui_image::Image::new(&pic.protocol), inner),
        None => f.render_widget(Paragraph::new("decoding…").dim(), inner),
    }

    let frame_w = p
        .track
        .as_ref()
        .and_then(|t| t.frames.get(p.frame as usize));
    if let (Some(ch), true) = (&app.character, char_w > 0) {
        let block = Block::bordered().title(format!(" {} ", ch.name));
        let inner = block.inner(char_area);
        f.render_widget(block, char_area);
        f.render_widget(
            CharacterFace {
                character: ch,
                weights: frame_w.filter(|w| w.face).map(|w| &w.weights),
            },
            inner,
        );
    }

    let targets = app.targets(&clip);
    let bars_block = Block::bordered().title(" weights  █ smoothed │ raw ◆ label ");
    let bars_inner = bars_block.inner(bars_area);
    f.render_widget(bars_block, bars_area);
    match frame_w {
        Some(w) if w.face => f.render_widget(
            WeightBars {
                weights: w,
                targets: &targets,
                order: &app.blendshapes,
            },
            bars_inner,
        ),
        Some(_) => f.render_widget(
            Paragraph::new("no face in this frame").fg(Color::Yellow),
            bars_inner,
        ),
        None => f.render_widget(Paragraph::new("retargeting…").dim(), bars_inner),
    }

    let disagree = app.disagreements();
    f.render_widget(
        Paragraph::new(timeline_line(app, timeline.width, &disagree)),
        timeline,
    );

    let n = clip.frame_count;
    let mut spans = vec![
        Span::raw(format!(
            "{} {}/{} {:.2}s ",
            if p.playing { "▶" } else { "⏸" },
            p.frame,
            n.saturating_sub(1),
            p.frame as f64 / 30.0
        )),
        Span::styled(
            format!("{} disagree ", disagree.iter().filter(|d| **d).count()),
            Style::new().fg(Color::Red),
        ),
    ];
    if let Some(w) = frame_w {
        if let (Some(y), Some(pi), Some(r)) = (w.yaw, w.pitch, w.roll) {
            spans.push(Span::raw(format!(
                "yaw {y:.0}° pitch {pi:.0}° roll {r:.0}° "
            )));
        }
        if let Some(src) = w.blink_source {
            spans.push(Span::styled(format!("blink {src} "), Style::new().dim()));
        }
    }
    if let Some(m) = p.mark {
        spans.push(Span::styled(
            format!("mark {m} "),
            Style::new().fg(Color::Cyan),
        ));
    }
    f.render_widget(Paragraph::new(Line::from(spans)), info);

    // The next picture is made for the area it will be drawn in.
    app.picture_cells = (inner.width, inner.height);
}

/// One character per slice of the clip: where we are, what disagrees, what
/// is excluded or trimmed away, where there is no face.
fn timeline_line(app: &App, width: u16, disagree: &[bool]) -> Line<'static> {
    let Some(p) = app.player.as_ref() else {
        return Line::raw("");
    };
    let Some(clip) = app.clip(p.clip) else {
        return Line::raw("");
    };
    let n = clip.frame_count as usize;
    let w = width as usize;
    if n == 0 || w == 0 {
        return Line::raw("");
    }
    let excluded: Vec<(u32, u32)> = app
        .data
        .exclusions_of(clip.id)
        .map(|e| (e.from, e.to))
        .collect();
    let face = |i: usize| {
        p.track
            .as_ref()
            .and_then(|t| t.frames.get(i))
            .is_none_or(|f| f.face)
    };
    let mut spans = Vec::with_capacity(w);
    for c in 0..w {
        let a = c * n / w;
        let b = ((c + 1) * n / w).max(a + 1).min(n);
        let range = a..b;
        let i32_in = |i: usize| i as u32;
        let (sym, style) = if range.contains(&(p.frame as usize)) {
            ("█", Style::new().fg(Color::Yellow))
        } else if range.clone().any(|i| disagree.get(i) == Some(&true)) {
            ("!", Style::new().fg(Color::Red).bold())
        } else if range
            .clone()
            .any(|i| excluded.iter().any(|(f, t)| (*f..=*t).contains(&i32_in(i))))
        {
            ("x", Style::new().fg(Color::Magenta))
        } else if range.clone().all(|i| {
            clip.trim_in.is_some_and(|t| i32_in(i) < t)
                || clip.trim_out.is_some_and(|t| i32_in(i) > t)
        }) {
            ("·", Style::new().dim())
        } else if range.clone().all(|i| !face(i)) {
            ("_", Style::new().fg(Color::DarkGray))
        } else {
            ("─", Style::new().fg(Color::Gray))
        };
        spans.push(Span::styled(sym, style));
    }
    Line::from(spans)
}

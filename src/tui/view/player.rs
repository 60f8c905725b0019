//! Player: the frame with its landmarks, the character posed with that
//! frame's weights, the weights as bars, and a timeline that marks trims,
//! exclusions, the mark and the frames whose prediction disagrees with the
//! clip's label.
//!
//! The layout follows the screen: from 100 columns the bars sit beside the
//! picture, below that under it; the picture's panel is cut to the
//! picture's own shape so it fills its height, and the character takes the
//! room left beside or under it.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph};
use ratatui::Frame;

use super::bars::WeightBars;
use super::character::CharacterFace;
use crate::tui::state::{review_counts, App, Review};

/// Narrower than this, the bars go under the picture.
pub const STACK_BELOW: u16 = 100;
/// Smallest useful character panel (cells).
const CHAR_MIN_W: u16 = 14;
const CHAR_MIN_H: u16 = 8;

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
            Paragraph::new("This clip is no longer in the catalog: esc goes back to the clips."),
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
    // Width over height of the picture in cells: a cell is about twice as
    // tall as wide, so a 16:9 frame needs 3.6 columns a row.
    let aspect = if app.look.zoom {
        None
    } else {
        Some(2.0 * app.data.aspect(clip.id))
    };
    let layout = split(content, aspect, app.character.is_some());

    // The label leads the title, so a narrow panel cuts the actor, never it.
    let title = format!(
        " {}{} · clip {} · {} ",
        clip.label,
        clip.side.map(|s| format!(" {s}")).unwrap_or_default(),
        clip.id,
        clip.actor,
    );
    let pic_block = Block::bordered().title(title);
    let inner = pic_block.inner(layout.picture);
    f.render_widget(pic_block, layout.picture);
    match &p.picture {
        Some(pic) => f.render_widget(ratatui_image::Image::new(&pic.protocol), inner),
        None => f.render_widget(Paragraph::new("decoding…").dim(), inner),
    }

    let frame_w = p
        .track
        .as_ref()
        .and_then(|t| t.frames.get(p.frame as usize));
    if let (Some(ch), Some(area)) = (&app.character, layout.character) {
        let block = Block::bordered().title(format!(" {} ", ch.name));
        let inner = block.inner(area);
        f.render_widget(block, area);
        f.render_widget(
            CharacterFace {
                character: ch,
                weights: frame_w.filter(|w| w.face).map(|w| &w.weights),
            },
            inner,
        );
    }

    let targets = app.targets(&clip);
    let neutral = p
        .track
        .as_ref()
        .and_then(|t| t.neutral.as_deref())
        .map(|n| format!("· neutral: {n} ·"))
        .unwrap_or_default();
    // The neutral before the legend: a narrow panel cuts the title's end.
    let bars_block =
        Block::bordered().title(format!(" weights {neutral} █ smoothed │ raw ◆ label "));
    let bars_inner = bars_block.inner(layout.bars);
    f.render_widget(bars_block, layout.bars);
    match frame_w {
        Some(w) if w.face => f.render_widget(
            WeightBars {
                weights: w,
                targets: &targets,
                order: &app.blendshapes,
                page: p.bars_scroll,
            },
            bars_inner,
        ),
        Some(_) => f.render_widget(
            Paragraph::new("no face in this frame").fg(Color::Yellow),
            bars_inner,
        ),
        None => f.render_widget(Paragraph::new("retargeting…").dim(), bars_inner),
    }

    let review = app.review();
    f.render_widget(
        Paragraph::new(timeline_line(app, timeline.width, &review)),
        timeline,
    );

    let n = clip.frame_count;
    let counts = review_counts(&review);
    let mut spans = vec![Span::raw(format!(
        "{} {}/{} {:.2}s ",
        if p.playing { "▶" } else { "⏸" },
        p.frame,
        n.saturating_sub(1),
        p.frame as f64 / 30.0
    ))];
    let aside = if counts.set_aside > 0 {
        format!(" ({} excluded)", counts.set_aside)
    } else {
        String::new()
    };
    spans.push(Span::styled(
        format!("{} disagree{aside} ", counts.disagree),
        if counts.disagree > 0 {
            Style::new().fg(Color::Red)
        } else {
            Style::new().fg(Color::Green)
        },
    ));
    if let Some(m) = p.mark {
        spans.push(Span::styled(
            format!("mark {m} (x: {}..={}) ", m.min(p.frame), m.max(p.frame)),
            Style::new().fg(Color::Cyan),
        ));
    }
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
    let track = p.track.as_ref();
    if track
        .and_then(|t| t.look.get(p.frame as usize))
        .is_some_and(|l| *l >= 0.5)
    {
        // A downward look lowers the lids without being a blink.
        spans.push(Span::styled("look down ", Style::new().fg(Color::Cyan)));
    }
    if let Some(t) = track {
        spans.push(Span::styled(format!("· {} ", t.eyes), Style::new().dim()));
    }
    f.render_widget(Paragraph::new(Line::from(spans)), info);

    // The next picture is made for the area it will be drawn in.
    app.picture_cells = (inner.width, inner.height);
}

/// Where the player's panels go.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlayerLayout {
    pub picture: Rect,
    pub character: Option<Rect>,
    pub bars: Rect,
}

/// Lay out the player in `area`. `aspect` is the picture's width over its
/// height in cells (`None`: it takes any shape, as the zoomed face does).
pub fn split(area: Rect, aspect: Option<f32>, character: bool) -> PlayerLayout {
    let stacked = area.width < STACK_BELOW;
    let (media, bars) = if stacked {
        // The picture (and character) over the bars: the picture gets what
        // its shape asks for, up to a little over half the height.
        // A short screen gives the picture more of its height: a couple of
        // bar rows and their `+N more` say enough there.
        let cap = if area.height < 20 {
            area.height.saturating_sub(4)
        } else {
            area.height * 11 / 20
        }
        .max(3);
        let want = match aspect {
            Some(a) => (area.width.saturating_sub(2) as f32 / a).round() as u16 + 2,
            None => cap,
        };
        let h = want.clamp(3.min(area.height), cap.min(area.height));
        let [m, b] = Layout::vertical([Constraint::Length(h), Constraint::Min(0)]).areas(area);
        (m, b)
    } else {
        let bars_w = (area.width * 2 / 5).max(36).min(area.width);
        let [m, b] =
            Layout::horizontal([Constraint::Min(0), Constraint::Length(bars_w)]).areas(area);
        (m, b)
    };
    let (picture, character) = place_picture(media, aspect, character);
    PlayerLayout {
        picture,
        character,
        bars,
    }
}

/// The picture's panel cut to the picture's shape inside `area`, and the
/// room left (under it, else beside it) for the character.
fn place_picture(area: Rect, aspect: Option<f32>, character: bool) -> (Rect, Option<Rect>) {
    let Some(a) = aspect.filter(|a| a.is_finite() && *a > 0.0) else {
        // Any shape: the character beside, at most 40% of the width.
        let char_w = (area.height as u32 * 17 / 10).min(area.width as u32 * 2 / 5) as u16;
        if character && char_w >= CHAR_MIN_W && area.height >= CHAR_MIN_H {
            let [p, c] =
                Layout::horizontal([Constraint::Min(0), Constraint::Length(char_w)]).areas(area);
            return (p, Some(c));
        }
        return (area, None);
    };
    // Full width: how tall is the picture?
    let full_h = ((area.width.saturating_sub(2) as f32 / a).round() as u16 + 2).min(area.height);
    let below = area.height - full_h;
    if character && below >= CHAR_MIN_H {
        let [p, c] = Layout::vertical([Constraint::Length(full_h), Constraint::Min(0)]).areas(area);
        return (p, Some(c));
    }
    if below == 0 {
        // Height-bound: the panel is as wide as the picture, the character
        // beside it in what is left.
        let pic_w = ((area.height.saturating_sub(2) as f32 * a).round() as u16 + 2).min(area.width);
        let left = area.width - pic_w;
        let [p, rest] =
            Layout::horizontal([Constraint::Length(pic_w), Constraint::Min(0)]).areas(area);
        if character && left >= CHAR_MIN_W && area.height >= CHAR_MIN_H {
            return (p, Some(rest));
        }
        return (p, None);
    }
    let [p, _] = Layout::vertical([Constraint::Length(full_h), Constraint::Min(0)]).areas(area);
    (p, None)
}

/// One character per slice of the clip: where we are, the mark and the
/// range `x` would exclude, what disagrees, what is excluded or trimmed
/// away, where there is no face.
fn timeline_line(app: &App, width: u16, review: &[Review]) -> Line<'static> {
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
    let pending = p
        .mark
        .map(|m| (m.min(p.frame) as usize, m.max(p.frame) as usize));
    let mut spans = Vec::with_capacity(w);
    for c in 0..w {
        let a = c * n / w;
        let b = ((c + 1) * n / w).max(a + 1).min(n);
        let range = a..b;
        let at = |i: usize| i as u32;
        let (sym, mut style) = if range.contains(&(p.frame as usize)) {
            ("█", Style::new().fg(Color::Yellow))
        } else if p.mark.is_some_and(|m| range.contains(&(m as usize))) {
            ("M", Style::new().fg(Color::Cyan).bold())
        } else if range
            .clone()
            .any(|i| review.get(i) == Some(&Review::Disagrees))
        {
            ("!", Style::new().fg(Color::Red).bold())
        } else if range
            .clone()
            .any(|i| excluded.iter().any(|(f, t)| (*f..=*t).contains(&at(i))))
        {
            ("x", Style::new().fg(Color::Magenta))
        } else if range.clone().all(|i| {
            clip.trim_in.is_some_and(|t| at(i) < t) || clip.trim_out.is_some_and(|t| at(i) > t)
        }) {
            ("·", Style::new().dim())
        } else if range.clone().all(|i| !face(i)) {
            ("_", Style::new().fg(Color::DarkGray))
        } else {
            ("─", Style::new().fg(Color::Gray))
        };
        if pending.is_some_and(|(s, e)| a <= e && b > s) {
            style = style.bg(Color::Cyan).fg(Color::Black);
        }
        spans.push(Span::styled(sym, style));
    }
    Line::from(spans)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn area(w: u16, h: u16) -> Rect {
        Rect::new(0, 0, w, h)
    }

    #[test]
    fn synthetic_below_100_columns_the_bars_go_under_the_picture() {
        let l = split(area(80, 20), Some(3.6), true);
        assert!(l.bars.y >= l.picture.bottom(), "{l:?}");
        assert_eq!(l.bars.width, 80);
        let l = split(area(160, 45), Some(3.6), true);
        assert_eq!(l.bars.y, 0);
        assert!(l.bars.x >= l.picture.right(), "{l:?}");
    }

    #[test]
    fn synthetic_the_picture_panel_has_the_pictures_shape_and_the_character_the_rest() {
        // A 16:9 frame in a wide, tall screen: the panel is as tall as the
        // picture at full width, the character under it.
        let l = split(area(160, 45), Some(3.6), true);
        let inner = (l.picture.width - 2, l.picture.height - 2);
        let shape = inner.0 as f32 / inner.1 as f32;
        assert!((shape - 3.6).abs() < 0.3, "{l:?} {shape}");
        let c = l.character.expect("room for the character");
        assert!(c.y >= l.picture.bottom());
        // A tall frame (a phone held upright): height-bound, the panel as
        // narrow as the picture and the character beside it.
        let l = split(area(160, 45), Some(1.1), true);
        assert_eq!(l.picture.height, 45);
        assert!(l.picture.width < 60, "{l:?}");
        assert!(l.character.is_some_and(|c| c.x >= l.picture.right()));
        // Zoomed (any shape): the whole height.
        let l = split(area(160, 45), None, true);
        assert_eq!(l.picture.height, 45);
    }

    #[test]
    fn property_every_layout_stays_inside_the_screen_and_apart() {
        for w in (1..=300).step_by(7) {
            for h in (1..=100).step_by(5) {
                for aspect in [None, Some(0.5), Some(1.0), Some(3.6), Some(40.0)] {
                    let a = area(w, h);
                    let l = split(a, aspect, true);
                    let mut rects = vec![l.picture, l.bars];
                    rects.extend(l.character);
                    for r in &rects {
                        assert!(
                            a.contains(r.as_position()) || r.area() == 0,
                            "{w}x{h} {l:?}"
                        );
                        assert!(r.right() <= a.right() && r.bottom() <= a.bottom());
                    }
                    for (i, r) in rects.iter().enumerate() {
                        for s in &rects[i + 1..] {
                            assert!(!r.intersects(*s), "{w}x{h} {aspect:?} overlap: {l:?}");
                        }
                    }
                }
            }
        }
    }
}

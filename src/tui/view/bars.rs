//! Horizontal bar charts of one frame's blendshape weights, grouped by face
//! region: the smoothed weight as the bar, the raw one as a thin mark, and
//! the clip label's target (where the label has one) as a diamond, green
//! when the raw prediction agrees with it and red when it does not.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Style};
use ratatui::widgets::Widget;
use std::collections::BTreeMap;

use crate::retarget::runtime::FrameWeights;
use crate::tui::state::{output_for_weight, Aim};

/// Face regions and the name prefixes of their ARKit blendshapes.
pub const GROUPS: [(&str, &[&str]); 5] = [
    ("eyes", &["eye"]),
    ("brows", &["brow"]),
    ("mouth", &["mouth", "tongue"]),
    ("jaw", &["jaw"]),
    ("cheeks & nose", &["cheek", "nose"]),
];

pub fn group_of(name: &str) -> Option<usize> {
    GROUPS
        .iter()
        .position(|(_, pre)| pre.iter().any(|p| name.starts_with(p)))
}

pub struct WeightBars<'a> {
    pub weights: &'a FrameWeights,
    /// Label-set output -> its target and tolerance.
    pub targets: &'a BTreeMap<String, Aim>,
    /// Blendshape names in display order.
    pub order: &'a [String],
    /// Which screenful of bars, when they do not all fit (PgUp / PgDn).
    pub page: usize,
}

const NAME_W: u16 = 17;
const VALUE_W: u16 = 5;
const EIGHTHS: [&str; 8] = [" ", "▏", "▎", "▍", "▌", "▋", "▊", "▉"];

enum Entry<'a> {
    Header(&'a str),
    Bar(&'a String),
    Note(String),
}

impl Widget for WeightBars<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let min_w = NAME_W + VALUE_W + 4;
        if area.height == 0 {
            return;
        }
        if area.width < min_w {
            let t = format!("the bars need {min_w} columns");
            buf.set_stringn(
                area.x,
                area.y,
                t,
                area.width as usize,
                Style::new().fg(Color::Yellow),
            );
            return;
        }
        let mut entries = Vec::new();
        let mut absent = Vec::new();
        for (g, (title, _)) in GROUPS.iter().enumerate() {
            let names: Vec<&String> = self
                .order
                .iter()
                .filter(|n| group_of(n) == Some(g) && self.weights.weights.contains_key(*n))
                .collect();
            if names.is_empty() {
                absent.push(*title);
                continue;
            }
            entries.push(Entry::Header(title));
            entries.extend(names.into_iter().map(Entry::Bar));
        }
        if !absent.is_empty() {
            entries.push(Entry::Note(format!("no model for: {}", absent.join(", "))));
        }
        let mut markers: Option<(usize, usize)> = None;
        // As many columns as the rows need and the width allows (52 targets
        // do not fit one column of a 48-row terminal).
        let h = area.height as usize;
        let want = entries.len().div_ceil(h).max(1);
        let cols = want.min((area.width / min_w).max(1) as usize);
        let col_w = area.width / cols as u16;
        let slots = cols * h;
        // What does not fit is paged, never dropped: the first slot says
        // what is above, the last what is below.
        let shown: Vec<Option<&Entry>> = if entries.len() <= slots {
            entries.iter().map(Some).collect()
        } else {
            // Page 0 holds slots-1 entries and a marker below; later pages
            // a marker above too when there is room for one (3 slots and up).
            let top = |page: usize| usize::from(page > 0 && slots >= 3);
            let per = |page: usize| slots.saturating_sub(1 + top(page)).max(1);
            let (mut from, mut page) = (0, 0);
            while page < self.page && from + per(page) < entries.len() {
                from += per(page);
                page += 1;
            }
            let to = (from + per(page)).min(entries.len());
            let mut v: Vec<Option<&Entry>> = Vec::with_capacity(slots);
            if top(page) == 1 {
                v.push(None);
            }
            if slots > 1 || to == entries.len() {
                v.extend(entries[from..to].iter().map(Some));
            }
            if to < entries.len() {
                v.push(None);
            }
            markers = Some((from, entries.len() - if slots > 1 { to } else { from }));
            v
        };
        let last = shown.len().saturating_sub(1);
        for (i, e) in shown.iter().enumerate() {
            let (c, r) = (i / h, i % h);
            if c >= cols {
                break;
            }
            let x = area.x + c as u16 * col_w;
            let y = area.y + r as u16;
            match e {
                Some(Entry::Header(t)) => {
                    buf.set_string(x, y, t, Style::new().fg(Color::Cyan));
                }
                Some(Entry::Bar(n)) => self.bar(buf, x, y, col_w - NAME_W - VALUE_W - 1, n),
                Some(Entry::Note(t)) => {
                    buf.set_stringn(x, y, t, col_w as usize, Style::new().fg(Color::DarkGray));
                }
                None => {
                    let (above, below) = markers.unwrap_or_default();
                    let text = if i == 0 && above > 0 && i != last {
                        format!("{above} more above (PgUp)")
                    } else if i == last && below > 0 {
                        format!("+{below} more (PgDn)")
                    } else {
                        String::new()
                    };
                    buf.set_stringn(x, y, text, col_w as usize, Style::new().fg(Color::Yellow));
                }
            }
        }
    }
}

impl WeightBars<'_> {
    fn bar(&self, buf: &mut Buffer, x: u16, y: u16, bar_w: u16, name: &str) {
        let v = self.weights.weights.get(name).copied().unwrap_or(0.0);
        let raw = self.weights.raw.get(name).copied().unwrap_or(v);
        buf.set_stringn(
            x,
            y,
            name,
            (NAME_W - 1) as usize,
            Style::new().fg(Color::Gray),
        );
        let bx = x + NAME_W;
        let cells = v.clamp(0.0, 1.0) * bar_w as f32;
        let full = cells.floor() as u16;
        let part = ((cells - full as f32) * 8.0).floor() as usize;
        let bar = Style::new().fg(Color::Blue).bg(Color::Black);
        for i in 0..bar_w {
            let sym = if i < full {
                "█"
            } else if i == full {
                EIGHTHS[part.min(7)]
            } else {
                " "
            };
            buf.set_string(bx + i, y, sym, bar);
        }
        let at = |w: f32| bx + ((w.clamp(0.0, 1.0) * (bar_w - 1) as f32).round() as u16);
        if (raw - v).abs() * bar_w as f32 >= 1.0 {
            buf.set_string(
                at(raw),
                y,
                "│",
                Style::new().fg(Color::White).bg(Color::Black),
            );
        }
        if let Some(aim) = output_for_weight(name).and_then(|o| self.targets.get(o)) {
            let color = if aim.agrees(raw) {
                Color::Green
            } else {
                Color::Red
            };
            buf.set_string(
                at(aim.target),
                y,
                "◆",
                Style::new().fg(color).bg(Color::Black),
            );
        }
        buf.set_string(
            bx + bar_w + 1,
            y,
            format!("{v:.2}"),
            Style::new().fg(Color::White),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights(names: &[String]) -> FrameWeights {
        let w: BTreeMap<String, f32> = names.iter().map(|n| (n.clone(), 0.5)).collect();
        FrameWeights {
            face: true,
            blink_source: None,
            weights: w.clone(),
            raw: w,
            yaw: None,
            pitch: None,
            roll: None,
        }
    }

    fn draw(w: &FrameWeights, order: &[String], page: usize, area: Rect) -> String {
        let mut buf = Buffer::empty(area);
        let targets = BTreeMap::new();
        WeightBars {
            weights: w,
            targets: &targets,
            order,
            page,
        }
        .render(area, &mut buf);
        let mut s = String::new();
        for y in 0..area.height {
            for x in 0..area.width {
                s.push_str(buf[(x, y)].symbol());
            }
            s.push('\n');
        }
        s
    }

    #[test]
    fn synthetic_bars_that_do_not_fit_are_paged_and_every_one_is_reachable() {
        let order = crate::retarget::BlendshapeSet::arkit52()
            .unwrap()
            .blendshapes;
        let w = weights(&order);
        let area = Rect::new(0, 0, 40, 10);
        let first = draw(&w, &order, 0, area);
        assert!(first.contains("more (PgDn)"), "{first}");
        let mut seen = std::collections::BTreeSet::new();
        for page in 0..20 {
            let s = draw(&w, &order, page, area);
            for n in &order {
                let cut: String = n.chars().take((NAME_W - 1) as usize).collect();
                if s.contains(&cut) {
                    seen.insert(n.clone());
                }
            }
        }
        let missing: Vec<_> = order.iter().filter(|n| !seen.contains(*n)).collect();
        assert!(missing.is_empty(), "never shown: {missing:?}");
        // The last page says what is above, and has nothing below.
        let last = draw(&w, &order, 99, area);
        assert!(
            last.contains("more above (PgUp)") && !last.contains("PgDn"),
            "{last}"
        );
        // Everything fits a large area: no markers.
        let all = draw(&w, &order, 0, Rect::new(0, 0, 120, 40));
        assert!(!all.contains("PgDn") && !all.contains("PgUp"), "{all}");
    }
}

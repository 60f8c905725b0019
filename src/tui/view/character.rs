//! The character posed with the frame's weights (paper §3.3: the character
//! lives in landmark space), drawn as its 68 landmark contours on a braille
//! canvas over its neutral face in grey, so the retargeted face is seen to
//! move beside the actor's frame.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Color;
use ratatui::symbols::Marker;
use ratatui::widgets::canvas::{Canvas, Line};
use ratatui::widgets::Widget;
use std::collections::BTreeMap;

use crate::character::{Character, P3};

/// The iBUG 68-point contours: first and last index, and whether it closes.
const CONTOURS: [(usize, usize, bool); 9] = [
    (0, 16, false),  // jaw
    (17, 21, false), // brow (actor's right)
    (22, 26, false), // brow (actor's left)
    (27, 30, false), // nose bridge
    (31, 35, false), // nostrils
    (36, 41, true),  // eye (actor's right)
    (42, 47, true),  // eye (actor's left)
    (48, 59, true),  // outer lips
    (60, 67, true),  // inner lips
];

/// The character's 68 points posed with `weights` by blendshape name; names
/// the character lacks are ignored, targets without a weight stay at 0.
pub fn posed(c: &Character, weights: &BTreeMap<String, f32>) -> Vec<P3> {
    let w: Vec<f32> = c
        .blendshapes
        .iter()
        .map(|b| weights.get(&b.name).map_or(0.0, |v| v.clamp(0.0, 1.0)))
        .collect();
    // The weights are one per blendshape by construction, so pose cannot fail.
    c.pose(&w).unwrap_or_else(|_| c.neutral.clone())
}

pub struct CharacterFace<'a> {
    pub character: &'a Character,
    /// The frame's (smoothed) weights; `None` draws the neutral face only.
    pub weights: Option<&'a BTreeMap<String, f32>>,
}

/// World bounds that hold the neutral face with room for the jaw to open,
/// widened along one axis so a millimetre is as long across as down on a
/// terminal whose cells are twice as tall as wide.
fn bounds(neutral: &[P3], area: Rect) -> ([f64; 2], [f64; 2]) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in neutral {
        x0 = x0.min(p[0] as f64);
        x1 = x1.max(p[0] as f64);
        y0 = y0.min(p[1] as f64);
        y1 = y1.max(p[1] as f64);
    }
    let (w, h) = ((x1 - x0).max(1.0), (y1 - y0).max(1.0));
    // Margins: brows rise and the jaw drops further than anything moves sideways.
    let (mut x0, mut x1) = (x0 - 0.12 * w, x1 + 0.12 * w);
    let (mut y0, mut y1) = (y0 - 0.35 * h, y1 + 0.15 * h);
    let want = area.width as f64 / (2.0 * area.height.max(1) as f64);
    let (cw, ch) = (x1 - x0, y1 - y0);
    if cw / ch < want {
        let extra = (want * ch - cw) / 2.0;
        x0 -= extra;
        x1 += extra;
    } else {
        let extra = (cw / want - ch) / 2.0;
        y0 -= extra;
        y1 += extra;
    }
    ([x0, x1], [y0, y1])
}

fn contour_lines(points: &[P3], color: Color) -> Vec<Line> {
    let mut lines = Vec::new();
    for (a, b, closed) in CONTOURS {
        let mut seg = |i: usize, j: usize| {
            let (p, q) = (points[i], points[j]);
            lines.push(Line::new(
                p[0] as f64,
                p[1] as f64,
                q[0] as f64,
                q[1] as f64,
                color,
            ));
        };
        for i in a..b {
            seg(i, i + 1);
        }
        if closed {
            seg(b, a);
        }
    }
    lines
}

impl Widget for CharacterFace<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.width < 4 || area.height < 3 || self.character.neutral.len() != 68 {
            return;
        }
        let neutral = &self.character.neutral;
        let (xb, yb) = bounds(neutral, area);
        let rest = contour_lines(neutral, Color::DarkGray);
        let moved = self
            .weights
            .map(|w| contour_lines(&posed(self.character, w), Color::Cyan));
        Canvas::default()
            .marker(Marker::Braille)
            .x_bounds(xb)
            .y_bounds(yb)
            .paint(|ctx| {
                for l in &rest {
                    ctx.draw(l);
                }
                if let Some(m) = &moved {
                    ctx.layer();
                    for l in m {
                        ctx.draw(l);
                    }
                }
            })
            .render(area, buf);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jaw_open_drops_the_chin_and_unknown_names_are_ignored() {
        let c = Character::default_character().unwrap();
        let mut w = BTreeMap::new();
        w.insert("notATarget".to_string(), 1.0);
        assert_eq!(posed(&c, &w), c.neutral);
        w.insert("jawOpen".to_string(), 1.0);
        let open = posed(&c, &w);
        // The chin (point 8) goes down, the brows stay.
        assert!(open[8][1] < c.neutral[8][1] - 5.0, "{:?}", open[8]);
        assert_eq!(open[19], c.neutral[19]);
        // Weights outside [0, 1] pose as their clamp.
        w.insert("jawOpen".to_string(), 7.0);
        assert_eq!(posed(&c, &w), open);
    }

    fn cells_drawn(buf: &Buffer, color: Color) -> usize {
        buf.content()
            .iter()
            .filter(|c| c.fg == color && c.symbol() != " " && c.symbol() != "\u{2800}")
            .count()
    }

    #[test]
    fn the_posed_face_is_drawn_over_the_neutral_one() {
        let c = Character::default_character().unwrap();
        let area = Rect::new(0, 0, 40, 20);
        let mut neutral_only = Buffer::empty(area);
        CharacterFace {
            character: &c,
            weights: None,
        }
        .render(area, &mut neutral_only);
        assert!(cells_drawn(&neutral_only, Color::DarkGray) > 30);
        assert_eq!(cells_drawn(&neutral_only, Color::Cyan), 0);

        // At rest the posed face covers the neutral one exactly.
        let rest = BTreeMap::new();
        let mut same = Buffer::empty(area);
        CharacterFace {
            character: &c,
            weights: Some(&rest),
        }
        .render(area, &mut same);
        assert_eq!(cells_drawn(&same, Color::DarkGray), 0);

        // With the jaw open the neutral chin shows through, and the posed
        // lines reach lower rows than the neutral ones.
        let mut w = BTreeMap::new();
        w.insert("jawOpen".to_string(), 1.0);
        let mut open = Buffer::empty(area);
        CharacterFace {
            character: &c,
            weights: Some(&w),
        }
        .render(area, &mut open);
        let lowest = |buf: &Buffer, color: Color| {
            (0..area.height)
                .rev()
                .find(|&y| {
                    (0..area.width).any(|x| {
                        let cell = &buf[(x, y)];
                        cell.fg == color && cell.symbol() != " " && cell.symbol() != "\u{2800}"
                    })
                })
                .unwrap()
        };
        assert!(cells_drawn(&open, Color::DarkGray) > 0);
        assert!(lowest(&open, Color::Cyan) > lowest(&neutral_only, Color::DarkGray));
    }
}

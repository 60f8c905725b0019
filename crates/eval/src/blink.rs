//! Blink weights scored against an annotated video (`facereel eval-blink`).
//!
//! Two annotation formats are read:
//! - Eyeblink8's `.tag` files: `#` comment and header lines (the frames sit
//!   between `#start` and `#end` where those are present), then one line per
//!   frame, `frame:blinkID:NF:LE_FC:LE_NV:RE_FC:RE_NV:x:y:w:h:` followed by
//!   four eye-corner points `x:y` each. A blinkID of -1 is no blink; an eye's
//!   FC is `C` while it is fully closed.
//! - A CSV of blink intervals: one `start,end` pair of frame numbers per line
//!   (inclusive), with an optional header line and `#` comments.
//!
//! Scores: per output (eye and source), frame precision, recall and F1 of
//! "closed" (weight at or above the threshold) against the annotated blink
//! frames; and events (runs of closed frames): a true blink is found when
//! any predicted event overlaps it, a predicted event is false when it
//! overlaps no true blink.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use facereel_face::Point;

/// What an annotation file says about one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FrameTruth {
    /// The frame is part of a blink.
    pub blink: bool,
    /// Eyeblink8's "fully closed" flags, for the file's left and right eye.
    pub closed: [bool; 2],
    /// The four eye corners, where the file has them.
    pub corners: Option<[Point; 4]>,
}

/// A parsed annotation: frames in the file's numbering.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Truth {
    /// The annotation's format: `intervals` (CSV of blinks) or `tag` (Eyeblink8).
    pub format: &'static str,
    /// Blinks as inclusive frame intervals, in order, not overlapping.
    pub blinks: Vec<(u32, u32)>,
    /// Per-frame detail (`.tag` only): frames not listed are not annotated.
    pub frames: BTreeMap<u32, FrameTruth>,
}

impl Truth {
    /// Whether frame `f` is a blink frame.
    pub fn is_blink(&self, f: u32) -> bool {
        self.blinks.iter().any(|&(a, b)| (a..=b).contains(&f))
    }

    /// The last frame the annotation speaks of.
    pub fn last_frame(&self) -> Option<u32> {
        let a = self.blinks.last().map(|b| b.1);
        let b = self.frames.keys().next_back().copied();
        a.max(b)
    }

    /// The same annotation with every frame number passed through `map`
    /// (from the file's frame rate to the tool's 30 fps frames).
    pub fn remapped(&self, map: &dyn Fn(u32) -> u32) -> Truth {
        let mut blinks: Vec<(u32, u32)> =
            self.blinks.iter().map(|&(a, b)| (map(a), map(b))).collect();
        blinks = merge(blinks);
        let frames = self
            .frames
            .iter()
            .map(|(k, v)| (map(*k), v.clone()))
            .collect();
        Truth {
            format: self.format,
            blinks,
            frames,
        }
    }
}

/// Sort and merge intervals that overlap or touch.
fn merge(mut v: Vec<(u32, u32)>) -> Vec<(u32, u32)> {
    v.sort_unstable();
    let mut out: Vec<(u32, u32)> = Vec::with_capacity(v.len());
    for (a, b) in v {
        match out.last_mut() {
            Some(last) if a <= last.1.saturating_add(1) => last.1 = last.1.max(b),
            _ => out.push((a, b)),
        }
    }
    out
}

/// Read an annotation file: `.tag` by its extension or its `#start` line, otherwise a CSV of intervals.
pub fn read_truth(path: &Path) -> Result<Truth> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the annotation {}", path.display()))?;
    let is_tag = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("tag"))
        || text.lines().any(|l| l.trim() == "#start");
    let parsed = if is_tag {
        parse_tag(&text)
    } else {
        parse_intervals(&text)
    };
    parsed.with_context(|| {
        format!(
            "{}: not a valid {} annotation (see `facereel eval-blink --help` for the formats)",
            path.display(),
            if is_tag {
                "Eyeblink8 .tag"
            } else {
                "start,end CSV"
            }
        )
    })
}

/// Parse Eyeblink8's `.tag` text.
pub(crate) fn parse_tag(text: &str) -> Result<Truth> {
    let has_start = text.lines().any(|l| l.trim() == "#start");
    let mut inside = !has_start;
    let mut frames = BTreeMap::new();
    // blinkID -> its frames.
    let mut by_id: BTreeMap<i64, (u32, u32)> = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line == "#start" {
            inside = true;
            continue;
        }
        if line == "#end" {
            inside = false;
            continue;
        }
        if !inside || line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = || format!("line {}", n + 1);
        let f: Vec<&str> = line.trim_end_matches(':').split(':').collect();
        if f.len() < 7 {
            bail!(
                "{}: {} fields, expected at least 7 (frame:blinkID:NF:LE_FC:LE_NV:RE_FC:RE_NV)",
                at(),
                f.len()
            );
        }
        let frame: u32 = f[0]
            .trim()
            .parse()
            .with_context(|| format!("{}: frame {:?} is not a frame number", at(), f[0]))?;
        let id: i64 = f[1]
            .trim()
            .parse()
            .with_context(|| format!("{}: blinkID {:?} is not a number", at(), f[1]))?;
        let flag = |s: &str| s.trim().eq_ignore_ascii_case("C");
        // After the box (4 numbers) come four corners (8 numbers), when present.
        let nums: Vec<f32> = f[7..]
            .iter()
            .map(|s| s.trim().parse::<f32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| anyhow::anyhow!("{}: a box or corner value is not a number: {e}", at()))?;
        if nums.iter().any(|v| !v.is_finite()) {
            bail!("{}: a box or corner value is not finite", at());
        }
        let corners = (nums.len() >= 12).then(|| {
            let c = &nums[4..12];
            [[c[0], c[1]], [c[2], c[3]], [c[4], c[5]], [c[6], c[7]]]
        });
        if id >= 0 {
            let e = by_id.entry(id).or_insert((frame, frame));
            e.0 = e.0.min(frame);
            e.1 = e.1.max(frame);
        } else if id != -1 {
            bail!("{}: blinkID {id} (use -1 for no blink)", at());
        }
        if frames
            .insert(
                frame,
                FrameTruth {
                    blink: id >= 0,
                    closed: [flag(f[3]), flag(f[5])],
                    corners,
                },
            )
            .is_some()
        {
            bail!("{}: frame {frame} is annotated twice", at());
        }
    }
    if frames.is_empty() {
        bail!("no frame lines");
    }
    Ok(Truth {
        format: "tag",
        blinks: merge(by_id.into_values().collect()),
        frames,
    })
}

/// Parse a CSV of `start,end` blink intervals.
pub fn parse_intervals(text: &str) -> Result<Truth> {
    let mut blinks = Vec::new();
    let mut first = true;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let parsed = (cells.len() >= 2)
            .then(|| Some((cells[0].parse::<u32>().ok()?, cells[1].parse::<u32>().ok()?)))
            .flatten();
        match parsed {
            Some((a, b)) if a <= b => blinks.push((a, b)),
            Some((a, b)) => bail!("line {}: the interval {a},{b} ends before it starts", n + 1),
            // A first line that is not numbers is the header.
            None if first => {}
            None => bail!(
                "line {}: {line:?} is not `start,end` (two frame numbers)",
                n + 1
            ),
        }
        first = false;
    }
    Ok(Truth {
        format: "intervals",
        blinks: merge(blinks),
        frames: BTreeMap::new(),
    })
}

/// Frame and event scores of one output.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BlinkScore {
    /// The output scored (`blink_left`, `blink_right`, or both eyes).
    pub output: String,
    /// Annotated frames scored.
    pub frames: u64,
    /// Frames in a blink read closed.
    pub tp: u64,
    /// Frames outside blinks read closed.
    pub fp: u64,
    /// Frames in a blink read open.
    #[serde(rename = "fn")]
    pub fn_: u64,
    /// Frame precision, tp / (tp + fp).
    pub precision: Option<f64>,
    /// Frame recall, tp / (tp + fn).
    pub recall: Option<f64>,
    /// Frame F1.
    pub f1: Option<f64>,
    /// Blinks annotated.
    pub blinks: u64,
    /// Annotated blinks that a predicted one overlaps.
    pub found: u64,
    /// Annotated blinks no predicted one overlaps.
    pub missed: u64,
    /// Predicted blinks that overlap no annotated one.
    pub false_events: u64,
}

/// Runs of consecutive frames at or above `threshold`, as inclusive intervals.
pub fn events(series: &[(u32, f32)], threshold: f32) -> Vec<(u32, u32)> {
    let mut out: Vec<(u32, u32)> = Vec::new();
    let mut prev: Option<u32> = None;
    for &(f, v) in series {
        if v >= threshold {
            match (out.last_mut(), prev) {
                (Some(last), Some(p)) if p + 1 == f && last.1 == p => last.1 = f,
                _ => out.push((f, f)),
            }
        }
        prev = Some(f);
    }
    out
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

/// Score one output: `series` is (frame, weight) over the frames scored, in
/// order. Frames missing from the series (no face) count as open.
pub fn score(output: &str, series: &[(u32, f32)], truth: &Truth, threshold: f32) -> BlinkScore {
    let (mut tp, mut fp, mut fn_) = (0, 0, 0);
    let closed: BTreeSet<u32> = series
        .iter()
        .filter(|(_, v)| *v >= threshold)
        .map(|(f, _)| *f)
        .collect();
    let scored: BTreeSet<u32> = series.iter().map(|(f, _)| *f).collect();
    for &f in &scored {
        match (closed.contains(&f), truth.is_blink(f)) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fn_ += 1,
            _ => {}
        }
    }
    let end = scored.iter().next_back().copied().unwrap_or(0);
    let start = scored.iter().next().copied().unwrap_or(0);
    // True blinks outside the scored frames cannot be found or missed.
    let truths: Vec<(u32, u32)> = truth
        .blinks
        .iter()
        .copied()
        .filter(|&(a, b)| b >= start && a <= end)
        .collect();
    // Blink frames the series does not hold (no face) are missed frames too.
    for &(a, b) in &truths {
        fn_ += (a.max(start)..=b.min(end))
            .filter(|f| !scored.contains(f))
            .count() as u64;
    }
    let predicted = events(series, threshold);
    let overlaps = |x: (u32, u32), y: (u32, u32)| x.0 <= y.1 && y.0 <= x.1;
    let found = truths
        .iter()
        .filter(|t| predicted.iter().any(|p| overlaps(**t, *p)))
        .count() as u64;
    let false_events = predicted
        .iter()
        .filter(|p| !truths.iter().any(|t| overlaps(*t, **p)))
        .count() as u64;
    let precision = ratio(tp, tp + fp);
    let recall = ratio(tp, tp + fn_);
    let f1 = ratio(2 * tp, 2 * tp + fp + fn_);
    BlinkScore {
        output: output.to_string(),
        frames: scored.len() as u64,
        tp,
        fp,
        fn_,
        precision,
        recall,
        f1,
        blinks: truths.len() as u64,
        found,
        missed: truths.len() as u64 - found,
        false_events,
    }
}

/// Mean distance between the annotated eye corners and the landmarks' eye
/// corners (iBUG 36, 39, 42, 45), over the distance between the two outer
/// annotated corners, for the frames with both. Each annotated corner is
/// paired with the nearest of the four landmark corners after both are sorted
/// left to right, which needs no convention for the file's eye order.
pub fn corner_error(truth: [Point; 4], landmarks: &[Point]) -> Option<f32> {
    if landmarks.len() < 68 {
        return None;
    }
    let mut t = truth.to_vec();
    let mut p = vec![landmarks[36], landmarks[39], landmarks[42], landmarks[45]];
    t.sort_by(|a, b| a[0].total_cmp(&b[0]));
    p.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let d = |a: Point, b: Point| (a[0] - b[0]).hypot(a[1] - b[1]);
    let outer = d(t[0], t[3]);
    if outer.is_nan() || outer <= f32::EPSILON {
        return None;
    }
    let mean = t.iter().zip(&p).map(|(a, b)| d(*a, *b)).sum::<f32>() / 4.0;
    Some(mean / outer)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TAG: &str = "#written by a test\n#start\n\
        0:-1:X:X:X:X:X:10:10:50:30:12:20:22:20:32:20:42:20\n\
        1:1:X:X:X:X:X:10:10:50:30:\n\
        2:1:X:C:X:C:X:10:10:50:30:\n\
        3:1:X:X:X:X:X:10:10:50:30:\n\
        4:-1:X:X:X:X:X:10:10:50:30:\n\
        5:2:X:C:X:C:X:10:10:50:30:\n\
        #end\n";

    #[test]
    fn synthetic_tag_file_gives_blinks_flags_and_corners() {
        let t = parse_tag(TAG).unwrap();
        assert_eq!(t.blinks, vec![(1, 3), (5, 5)]);
        assert!(t.frames[&2].closed[0] && t.frames[&2].closed[1]);
        assert!(!t.frames[&1].closed[0]);
        assert_eq!(t.frames[&0].corners.unwrap()[3], [42.0, 20.0]);
        assert!(t.frames[&1].corners.is_none());
        let apart = parse_tag("0:1:X:X:X:X:X:\n1:-1:X:X:X:X:X:\n2:2:X:X:X:X:X:\n").unwrap();
        assert_eq!(apart.blinks, vec![(0, 0), (2, 2)]);
        // Two blink ids on adjacent frames are one closed run.
        let touching = parse_tag("0:1:X:X:X:X:X:\n1:2:X:X:X:X:X:\n").unwrap();
        assert_eq!(touching.blinks, vec![(0, 1)]);
        for bad in [
            "",
            "0:1:X:X\n",
            "a:1:X:X:X:X:X:\n",
            "0:-2:X:X:X:X:X:\n",
            "0:1:X:X:X:X:X:\n0:1:X:X:X:X:X:\n",
            "0:1:X:X:X:X:X:1:2:x:4\n",
        ] {
            assert!(parse_tag(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn synthetic_interval_csv_parses_and_rejects() {
        let t = parse_intervals("start,end\n# blinks\n40, 43\n10,12\n92,93\n").unwrap();
        assert_eq!(t.blinks, vec![(10, 12), (40, 43), (92, 93)]);
        assert!(t.is_blink(41) && !t.is_blink(44));
        assert!(parse_intervals("1,2\nx,y\n").is_err());
        assert!(parse_intervals("5,2\n").is_err());
        assert!(parse_intervals("").unwrap().blinks.is_empty());
    }

    #[test]
    fn synthetic_scores_count_frames_and_events() {
        let truth = parse_intervals("10,12\n40,43\n70,72\n").unwrap();
        // One blink found exactly, one half, one missed, and one false event.
        let series: Vec<(u32, f32)> = (0..100)
            .map(|f| {
                let on = (10..=12).contains(&f) || (42..=43).contains(&f) || (55..=56).contains(&f);
                (f, if on { 0.9 } else { 0.1 })
            })
            .collect();
        let s = score("x", &series, &truth, 0.5);
        assert_eq!((s.tp, s.fp, s.fn_), (5, 2, 5));
        assert_eq!((s.blinks, s.found, s.missed, s.false_events), (3, 2, 1, 1));
        assert!((s.f1.unwrap() - 10.0 / 17.0).abs() < 1e-9);
        // A frame with no face (absent from the series) inside a blink is a miss.
        let holed: Vec<(u32, f32)> = series.iter().copied().filter(|(f, _)| *f != 11).collect();
        assert_eq!(score("x", &holed, &truth, 0.5).fn_, 6);
        assert_eq!(events(&holed, 0.5)[0], (10, 10));
        let none = score("x", &[], &truth, 0.5);
        assert_eq!((none.f1, none.blinks), (None, 0));
    }

    #[test]
    fn hostile_annotation_text_never_panics() {
        // Property-style: random bytes and mangled lines give Ok or Err, never a panic.
        let mut x: u64 = 0x9e3779b97f4a7c15;
        let alphabet = b"0123456789:-,#XCN \n.startend";
        for _ in 0..2000 {
            let len = (x % 200) as usize;
            let mut s = String::new();
            for _ in 0..len {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                s.push(alphabet[(x % alphabet.len() as u64) as usize] as char);
            }
            let _ = parse_tag(&s);
            let _ = parse_intervals(&s);
            if let Ok(t) = parse_tag(&s) {
                let _ = t.remapped(&|f| f.saturating_mul(2));
            }
        }
    }

    #[test]
    fn corner_error_is_relative_to_the_outer_corners() {
        let mut lm = vec![[0.0, 0.0]; 68];
        lm[36] = [10.0, 20.0];
        lm[39] = [20.0, 20.0];
        lm[42] = [30.0, 20.0];
        lm[45] = [40.0, 20.0];
        let truth = [[43.0, 20.0], [10.0, 20.0], [30.0, 20.0], [20.0, 20.0]];
        let e = corner_error(truth, &lm).unwrap();
        assert!((e - 3.0 / 4.0 / 33.0).abs() < 1e-6, "{e}");
        assert!(corner_error([[0.0, 0.0]; 4], &lm).is_none());
    }
}

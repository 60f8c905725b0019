//! Constant-rate resampling to 30 fps by timestamps.
//!
//! This is the frame selection of FFmpeg's `fps` filter with its defaults
//! (`round=near`, `eof_action=round`, no `start_time`), as the `ffmpeg` CLI
//! drives it: every source frame's pts is rounded to the 1/30 s grid; the first
//! frame anchors the grid; output slot `n` shows the latest source frame whose
//! rounded pts is `<= n`; the stream ends at the rounded end time of the last
//! frame (its pts plus its duration). Keeping the arithmetic here, apart from
//! any decoding, lets it be tested on plain numbers.

/// A rational number `num / den`, for time bases and frame rates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Rational {
    /// Numerator.
    pub num: i64,
    /// Denominator.
    pub den: i64,
}

impl Rational {
    /// `num / den`.
    pub const fn new(num: i64, den: i64) -> Self {
        Rational { num, den }
    }
    /// Its value; 0 for a zero denominator.
    pub fn as_f64(self) -> f64 {
        if self.den == 0 {
            0.0
        } else {
            self.num as f64 / self.den as f64
        }
    }
}

/// The output time base: one tick is one frame at 30 fps.
pub(crate) const OUT_TB: Rational = Rational::new(1, 30);
/// FFmpeg's internal microsecond time base (`AV_TIME_BASE_Q`).
pub(crate) const MICROS_TB: Rational = Rational::new(1, 1_000_000);

/// `a * from / to`, rounded to the nearest integer, halves away from zero
/// (libavutil's `av_rescale_q_rnd` with `AV_ROUND_NEAR_INF`).
pub(crate) fn rescale_near(a: i64, from: Rational, to: Rational) -> i64 {
    let num = a as i128 * from.num as i128 * to.den as i128;
    let den = from.den as i128 * to.num as i128;
    if den == 0 {
        return 0;
    }
    let (num, den) = if den < 0 { (-num, -den) } else { (num, den) };
    let q = if num >= 0 {
        (num + den / 2) / den
    } else {
        -((-num + den / 2) / den)
    };
    q.clamp(i64::MIN as i128 + 1, i64::MAX as i128) as i64
}

/// A slot on the 30 fps output grid, counted from the clip's first output frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Frame30(pub u32);

impl Frame30 {
    /// Seconds from the first output frame.
    pub fn seconds(self) -> f64 {
        self.0 as f64 / 30.0
    }
}

/// Streaming state of the selection. Feed it each source frame's pts in
/// presentation order; it answers which 30 fps slots the *previous* frame
/// fills. This mirrors the filter's two-frame queue.
#[derive(Debug, Default, Clone)]
pub(crate) struct Fps30Selector {
    /// Grid position (in 1/30 s ticks of the file timeline) of the next slot to fill.
    next: Option<i64>,
    /// Grid position of the first slot; slot indices count from here.
    anchor: i64,
}

impl Fps30Selector {
    /// A selector before the first source frame.
    pub fn new() -> Self {
        Self::default()
    }

    /// A new source frame with presentation time `pts` (in `tb`) arrived.
    /// Returns the grid range that the frame *before* it fills (empty for the first frame).
    pub fn push(&mut self, pts: i64, tb: Rational) -> std::ops::Range<i64> {
        let r = rescale_near(pts, tb, OUT_TB);
        match self.next {
            None => {
                self.next = Some(r);
                self.anchor = r;
                r..r
            }
            Some(next) => {
                let end = r.max(next);
                self.next = Some(end);
                next..end
            }
        }
    }

    /// The source ended at `end_pts` (last frame's pts plus its duration, in `tb`).
    /// Returns the grid range that the last frame fills.
    pub fn finish(&mut self, end_pts: i64, tb: Rational) -> std::ops::Range<i64> {
        match self.next {
            None => 0..0,
            Some(next) => {
                let end = rescale_near(end_pts, tb, OUT_TB).max(next);
                self.next = Some(end);
                next..end
            }
        }
    }

    /// Slot index of a grid position.
    pub fn slot(&self, grid: i64) -> Frame30 {
        Frame30((grid - self.anchor).max(0) as u32)
    }
}

/// Select over a whole list of presentation times at once: for each output
/// slot, the index of the source frame it shows. `end_pts` closes the stream.
pub fn select_all(pts: &[i64], end_pts: i64, tb: Rational) -> Vec<usize> {
    let mut sel = Fps30Selector::new();
    let mut out = Vec::new();
    for (i, &p) in pts.iter().enumerate() {
        let range = sel.push(p, tb);
        if i > 0 {
            out.extend(range.map(|_| i - 1));
        }
    }
    if !pts.is_empty() {
        out.extend(sel.finish(end_pts, tb).map(|_| pts.len() - 1));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_half_away_from_zero() {
        let tb = Rational::new(1, 60);
        assert_eq!(rescale_near(1, tb, OUT_TB), 1); // 0.5 -> 1
        assert_eq!(rescale_near(-1, tb, OUT_TB), -1);
        assert_eq!(rescale_near(2, tb, OUT_TB), 1);
        assert_eq!(rescale_near(3, tb, OUT_TB), 2); // 1.5 -> 2
    }

    #[test]
    fn same_rate_is_identity() {
        let tb = Rational::new(1, 15360);
        let pts: Vec<i64> = (0..10).map(|i| i * 512).collect();
        assert_eq!(select_all(&pts, 10 * 512, tb), (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn sixty_fps_keeps_every_other_frame() {
        let tb = Rational::new(1, 60);
        let pts: Vec<i64> = (0..8).collect();
        // 1/60 s ticks rounded to 1/30: 0,1,1,2,2,3,3,4 -> latest frame at or before each slot.
        assert_eq!(select_all(&pts, 8, tb), vec![0, 2, 4, 6]);
    }

    #[test]
    fn twenty_four_fps_repeats_one_frame_in_four() {
        let tb = Rational::new(1, 24);
        let pts: Vec<i64> = (0..472).collect();
        let sel = select_all(&pts, 472, tb);
        // 472 / 24 s = 19.667 s -> 590 slots.
        assert_eq!(sel.len(), 590);
        assert_eq!(&sel[..10], &[0, 1, 1, 2, 3, 4, 5, 5, 6, 7]);
        assert_eq!(*sel.last().unwrap(), 471);
    }

    #[test]
    fn gaps_repeat_and_bursts_drop() {
        let tb = Rational::new(1, 1000);
        // A stall of 200 ms then a burst of three frames inside one slot.
        let pts = [0, 33, 233, 240, 250, 260, 300];
        let sel = select_all(&pts, 333, tb);
        let expect = vec![0, 1, 1, 1, 1, 1, 1, 3, 5, 6];
        assert_eq!(sel, expect);
    }

    #[test]
    fn nonzero_start_anchors_the_grid() {
        let tb = Rational::new(1, 30);
        let mut s = Fps30Selector::new();
        assert_eq!(s.push(100, tb), 100..100);
        assert_eq!(s.push(101, tb), 100..101);
        assert_eq!(s.slot(100), Frame30(0));
        assert_eq!(s.finish(102, tb), 101..102);
    }
}

//! A robust running centre and spread of one quantity, learned online.
//!
//! The last `window` samples are kept; the centre is their median and the
//! spread 1.4826 times their median absolute deviation (the standard
//! deviation, for a normal distribution), so a minority of outliers (a
//! glance, a blink the gate let through, a landmark slip) moves neither.
//! Until the window has filled a little, a prior holds: the estimates are
//! `(n * data + w * prior) / (n + w)` for `n` samples and a prior worth `w`
//! samples, so the first frames of a clip read the prior and the data take
//! over within about `w` frames.

use std::collections::VecDeque;

/// What a statistic reads before its samples take over.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prior {
    /// The centre.
    pub centre: f32,
    /// The spread.
    pub spread: f32,
    /// How many samples the prior is worth.
    pub weight: f32,
}

/// A robust centre and spread (median and MAD) of the last `window`
/// samples, blended with a prior.
#[derive(Clone, Debug, PartialEq)]
pub struct RunningStat {
    prior: Prior,
    window: usize,
    samples: VecDeque<f32>,
    /// (centre, spread) of the samples, recomputed on demand.
    cached: Option<(f32, f32)>,
}

fn median(v: &mut [f32]) -> f32 {
    let n = v.len();
    let mid = n / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    let m = *m;
    if n % 2 == 1 {
        m
    } else {
        // The largest of the lower half.
        let lower = v[..mid].iter().copied().fold(f32::NEG_INFINITY, f32::max);
        (m + lower) / 2.0
    }
}

impl RunningStat {
    /// A statistic with no samples yet.
    pub fn new(prior: Prior, window: usize) -> RunningStat {
        RunningStat {
            prior,
            window: window.max(1),
            samples: VecDeque::new(),
            cached: None,
        }
    }

    /// Add a sample; non-finite values are ignored.
    pub fn push(&mut self, x: f32) {
        if !x.is_finite() {
            return;
        }
        if self.samples.len() == self.window {
            self.samples.pop_front();
        }
        self.samples.push_back(x);
        self.cached = None;
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether no sample is held.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    fn data(&mut self) -> Option<(f32, f32)> {
        if self.samples.is_empty() {
            return None;
        }
        if self.cached.is_none() {
            let mut v: Vec<f32> = self.samples.iter().copied().collect();
            let c = median(&mut v);
            for x in v.iter_mut() {
                *x = (*x - c).abs();
            }
            let s = 1.4826 * median(&mut v);
            self.cached = Some((c, s));
        }
        self.cached
    }

    fn blend(&self, data: f32, prior: f32) -> f32 {
        let n = self.samples.len() as f32;
        let w = self.prior.weight.max(0.0);
        if n + w <= 0.0 {
            return prior;
        }
        (n * data + w * prior) / (n + w)
    }

    /// The running centre (the prior's, before any sample).
    pub fn centre(&mut self) -> f32 {
        match self.data() {
            Some((c, _)) => self.blend(c, self.prior.centre),
            None => self.prior.centre,
        }
    }

    /// The running spread (one standard deviation, robustly).
    pub fn spread(&mut self) -> f32 {
        match self.data() {
            Some((_, s)) => self.blend(s, self.prior.spread),
            None => self.prior.spread,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noise(i: usize) -> f32 {
        // A fixed, zero-mean, roughly uniform sequence in [-1, 1].
        ((i * 7919 % 1000) as f32 / 500.0) - 1.0
    }

    #[test]
    fn synthetic_prior_first_then_the_data_and_outliers_do_not_move_it() {
        let prior = Prior {
            centre: 0.0,
            spread: 0.05,
            weight: 10.0,
        };
        let mut s = RunningStat::new(prior, 300);
        assert_eq!((s.centre(), s.spread()), (0.0, 0.05));
        // Data at 0.2 with spread about 0.01 (uniform of half-width 0.017), and one in
        // five samples a wild outlier.
        for i in 0..300 {
            let x = if i % 5 == 0 {
                5.0
            } else {
                0.2 + 0.017 * noise(i)
            };
            s.push(x);
            if i == 9 {
                // Ten samples against a prior worth ten: half way.
                let c = s.centre();
                assert!(c > 0.05 && c < 0.15, "{c}");
            }
        }
        let (c, sp) = (s.centre(), s.spread());
        assert!((c - 0.2).abs() < 0.02, "{c}");
        assert!(sp < 0.04, "{sp}");
        s.push(f32::NAN);
        assert_eq!(s.len(), 300, "the window holds its size; NaN is ignored");
    }

    #[test]
    fn synthetic_window_follows_a_change() {
        let prior = Prior {
            centre: 0.0,
            spread: 0.1,
            weight: 1.0,
        };
        let mut s = RunningStat::new(prior, 50);
        for _ in 0..100 {
            s.push(1.0);
        }
        for _ in 0..40 {
            s.push(3.0);
        }
        assert!((s.centre() - 3.0).abs() < 0.1);
        assert!(median(&mut [4.0, 1.0, 3.0, 2.0]) == 2.5);
    }
}

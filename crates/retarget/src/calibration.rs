//! Online K-means eyelid calibration (paper §3.5.1).
//!
//! Each frame's eyelid openness (the lid distance over the eye width) joins
//! one of two clusters, open or closed, whichever centroid is nearer, and that
//! centroid moves to the running mean of its members. The open centroid is
//! the actor's natural opening; narrow eyes have a small one, and a blink
//! model reads them as half closed. So the open centroid is mapped linearly to
//! a low edge of the blink range,
//!
//! `low = clamp(gain * (reference_open - open) / reference_open, 0, max_low)`,
//!
//! and a blink weight `b` becomes `clamp((b - low) / (1 - low), 0, 1)`. With
//! no blink model the weight comes from the geometry itself:
//! `1 - (openness - closed) / (open - closed)`, clamped to [0, 1].

use serde::{Deserialize, Serialize};

/// Settings of the eyelid calibration (paper §3.2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationConfig {
    /// Openness of a typical open eye (eye aspect ratio; 0.30 for the 68-point model).
    pub reference_open: f32,
    /// How strongly a narrower-than-typical eye raises the low edge.
    pub gain: f32,
    /// The low edge never goes above this.
    pub max_low: f32,
    /// Where the closed centroid starts, as a fraction of `reference_open`.
    pub closed_start: f32,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            reference_open: 0.30,
            gain: 1.0,
            max_low: 0.6,
            closed_start: 0.15,
        }
    }
}

/// Two-cluster online K-means over one eye's openness.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct EyeCalibration {
    cfg: CalibrationConfig,
    open: f32,
    closed: f32,
    n_open: u64,
    n_closed: u64,
}

impl EyeCalibration {
    /// A calibration that has seen no frame yet.
    pub fn new(cfg: CalibrationConfig) -> EyeCalibration {
        EyeCalibration {
            cfg,
            open: f32::NAN,
            closed: f32::NAN,
            n_open: 0,
            n_closed: 0,
        }
    }

    /// Add one frame's openness. The centroids start from a prior (a
    /// typical open eye and `closed_start` times it, each counted as one
    /// frame), so a take that holds the eyes closed throughout still reads
    /// closed instead of becoming its own 'open' cluster.
    pub fn update(&mut self, openness: f32) {
        if !openness.is_finite() {
            return;
        }
        self.start();
        if (openness - self.open).abs() <= (openness - self.closed).abs() {
            self.n_open += 1;
            self.open += (openness - self.open) / self.n_open as f32;
        } else {
            self.n_closed += 1;
            self.closed += (openness - self.closed) / self.n_closed as f32;
        }
        // Keep the labels meaning what they say.
        if self.closed > self.open {
            std::mem::swap(&mut self.open, &mut self.closed);
            std::mem::swap(&mut self.n_open, &mut self.n_closed);
        }
    }

    /// Put the centroids at the prior, if no frame has moved them yet.
    pub fn start(&mut self) {
        if self.open.is_nan() {
            self.open = self.cfg.reference_open;
            self.closed = self.cfg.reference_open * self.cfg.closed_start;
            self.n_open = 1;
            self.n_closed = 1;
        }
    }

    /// The open and the closed centroid (NaN before the first frame).
    pub fn centroids(&self) -> (f32, f32) {
        (self.open, self.closed)
    }

    /// The low edge of the blink range for this eye.
    pub(crate) fn low_edge(&self) -> f32 {
        if self.open.is_nan() {
            return 0.0;
        }
        let c = &self.cfg;
        (c.gain * (c.reference_open - self.open) / c.reference_open).clamp(0.0, c.max_low)
    }

    /// A blink model's weight, re-ranged to this eye.
    pub(crate) fn adjust(&self, blink: f32) -> f32 {
        let low = self.low_edge();
        ((blink - low) / (1.0 - low)).clamp(0.0, 1.0)
    }

    /// A blink weight from openness alone, between this eye's two centroids.
    pub fn geometric(&self, openness: f32) -> f32 {
        let span = self.open - self.closed;
        if !span.is_finite() || span <= f32::EPSILON {
            return 0.0;
        }
        (1.0 - (openness - self.closed) / span).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic series: open at `open` with jitter, blinks at `closed` one frame in eight.
    fn series(open: f32, closed: f32, n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| {
                let jitter = ((i * 37 % 11) as f32 - 5.0) * 0.002;
                if i % 8 == 5 {
                    closed + jitter
                } else {
                    open + jitter
                }
            })
            .collect()
    }

    #[test]
    fn converges_on_a_known_split() {
        let mut c = EyeCalibration::new(CalibrationConfig::default());
        for x in series(0.32, 0.06, 400) {
            c.update(x);
        }
        let (o, cl) = c.centroids();
        assert!(
            (o - 0.32).abs() < 0.01 && (cl - 0.06).abs() < 0.01,
            "{o} {cl}"
        );
        // A take of closed eyes only: the frames join the closed cluster and read as blinks.
        let mut shut = EyeCalibration::new(CalibrationConfig::default());
        for x in series(0.07, 0.05, 100) {
            shut.update(x);
        }
        assert!(shut.geometric(0.07) > 0.8, "{:?}", shut.centroids());
        // Starting on a closed frame still ends with the right centroids.
        let mut c = EyeCalibration::new(CalibrationConfig::default());
        for x in std::iter::once(0.05).chain(series(0.3, 0.05, 400)) {
            c.update(x);
        }
        let (o, cl) = c.centroids();
        assert!(
            (o - 0.3).abs() < 0.02 && (cl - 0.05).abs() < 0.02,
            "{o} {cl}"
        );
    }

    #[test]
    fn narrow_eyes_raise_the_low_edge() {
        let mut wide = EyeCalibration::new(CalibrationConfig::default());
        let mut narrow = EyeCalibration::new(CalibrationConfig::default());
        for (a, b) in series(0.32, 0.05, 200)
            .into_iter()
            .zip(series(0.2, 0.04, 200))
        {
            wide.update(a);
            narrow.update(b);
        }
        assert_eq!(wide.low_edge(), 0.0);
        let low = narrow.low_edge();
        assert!(
            (low - (0.30 - narrow.centroids().0) / 0.30).abs() < 1e-6 && low > 0.2,
            "{low}"
        );
        // A half-closed reading from a narrow open eye becomes open; a full blink stays a blink.
        assert!(narrow.adjust(0.3) < 0.1);
        assert_eq!(narrow.adjust(1.0), 1.0);
        assert_eq!(wide.adjust(0.3), 0.3);
        // Geometric blink: 0 at the open centroid, 1 at the closed one.
        let (o, c) = wide.centroids();
        assert!(wide.geometric(o) < 1e-6 && (wide.geometric(c) - 1.0).abs() < 1e-6);
    }
}

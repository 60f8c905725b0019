//! Exponential moving average over a frame's weights (paper §3.2), restarted
//! when the face is lost so a new face does not inherit the old one's state.

/// `s = alpha * x + (1 - alpha) * s`; alpha in (0, 1], 1 = no smoothing.
#[derive(Clone, Debug)]
pub(crate) struct Ema {
    alpha: f32,
    state: Option<Vec<f32>>,
}

impl Ema {
    /// An EMA with factor `alpha`, clamped into (0, 1].
    pub fn new(alpha: f32) -> Ema {
        Ema {
            alpha: alpha.clamp(f32::EPSILON, 1.0),
            state: None,
        }
    }

    /// Smooth one frame's values (the first frame after a reset passes through).
    pub fn update(&mut self, x: &[f32]) -> Vec<f32> {
        let a = self.alpha;
        let next = match &self.state {
            Some(s) if s.len() == x.len() => s
                .iter()
                .zip(x)
                .map(|(s, x)| a * x + (1.0 - a) * s)
                .collect(),
            _ => x.to_vec(),
        };
        self.state = Some(next.clone());
        next
    }

    /// Forget the state (face lost).
    pub fn reset(&mut self) {
        self.state = None;
    }
}

#[cfg(test)]
mod tests {
    use super::Ema;

    #[test]
    fn follows_the_definition_and_restarts() {
        let mut e = Ema::new(0.25);
        assert_eq!(e.update(&[1.0, 0.0]), vec![1.0, 0.0]);
        let v = e.update(&[0.0, 1.0]);
        assert!((v[0] - 0.75).abs() < 1e-6 && (v[1] - 0.25).abs() < 1e-6);
        let v = e.update(&[0.0, 1.0]);
        assert!((v[0] - 0.5625).abs() < 1e-6 && (v[1] - 0.4375).abs() < 1e-6);
        e.reset();
        assert_eq!(e.update(&[0.3, 0.3]), vec![0.3, 0.3]);
        let mut none = Ema::new(1.0);
        none.update(&[1.0]);
        assert_eq!(none.update(&[0.2]), vec![0.2]);
    }
}

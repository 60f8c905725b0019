//! Classifier metrics from per-frame predictions: per output MAE, and, at a
//! threshold, accuracy, precision, recall, F1 and ROC AUC; the confusion
//! matrix of clip label x predicted state; the same per actor.
//!
//! Binary metrics count the frames whose target for the output is 0 or 1;
//! a `partial` target (0.5) is neither state and enters MAE and the confusion
//! matrix only. Outputs a label does not care about enter nothing.

use serde::Serialize;
use std::collections::BTreeMap;

use facereel_dataset::kind::ModelKind;

/// One frame's prediction next to its targets.
#[derive(Clone, Debug)]
pub struct FramePrediction {
    /// The clip's catalog id.
    pub clip: i64,
    /// The frame's index in the clip's 30 fps sequence.
    pub frame: u32,
    /// The clip's actor.
    pub actor: String,
    /// The clip's label, with the side of a sided label (`wink:left`).
    pub label: String,
    /// The label's target for each output (`ModelKind::outputs` order).
    pub targets: [f32; 2],
    /// Whether the label says anything about each output.
    pub care: [bool; 2],
    /// The model's output for each.
    pub pred: [f32; 2],
}

/// The scores of one output over the frames that care about it; the binary
/// scores count a prediction at or above the threshold as 1.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct OutputMetrics {
    /// The output's name (`blink_left`, `puff`, ...).
    pub output: String,
    /// Frames that care about this output.
    pub frames: u64,
    /// Mean absolute error against the targets.
    pub mae: Option<f64>,
    /// Frames with a 0 or 1 target, which the binary metrics count.
    pub binary_frames: u64,
    /// Target 1, predicted 1.
    pub tp: u64,
    /// Target 0, predicted 1.
    pub fp: u64,
    /// Target 0, predicted 0.
    pub tn: u64,
    /// Target 1, predicted 0.
    #[serde(rename = "fn")]
    pub fn_: u64,
    /// (tp + tn) / binary frames.
    pub accuracy: Option<f64>,
    /// tp / (tp + fp).
    pub precision: Option<f64>,
    /// tp / (tp + fn).
    pub recall: Option<f64>,
    /// The harmonic mean of precision and recall.
    pub f1: Option<f64>,
    /// Needs both states among the binary frames.
    pub roc_auc: Option<f64>,
}

/// Clip labels against the states the model predicts.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Confusion {
    /// Clip labels (with the side of sided labels), the rows.
    pub labels: Vec<String>,
    /// Predicted states, the columns.
    pub states: Vec<String>,
    /// counts[row][column]
    pub counts: Vec<Vec<u64>>,
}

/// The scores on one actor's frames.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ActorMetrics {
    /// The actor.
    pub actor: String,
    /// Their frames.
    pub frames: u64,
    /// Per output, as in [`Metrics::outputs`].
    pub outputs: Vec<OutputMetrics>,
}

/// A model's scores on a set of labelled frames.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Metrics {
    /// The model's kind.
    pub kind: ModelKind,
    /// The output value at and above which a prediction counts as 1.
    pub threshold: f64,
    /// Frames scored.
    pub frames: u64,
    /// Per output.
    pub outputs: Vec<OutputMetrics>,
    /// Clip labels against predicted states.
    pub confusion: Confusion,
    /// Per actor, in name order.
    pub per_actor: Vec<ActorMetrics>,
}

/// The states a model's two outputs give at a threshold, in column order.
pub fn states(kind: ModelKind) -> [&'static str; 4] {
    match kind {
        ModelKind::Blink => ["open", "closed", "wink:left", "wink:right"],
        ModelKind::Special => ["neither", "puff", "sneer", "puff+sneer"],
    }
}

/// The predicted state of one frame.
pub fn state(kind: ModelKind, pred: [f32; 2], threshold: f64) -> &'static str {
    let on = |v: f32| f64::from(v) >= threshold;
    let s = states(kind);
    match (kind, on(pred[0]), on(pred[1])) {
        (_, false, false) => s[0],
        (ModelKind::Blink, true, true) => s[1],
        (ModelKind::Blink, true, false) => s[2],
        (ModelKind::Blink, false, true) => s[3],
        (ModelKind::Special, true, false) => s[1],
        (ModelKind::Special, false, true) => s[2],
        (ModelKind::Special, true, true) => s[3],
    }
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

/// ROC AUC as the Mann-Whitney statistic: the chance that a positive frame
/// scores above a negative one, ties counting half (average ranks).
pub fn roc_auc(scores: &[(f32, bool)]) -> Option<f64> {
    let pos = scores.iter().filter(|s| s.1).count();
    let neg = scores.len() - pos;
    if pos == 0 || neg == 0 {
        return None;
    }
    let mut v: Vec<(f32, bool)> = scores.to_vec();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1].0 == v[i].0 {
            j += 1;
        }
        // Ranks i+1..=j+1 share their average.
        let avg = (i + j + 2) as f64 / 2.0;
        rank_sum += avg * v[i..=j].iter().filter(|s| s.1).count() as f64;
        i = j + 1;
    }
    let pos = pos as f64;
    Some((rank_sum - pos * (pos + 1.0) / 2.0) / (pos * neg as f64))
}

fn output_metrics(
    name: &str,
    k: usize,
    preds: &[&FramePrediction],
    threshold: f64,
) -> OutputMetrics {
    let (mut n, mut abs) = (0u64, 0.0f64);
    let (mut tp, mut fp, mut tn, mut fn_) = (0u64, 0u64, 0u64, 0u64);
    let mut scores = Vec::new();
    for p in preds.iter().filter(|p| p.care[k]) {
        let (t, y) = (f64::from(p.targets[k]), f64::from(p.pred[k]));
        n += 1;
        abs += (y - t).abs();
        let truth = if t >= 1.0 - 1e-6 {
            true
        } else if t <= 1e-6 {
            false
        } else {
            continue;
        };
        scores.push((p.pred[k], truth));
        match (truth, y >= threshold) {
            (true, true) => tp += 1,
            (false, true) => fp += 1,
            (false, false) => tn += 1,
            (true, false) => fn_ += 1,
        }
    }
    let precision = ratio(tp, tp + fp);
    let recall = ratio(tp, tp + fn_);
    let f1 = match (precision, recall) {
        (Some(p), Some(r)) if p + r > 0.0 => Some(2.0 * p * r / (p + r)),
        (Some(_), Some(_)) => Some(0.0),
        _ => None,
    };
    let binary = tp + fp + tn + fn_;
    OutputMetrics {
        output: name.to_string(),
        frames: n,
        mae: (n > 0).then(|| abs / n as f64),
        binary_frames: binary,
        tp,
        fp,
        tn,
        fn_,
        accuracy: ratio(tp + tn, binary),
        precision,
        recall,
        f1,
        roc_auc: roc_auc(&scores),
    }
}

/// Every metric of `preds` at `threshold`.
pub fn compute(kind: ModelKind, preds: &[FramePrediction], threshold: f64) -> Metrics {
    let all: Vec<&FramePrediction> = preds.iter().collect();
    let outputs: Vec<OutputMetrics> = kind
        .outputs()
        .iter()
        .enumerate()
        .map(|(k, o)| output_metrics(o, k, &all, threshold))
        .collect();
    let cols = states(kind);
    let mut rows: BTreeMap<&str, Vec<u64>> = BTreeMap::new();
    for p in preds {
        let s = state(kind, p.pred, threshold);
        let c = cols.iter().position(|x| *x == s).unwrap_or(0);
        rows.entry(&p.label).or_insert_with(|| vec![0; cols.len()])[c] += 1;
    }
    let mut by_actor: BTreeMap<&str, Vec<&FramePrediction>> = BTreeMap::new();
    for p in preds {
        by_actor.entry(&p.actor).or_default().push(p);
    }
    let per_actor = by_actor
        .into_iter()
        .map(|(actor, ps)| ActorMetrics {
            actor: actor.to_string(),
            frames: ps.len() as u64,
            outputs: kind
                .outputs()
                .iter()
                .enumerate()
                .map(|(k, o)| output_metrics(o, k, &ps, threshold))
                .collect(),
        })
        .collect();
    Metrics {
        kind,
        threshold,
        frames: preds.len() as u64,
        outputs,
        confusion: Confusion {
            labels: rows.keys().map(|s| s.to_string()).collect(),
            states: cols.iter().map(|s| s.to_string()).collect(),
            counts: rows.into_values().collect(),
        },
        per_actor,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(label: &str, t: [f32; 2], pred: [f32; 2]) -> FramePrediction {
        FramePrediction {
            clip: 1,
            frame: 0,
            actor: "a".into(),
            label: label.into(),
            targets: t,
            care: [true, true],
            pred,
        }
    }

    #[test]
    fn auc_counts_pairs_and_ties() {
        assert_eq!(roc_auc(&[(0.9, true), (0.1, false)]), Some(1.0));
        assert_eq!(roc_auc(&[(0.1, true), (0.9, false)]), Some(0.0));
        assert_eq!(roc_auc(&[(0.5, true), (0.5, false)]), Some(0.5));
        // Pairs: (0.8 > 0.3) (0.8 > 0.6) (0.4 > 0.3) (0.4 < 0.6) -> 3/4.
        assert_eq!(
            roc_auc(&[(0.8, true), (0.4, true), (0.3, false), (0.6, false)]),
            Some(0.75)
        );
        assert_eq!(roc_auc(&[(0.8, true)]), None);
    }

    #[test]
    fn counts_states_and_skips_partial_in_binary_metrics() {
        let preds = vec![
            p("closed", [1.0, 1.0], [0.9, 0.8]),
            p("open", [0.0, 0.0], [0.2, 0.6]),
            p("partial", [0.5, 0.5], [0.5, 0.5]),
        ];
        let m = compute(ModelKind::Blink, &preds, 0.5);
        let l = &m.outputs[0];
        assert_eq!((l.frames, l.binary_frames, l.tp, l.tn), (3, 2, 1, 1));
        assert_eq!(l.accuracy, Some(1.0));
        let r = &m.outputs[1];
        assert_eq!((r.tp, r.fp), (1, 1));
        assert_eq!(r.precision, Some(0.5));
        assert!((l.mae.unwrap() - (0.1 + 0.2 + 0.0) / 3.0).abs() < 1e-6);
        assert_eq!(m.confusion.labels, ["closed", "open", "partial"]);
        // open frame: left off, right on -> wink:right.
        assert_eq!(m.confusion.counts[1], [0, 0, 0, 1]);
        assert_eq!(m.confusion.counts[2], [0, 1, 0, 0]);
    }
}

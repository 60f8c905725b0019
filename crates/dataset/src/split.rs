//! Subject-independent splits. Every frame of a clip carries the clip's
//! label, so frames of one actor are near-duplicates: a frame-level split
//! would put the same person in train and test and report accuracy that does
//! not carry over to new people. Whole groups (actors, or sessions) are
//! assigned instead.
//!
//! A group's split comes from a hash of (seed, group name) placed on the
//! cumulative ratios, so it does not depend on which other groups exist:
//! adding an actor leaves everyone else where they were. Then, where a split
//! lacks a label that another split holds through two or more groups, one of
//! those groups moves over (never one whose move would take a label away from
//! its split); what cannot be covered is reported as a warning.

use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};

/// The splits, in index order.
pub const SPLITS: [&str; 3] = ["train", "validation", "test"];

/// One of the three splits, as the command line names it.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// What a model learns from.
    Train,
    /// What picks the best epoch and stops training early.
    Validation,
    /// Held out from both.
    Test,
}

impl Split {
    /// Its index into [`SPLITS`] and the per-split counts.
    pub fn index(self) -> usize {
        self as usize
    }
    /// Its name in [`SPLITS`].
    pub fn name(self) -> &'static str {
        SPLITS[self.index()]
    }
}

/// Where a group's hash falls in [0, 1).
pub fn unit(seed: u64, group: &str) -> f64 {
    let d = Sha256::digest(format!("{seed}\u{0}{group}").as_bytes());
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[..8]);
    (u64::from_be_bytes(b) >> 11) as f64 / (1u64 << 53) as f64
}

/// The split of one group by its hash alone. `ratios` are normalised, at
/// least one positive.
pub(crate) fn by_hash(seed: u64, group: &str, ratios: &[f64; 3]) -> usize {
    let x = unit(seed, group);
    let mut cum = 0.0;
    let mut last = 0;
    for (i, r) in ratios.iter().enumerate() {
        if *r <= 0.0 {
            continue;
        }
        cum += r;
        last = i;
        if x < cum {
            return i;
        }
    }
    // Rounding can leave x just above the sum: the last used split takes it.
    last
}

/// Groups assigned to splits.
pub(crate) struct Assignment {
    /// Group -> split.
    pub split_of: BTreeMap<String, usize>,
    /// What the user should know about the assignment.
    pub warnings: Vec<String>,
}

/// Assign every group (name -> the labels it has samples of) to a split.
/// `noun` names a group in warnings ("actor", "session").
pub(crate) fn assign(
    groups: &BTreeMap<String, BTreeSet<String>>,
    ratios: &[f64; 3],
    seed: u64,
    noun: &str,
) -> Assignment {
    let mut split_of: BTreeMap<String, usize> = groups
        .keys()
        .map(|g| (g.clone(), by_hash(seed, g, ratios)))
        .collect();
    let active: Vec<usize> = (0..3).filter(|&i| ratios[i] > 0.0).collect();
    let labels: BTreeSet<&String> = groups.values().flatten().collect();
    let holders = |split_of: &BTreeMap<String, usize>, s: usize, label: &str| -> usize {
        groups
            .iter()
            .filter(|(g, ls)| split_of[*g] == s && ls.contains(label))
            .count()
    };
    // Each move adds a covered (split, label) pair and removes none, so this ends.
    loop {
        let mut moved = false;
        for label in &labels {
            for &s in &active {
                if holders(&split_of, s, label) > 0 {
                    continue;
                }
                let mut best: Option<(usize, f64, &String)> = None;
                for (g, ls) in groups {
                    let t = split_of[g];
                    if t == s || !ls.contains(*label) {
                        continue;
                    }
                    // Moving g must leave every label of g still covered in t.
                    if ls.iter().any(|l| holders(&split_of, t, l) < 2) {
                        continue;
                    }
                    let key = (holders(&split_of, t, label), unit(seed, g), g);
                    let better = match &best {
                        None => true,
                        Some(b) => key.0 > b.0 || (key.0 == b.0 && key.1 < b.1),
                    };
                    if better {
                        best = Some(key);
                    }
                }
                if let Some((_, _, g)) = best {
                    split_of.insert(g.clone(), s);
                    moved = true;
                }
            }
        }
        if !moved {
            break;
        }
    }
    let mut warnings = Vec::new();
    for label in &labels {
        let n = groups.values().filter(|ls| ls.contains(*label)).count();
        for &s in &active {
            if holders(&split_of, s, label) == 0 {
                warnings.push(format!(
                    "split {} gets no {label:?} samples: only {n} {noun}{} {} that label",
                    SPLITS[s],
                    if n == 1 { "" } else { "s" },
                    if n == 1 { "has" } else { "have" },
                ));
            }
        }
    }
    for &s in &active {
        if !split_of.values().any(|&v| v == s) {
            warnings.push(format!("split {} has no {noun}s at all", SPLITS[s]));
        }
    }
    Assignment { split_of, warnings }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn groups(spec: &[(&str, &[&str])]) -> BTreeMap<String, BTreeSet<String>> {
        spec.iter()
            .map(|(g, ls)| (g.to_string(), ls.iter().map(|l| l.to_string()).collect()))
            .collect()
    }

    #[test]
    fn adding_groups_keeps_everyone_where_they_were() {
        let r = [0.7, 0.15, 0.15];
        let spec: Vec<(String, BTreeSet<String>)> = (0..40)
            .map(|i| (format!("actor{i}"), ["open".to_string()].into()))
            .collect();
        let before = assign(&spec[..30].iter().cloned().collect(), &r, 7, "actor");
        let after = assign(&spec.iter().cloned().collect(), &r, 7, "actor");
        for (g, s) in &before.split_of {
            assert_eq!(after.split_of[g], *s, "{g} moved");
        }
        let counts: Vec<usize> = (0..3)
            .map(|s| after.split_of.values().filter(|&&x| x == s).count())
            .collect();
        assert!(counts[0] > counts[1] && counts[0] > counts[2], "{counts:?}");
        let other = assign(&spec.iter().cloned().collect(), &r, 8, "actor");
        assert_ne!(after.split_of, other.split_of, "the seed matters");
    }

    #[test]
    fn every_split_gets_every_label_when_possible_and_warns_otherwise() {
        let g = groups(&[
            ("a", &["closed", "open"]),
            ("b", &["open"]),
            ("c", &["closed", "open"]),
            ("d", &["closed", "open"]),
        ]);
        for seed in 0..20 {
            let a = assign(&g, &[0.7, 0.15, 0.15], seed, "actor");
            for s in 0..3 {
                for label in ["closed", "open"] {
                    assert!(
                        g.iter()
                            .any(|(n, ls)| a.split_of[n] == s && ls.contains(label)),
                        "seed {seed}: split {s} lacks {label}: {:?}",
                        a.split_of
                    );
                }
            }
            assert!(a.warnings.is_empty(), "{:?}", a.warnings);
        }
        let g = groups(&[("a", &["closed", "open"]), ("b", &["open"])]);
        let a = assign(&g, &[0.7, 0.15, 0.15], 1, "actor");
        assert!(
            a.warnings.iter().any(|w| w.contains("\"closed\"")),
            "{:?}",
            a.warnings
        );
    }

    #[test]
    fn a_zero_ratio_split_is_unused() {
        let g = groups(&[("a", &["x"]), ("b", &["x"]), ("c", &["x"])]);
        let a = assign(&g, &[0.5, 0.5, 0.0], 3, "actor");
        assert!(a.split_of.values().all(|&s| s != 2));
        assert!(a.warnings.is_empty(), "{:?}", a.warnings);
    }
}

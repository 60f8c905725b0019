//! The label set: which labels a clip can carry and what each implies for the
//! classifier outputs. It is data (`labels/default.toml`), validated against
//! `schemas/label-set.schema.json` when loaded, and stored in the catalog so a
//! catalog always knows the labels it was made with.

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

/// The JSON Schema every label set is checked against (`schemas/label-set.schema.json`).
pub(crate) const SCHEMA: &str = include_str!("../../../schemas/label-set.schema.json");
/// The label set a new catalog gets (`labels/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../../../labels/default.toml");

/// Keys the TUI itself uses: a label set must not take them (its label keys
/// are typed in the same views).
pub const RESERVED_KEYS: &[char] = &[
    'q', '?', 'j', 'k', 'h', 'l', 'H', 'L', 'g', 'G', '/', 'r', 'u', 'U', 'a', 't', '[', ']', 'T',
    'm', 'x', 'X', 'n', 'N', ':', ' ', '1', '2', '3', '4', 'z', 'd',
];

/// What a label says about one classifier output.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Target {
    /// The output's value for every frame of such a clip, in [0, 1].
    Value(f64),
    /// The label says nothing about this output (a puff take about the eyes).
    DontCare(DontCare),
}

/// The spelling of a don't-care target in a label-set file: `"dont_care"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DontCare {
    /// `"dont_care"`.
    DontCare,
}

/// Which eye a sided label (wink) is about: the actor's own left or right.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// The actor's own left.
    #[cfg_attr(feature = "clap", value(alias = "l"))]
    Left,
    /// The actor's own right.
    #[cfg_attr(feature = "clap", value(alias = "r"))]
    Right,
}

impl Side {
    /// `left` or `right`, as the catalog and the command line spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
    /// `left`/`l` or `right`/`r`, in any case.
    pub fn parse(s: &str) -> Result<Side> {
        match s.to_ascii_lowercase().as_str() {
            "left" | "l" => Ok(Side::Left),
            "right" | "r" => Ok(Side::Right),
            other => bail!("unknown side {other:?}: use left or right (the actor's own)"),
        }
    }
}

impl fmt::Display for Side {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A sided label's extra targets for each side (a left wink closes the left eye).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sides {
    /// Targets added when the clip is about the actor's left.
    pub left: BTreeMap<String, Target>,
    /// Targets added when the clip is about the actor's right.
    pub right: BTreeMap<String, Target>,
}

/// One label a clip can carry, and what it implies for every frame of the clip.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Label {
    /// The name clips are labelled with (`closed`, `wink`, ...).
    pub name: String,
    /// The key that applies it in the TUI.
    pub key: String,
    /// One line for the TUI's help and `facereel labels`.
    pub description: String,
    /// Whether a clip with this label also names a side.
    #[serde(default)]
    pub sided: bool,
    /// Output name -> target, for every frame of such a clip.
    pub targets: BTreeMap<String, Target>,
    /// The extra targets of each side (sided labels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sides: Option<Sides>,
    /// How far a prediction may be from this label's targets before the TUI
    /// marks the frame as disagreeing; unset, `default_tolerance` applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
}

/// The disagreement tolerance of a target no label set overrides: half the
/// range for a target at either end (0 or 1), and half the distance to the
/// nearer end for a mid-range one, so a `partial` (0.5) frame read fully
/// open or fully shut disagrees.
pub(crate) fn default_tolerance(target: f64) -> f64 {
    let to_end = target.min(1.0 - target).max(0.0);
    if to_end < 1e-6 {
        0.5
    } else {
        to_end / 2.0
    }
}

/// The labels of a catalog and the classifier outputs they speak about.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelSet {
    /// The set's name, stored with the catalog.
    pub name: String,
    /// The classifier outputs every label gives a target for.
    pub outputs: Vec<String>,
    /// The labels, in the order the TUI lists them.
    pub labels: Vec<Label>,
}

impl LabelSet {
    /// The label set shipped in `labels/default.toml`.
    pub fn default_set() -> Result<LabelSet> {
        Self::from_toml(DEFAULT_TOML).context("the built-in labels/default.toml is invalid")
    }

    /// Read and check a label-set TOML file; errors name the file.
    pub fn load(path: &Path) -> Result<LabelSet> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read label set {}", path.display()))?;
        Self::from_toml(&text).with_context(|| format!("label set {} is invalid", path.display()))
    }

    /// Parse and check a label set written as TOML.
    pub(crate) fn from_toml(text: &str) -> Result<LabelSet> {
        let value: toml::Value =
            toml::from_str(text).map_err(|e| anyhow!("not valid TOML: {e}"))?;
        let json = serde_json::to_value(value)?;
        Self::from_json_value(json)
    }

    /// Check a label set already read (as the catalog stores it) against the schema and the rules.
    pub fn from_json_value(json: serde_json::Value) -> Result<LabelSet> {
        let schema = crate::schema::Schema::compile(SCHEMA, "schemas/label-set.schema.json")?;
        let errors = schema.violations(&json, usize::MAX);
        if !errors.is_empty() {
            bail!(
                "does not match schemas/label-set.schema.json: {}",
                errors.join("; ")
            );
        }
        let set: LabelSet = serde_json::from_value(json)?;
        set.check()?;
        Ok(set)
    }

    /// Rules the schema cannot say: unique names and keys, every output covered.
    fn check(&self) -> Result<()> {
        let mut names = std::collections::HashSet::new();
        let mut keys = std::collections::HashSet::new();
        for l in &self.labels {
            if !names.insert(&l.name) {
                bail!("label {:?} is defined twice", l.name);
            }
            if !keys.insert(&l.key) {
                bail!("key {:?} is used by two labels", l.key);
            }
            let sides: &[Option<Side>] = if l.sided {
                &[Some(Side::Left), Some(Side::Right)]
            } else {
                &[None]
            };
            for &side in sides {
                let t = self.resolve(l, side);
                for out in &self.outputs {
                    if !t.contains_key(out) {
                        bail!("label {:?} gives no target for output {out:?}", l.name);
                    }
                }
                if let Some(extra) = t.keys().find(|k| !self.outputs.contains(k)) {
                    bail!(
                        "label {:?} names {extra:?}, which is not in outputs",
                        l.name
                    );
                }
            }
        }
        Ok(())
    }

    /// The rule a catalog's label set must meet for the TUI: every key one
    /// character, none of [`RESERVED_KEYS`]. Checked when a catalog is made
    /// or its set replaced; a stored set is not re-checked on open, so an
    /// older catalog can still be read.
    pub fn check_keys(&self) -> Result<()> {
        for l in &self.labels {
            let mut chars = l.key.chars();
            let (Some(c), None) = (chars.next(), chars.next()) else {
                bail!(
                    "label {:?} has key {:?}: a key is one character",
                    l.name,
                    l.key
                );
            };
            if RESERVED_KEYS.contains(&c) {
                bail!(
                    "label {:?} has key {:?}, which the TUI uses for itself; give it another key \
                     (reserved: {})",
                    l.name,
                    l.key,
                    RESERVED_KEYS.iter().collect::<String>()
                );
            }
        }
        Ok(())
    }

    fn resolve(&self, l: &Label, side: Option<Side>) -> BTreeMap<String, Target> {
        let mut t = l.targets.clone();
        if let (Some(sides), Some(side)) = (&l.sides, side) {
            let extra = match side {
                Side::Left => &sides.left,
                Side::Right => &sides.right,
            };
            t.extend(extra.iter().map(|(k, v)| (k.clone(), *v)));
        }
        t
    }

    /// The labels' names, in order.
    pub fn names(&self) -> Vec<&str> {
        self.labels.iter().map(|l| l.name.as_str()).collect()
    }

    /// Look a label up by name; the error lists the valid ones.
    pub fn get(&self, name: &str) -> Result<&Label> {
        self.labels.iter().find(|l| l.name == name).ok_or_else(|| {
            anyhow!(
                "unknown label {name:?}: the label set {:?} has {}",
                self.name,
                self.names().join(", ")
            )
        })
    }

    /// Check a label and side together: a sided label needs a side, others take none.
    pub fn validate(&self, name: &str, side: Option<Side>) -> Result<&Label> {
        let l = self.get(name)?;
        match (l.sided, side) {
            (true, None) => bail!("label {name:?} needs a side: add --side left or --side right"),
            (false, Some(s)) => bail!("label {name:?} has no side, but side {s} was given"),
            _ => Ok(l),
        }
    }

    /// The targets of a label (with its side, for a sided label), output by output.
    pub fn targets(&self, name: &str, side: Option<Side>) -> Result<BTreeMap<String, Target>> {
        let l = self.validate(name, side)?;
        Ok(self.resolve(l, side))
    }

    /// The disagreement tolerance of a label's target: the label's own
    /// `tolerance`, else `default_tolerance`.
    pub fn tolerance(&self, name: &str, target: f64) -> f64 {
        self.labels
            .iter()
            .find(|l| l.name == name)
            .and_then(|l| l.tolerance)
            .unwrap_or_else(|| default_tolerance(target))
    }

    /// Canonical JSON: field order fixed by the types, maps sorted.
    pub fn canonical_json(&self) -> String {
        // Serialising these plain types cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// SHA-256 of the canonical JSON, so comments and layout of the TOML do not change it.
    pub fn hash(&self) -> String {
        crate::hash::sha256_hex(self.canonical_json().as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_set_has_the_six_labels() {
        let set = LabelSet::default_set().unwrap();
        assert_eq!(
            set.names(),
            ["closed", "open", "wink", "partial", "puff", "sneer"]
        );
        let wink = set.targets("wink", Some(Side::Left)).unwrap();
        assert_eq!(wink["blink_left"], Target::Value(1.0));
        assert_eq!(wink["blink_right"], Target::Value(0.0));
        assert_eq!(wink["puff"], Target::DontCare(DontCare::DontCare));
        let puff = set.targets("puff", None).unwrap();
        assert_eq!(puff["puff"], Target::Value(1.0));
        assert_eq!(puff["blink_left"], Target::DontCare(DontCare::DontCare));
    }

    #[test]
    fn unknown_label_lists_the_valid_ones() {
        let set = LabelSet::default_set().unwrap();
        let err = set.get("smile").unwrap_err().to_string();
        assert!(
            err.contains("smile") && err.contains("closed, open, wink, partial, puff, sneer"),
            "{err}"
        );
        assert!(set.validate("wink", None).is_err());
        assert!(set.validate("open", Some(Side::Left)).is_err());
    }

    #[test]
    fn hash_ignores_comments_but_not_content() {
        let a = LabelSet::from_toml(DEFAULT_TOML).unwrap();
        let b = LabelSet::from_toml(&format!("# another comment\n{DEFAULT_TOML}")).unwrap();
        assert_eq!(a.hash(), b.hash());
        let changed = DEFAULT_TOML.replace("blink_left = 0.5", "blink_left = 0.4");
        assert_ne!(a.hash(), LabelSet::from_toml(&changed).unwrap().hash());
    }

    #[test]
    fn the_default_keys_pass_and_every_reserved_key_is_refused() {
        let set = LabelSet::default_set().unwrap();
        set.check_keys().unwrap();
        for &k in RESERVED_KEYS {
            let mut s = set.clone();
            s.labels[0].key = k.to_string();
            let e = s.check_keys().unwrap_err().to_string();
            assert!(e.contains("TUI"), "{k:?}: {e}");
        }
        let mut s = set.clone();
        s.labels[0].key = "cc".into();
        assert!(s.check_keys().is_err());
    }

    #[test]
    fn invalid_sets_are_refused() {
        let cases = [
            DEFAULT_TOML.replace("key = \"o\"", "key = \"c\""),
            DEFAULT_TOML.replace("blink_left = 0.5", "blink_left = 1.5"),
            DEFAULT_TOML.replace("blink_left = 0.5", "blink_left = \"maybe\""),
            DEFAULT_TOML.replace("sided = true\n", ""),
            DEFAULT_TOML.replace("puff = 1.0, sneer = 0.0", "puff = 1.0"),
            DEFAULT_TOML.replace("name = \"sneer\"", "name = \"puff\""),
            format!("{DEFAULT_TOML}\ncolour = \"red\"\n"),
            "not = [toml".to_string(),
        ];
        for (i, c) in cases.iter().enumerate() {
            assert!(
                LabelSet::from_toml(c).is_err(),
                "case {i} should be refused"
            );
        }
    }
}

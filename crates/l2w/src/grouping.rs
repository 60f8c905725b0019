//! The grouping table of the landmarks-to-weights network (paper §3.4,
//! Fig. 3): the eight landmark regions, the groups of regions that a target
//! depending on several reads through a group MLP, and which region or
//! group feeds each target's head. It is data (`models/l2w-grouping.json`,
//! schema `schemas/l2w-grouping.schema.json`), so a rig with other targets
//! brings its own table instead of a code change.

use anyhow::{anyhow, bail, Context, Result};
use facereel_core::schema::Schema;
use serde::Deserialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The schema of a grouping table.
pub(crate) const GROUPING_SCHEMA: &str = include_str!("../../../schemas/l2w-grouping.schema.json");

/// The table for the default character (`models/l2w-grouping.json`).
pub(crate) const DEFAULT_GROUPING_JSON: &str = include_str!("../../../models/l2w-grouping.json");

/// The eight regions, in the order the network lays them out.
pub(crate) const REGION_NAMES: [&str; 8] = [
    "eyebrow_left",
    "eyebrow_right",
    "eye_left",
    "eye_right",
    "nose",
    "nostril",
    "teeth",
    "lips",
];

#[derive(Deserialize)]
struct File {
    regions: BTreeMap<String, Vec<[usize; 2]>>,
    groups: BTreeMap<String, Vec<String>>,
    targets: BTreeMap<String, String>,
}

/// One region: its landmark indices, in the order the table lists them.
#[derive(Clone, Debug, PartialEq)]
pub struct Region {
    /// Its name (`mouth`).
    pub name: String,
    /// Its landmarks (iBUG indices, 0-based).
    pub points: Vec<usize>,
}

impl Region {
    /// Maximal runs of consecutive indices, as `(first, end exclusive)`: what
    /// the network slices out of its input.
    pub fn runs(&self) -> Vec<(usize, usize)> {
        let mut out: Vec<(usize, usize)> = Vec::new();
        for &p in &self.points {
            match out.last_mut() {
                Some(r) if r.1 == p => r.1 = p + 1,
                _ => out.push((p, p + 1)),
            }
        }
        out
    }
}

/// Regions read together by the targets that span them.
#[derive(Clone, Debug, PartialEq)]
pub struct Group {
    /// Its name.
    pub name: String,
    /// Indices into [`Grouping::regions`].
    pub regions: Vec<usize>,
}

/// What a target's head reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Source {
    /// One region (index into [`Grouping::regions`]).
    Region(usize),
    /// A group of regions (index into [`Grouping::groups`]).
    Group(usize),
}

/// The table of regions, groups and target sources (paper Fig. 3).
#[derive(Clone, Debug, PartialEq)]
pub struct Grouping {
    /// The regions.
    pub regions: Vec<Region>,
    /// The groups.
    pub groups: Vec<Group>,
    /// Target name to source.
    pub targets: BTreeMap<String, Source>,
    /// SHA-256 of the file's text, written into trained models.
    pub hash: String,
}

impl Grouping {
    /// The table shipped in `models/l2w-grouping.json`.
    pub fn default_grouping() -> Result<Grouping> {
        Self::parse(DEFAULT_GROUPING_JSON, "models/l2w-grouping.json")
    }

    /// Read and check a table file; errors name it.
    pub fn load(path: &Path) -> Result<Grouping> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the grouping table {}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Read and check a table; `what` names it in errors.
    pub fn parse(text: &str, what: &str) -> Result<Grouping> {
        let json: serde_json::Value = serde_json::from_str(text).map_err(|e| {
            anyhow!("grouping table {what} is not JSON ({e}); see schemas/l2w-grouping.schema.json")
        })?;
        let schema = Schema::compile(GROUPING_SCHEMA, "schemas/l2w-grouping.schema.json")?;
        let errors = schema.violations(&json, 5);
        if !errors.is_empty() {
            bail!(
                "grouping table {what} does not follow schemas/l2w-grouping.schema.json: {}",
                errors.join("; ")
            );
        }
        let f: File =
            serde_json::from_value(json).with_context(|| format!("grouping table {what}"))?;
        let mut owner: BTreeMap<usize, &str> = BTreeMap::new();
        let mut regions = Vec::new();
        for name in REGION_NAMES {
            let mut points = Vec::new();
            for &[a, b] in &f.regions[name] {
                if a > b {
                    bail!("grouping table {what}: region {name} has the range [{a}, {b}], whose first index is after its last");
                }
                for p in a..=b {
                    if let Some(other) = owner.insert(p, name) {
                        bail!("grouping table {what}: landmark {p} is in both {other} and {name}; a landmark belongs to one region");
                    }
                    points.push(p);
                }
            }
            regions.push(Region {
                name: name.to_string(),
                points,
            });
        }
        let region_index = |n: &str| REGION_NAMES.iter().position(|r| *r == n);
        let mut groups = Vec::new();
        for (name, members) in &f.groups {
            if region_index(name).is_some() {
                bail!("grouping table {what}: group {name} has a region's name; name it otherwise");
            }
            let regions = members
                .iter()
                .map(|m| region_index(m).ok_or_else(|| anyhow!("group {name}: no region {m}")))
                .collect::<Result<Vec<_>>>()?;
            groups.push(Group {
                name: name.clone(),
                regions,
            });
        }
        let mut targets = BTreeMap::new();
        for (t, s) in &f.targets {
            let src = match (
                region_index(s),
                groups.iter().position(|g| &g.name == s),
            ) {
                (Some(r), _) => Source::Region(r),
                (None, Some(g)) => Source::Group(g),
                (None, None) => bail!(
                    "grouping table {what}: target {t} reads {s:?}, which is neither a region ({}) nor a group ({})",
                    REGION_NAMES.join(", "),
                    groups.iter().map(|g| g.name.as_str()).collect::<Vec<_>>().join(", ")
                ),
            };
            targets.insert(t.clone(), src);
        }
        // Parts that feed no head would be trained for nothing: most likely a typo.
        let used: BTreeSet<Source> = targets.values().copied().collect();
        for (gi, g) in groups.iter().enumerate() {
            if !used.contains(&Source::Group(gi)) {
                bail!("grouping table {what}: group {} feeds no target; remove it or point a target at it", g.name);
            }
        }
        for (ri, r) in regions.iter().enumerate() {
            let feeds = used.contains(&Source::Region(ri))
                || groups
                    .iter()
                    .enumerate()
                    .any(|(gi, g)| g.regions.contains(&ri) && used.contains(&Source::Group(gi)));
            if !feeds {
                bail!(
                    "grouping table {what}: region {} feeds no target, directly or through a group",
                    r.name
                );
            }
        }
        Ok(Grouping {
            regions,
            groups,
            targets,
            hash: facereel_core::hash::sha256_hex(text.as_bytes()),
        })
    }

    /// The source of each of `names` (a character's targets, in its order).
    /// Every target needs a row, and every row a target: a table written for
    /// another rig is refused rather than half used.
    pub fn resolve(&self, names: &[&str]) -> Result<Vec<Source>> {
        let missing: Vec<&str> = names
            .iter()
            .filter(|n| !self.targets.contains_key(**n))
            .copied()
            .collect();
        if !missing.is_empty() {
            bail!(
                "the grouping table has no row for the character's targets {}: add them to it (--grouping)",
                missing.join(", ")
            );
        }
        let extra: Vec<&str> = self
            .targets
            .keys()
            .filter(|t| !names.contains(&t.as_str()))
            .map(|t| t.as_str())
            .collect();
        if !extra.is_empty() {
            bail!(
                "the grouping table names targets the character does not have: {}; it was written for another rig",
                extra.join(", ")
            );
        }
        Ok(names.iter().map(|n| self.targets[*n]).collect())
    }

    /// Every landmark some region uses, ascending: the points the
    /// No-Grouping network sees too, so the variants differ only in how
    /// they combine the same input.
    pub fn used_points(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .regions
            .iter()
            .flat_map(|r| r.points.iter().copied())
            .collect();
        v.sort_unstable();
        v
    }

    /// A name for a source.
    pub fn source_name(&self, s: Source) -> &str {
        match s {
            Source::Region(r) => &self.regions[r].name,
            Source::Group(g) => &self.groups[g].name,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use facereel_character::Character;

    #[test]
    fn the_default_table_covers_the_default_character() {
        let g = Grouping::default_grouping().unwrap();
        let c = Character::default_character().unwrap();
        let src = g.resolve(&c.names()).unwrap();
        assert_eq!(src.len(), 66);
        let at = |n: &str| src[c.index(n).unwrap()];
        // Fig. 3's examples: a viseme reads the mouth group, a brow target its region.
        assert_eq!(g.source_name(at("viseme_aa")), "mouth");
        assert_eq!(g.source_name(at("browDownLeft")), "eyebrow_left");
        assert_eq!(g.regions[6].runs(), vec![(60, 68), (3, 14)]);
        let pts = g.used_points();
        assert_eq!(pts.len(), 68 - 6);
        assert!(!pts.contains(&0) && !pts.contains(&16) && pts.contains(&8));
    }

    #[test]
    fn bad_tables_are_refused_with_the_cause() {
        let base: serde_json::Value = serde_json::from_str(DEFAULT_GROUPING_JSON).unwrap();
        let err = |f: &dyn Fn(&mut serde_json::Value)| {
            let mut v = base.clone();
            f(&mut v);
            format!(
                "{:#}",
                Grouping::parse(&v.to_string(), "t.json").err().unwrap()
            )
        };
        let e = err(&|v| v["regions"]["lips"] = serde_json::json!([[48, 60]]));
        assert!(e.contains("landmark 60"), "{e}");
        let e = err(&|v| v["targets"]["jawOpen"] = "chin".into());
        assert!(e.contains("jawOpen") && e.contains("chin"), "{e}");
        let e = err(&|v| {
            v["regions"].as_object_mut().unwrap().remove("nose");
        });
        assert!(e.contains("schema"), "{e}");
        let e = err(&|v| v["groups"]["spare"] = serde_json::json!(["nose", "lips"]));
        assert!(e.contains("spare"), "{e}");
        let e = err(&|v| v["regions"]["nose"] = serde_json::json!([[30, 27]]));
        assert!(e.contains("after its last"), "{e}");
        assert!(Grouping::parse("{", "t.json").is_err());
        // A table for another rig does not resolve against this character.
        let g = Grouping::default_grouping().unwrap();
        let c = Character::default_character().unwrap();
        let mut names = c.names();
        names.pop();
        let e = format!("{:#}", g.resolve(&names).err().unwrap());
        assert!(e.contains("viseme_U"), "{e}");
        names.push("somethingElse");
        let e = format!("{:#}", g.resolve(&names).err().unwrap());
        assert!(e.contains("somethingElse"), "{e}");
    }
}

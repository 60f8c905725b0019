//! Each actor's neutral face: the resting shape their expressions are
//! measured from. A stored neutral was set by hand (one frame, or a take at
//! rest) or fixed from an estimate; an actor without one gets the estimate
//! over their takes (`l2w::solver::actor_neutral`), which moves as takes are
//! added.

use anyhow::{bail, Context, Result};
use rusqlite::{params, OptionalExtension};
use serde::Serialize;

use super::{audit, Catalog};

/// How a stored neutral was made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NeutralMethod {
    /// One frame chosen by hand.
    Frame,
    /// The median of a take recorded at rest.
    Take,
    /// The estimate over the actor's takes, fixed when it was stored.
    Estimate,
}

impl NeutralMethod {
    /// Its name, as stored.
    pub fn name(self) -> &'static str {
        match self {
            NeutralMethod::Frame => "frame",
            NeutralMethod::Take => "take",
            NeutralMethod::Estimate => "estimate",
        }
    }

    fn from_name(s: &str) -> Result<NeutralMethod> {
        Ok(match s {
            "frame" => NeutralMethod::Frame,
            "take" => NeutralMethod::Take,
            "estimate" => NeutralMethod::Estimate,
            _ => bail!("unknown neutral method {s:?} in the catalog"),
        })
    }
}

/// A neutral to store.
#[derive(Clone, Debug, PartialEq)]
pub struct NewNeutral {
    /// 68 points in the template's frame.
    pub points: Vec<[f32; 2]>,
    /// How it was made.
    pub method: NeutralMethod,
    /// The clip it was taken from, for `frame` and `take`.
    pub clip: Option<i64>,
    /// The frame, for `frame`.
    pub frame: Option<u32>,
    /// Faces it was made from.
    pub faces: u64,
    /// Where it came from, in words.
    pub source: String,
}

/// A stored neutral.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StoredNeutral {
    /// The actor.
    pub actor: String,
    /// 68 points in the template's frame.
    pub points: Vec<[f32; 2]>,
    /// How it was made.
    pub method: NeutralMethod,
    /// The clip it was taken from.
    pub clip: Option<i64>,
    /// The frame it was taken from.
    pub frame: Option<u32>,
    /// Faces it was made from.
    pub faces: u64,
    /// Where it came from, in words.
    pub source: String,
    /// Who stored it.
    pub set_by: String,
    /// When (UTC).
    pub set_at: String,
}

/// Points of a neutral: 68 finite numbers pairs.
fn check_points(points: &[[f32; 2]]) -> Result<()> {
    if points.len() != 68 {
        bail!("a neutral has 68 landmarks, not {}", points.len());
    }
    if points.iter().flatten().any(|v| !v.is_finite()) {
        bail!("a neutral's landmarks must be finite numbers");
    }
    Ok(())
}

impl Catalog {
    /// The neutral stored for `actor`, if any; an unknown actor is an error.
    pub fn actor_neutral(&self, actor: &str) -> Result<Option<StoredNeutral>> {
        let id = self.actor_id(actor)?;
        let row = self
            .conn
            .query_row(
                "SELECT points, method, clip_id, frame, faces, source, set_by, set_at
                 FROM actor_neutrals WHERE actor_id = ?1",
                [id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, Option<i64>>(2)?,
                        r.get::<_, Option<u32>>(3)?,
                        r.get::<_, i64>(4)?,
                        r.get::<_, String>(5)?,
                        r.get::<_, String>(6)?,
                        r.get::<_, String>(7)?,
                    ))
                },
            )
            .optional()?;
        let Some((points, method, clip, frame, faces, source, set_by, set_at)) = row else {
            return Ok(None);
        };
        let why = || {
            format!(
                "the neutral stored for actor {actor:?} in {} is damaged; set it again with \
                 `facereel actor neutral {actor} --clip N [--frame F]` or `--clear` it",
                self.path.display()
            )
        };
        let points: Vec<[f32; 2]> = serde_json::from_str(&points).with_context(why)?;
        check_points(&points).with_context(why)?;
        Ok(Some(StoredNeutral {
            actor: actor.to_string(),
            points,
            method: NeutralMethod::from_name(&method).with_context(why)?,
            clip,
            frame,
            faces: faces.max(0) as u64,
            source,
            set_by,
            set_at,
        }))
    }

    /// Store `actor`'s neutral in place of the one before (one transaction,
    /// with an audit row saying what it replaced).
    pub fn set_actor_neutral(&self, actor: &str, n: &NewNeutral) -> Result<()> {
        check_points(&n.points)?;
        let id = self.actor_id(actor)?;
        let who = super::current_user();
        let points = serde_json::to_string(&n.points)?;
        self.write(|tx| {
            let old: Option<String> = tx
                .query_row(
                    "SELECT source FROM actor_neutrals WHERE actor_id = ?1",
                    [id],
                    |r| r.get(0),
                )
                .optional()?;
            tx.execute(
                "INSERT OR REPLACE INTO actor_neutrals
                    (actor_id, points, method, clip_id, frame, faces, source, set_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    id,
                    points,
                    n.method.name(),
                    n.clip,
                    n.frame,
                    n.faces as i64,
                    n.source,
                    who
                ],
            )?;
            audit(
                tx,
                &who,
                n.clip,
                &format!("actor.neutral:{actor}"),
                old.as_deref(),
                Some(&n.source),
            )
        })
    }

    /// Forget `actor`'s stored neutral, so the estimate is used again.
    /// Whether there was one.
    pub fn clear_actor_neutral(&self, actor: &str) -> Result<bool> {
        let id = self.actor_id(actor)?;
        let who = super::current_user();
        self.write(|tx| {
            let old: Option<String> = tx
                .query_row(
                    "SELECT source FROM actor_neutrals WHERE actor_id = ?1",
                    [id],
                    |r| r.get(0),
                )
                .optional()?;
            if old.is_none() {
                return Ok(false);
            }
            tx.execute("DELETE FROM actor_neutrals WHERE actor_id = ?1", [id])?;
            audit(
                tx,
                &who,
                None,
                &format!("actor.neutral:{actor}"),
                old.as_deref(),
                None,
            )?;
            Ok(true)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use facereel_core::labels::LabelSet;

    fn points(shift: f32) -> Vec<[f32; 2]> {
        (0..68)
            .map(|k| [k as f32 + shift, 2.0 * k as f32])
            .collect()
    }

    #[test]
    fn a_neutral_is_stored_replaced_and_cleared_with_an_audit_trail() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.db");
        let cat = Catalog::create(&path, &LabelSet::default_set().unwrap()).unwrap();
        cat.add_actor("ana", "").unwrap();
        assert_eq!(cat.actor_neutral("ana").unwrap(), None);
        assert!(cat.actor_neutral("nobody").is_err());
        let first = NewNeutral {
            points: points(0.0),
            method: NeutralMethod::Frame,
            clip: Some(3),
            frame: Some(7),
            faces: 1,
            source: "clip 3 frame 7".into(),
        };
        cat.set_actor_neutral("ana", &first).unwrap();
        let got = cat.actor_neutral("ana").unwrap().unwrap();
        assert_eq!(
            (got.points.clone(), got.method, got.clip, got.frame),
            (points(0.0), NeutralMethod::Frame, Some(3), Some(7))
        );
        let second = NewNeutral {
            points: points(1.5),
            method: NeutralMethod::Take,
            clip: Some(4),
            frame: None,
            faces: 90,
            source: "take: clip 4".into(),
        };
        cat.set_actor_neutral("ana", &second).unwrap();
        let got = cat.actor_neutral("ana").unwrap().unwrap();
        assert_eq!((got.points, got.faces), (points(1.5), 90));
        // Bad points are refused and the stored one stays.
        let mut bad = second.clone();
        bad.points[5][1] = f32::NAN;
        assert!(cat.set_actor_neutral("ana", &bad).is_err());
        bad.points.truncate(10);
        assert!(cat.set_actor_neutral("ana", &bad).is_err());
        assert_eq!(
            cat.actor_neutral("ana").unwrap().unwrap().source,
            "take: clip 4"
        );
        assert!(cat.clear_actor_neutral("ana").unwrap());
        assert!(!cat.clear_actor_neutral("ana").unwrap());
        assert_eq!(cat.actor_neutral("ana").unwrap(), None);
        let trail: Vec<(Option<String>, Option<String>)> = cat
            .conn
            .prepare("SELECT old, new FROM audit WHERE field = 'actor.neutral:ana' ORDER BY id")
            .unwrap()
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .unwrap()
            .collect::<rusqlite::Result<_>>()
            .unwrap();
        assert_eq!(
            trail,
            vec![
                (None, Some("clip 3 frame 7".into())),
                (Some("clip 3 frame 7".into()), Some("take: clip 4".into())),
                (Some("take: clip 4".into()), None),
            ]
        );
    }

    #[test]
    fn property_damaged_or_hostile_stored_neutrals_are_errors_that_say_how_to_fix_them() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.db");
        let cat = Catalog::create(&path, &LabelSet::default_set().unwrap()).unwrap();
        cat.add_actor("ana", "").unwrap();
        let good = serde_json::to_string(&points(0.0)).unwrap();
        let mut cases: Vec<(String, String)> = vec![
            ("[[1,2]]".into(), "frame".into()),
            (good.replace("[0.0,0.0]", "[1e999,0.0]"), "frame".into()),
            (good.replace("[0.0,0.0]", "[null,0.0]"), "frame".into()),
            (good.clone(), "guess".into()),
            (good[..good.len() / 2].to_string(), "take".into()),
            ("{\"a\":1}".into(), "take".into()),
            (String::new(), "estimate".into()),
        ];
        // Random bytes and random cuts of a good row.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for _ in 0..40 {
            let len = (next() % 300) as usize;
            let junk: String = (0..len)
                .map(|_| char::from_u32((next() % 0x3000) as u32).unwrap_or('?'))
                .collect();
            cases.push((junk, "frame".into()));
            let cut = (next() as usize) % good.len();
            cases.push((good[..cut].to_string(), "take".into()));
        }
        for (points_text, method) in cases {
            // The table's CHECK keeps unknown methods out; a catalog edited
            // by other tools may hold anything else.
            cat.conn
                .execute_batch("DELETE FROM actor_neutrals; PRAGMA ignore_check_constraints = ON;")
                .unwrap();
            cat.conn
                .execute(
                    "INSERT INTO actor_neutrals(actor_id, points, method, faces, source, set_by)
                     VALUES (1, ?1, ?2, 1, 'x', 'y')",
                    params![points_text, method],
                )
                .unwrap();
            let e = format!("{:#}", cat.actor_neutral("ana").unwrap_err());
            assert!(e.contains("--clear") && e.contains("ana"), "{e}");
        }
        // And a good row still reads.
        cat.conn
            .execute_batch("DELETE FROM actor_neutrals")
            .unwrap();
        cat.conn
            .execute(
                "INSERT INTO actor_neutrals(actor_id, points, method, faces, source, set_by)
                 VALUES (1, ?1, 'frame', 1, 'x', 'y')",
                [good],
            )
            .unwrap();
        assert_eq!(
            cat.actor_neutral("ana").unwrap().unwrap().points,
            points(0.0)
        );
    }
}

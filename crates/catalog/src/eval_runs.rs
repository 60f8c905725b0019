//! Stored classifier evaluations (`facereel eval`): one `eval_runs` row per
//! run with its metrics as JSON, and every per-frame prediction beside it so
//! the numbers can be recomputed from the catalog alone.

use anyhow::{Context, Result};
use rusqlite::params;
use serde::Serialize;

use super::Catalog;

/// A run to store.
#[derive(Clone, Debug)]
pub struct NewEvalRun {
    /// SHA-256 of the model file.
    pub model_sha256: String,
    /// The model file.
    pub model_path: String,
    /// `blink` or `special`.
    pub kind: String,
    /// The data set's hash (`Provenance::dataset_hash`).
    pub dataset: String,
    /// `catalog PATH` or `export DIR`.
    pub dataset_source: String,
    /// `test`, `validation`, `train`, or `clip:N`.
    pub split: String,
    /// The threshold the metrics used.
    pub threshold: f64,
    /// Frames evaluated.
    pub frames: u64,
    /// The metrics, as `eval` computed them.
    pub metrics: serde_json::Value,
}

/// One model output on one frame. `target` is `None` where the label does not care.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StoredPrediction {
    /// The clip.
    pub clip: i64,
    /// The frame's index in the clip.
    pub frame: u32,
    /// The clip's actor.
    pub actor: String,
    /// The clip's label.
    pub label: String,
    /// The model output (`blink_left`, ...).
    pub output: String,
    /// The label's target for it.
    pub target: Option<f64>,
    /// The model's value.
    pub prediction: f64,
}

/// A stored evaluation run.
#[derive(Clone, Debug, Serialize)]
pub struct EvalRun {
    /// Its row id.
    pub id: i64,
    /// When it was stored (UTC).
    pub at: String,
    /// SHA-256 of the model file.
    pub model_sha256: String,
    /// The model file.
    pub model_path: String,
    /// `blink` or `special`.
    pub kind: String,
    /// The data set's hash.
    pub dataset: String,
    /// `catalog PATH` or `export DIR`.
    pub dataset_source: String,
    /// Which frames: a split or `clip:N`.
    pub split: String,
    /// The threshold the metrics used.
    pub threshold: f64,
    /// Frames evaluated.
    pub frames: u64,
    /// The metrics.
    pub metrics: serde_json::Value,
}

impl Catalog {
    /// Store a run and its predictions in one transaction; returns its id.
    pub fn insert_eval_run(&self, run: &NewEvalRun, preds: &[StoredPrediction]) -> Result<i64> {
        self.write(|tx| {
            tx.execute(
                "INSERT INTO eval_runs(model_sha256, model_path, kind, dataset, dataset_source,
                                       split, threshold, frames, metrics)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                params![
                    run.model_sha256,
                    run.model_path,
                    run.kind,
                    run.dataset,
                    run.dataset_source,
                    run.split,
                    run.threshold,
                    run.frames as i64,
                    run.metrics.to_string()
                ],
            )?;
            let id = tx.last_insert_rowid();
            let mut st = tx.prepare(
                "INSERT INTO eval_predictions(run_id, clip_id, frame, actor, label, output, target, prediction)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            )?;
            for p in preds {
                st.execute(params![
                    id,
                    p.clip,
                    p.frame,
                    p.actor,
                    p.label,
                    p.output,
                    p.target,
                    p.prediction
                ])?;
            }
            Ok(id)
        })
    }

    /// Evaluation runs, newest first; only those of one model (by SHA-256)
    /// when `model_sha256` is given. What the TUI's Models view lists.
    pub fn list_eval_runs(&self, model_sha256: Option<&str>, limit: u32) -> Result<Vec<EvalRun>> {
        let mut st = self.conn.prepare(
            "SELECT id, at, model_sha256, model_path, kind, dataset, dataset_source, split,
                    threshold, frames, metrics
             FROM eval_runs WHERE ?1 IS NULL OR model_sha256 = ?1
             ORDER BY id DESC LIMIT ?2",
        )?;
        let rows = st.query_map(params![model_sha256, limit], |r| {
            Ok((
                EvalRun {
                    id: r.get(0)?,
                    at: r.get(1)?,
                    model_sha256: r.get(2)?,
                    model_path: r.get(3)?,
                    kind: r.get(4)?,
                    dataset: r.get(5)?,
                    dataset_source: r.get(6)?,
                    split: r.get(7)?,
                    threshold: r.get(8)?,
                    frames: r.get::<_, i64>(9)? as u64,
                    metrics: serde_json::Value::Null,
                },
                r.get::<_, String>(10)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (mut run, metrics) = row?;
            run.metrics = serde_json::from_str(&metrics)
                .with_context(|| format!("eval run {}: stored metrics are not JSON", run.id))?;
            out.push(run);
        }
        Ok(out)
    }

    /// The stored predictions of run `id`, by clip, frame and output.
    pub fn eval_predictions(&self, id: i64) -> Result<Vec<StoredPrediction>> {
        let mut st = self.conn.prepare(
            "SELECT clip_id, frame, actor, label, output, target, prediction
             FROM eval_predictions WHERE run_id = ?1 ORDER BY clip_id, frame, output",
        )?;
        let rows = st.query_map([id], |r| {
            Ok(StoredPrediction {
                clip: r.get(0)?,
                frame: r.get(1)?,
                actor: r.get(2)?,
                label: r.get(3)?,
                output: r.get(4)?,
                target: r.get(5)?,
                prediction: r.get(6)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{create_at_version, schema};
    use facereel_core::labels::LabelSet;

    fn run(split: &str) -> NewEvalRun {
        NewEvalRun {
            model_sha256: "ab".repeat(32),
            model_path: "/m/blink.onnx".into(),
            kind: "blink".into(),
            dataset: "d".into(),
            dataset_source: "catalog x.db".into(),
            split: split.into(),
            threshold: 0.5,
            frames: 1,
            metrics: serde_json::json!({"frames": 1}),
        }
    }

    fn pred(output: &str, target: Option<f64>) -> StoredPrediction {
        StoredPrediction {
            clip: 1,
            frame: 0,
            actor: "ana".into(),
            label: "open".into(),
            output: output.into(),
            target,
            prediction: 0.25,
        }
    }

    #[test]
    fn a_v3_catalog_migrates_and_stores_runs_in_one_transaction() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("v3.db");
        {
            let conn = create_at_version(&db, 3).unwrap();
            let set = LabelSet::default_set().unwrap();
            conn.execute(
                "INSERT INTO meta VALUES ('label_set.json', ?1)",
                [set.canonical_json()],
            )
            .unwrap();
            conn.execute_batch("INSERT INTO actors(name) VALUES ('ana');")
                .unwrap();
        }
        let cat = Catalog::open(&db).unwrap();
        assert_eq!(cat.schema_version().unwrap(), schema::CURRENT);
        assert_eq!(cat.actors().unwrap().len(), 1, "old rows survive");
        let preds = [pred("blink_left", Some(0.0)), pred("blink_right", None)];
        let id = cat.insert_eval_run(&run("test"), &preds).unwrap();
        assert_eq!(cat.eval_predictions(id).unwrap(), preds);
        // A duplicate prediction fails the insert: no half-stored run remains.
        let dup = [pred("blink_left", Some(0.0)), pred("blink_left", Some(0.0))];
        assert!(cat.insert_eval_run(&run("validation"), &dup).is_err());
        let runs = cat.list_eval_runs(None, 10).unwrap();
        assert_eq!(runs.len(), 1);
        assert_eq!(runs[0].split, "test");
        assert_eq!(runs[0].metrics["frames"], 1);
        assert!(cat.list_eval_runs(Some("other"), 10).unwrap().is_empty());
    }
}

//! The split a classifier was trained with, rebuilt from its metadata, so
//! that evaluating on "test" reads the frames training held out.

use anyhow::Result;
use std::collections::BTreeMap;

use facereel_dataset::kind::ModelKind;
use facereel_dataset::{parse_ratios, Options, SplitBy};
use facereel_models::infer::SPLIT_KEY;

/// Split rules given on the command line; each one given replaces the
/// model's own.
#[derive(Clone, Debug, Default)]
pub struct SplitOverrides {
    /// `--split-by`.
    pub split_by: Option<SplitBy>,
    /// `--ratios`, normalised.
    pub ratios: Option<[f64; 3]>,
    /// `--split-seed`.
    pub seed: Option<u64>,
}

/// The export options that cut the catalog as the model's training did:
/// the rules recorded under [`SPLIT_KEY`] in `meta`, with `overrides` on
/// top. A model without the record (or with one that does not parse) gets
/// the export's defaults, by actor, seed 0.
pub fn trained_split(
    meta: &BTreeMap<String, String>,
    kind: ModelKind,
    overrides: &SplitOverrides,
) -> Result<Options> {
    let record: Option<serde_json::Value> = meta
        .get(SPLIT_KEY)
        .and_then(|s| serde_json::from_str(s).ok());
    let field = |name: &str| record.as_ref().map(|r| &r[name]);
    let split_by = match (
        overrides.split_by,
        field("split_by").and_then(|v| v.as_str()),
    ) {
        (Some(s), _) => s,
        (None, Some(s)) => SplitBy::parse(s)?,
        (None, None) => SplitBy::Actor,
    };
    let recorded_ratios = field("ratios")
        .and_then(|v| v.as_array())
        .map(|r| r.iter().filter_map(|x| x.as_f64()).collect::<Vec<_>>())
        .filter(|r| r.len() == 3);
    let ratios = match (overrides.ratios, recorded_ratios) {
        (Some(r), _) => r,
        // Checked and normalised as the command line's would be: metadata is
        // outside input too.
        (None, Some(r)) => parse_ratios(&format!("{},{},{}", r[0], r[1], r[2]))?,
        (None, None) => Options::default().ratios,
    };
    let seed = overrides
        .seed
        .or_else(|| field("seed").and_then(|v| v.as_u64()))
        .unwrap_or(0);
    Ok(Options {
        kind: kind.export_kind(),
        split_by,
        ratios,
        seed,
        include_excluded: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(split: &str) -> BTreeMap<String, String> {
        BTreeMap::from([(SPLIT_KEY.to_string(), split.to_string())])
    }

    #[test]
    fn the_recorded_rules_come_back_and_overrides_win() {
        let m = meta(r#"{"split_by":"session","ratios":[2.0,1.0,1.0],"seed":7}"#);
        let o = trained_split(&m, ModelKind::Blink, &SplitOverrides::default()).unwrap();
        assert_eq!(o.split_by, SplitBy::Session);
        assert_eq!(o.ratios, [0.5, 0.25, 0.25]);
        assert_eq!(o.seed, 7);
        assert_eq!(o.kind, facereel_dataset::Kind::Blink);
        let over = SplitOverrides {
            split_by: Some(SplitBy::Actor),
            ratios: Some([0.6, 0.2, 0.2]),
            seed: Some(3),
        };
        let o = trained_split(&m, ModelKind::Special, &over).unwrap();
        assert_eq!(
            (o.split_by, o.ratios, o.seed),
            (SplitBy::Actor, [0.6, 0.2, 0.2], 3)
        );
        assert_eq!(o.kind, facereel_dataset::Kind::Special);
    }

    #[test]
    fn a_model_without_a_record_gets_the_export_defaults() {
        for m in [
            BTreeMap::new(),
            meta("not json"),
            meta(r#"{"ratios":[1,2]}"#),
        ] {
            let o = trained_split(&m, ModelKind::Blink, &SplitOverrides::default()).unwrap();
            assert_eq!(o.split_by, SplitBy::Actor);
            assert_eq!(o.ratios, Options::default().ratios);
            assert_eq!(o.seed, 0);
        }
    }

    #[test]
    fn a_recorded_rule_that_is_wrong_is_an_error_not_a_guess() {
        let bad_by = meta(r#"{"split_by":"weekday"}"#);
        assert!(trained_split(&bad_by, ModelKind::Blink, &SplitOverrides::default()).is_err());
        let bad_ratios = meta(r#"{"ratios":[0,0,0]}"#);
        assert!(trained_split(&bad_ratios, ModelKind::Blink, &SplitOverrides::default()).is_err());
    }
}

//! The JSON Schemas of the files facereel reads and writes (`schemas/`):
//! one compiled schema, and its violations in words a user can act on.

use anyhow::{anyhow, Result};
use serde_json::Value;

/// A compiled JSON Schema, with the name errors give it.
pub struct Schema {
    name: String,
    validator: jsonschema::Validator,
}

impl Schema {
    /// Compile `text`, the schema that errors call `name` (its path under
    /// the checkout, such as `schemas/character.schema.json`).
    pub fn compile(text: &str, name: &str) -> Result<Schema> {
        let json: Value =
            serde_json::from_str(text).map_err(|e| anyhow!("{name} is not JSON: {e}"))?;
        let validator = jsonschema::validator_for(&json).map_err(|e| anyhow!("{name}: {e}"))?;
        Ok(Schema {
            name: name.to_string(),
            validator,
        })
    }

    /// The name errors give the schema.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Up to `limit` violations of `value`, each as `at /pointer: what is wrong`
    /// (`/` for the document itself).
    pub fn violations(&self, value: &Value, limit: usize) -> Vec<String> {
        self.validator
            .iter_errors(value)
            .take(limit)
            .map(|e| {
                let at = e.instance_path.to_string();
                let at = if at.is_empty() { "/".to_string() } else { at };
                format!("at {at}: {e}")
            })
            .collect()
    }

    /// `Ok` when `value` follows the schema, else an error that says which
    /// file (`what`) breaks which schema and where.
    pub fn check(&self, value: &Value, what: &str) -> Result<()> {
        let v = self.violations(value, 5);
        if v.is_empty() {
            Ok(())
        } else {
            Err(anyhow!(
                "{what} does not match {}: {}",
                self.name,
                v.join("; ")
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    const S: &str =
        r#"{"type": "object", "required": ["a"], "properties": {"a": {"type": "integer"}}}"#;

    #[test]
    fn violations_name_where_and_what() {
        let s = Schema::compile(S, "schemas/t.json").unwrap();
        assert!(s.check(&json!({"a": 1}), "f").is_ok());
        let e = s
            .check(&json!({"a": "x"}), "file f")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("file f does not match schemas/t.json: at /a:"),
            "{e}"
        );
        let v = s.violations(&json!([]), 5);
        assert_eq!(v.len(), 1);
        assert!(v[0].starts_with("at /: "), "{v:?}");
    }

    #[test]
    fn a_broken_schema_is_an_error_that_names_it() {
        let e = Schema::compile("{", "schemas/t.json")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("schemas/t.json"), "{e}");
        let e = Schema::compile(r#"{"type": 5}"#, "schemas/u.json")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("schemas/u.json"), "{e}");
    }
}

//! Named figures that stages report (porosity, bonds, moduli...) for `summary.json`.

use std::collections::BTreeMap;

use bevy_ecs::prelude::*;
use serde_json::{Map, Value};

/// Figures by dotted name (`packing.porosity`); a dot makes a nested object in the summary.
#[derive(Resource, Default, Debug, Clone, PartialEq)]
pub struct Report {
    /// Values by name.
    pub values: BTreeMap<String, Value>,
}

impl Report {
    /// Sets a number (non-finite values become null, JSON has no NaN).
    pub fn set(&mut self, name: &str, value: f64) {
        let v = if value.is_finite() {
            Value::from(value)
        } else {
            Value::Null
        };
        self.values.insert(name.to_string(), v);
    }

    /// Sets any JSON value.
    pub fn set_value(&mut self, name: &str, value: Value) {
        self.values.insert(name.to_string(), value);
    }

    /// A number, if set.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.values.get(name).and_then(|v| v.as_f64())
    }

    /// Inserts the figures into a JSON object, nesting at dots.
    pub fn merge_into(&self, out: &mut Map<String, Value>) {
        for (name, v) in &self.values {
            let mut parts = name.split('.').peekable();
            let mut node = &mut *out;
            while let Some(p) = parts.next() {
                if parts.peek().is_none() {
                    node.insert(p.to_string(), v.clone());
                } else {
                    let entry = node
                        .entry(p.to_string())
                        .or_insert_with(|| Value::Object(Map::new()));
                    if !entry.is_object() {
                        *entry = Value::Object(Map::new());
                    }
                    match entry {
                        Value::Object(m) => node = m,
                        _ => break,
                    }
                }
            }
        }
    }
}

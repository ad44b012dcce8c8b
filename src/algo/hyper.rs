//! Hyperparameters: SB3 names, defaults, presets, and validated overrides.
//!
//! Each algorithm's config is a serde struct whose field names are Stable-Baselines3's. A run's
//! configuration is built in three layers: the struct's `Default` (SB3's defaults), the
//! environment's preset (rl-baselines3-zoo's tuned values), then the user's overrides. Overrides
//! are checked by name against the struct's fields, then by type, then by each config's
//! `validate`, and every rejection names the hyperparameter and what it accepts.

use std::collections::BTreeMap;
use std::fmt;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::LearnError;

/// Hyperparameter values by SB3 name, as JSON values (numbers, strings, lists, booleans).
pub type HyperParams = BTreeMap<String, Value>;

/// Parses `key=value` as given on a command line: the value is read as JSON when it is valid
/// JSON (`1e-3`, `[400,300]`, `true`), and as a string otherwise (`auto`, `lin_7.3e-4`).
pub fn parse_assignment(text: &str) -> Option<(String, Value)> {
    let (key, value) = text.split_once('=')?;
    let key = key.trim();
    if key.is_empty() {
        return None;
    }
    let value = value.trim();
    let value = serde_json::from_str(value).unwrap_or_else(|_| Value::String(value.to_owned()));
    Some((key.to_owned(), value))
}

/// A config that knows its algorithm's name and the ranges of its fields.
pub trait Config: Serialize + DeserializeOwned + Default + Clone {
    /// Algorithm name for messages.
    const ALGO: &'static str;

    /// The zoo preset for an environment id (empty when the zoo has none).
    fn preset(env_id: &str) -> HyperParams;

    /// Checks value ranges and combinations; errors name the field.
    fn validate(&self) -> Result<(), LearnError>;
}

/// An error for field `name` of algorithm `C`.
pub fn invalid<C: Config>(name: &str, value: impl fmt::Display, allowed: &str) -> LearnError {
    LearnError::InvalidHyperparameter {
        algo: C::ALGO,
        name: name.to_owned(),
        value: value.to_string(),
        allowed: allowed.to_owned(),
    }
}

/// Checks `lo <= x <= hi`.
pub fn check_range<C: Config, T: PartialOrd + fmt::Display + Copy>(
    name: &str,
    x: T,
    lo: T,
    hi: T,
) -> Result<(), LearnError> {
    if x >= lo && x <= hi {
        Ok(())
    } else {
        Err(invalid::<C>(name, x, &format!("[{lo}, {hi}]")))
    }
}

/// Builds the config: defaults, then the environment preset, then `overrides`.
pub fn resolve<C: Config>(env_id: &str, overrides: &HyperParams) -> Result<C, LearnError> {
    let defaults = serde_json::to_value(C::default()).expect("configs serialise to JSON objects");
    let Value::Object(mut fields) = defaults.clone() else {
        unreachable!("configs are structs")
    };
    let allowed = || fields_list(&defaults);
    for (name, value) in C::preset(env_id).into_iter().chain(overrides.clone()) {
        if !fields.contains_key(&name) {
            return Err(LearnError::UnknownHyperparameter {
                algo: C::ALGO,
                name,
                allowed: allowed(),
            });
        }
        // Deserialise this one field alone first, so a type error names it.
        let mut single = defaults.clone();
        single[&name] = value.clone();
        if let Err(e) = serde_json::from_value::<C>(single) {
            return Err(invalid::<C>(&name, &value, &type_hint(&e.to_string())));
        }
        fields.insert(name, value);
    }
    let config: C = serde_json::from_value(Value::Object(fields))
        .map_err(|e| LearnError::bad_checkpoint(format!("config does not deserialise: {e}")))?;
    config.validate()?;
    Ok(config)
}

fn fields_list(defaults: &Value) -> String {
    defaults
        .as_object()
        .map(|o| o.keys().cloned().collect::<Vec<_>>().join(", "))
        .unwrap_or_default()
}

/// Turns serde's "invalid type: string \"x\", expected f32" into "expected f32".
fn type_hint(message: &str) -> String {
    match message.find("expected") {
        Some(i) => message[i..].to_owned(),
        None => message.to_owned(),
    }
}

/// A learning-rate (or clip-range) schedule over training progress, as in the zoo:
/// a number is constant, `"lin_X"` decays linearly from X to 0 over the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Schedule {
    /// The same value throughout.
    Constant(f64),
    /// `start * (1 - progress)`, progress going from 0 to 1 over the run.
    Linear {
        /// Value at the first step.
        start: f64,
    },
}

impl Schedule {
    /// The value at `progress` in [0, 1] (SB3's `1 - progress_remaining`).
    pub fn value(self, progress: f64) -> f64 {
        match self {
            Schedule::Constant(x) => x,
            Schedule::Linear { start } => start * (1.0 - progress.clamp(0.0, 1.0)),
        }
    }

    /// The value at the first step.
    pub fn initial(self) -> f64 {
        self.value(0.0)
    }
}

impl Serialize for Schedule {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            Schedule::Constant(x) => s.serialize_f64(x),
            Schedule::Linear { start } => s.serialize_str(&format!("lin_{start}")),
        }
    }
}

impl<'de> Deserialize<'de> for Schedule {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Number(f64),
            Text(String),
        }
        match Raw::deserialize(d)? {
            Raw::Number(x) => Ok(Schedule::Constant(x)),
            Raw::Text(t) => t
                .strip_prefix("lin_")
                .and_then(|x| x.parse().ok())
                .map(|start| Schedule::Linear { start })
                .ok_or_else(|| serde::de::Error::custom("expected a number or \"lin_<start>\"")),
        }
    }
}

/// Validates a schedule's start value.
pub fn check_schedule<C: Config>(
    name: &str,
    s: Schedule,
    lo: f64,
    hi: f64,
) -> Result<(), LearnError> {
    check_range::<C, f64>(name, s.initial(), lo, hi)
}

/// A JSON object from `(name, value)` pairs, for presets.
pub fn params<const N: usize>(pairs: [(&str, Value); N]) -> HyperParams {
    pairs.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assignments_parse_as_json_or_text() {
        assert_eq!(
            parse_assignment("tau=0.01"),
            Some(("tau".into(), serde_json::json!(0.01)))
        );
        assert_eq!(
            parse_assignment("net_arch=[400, 300]"),
            Some(("net_arch".into(), serde_json::json!([400, 300])))
        );
        assert_eq!(
            parse_assignment("learning_rate=lin_7.3e-4"),
            Some(("learning_rate".into(), serde_json::json!("lin_7.3e-4")))
        );
        assert_eq!(parse_assignment("novalue"), None);
        assert_eq!(parse_assignment("=3"), None);
    }

    #[test]
    fn schedules_parse_and_decay() {
        let s: Schedule = serde_json::from_value(serde_json::json!("lin_7.3e-4")).unwrap();
        assert_eq!(s, Schedule::Linear { start: 7.3e-4 });
        assert!((s.value(0.5) - 3.65e-4).abs() < 1e-12);
        assert_eq!(s.value(1.0), 0.0);
        let c: Schedule = serde_json::from_value(serde_json::json!(1e-3)).unwrap();
        assert_eq!(c.value(0.9), 1e-3);
        assert!(serde_json::from_value::<Schedule>(serde_json::json!("exp_1")).is_err());
        assert_eq!(
            serde_json::to_value(s).unwrap(),
            serde_json::json!("lin_0.00073")
        );
    }
}

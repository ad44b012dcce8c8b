//! Typed, validated environment parameters.
//!
//! Each environment declares its parameters as a table of [`ParamSpec`]s (name, meaning, unit,
//! default, allowed range). A job passes a [`Params`] map; [`ParamReader`] checks it against the
//! table once, at `make` time, so an unknown name or an out-of-range value is an error that names
//! the parameter and what is allowed, and the environment only ever sees valid typed values.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result, shorten};

/// A parameter value as a user gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    /// A number (integers are given as numbers too).
    Number(f64),
    /// A flag.
    Bool(bool),
    /// A choice among named options.
    Text(String),
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Number(x) => write!(f, "{x}"),
            Self::Bool(b) => write!(f, "{b}"),
            Self::Text(s) => write!(f, "{s:?}"),
        }
    }
}

impl From<f64> for ParamValue {
    fn from(x: f64) -> Self {
        Self::Number(x)
    }
}

impl From<bool> for ParamValue {
    fn from(b: bool) -> Self {
        Self::Bool(b)
    }
}

impl From<&str> for ParamValue {
    fn from(s: &str) -> Self {
        Self::Text(s.to_owned())
    }
}

/// Parameters for `make`, by name. Unset parameters take their defaults.
pub type Params = BTreeMap<String, ParamValue>;

/// The type, default and allowed values of one parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum ParamKind {
    /// A real number in `[min, max]`.
    Float {
        /// Value when unset.
        default: f64,
        /// Smallest allowed value.
        min: f64,
        /// Largest allowed value.
        max: f64,
    },
    /// An integer in `[min, max]`.
    Int {
        /// Value when unset.
        default: i64,
        /// Smallest allowed value.
        min: i64,
        /// Largest allowed value.
        max: i64,
    },
    /// `true` or `false`.
    Bool {
        /// Value when unset.
        default: bool,
    },
    /// One of a fixed set of names.
    Choice {
        /// Value when unset.
        default: &'static str,
        /// Allowed names.
        options: &'static [&'static str],
    },
}

impl ParamKind {
    /// The allowed values, as shown in error messages and `ListEnvironments`.
    pub fn allowed(&self) -> String {
        match self {
            Self::Float { min, max, .. } => format!("a number in [{min}, {max}]"),
            Self::Int { min, max, .. } => format!("an integer in [{min}, {max}]"),
            Self::Bool { .. } => "true or false".to_owned(),
            Self::Choice { options, .. } => format!("one of {}", options.join(", ")),
        }
    }

    /// The default value.
    pub fn default_value(&self) -> ParamValue {
        match *self {
            Self::Float { default, .. } => ParamValue::Number(default),
            Self::Int { default, .. } => ParamValue::Number(default as f64),
            Self::Bool { default } => ParamValue::Bool(default),
            Self::Choice { default, .. } => ParamValue::Text(default.to_owned()),
        }
    }
}

/// One declared parameter of an environment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamSpec {
    /// Name used in [`Params`].
    pub name: &'static str,
    /// What it changes, with its unit.
    pub doc: &'static str,
    /// Type, default and range.
    pub kind: ParamKind,
}

impl ParamSpec {
    /// A real-valued parameter.
    pub const fn float(
        name: &'static str,
        doc: &'static str,
        default: f64,
        min: f64,
        max: f64,
    ) -> Self {
        Self {
            name,
            doc,
            kind: ParamKind::Float { default, min, max },
        }
    }

    /// An integer parameter.
    pub const fn int(
        name: &'static str,
        doc: &'static str,
        default: i64,
        min: i64,
        max: i64,
    ) -> Self {
        Self {
            name,
            doc,
            kind: ParamKind::Int { default, min, max },
        }
    }

    /// A flag.
    pub const fn flag(name: &'static str, doc: &'static str, default: bool) -> Self {
        Self {
            name,
            doc,
            kind: ParamKind::Bool { default },
        }
    }

    /// A named choice.
    pub const fn choice(
        name: &'static str,
        doc: &'static str,
        default: &'static str,
        options: &'static [&'static str],
    ) -> Self {
        Self {
            name,
            doc,
            kind: ParamKind::Choice { default, options },
        }
    }
}

/// Reads typed values out of a [`Params`] map after checking every given name is declared.
pub struct ParamReader<'a> {
    env: &'a str,
    specs: &'a [ParamSpec],
    params: &'a Params,
}

impl<'a> ParamReader<'a> {
    /// Checks that every key of `params` is declared in `specs`.
    pub fn new(env: &'a str, specs: &'a [ParamSpec], params: &'a Params) -> Result<Self> {
        check_names(env, specs, params.keys().map(String::as_str))?;
        Ok(Self { env, specs, params })
    }

    fn spec(&self, name: &str) -> &'a ParamSpec {
        self.specs
            .iter()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("{}: parameter {name} read but not declared", self.env))
    }

    fn invalid(&self, spec: &ParamSpec, value: &ParamValue) -> EnvError {
        let value = match value {
            // Cut before quoting, so the cut value still reads as a quoted string.
            ParamValue::Text(s) => format!("{:?}", shorten(s)),
            v => v.to_string(),
        };
        EnvError::InvalidParameter {
            env: self.env.to_owned(),
            name: spec.name.to_owned(),
            value,
            allowed: spec.kind.allowed(),
        }
    }

    /// The value of a `Float` parameter.
    pub fn float(&self, name: &str) -> Result<f64> {
        let spec = self.spec(name);
        let ParamKind::Float { default, min, max } = spec.kind else {
            panic!("{}: parameter {name} is not declared as a float", self.env)
        };
        match self.params.get(name) {
            None => Ok(default),
            Some(ParamValue::Number(x)) if (min..=max).contains(x) => Ok(*x),
            Some(v) => Err(self.invalid(spec, v)),
        }
    }

    /// The value of an `Int` parameter.
    pub fn int(&self, name: &str) -> Result<i64> {
        let spec = self.spec(name);
        let ParamKind::Int { default, min, max } = spec.kind else {
            panic!(
                "{}: parameter {name} is not declared as an integer",
                self.env
            )
        };
        match self.params.get(name) {
            None => Ok(default),
            Some(ParamValue::Number(x))
                if x.fract() == 0.0 && (min as f64..=max as f64).contains(x) =>
            {
                Ok(*x as i64)
            }
            Some(v) => Err(self.invalid(spec, v)),
        }
    }

    /// The value of a `Bool` parameter.
    pub fn flag(&self, name: &str) -> Result<bool> {
        let spec = self.spec(name);
        let ParamKind::Bool { default } = spec.kind else {
            panic!("{}: parameter {name} is not declared as a flag", self.env)
        };
        match self.params.get(name) {
            None => Ok(default),
            Some(ParamValue::Bool(b)) => Ok(*b),
            Some(v) => Err(self.invalid(spec, v)),
        }
    }

    /// The value of a `Choice` parameter.
    pub fn choice(&self, name: &str) -> Result<&'static str> {
        let spec = self.spec(name);
        let ParamKind::Choice { default, options } = spec.kind else {
            panic!("{}: parameter {name} is not declared as a choice", self.env)
        };
        match self.params.get(name) {
            None => Ok(default),
            Some(ParamValue::Text(s)) => options
                .iter()
                .find(|o| **o == s.as_str())
                .copied()
                .ok_or_else(|| self.invalid(spec, &ParamValue::Text(s.clone()))),
            Some(v) => Err(self.invalid(spec, v)),
        }
    }
}

/// Checks that every name in `names` is declared in `specs` (environment `env`), before any
/// value is read: an unknown name is the first thing to fix, whatever its value.
pub fn check_names<'n>(
    env: &str,
    specs: &[ParamSpec],
    names: impl IntoIterator<Item = &'n str>,
) -> Result<()> {
    match names
        .into_iter()
        .find(|name| !specs.iter().any(|s| s.name == *name))
    {
        None => Ok(()),
        Some(name) => Err(EnvError::UnknownParameter {
            env: env.to_owned(),
            name: name.to_owned(),
            allowed: specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", "),
        }),
    }
}

/// Parses `key=value` text (from a command line or a form) into a [`ParamValue`] of the kind
/// the parameter is declared with, so `gravity=9.81`, `enable_wind=true`, `reward_type=dense` work.
pub fn parse_value(spec: &ParamSpec, text: &str) -> Option<ParamValue> {
    match spec.kind {
        ParamKind::Float { .. } | ParamKind::Int { .. } => {
            text.trim().parse::<f64>().ok().map(ParamValue::Number)
        }
        ParamKind::Bool { .. } => text.trim().parse::<bool>().ok().map(ParamValue::Bool),
        ParamKind::Choice { .. } => Some(ParamValue::Text(text.trim().to_owned())),
    }
}

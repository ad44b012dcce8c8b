//! Hyperparameters: SB3 names, defaults, presets, and validated overrides.
//!
//! Each algorithm's config is a serde struct whose field names are Stable-Baselines3's. A run's
//! configuration is built in three layers: the struct's `Default` (SB3's defaults), the
//! environment's preset (rl-baselines3-zoo's tuned values), then the user's overrides. Overrides
//! are checked by name against the struct's fields (every name before any value), then by type,
//! then by range. Each config declares what its fields allow once, in [`Config::visit`]; the
//! range check and the message of a type error both read that declaration, so every rejection
//! names the hyperparameter and says in words what it accepts ("a whole number from 1 to
//! 65536"), never serde's "expected usize".

use std::collections::BTreeMap;
use std::fmt;

use dojo_envs::shorten;
use serde::de::{self, DeserializeOwned, Unexpected, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::LearnError;
use crate::nn::{AmxUnavailable, Precision};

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

/// A config that knows its algorithm's name and what each of its fields allows.
pub trait Config: Serialize + DeserializeOwned + Default + Clone {
    /// Algorithm name for messages.
    const ALGO: &'static str;

    /// The hyperparameters a running job may change between two units (UpdateJob); every
    /// other one shapes networks, buffers or the loop and is fixed for the run.
    const CHANGEABLE: &'static [&'static str];

    /// The hyperparameters a job started from a checkpoint (StartJob's `init_from`) must
    /// share with the run that wrote it: they shape the networks and statistics it takes.
    const SHAPING: &'static [&'static str];

    /// The zoo preset for an environment id (empty when the zoo has none).
    fn preset(env_id: &str) -> HyperParams;

    /// Refuses a change from `self` to `new` that the running learner cannot make, beyond
    /// what [`Config::visit`] says of `new` alone (SAC: a tuned `ent_coef` cannot become a
    /// fixed one). Only fields in [`Config::CHANGEABLE`] differ between the two.
    fn check_change(&self, _new: &Self) -> Result<(), LearnError> {
        Ok(())
    }

    /// Declares every field, with its value and what it allows, to `v`, then the rules that
    /// tie fields together. This is the one list of ranges: the range check
    /// ([`Config::validate`]) and the message of a type error ([`Config::allowed`]) both read
    /// it. Every field is declared unconditionally, so a question about it always has an answer.
    fn visit(&self, v: &mut Validator<'_>);

    /// The `precision` field, which [`resolve`] decides for this machine.
    fn precision_mut(&mut self) -> &mut Precision;

    /// Checks value ranges and combinations; the error names the first field that fails.
    fn validate(&self) -> Result<(), LearnError> {
        let mut v = Validator::checking(Self::ALGO);
        self.visit(&mut v);
        v.finish()
    }

    /// What field `name` allows, in words; `None` for a name [`Config::visit`] does not declare.
    fn allowed(name: &str) -> Option<String> {
        let mut v = Validator::asking(Self::ALGO, name);
        Self::default().visit(&mut v);
        v.answer
    }
}

/// The visitor of [`Config::visit`]: either checks each declared field (recording the first
/// failure), or answers what one field allows without checking anything.
pub struct Validator<'q> {
    algo: &'static str,
    /// The field asked about; `None` checks instead.
    asking: Option<&'q str>,
    error: Option<LearnError>,
    answer: Option<String>,
}

impl<'q> Validator<'q> {
    /// A validator that checks every declaration.
    pub fn checking(algo: &'static str) -> Self {
        Self {
            algo,
            asking: None,
            error: None,
            answer: None,
        }
    }

    /// A validator that only records what field `name` allows.
    pub fn asking(algo: &'static str, name: &'q str) -> Self {
        Self {
            asking: Some(name),
            ..Self::checking(algo)
        }
    }

    /// The first failure of the visit, if any.
    pub fn finish(self) -> Result<(), LearnError> {
        self.error.map_or(Ok(()), Err)
    }

    /// Declares field `name` with its value, whether the value is allowed, and (built only when
    /// needed) what is allowed. The first declaration of a name is its answer, so a rule added
    /// after a field's own range does not change what a type error says about it.
    pub fn rule(
        &mut self,
        name: &str,
        ok: bool,
        value: impl fmt::Display,
        allowed: impl FnOnce() -> String,
    ) {
        match self.asking {
            Some(asked) => {
                if asked == name && self.answer.is_none() {
                    self.answer = Some(allowed());
                }
            }
            None => {
                if !ok && self.error.is_none() {
                    let value = shorten(&value.to_string()).into_owned();
                    self.error = Some(invalid(self.algo, name, value, &allowed()));
                }
            }
        }
    }

    /// A whole number in `[lo, hi]`.
    pub fn whole<T: PartialOrd + fmt::Display + Copy>(&mut self, name: &str, x: T, lo: T, hi: T) {
        let ok = x >= lo && x <= hi;
        self.rule(name, ok, x, || format!("a whole number from {lo} to {hi}"));
    }

    /// A number in `[lo, hi]`.
    pub fn number(&mut self, name: &str, x: f64, lo: f64, hi: f64) {
        let ok = x >= lo && x <= hi;
        self.rule(name, ok, x, || number_in(lo, hi));
    }

    /// `null`, or a number in `[lo, hi]`.
    pub fn optional_number(&mut self, name: &str, x: Option<f64>, lo: f64, hi: f64) {
        let ok = x.is_none_or(|x| x >= lo && x <= hi);
        self.rule(name, ok, Shown(x), || {
            format!("null or {}", number_in(lo, hi))
        });
    }

    /// A [`Schedule`] whose first value is in `[lo, hi]`.
    pub fn schedule(&mut self, name: &str, s: Schedule, lo: f64, hi: f64) {
        let x = s.initial();
        let ok = x >= lo && x <= hi;
        self.rule(name, ok, x, || schedule_in(lo, hi));
    }

    /// `null`, or a [`Schedule`] whose first value is in `[lo, hi]`.
    pub fn optional_schedule(&mut self, name: &str, s: Option<Schedule>, lo: f64, hi: f64) {
        let x = s.map(Schedule::initial);
        let ok = x.is_none_or(|x| x >= lo && x <= hi);
        self.rule(name, ok, Shown(x), || {
            format!("null, {}", schedule_in(lo, hi))
        });
    }

    /// Layer widths: 1 to `max_len` whole numbers in `[lo, hi]`.
    pub fn widths(&mut self, name: &str, widths: &[usize], lo: usize, hi: usize, max_len: usize) {
        let ok =
            (1..=max_len).contains(&widths.len()) && widths.iter().all(|w| (lo..=hi).contains(w));
        self.rule(name, ok, format_args!("{widths:?}"), || {
            format!("a list of 1 to {max_len} whole numbers from {lo} to {hi}")
        });
    }

    /// A flag; any boolean is allowed.
    pub fn flag(&mut self, name: &str) {
        self.rule(name, true, "", || "true or false".to_owned());
    }

    /// One of named options; the type already holds only these, so nothing is checked.
    pub fn one_of(&mut self, name: &str, options: &[&str]) {
        self.rule(name, true, "", || {
            let quoted: Vec<_> = options.iter().map(|o| format!("{o:?}")).collect();
            format!("one of {}", quoted.join(", "))
        });
    }
}

/// `value` as JSON shows it: `null` for `None`.
struct Shown(Option<f64>);

impl fmt::Display for Shown {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(x) => write!(f, "{x}"),
            None => f.write_str("null"),
        }
    }
}

/// A bound as people write it: `1e-8` rather than `0.00000001`.
struct Bound(f64);

impl fmt::Display for Bound {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0.abs();
        if x != 0.0 && !(1e-3..1e6).contains(&x) {
            write!(f, "{:e}", self.0)
        } else {
            write!(f, "{}", self.0)
        }
    }
}

fn number_in(lo: f64, hi: f64) -> String {
    format!("a number in [{}, {}]", Bound(lo), Bound(hi))
}

fn schedule_in(lo: f64, hi: f64) -> String {
    let (lo, hi) = (Bound(lo), Bound(hi));
    format!(
        "a number in [{lo}, {hi}], or \"lin_<start>\" (from start down to 0 over the run) with \
         start in [{lo}, {hi}]"
    )
}

/// An error for field `name` of algorithm `algo`; `value` is shown as it is, so the caller
/// cuts it (see [`dojo_envs::shorten`]).
fn invalid(algo: &'static str, name: &str, value: String, allowed: &str) -> LearnError {
    LearnError::InvalidHyperparameter {
        algo,
        name: name.to_owned(),
        value,
        allowed: allowed.to_owned(),
    }
}

/// A JSON value as a message quotes it: a string cut before it is quoted (so the quote still
/// closes), anything else cut as written.
fn quoted(value: &Value) -> String {
    match value {
        Value::String(s) => Value::String(shorten(s).into_owned()).to_string(),
        v => shorten(&v.to_string()).into_owned(),
    }
}

/// The field names of `C`, from its defaults.
fn field_names<C: Config>() -> Vec<String> {
    match serde_json::to_value(C::default()) {
        Ok(Value::Object(fields)) => fields.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

/// Checks that every name is a field of `C`: an unknown name is the first thing to fix,
/// whatever its value.
pub fn check_names<'n, C: Config>(
    names: impl IntoIterator<Item = &'n str>,
) -> Result<(), LearnError> {
    let fields = field_names::<C>();
    match names
        .into_iter()
        .find(|name| !fields.iter().any(|f| f == name))
    {
        None => Ok(()),
        Some(name) => Err(LearnError::UnknownHyperparameter {
            algo: C::ALGO,
            name: name.to_owned(),
            allowed: fields.join(", "),
        }),
    }
}

/// Builds the config: defaults, then the environment preset, then `overrides`.
pub fn resolve<C: Config>(env_id: &str, overrides: &HyperParams) -> Result<C, LearnError> {
    let defaults = serde_json::to_value(C::default()).expect("configs serialise to JSON objects");
    let Value::Object(mut fields) = defaults.clone() else {
        unreachable!("configs are structs")
    };
    let preset = C::preset(env_id);
    check_names::<C>(preset.keys().chain(overrides.keys()).map(String::as_str))?;
    for (name, value) in preset.into_iter().chain(overrides.clone()) {
        // Deserialise this one field alone first, so a type error names it.
        let mut single = defaults.clone();
        single[&name] = value.clone();
        if let Err(e) = serde_json::from_value::<C>(single) {
            let allowed = C::allowed(&name).unwrap_or_else(|| type_hint(&e.to_string()));
            return Err(invalid(C::ALGO, &name, quoted(&value), &allowed));
        }
        fields.insert(name, value);
    }
    let mut config: C = serde_json::from_value(Value::Object(fields))
        .map_err(|e| LearnError::bad_checkpoint(format!("config does not deserialise: {e}")))?;
    config.validate()?;
    let precision = config.precision_mut();
    *precision = resolve_precision(C::ALGO, *precision)?;
    Ok(config)
}

/// `precision` as this machine runs it ([`Precision::resolve`]); bf16 without AMX-BF16 is
/// refused with what the CPU or OS lacks.
pub fn resolve_precision(
    algo: &'static str,
    precision: Precision,
) -> Result<Precision, LearnError> {
    precision
        .resolve()
        .map_err(|reason| precision_unavailable(algo, precision, &reason))
}

/// The refusal of a `precision` this machine cannot run (bf16 without AMX-BF16): from a spec,
/// or from a checkpoint written in bf16 elsewhere.
pub fn precision_unavailable(
    algo: &'static str,
    precision: Precision,
    reason: &AmxUnavailable,
) -> LearnError {
    invalid(
        algo,
        "precision",
        format!("{:?}", precision.as_str()),
        &format!(
            "\"f32\" or \"auto\" on this machine: bf16 products run on AMX-BF16, and {reason}"
        ),
    )
}

/// One setting's change, as UpdateJob records it: name, value before, value after (as JSON,
/// the form the spec and `resolved_hyperparams` show).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Change {
    /// SB3 hyperparameter name, or the job setting's name (`total_steps`).
    pub name: String,
    /// Value before the change (`null` for an unset `stop_score`).
    pub from: Value,
    /// Value after it.
    pub to: Value,
}

impl fmt::Display for Change {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Strings unquoted, so a schedule reads as people write it: lin_0.00073 -> 0.0003.
        let shown = |v: &Value| match v {
            Value::String(s) => shorten(s).into_owned(),
            v => shorten(&v.to_string()).into_owned(),
        };
        write!(
            f,
            "{} {} -> {}",
            self.name,
            shown(&self.from),
            shown(&self.to)
        )
    }
}

/// A config with `changes` applied to a run's `overrides`: the new config, the new overrides,
/// and what differs from `current` (the config `overrides` resolve to), in name order.
#[derive(Debug, Clone)]
pub struct Retuned<C> {
    /// The configuration after the change.
    pub config: C,
    /// The run's overrides with the changes merged in.
    pub overrides: HyperParams,
    /// Each changed field with its old and new value (a name set to its value is left out).
    pub changes: Vec<Change>,
}

/// Applies `changes` to a run configured by `overrides` (resolving to `current`) on `env_id`:
/// every name must be in [`Config::CHANGEABLE`] (an unknown or fixed one is refused listing
/// those that can change), and the merged overrides are resolved and range-checked exactly as
/// at the start of a run, then [`Config::check_change`] has its say.
pub fn retune<C: Config>(
    env_id: &str,
    overrides: &HyperParams,
    current: &C,
    changes: &HyperParams,
) -> Result<Retuned<C>, LearnError> {
    if let Some(name) = changes
        .keys()
        .find(|name| !C::CHANGEABLE.contains(&name.as_str()))
    {
        return Err(LearnError::Unchangeable {
            algo: C::ALGO,
            name: name.clone(),
            known: field_names::<C>().contains(name),
            changeable: C::CHANGEABLE.join(", "),
        });
    }
    let mut merged = overrides.clone();
    merged.extend(changes.iter().map(|(k, v)| (k.clone(), v.clone())));
    let config: C = resolve(env_id, &merged)?;
    current.check_change(&config)?;
    let (before, after) = (to_json(current), to_json(&config));
    let changes = changes
        .keys()
        .filter_map(|name| {
            let (from, to) = (before.get(name)?, after.get(name)?);
            (from != to).then(|| Change {
                name: name.clone(),
                from: from.clone(),
                to: to.clone(),
            })
        })
        .collect();
    Ok(Retuned {
        config,
        overrides: merged,
        changes,
    })
}

/// A config as a JSON object (`Null` if it does not serialise, which configs always do).
fn to_json<C: Config>(config: &C) -> Value {
    serde_json::to_value(config).unwrap_or_default()
}

/// Turns serde's "invalid type: string \"x\", expected f32" into "expected f32": the fallback
/// for a field [`Config::visit`] does not declare.
fn type_hint(message: &str) -> String {
    let hint = match message.find("expected") {
        Some(i) => &message[i..],
        None => message,
    };
    shorten(hint).into_owned()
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
        number_or_word(d, "a number or \"lin_<start>\"", Schedule::Constant, |t| {
            t.strip_prefix("lin_")
                .and_then(|x| x.parse().ok())
                .map(|start| Schedule::Linear { start })
        })
    }
}

/// Reads a hyperparameter that is a number or a word (`"lin_<start>"`, `"auto"`): `number`
/// maps a number, `word` a string (`None` refuses it). `expecting` names the forms, so serde's
/// error says what is allowed; an untagged enum would say only that no variant matched.
pub(crate) fn number_or_word<'de, D, T>(
    d: D,
    expecting: &'static str,
    number: fn(f64) -> T,
    word: fn(&str) -> Option<T>,
) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
{
    struct Forms<T> {
        expecting: &'static str,
        number: fn(f64) -> T,
        word: fn(&str) -> Option<T>,
    }

    impl<T> Visitor<'_> for Forms<T> {
        type Value = T;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str(self.expecting)
        }

        fn visit_f64<E: de::Error>(self, x: f64) -> Result<T, E> {
            Ok((self.number)(x))
        }

        fn visit_i64<E: de::Error>(self, x: i64) -> Result<T, E> {
            Ok((self.number)(x as f64))
        }

        fn visit_u64<E: de::Error>(self, x: u64) -> Result<T, E> {
            Ok((self.number)(x as f64))
        }

        fn visit_str<E: de::Error>(self, t: &str) -> Result<T, E> {
            (self.word)(t).ok_or_else(|| E::invalid_value(Unexpected::Str(&shorten(t)), &self))
        }
    }

    d.deserialize_any(Forms {
        expecting,
        number,
        word,
    })
}

/// A JSON object from `(name, value)` pairs, for presets.
pub fn params<const N: usize>(pairs: [(&str, Value); N]) -> HyperParams {
    pairs.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
}

#[cfg(test)]
mod tests {
    use super::super::{
        a2c::A2cConfig, ddpg::DdpgConfig, dqn::DqnConfig, ppo::PpoConfig,
        reinforce::ReinforceConfig, sac::SacConfig, td3::Td3Config,
    };
    use super::*;
    use serde_json::json;

    fn every_field_is_declared<C: Config>() {
        let names = field_names::<C>();
        assert!(names.len() > 10, "{}: {names:?}", C::ALGO);
        for name in names {
            assert!(
                C::allowed(&name).is_some(),
                "{}: {name} is not declared in visit",
                C::ALGO
            );
        }
        assert_eq!(C::allowed("no_such_field"), None);
    }

    #[test]
    fn every_field_of_every_config_says_what_it_allows() {
        every_field_is_declared::<DdpgConfig>();
        every_field_is_declared::<Td3Config>();
        every_field_is_declared::<SacConfig>();
        every_field_is_declared::<PpoConfig>();
        every_field_is_declared::<A2cConfig>();
        every_field_is_declared::<ReinforceConfig>();
        every_field_is_declared::<DqnConfig>();
    }

    fn error<C: Config>(overrides: &[(&str, Value)]) -> String {
        let overrides = overrides
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect();
        match resolve::<C>("Pendulum-v1", &overrides) {
            Ok(_) => panic!("{} accepted {overrides:?}", C::ALGO),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn type_errors_and_range_errors_say_the_same_range() {
        let words = "allowed: a whole number from 1 to 100000000";
        for value in [json!(1e18), json!(0), json!(-5), json!(2.5), json!("big")] {
            let message = error::<SacConfig>(&[("buffer_size", value)]);
            assert!(message.contains(words), "{message}");
        }
        let message = error::<PpoConfig>(&[("gamma", json!("high"))]);
        assert!(
            message.ends_with("allowed: a number in [0, 1]"),
            "{message}"
        );
        let message = error::<Td3Config>(&[("learning_rate", json!(true))]);
        assert!(
            message.contains("allowed: a number in [1e-8, 1], or \"lin_<start>\""),
            "{message}"
        );
        let message = error::<PpoConfig>(&[("clip_range_vf", json!([1]))]);
        assert!(
            message.contains("allowed: null, a number in [1e-6, 1e6]"),
            "{message}"
        );
        // A rule over several fields does not replace a field's own range.
        let message = error::<PpoConfig>(&[("n_steps", json!("long"))]);
        assert!(message.contains("from 1 to 1000000"), "{message}");
        let message = error::<PpoConfig>(&[("n_steps", json!(1_000_000)), ("n_envs", json!(11))]);
        assert!(message.contains("n_steps * n_envs"), "{message}");
    }

    #[test]
    fn an_unknown_name_is_reported_before_any_value() {
        // "batch_size" sorts first, and its value is of the wrong type.
        let message = error::<SacConfig>(&[("batch_size", json!("big")), ("zzz", json!(1))]);
        assert!(message.contains("no hyperparameter \"zzz\""), "{message}");
    }

    #[test]
    fn a_long_value_is_quoted_cut() {
        let long = "x".repeat(100_000);
        let message = error::<SacConfig>(&[("net_arch", json!(long))]);
        assert!(message.len() < 600, "{} bytes", message.len());
        assert!(message.contains("xxx...\" is invalid"), "{message}");
        let message = error::<SacConfig>(&[(long.as_str(), json!(1))]);
        assert!(message.len() < 600, "{} bytes", message.len());
    }

    #[test]
    fn numbers_or_words_say_which_forms_they_take() {
        let e = serde_json::from_value::<Schedule>(json!(true)).unwrap_err();
        assert!(e.to_string().contains("a number or \"lin_<start>\""), "{e}");
        let e = serde_json::from_value::<Schedule>(json!("lin_x")).unwrap_err();
        assert!(e.to_string().contains("a number or \"lin_<start>\""), "{e}");
        let e = serde_json::from_value::<super::super::sac::EntCoef>(json!([1])).unwrap_err();
        assert!(e.to_string().contains("\"auto_<initial>\""), "{e}");
        let e = serde_json::from_value::<super::super::sac::TargetEntropy>(json!("x")).unwrap_err();
        assert!(e.to_string().contains("\"auto\" or a number"), "{e}");
    }

    #[test]
    fn bounds_read_as_people_write_them() {
        assert_eq!(number_in(1e-8, 1.0), "a number in [1e-8, 1]");
        assert_eq!(number_in(-1e3, 1e6), "a number in [-1000, 1e6]");
        assert_eq!(number_in(0.0, 0.5), "a number in [0, 0.5]");
    }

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

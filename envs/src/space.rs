//! Spaces: the shape and bounds of observations (boxes) and actions (boxes or discrete).

use serde::{Deserialize, Serialize};

/// A Gymnasium `Box`: a one-dimensional array of `f32` with per-component bounds.
///
/// Unbounded components use `f32::INFINITY` / `f32::NEG_INFINITY`, as Gymnasium does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    /// Array shape; every dojo space is one-dimensional, so this is `[n]`.
    pub shape: Vec<usize>,
    /// Lower bound of each component.
    pub low: Vec<f32>,
    /// Upper bound of each component.
    pub high: Vec<f32>,
}

impl BoxSpace {
    /// A space with the given bounds; `low` and `high` must have the same length.
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Self {
        assert_eq!(
            low.len(),
            high.len(),
            "BoxSpace bounds of different lengths"
        );
        Self {
            shape: vec![low.len()],
            low,
            high,
        }
    }

    /// A space of `n` components all bounded by `[low, high]`.
    pub fn uniform(n: usize, low: f32, high: f32) -> Self {
        Self::new(vec![low; n], vec![high; n])
    }

    /// A space bounded symmetrically by `[-high, high]`.
    pub fn symmetric(high: &[f32]) -> Self {
        Self::new(high.iter().map(|h| -h).collect(), high.to_vec())
    }

    /// Number of components.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Whether `x` has the right length and lies within the bounds (NaN never does).
    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi)
    }

    /// Clips `x` into the bounds in place.
    pub fn clip(&self, x: &mut [f32]) {
        for (v, (lo, hi)) in x.iter_mut().zip(self.low.iter().zip(&self.high)) {
            *v = v.clamp(*lo, *hi);
        }
    }
}

/// A Gymnasium `Discrete(n)`: one of the integers `0..n`.
///
/// An action of a discrete space travels as one `f32` holding the index (`0.0`, `1.0`, ...), so
/// every buffer, batch and wire format that carries box actions carries discrete ones unchanged;
/// `f32` holds every integer below 2^24 exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Discrete {
    /// Number of actions.
    pub n: usize,
}

impl Discrete {
    /// Whether `a` is one of the indices `0..n` (a whole number; NaN never is).
    pub fn contains(&self, a: f32) -> bool {
        a >= 0.0 && a.fract() == 0.0 && (a as usize) < self.n
    }
}

/// What an environment's actions are: a box of reals or one of `n` choices.
///
/// Serialised without a tag: a box as `{shape, low, high}` (as before discrete spaces existed,
/// so saved policies still read), a discrete space as `{n}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ActionSpace {
    /// Continuous actions.
    Box(BoxSpace),
    /// One of `n` actions.
    Discrete(Discrete),
}

impl ActionSpace {
    /// Values per action: the box's dimension, 1 for a discrete space (the index).
    pub fn dim(&self) -> usize {
        match self {
            Self::Box(b) => b.dim(),
            Self::Discrete(_) => 1,
        }
    }

    /// The box, for continuous actions.
    pub fn as_box(&self) -> Option<&BoxSpace> {
        match self {
            Self::Box(b) => Some(b),
            Self::Discrete(_) => None,
        }
    }

    /// The discrete space, for discrete actions.
    pub fn as_discrete(&self) -> Option<&Discrete> {
        match self {
            Self::Discrete(d) => Some(d),
            Self::Box(_) => None,
        }
    }

    /// A uniformly random action into `out` (`dim()` values), as Gymnasium's `sample`: each
    /// box component uniform in its bounds (in `[-1, 1]` where a bound is infinite), or one
    /// index uniform in `0..n`.
    pub fn sample(&self, rng: &mut impl rand::Rng, out: &mut [f32]) {
        use rand::RngExt;
        match self {
            Self::Box(b) => {
                for (a, (lo, hi)) in out.iter_mut().zip(b.low.iter().zip(&b.high)) {
                    *a = if lo.is_finite() && hi.is_finite() && lo < hi {
                        rng.random_range(*lo..*hi)
                    } else {
                        rng.random_range(-1.0f32..1.0)
                    };
                }
            }
            Self::Discrete(d) => out[0] = rng.random_range(0..d.n) as f32,
        }
    }

    /// How a message names this kind of space: `Box(3)` or `Discrete(4)`.
    pub fn describe(&self) -> String {
        match self {
            Self::Box(b) => format!("Box({})", b.dim()),
            Self::Discrete(d) => format!("Discrete({})", d.n),
        }
    }
}

impl From<BoxSpace> for ActionSpace {
    fn from(b: BoxSpace) -> Self {
        Self::Box(b)
    }
}

impl From<Discrete> for ActionSpace {
    fn from(d: Discrete) -> Self {
        Self::Discrete(d)
    }
}

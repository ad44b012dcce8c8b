//! Adam, computed exactly as PyTorch's `torch.optim.Adam` (single-tensor CPU path).

use serde::{Deserialize, Serialize};

use super::error::NnError;
use super::mlp::Mlp;
use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter};

/// Adam's hyperparameters; defaults are PyTorch's, with SB3's learning rate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Step size; SB3's default 3e-4. May change between steps (linear schedules).
    pub learning_rate: f32,
    /// Decay of the first-moment average; default 0.9.
    pub beta1: f32,
    /// Decay of the second-moment average; default 0.999.
    pub beta2: f32,
    /// Added to the denominator for stability; default 1e-8 (SB3's PPO uses 1e-5).
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam's state for one flat parameter vector: two moment vectors and the step count.
///
/// Serialisable with serde for checkpoints; deserialising checks that the two moment
/// vectors have the same length (compare [`Adam::num_params`] with the network's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "AdamState")]
pub struct Adam {
    /// Hyperparameters; `learning_rate` may be changed between steps.
    pub config: AdamConfig,
    /// First-moment average, PyTorch's `exp_avg`.
    exp_avg: Vec<f32>,
    /// Second-moment average, PyTorch's `exp_avg_sq`.
    exp_avg_sq: Vec<f32>,
    /// Steps taken so far, PyTorch's `step`.
    step: u64,
}

/// Adam as stored, before its lengths are checked.
#[derive(Deserialize)]
struct AdamState {
    config: AdamConfig,
    exp_avg: Vec<f32>,
    exp_avg_sq: Vec<f32>,
    step: u64,
}

/// What a checkpoint keeps of an Adam state as metadata; its moments are tensors beside it.
#[derive(Serialize, Deserialize)]
struct AdamMeta {
    config: AdamConfig,
    step: u64,
}

impl TryFrom<AdamState> for Adam {
    type Error = NnError;

    fn try_from(s: AdamState) -> Result<Self, NnError> {
        Adam::from_state(s.config, s.exp_avg, s.exp_avg_sq, s.step)
    }
}

impl Adam {
    /// Rebuilds a state from its parts (e.g. a checkpoint); the moments must match in length.
    pub fn from_state(
        config: AdamConfig,
        exp_avg: Vec<f32>,
        exp_avg_sq: Vec<f32>,
        step: u64,
    ) -> Result<Self, NnError> {
        if exp_avg.len() != exp_avg_sq.len() {
            return Err(NnError::ParamCountMismatch {
                expected: exp_avg.len(),
                found: exp_avg_sq.len(),
            });
        }
        Ok(Self {
            config,
            exp_avg,
            exp_avg_sq,
            step,
        })
    }

    /// Writes this state into a checkpoint as `name`: the moments as tensors (`name.exp_avg`,
    /// `name.exp_avg_sq`), the configuration and step count as the metadata entry `name`.
    /// Kept out of the metadata, the moments of a large network do not overflow the
    /// safetensors header (100 MB) and cost no JSON.
    pub fn save(&self, w: &mut CheckpointWriter, name: &str) -> Result<(), CheckpointError> {
        w.f32(&format!("{name}.exp_avg"), &self.exp_avg);
        w.f32(&format!("{name}.exp_avg_sq"), &self.exp_avg_sq);
        let meta = AdamMeta {
            config: self.config,
            step: self.step,
        };
        w.meta(name, &meta)
    }

    /// Reads a state [`Adam::save`] wrote as `name`, or one an older dojo kept whole (moments
    /// included) in the metadata entry `name`.
    pub fn load(c: &Checkpoint, name: &str) -> Result<Adam, CheckpointError> {
        let exp_avg = format!("{name}.exp_avg");
        if !c.has_tensor(&exp_avg) {
            return c.meta(name);
        }
        let meta: AdamMeta = c.meta(name)?;
        let exp_avg_sq = c.f32(&format!("{name}.exp_avg_sq"))?;
        Adam::from_state(meta.config, c.f32(&exp_avg)?, exp_avg_sq, meta.step)
            .map_err(|e| CheckpointError::Invalid(format!("{name}: {e}")))
    }

    /// [`Adam::save`] for several states, as `name.0`, `name.1`, ...
    pub fn save_all(
        states: &[Adam],
        w: &mut CheckpointWriter,
        name: &str,
    ) -> Result<(), CheckpointError> {
        states
            .iter()
            .enumerate()
            .try_for_each(|(i, s)| s.save(w, &format!("{name}.{i}")))
    }

    /// Reads `n` states [`Adam::save_all`] wrote as `name`, or an older dojo's list of them in
    /// the metadata entry `name`.
    pub fn load_all(c: &Checkpoint, name: &str, n: usize) -> Result<Vec<Adam>, CheckpointError> {
        if !c.has_tensor(&format!("{name}.0.exp_avg")) {
            let states: Vec<Adam> = c.meta(name)?;
            if states.len() != n {
                return Err(CheckpointError::Invalid(format!(
                    "{name}: {} optimiser states, expected {n}",
                    states.len()
                )));
            }
            return Ok(states);
        }
        (0..n)
            .map(|i| Adam::load(c, &format!("{name}.{i}")))
            .collect()
    }

    /// Fresh state for `num_params` parameters.
    pub fn new(num_params: usize, config: AdamConfig) -> Self {
        Self {
            config,
            exp_avg: vec![0.0; num_params],
            exp_avg_sq: vec![0.0; num_params],
            step: 0,
        }
    }

    /// Bytes the state for `num_params` parameters holds (its two moment vectors).
    pub fn bytes_for(num_params: usize) -> u64 {
        8 * num_params as u64
    }

    /// Sets the learning rate for the following steps.
    pub fn set_learning_rate(&mut self, learning_rate: f32) {
        self.config.learning_rate = learning_rate;
    }

    /// Number of parameters this state is for.
    pub fn num_params(&self) -> usize {
        self.exp_avg.len()
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The first-moment average (`exp_avg`).
    pub fn exp_avg(&self) -> &[f32] {
        &self.exp_avg
    }

    /// The second-moment average (`exp_avg_sq`).
    pub fn exp_avg_sq(&self) -> &[f32] {
        &self.exp_avg_sq
    }

    /// One update of `net`'s parameters from its gradients, then the repacking of its
    /// weights for the kernels (what [`Mlp::params_and_grads_mut`] and [`Adam::step`] do
    /// together).
    ///
    /// # Panics
    ///
    /// If this state was made for another number of parameters.
    pub fn step_mlp(&mut self, net: &mut Mlp) {
        let (mut params, grads) = net.params_and_grads_mut();
        self.step(&mut params, grads);
    }

    /// One update of `params` from `grads`.
    ///
    /// PyTorch's formula, in its order of operations:
    /// `m = lerp(m, g, 1 - b1)`, `v = b2 v + (1 - b2) g^2`,
    /// `p -= (lr / (1 - b1^t)) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`,
    /// with the bias corrections computed in f64 as PyTorch does in Python floats.
    ///
    /// One deliberate difference: moments that fall below f32's smallest normal number
    /// (1.2e-38) are set to 0. A dead ReLU unit has exactly zero gradient, so its `m` decays
    /// by 0.9 per step and is subnormal within ~800 steps; arithmetic on subnormals takes a
    /// slow microcode path, and made this step 6x slower (3 -> 19 us for 4.4k parameters).
    /// The parameter change this drops is below 1e-30.
    ///
    /// # Panics
    ///
    /// If `params` or `grads` do not have the length this state was made for.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        let n = self.exp_avg.len();
        assert!(
            params.len() == n && grads.len() == n,
            "Adam::step: state has {n} parameters, got {} params and {} grads",
            params.len(),
            grads.len()
        );
        self.step += 1;
        let AdamConfig {
            learning_rate,
            beta1,
            beta2,
            eps,
        } = self.config;
        let t = self.step as f64;
        let bias_correction1 = 1.0 - f64::from(beta1).powf(t);
        let bias_correction2 = 1.0 - f64::from(beta2).powf(t);
        let step_size = (f64::from(learning_rate) / bias_correction1) as f32;
        let bias_correction2_sqrt = bias_correction2.sqrt() as f32;
        let weight1 = 1.0 - beta1;
        let weight2 = 1.0 - beta2;
        let (exp_avg, exp_avg_sq) = (&mut self.exp_avg, &mut self.exp_avg_sq);
        super::simd::vectorized(
            #[inline(always)]
            || {
                for (((p, &g), m), v) in params
                    .iter_mut()
                    .zip(grads)
                    .zip(exp_avg.iter_mut())
                    .zip(exp_avg_sq.iter_mut())
                {
                    // torch.lerp with weight < 0.5: m + w * (g - m).
                    *m = flush_subnormal(*m + weight1 * (g - *m));
                    *v = flush_subnormal(*v * beta2 + weight2 * g * g);
                    let denom = v.sqrt() / bias_correction2_sqrt + eps;
                    *p += -step_size * *m / denom;
                }
            },
        );
    }
}

/// `x`, or 0 if it is subnormal (see [`Adam::step`]); vectorises to a compare and a blend.
#[inline(always)]
pub(super) fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two steps by hand, in f64, from PyTorch's documented algorithm.
    #[test]
    fn two_steps_match_hand_computation() {
        let config = AdamConfig {
            learning_rate: 0.1,
            ..AdamConfig::default()
        };
        let mut adam = Adam::new(3, config);
        let mut p = [1.0f32, -2.0, 0.5];
        let g1 = [0.5f32, -1.0, 0.0];
        let g2 = [-0.25f32, 2.0, 1e-3];

        let (b1, b2, eps, lr) = (0.9f64, 0.999f64, 1e-8f64, 0.1f64);
        let mut want = [1.0f64, -2.0, 0.5];
        let (mut m, mut v) = ([0.0f64; 3], [0.0f64; 3]);
        for (t, g) in [(1, g1), (2, g2)] {
            for i in 0..3 {
                let g = f64::from(g[i]);
                m[i] = b1 * m[i] + (1.0 - b1) * g;
                v[i] = b2 * v[i] + (1.0 - b2) * g * g;
                let m_hat = m[i] / (1.0 - b1.powi(t));
                let v_hat_sqrt = v[i].sqrt() / (1.0 - b2.powi(t)).sqrt();
                want[i] -= lr * m_hat / (v_hat_sqrt + eps);
            }
        }
        adam.step(&mut p, &g1);
        // After one step every coordinate with g != 0 moves by exactly lr against its sign.
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] - -1.9).abs() < 1e-6 && p[2] == 0.5);
        adam.step(&mut p, &g2);
        assert_eq!(adam.steps(), 2);
        for i in 0..3 {
            assert!(
                (f64::from(p[i]) - want[i]).abs() < 1e-6,
                "param {i}: {} vs {}",
                p[i],
                want[i]
            );
        }
        // Step 2 by hand for p[0]: m = 0.9*0.05 + 0.1*(-0.25) = 0.02,
        // v = 0.999*0.00025 + 0.001*0.0625 = 0.00031225,
        // p = 0.9 - 0.1 * (0.02/0.19) / (sqrt(0.00031225)/sqrt(0.001999) + 1e-8).
        let by_hand = 0.9 - 0.1 * (0.02 / 0.19) / ((0.00031225f64).sqrt() / 0.001999f64.sqrt());
        assert!((f64::from(p[0]) - by_hand).abs() < 1e-6);
    }

    #[test]
    fn serde_round_trip_and_validation() {
        let mut adam = Adam::new(2, AdamConfig::default());
        let mut p = [1.0f32, 2.0];
        adam.step(&mut p, &[0.1, -0.2]);
        let json = serde_json::to_string(&adam).unwrap();
        let back: Adam = serde_json::from_str(&json).unwrap();
        assert_eq!(back, adam);
        let bad = r#"{"config":{"learning_rate":0.1,"beta1":0.9,"beta2":0.999,"eps":1e-8},
                      "exp_avg":[0.0,1.0],"exp_avg_sq":[0.0],"step":3}"#;
        assert!(serde_json::from_str::<Adam>(bad).is_err());
    }

    #[test]
    fn moments_of_zero_gradients_flush_to_zero_instead_of_going_subnormal() {
        let mut adam = Adam::new(1, AdamConfig::default());
        let mut p = [0.0f32];
        adam.step(&mut p, &[1.0]);
        for _ in 0..2000 {
            adam.step(&mut p, &[0.0]);
            assert!(!adam.exp_avg()[0].is_subnormal() && !adam.exp_avg_sq()[0].is_subnormal());
        }
        assert_eq!(adam.exp_avg()[0], 0.0);
        assert!(adam.exp_avg_sq()[0] > 0.0); // 0.001 * 0.999^2000, still normal
    }

    #[test]
    fn learning_rate_can_change_between_steps() {
        let mut adam = Adam::new(1, AdamConfig::default());
        let mut p = [0.0f32];
        adam.set_learning_rate(0.5);
        adam.step(&mut p, &[1.0]);
        assert!((p[0] + 0.5).abs() < 1e-6);
    }

    #[test]
    fn states_round_trip_through_a_checkpoint_and_older_ones_still_load() {
        let mut a = Adam::new(3, AdamConfig::default());
        let mut p = [0.0f32; 3];
        a.step(&mut p, &[1.0, -2.0, 0.5]);
        let b = Adam::new(2, AdamConfig::default());
        let mut w = CheckpointWriter::new();
        a.save(&mut w, "actor_opt").expect("save");
        Adam::save_all(&[a.clone(), b.clone()], &mut w, "critic_opts").expect("save");
        // What an older dojo wrote: whole states as JSON.
        w.meta("old_opt", &a).expect("meta");
        w.meta("old_opts", &[&a, &b]).expect("meta");
        let c = Checkpoint::from_bytes(&w.into_bytes().expect("bytes")).expect("parse");
        assert!(c.has_tensor("actor_opt.exp_avg"));
        assert_eq!(Adam::load(&c, "actor_opt").expect("load"), a);
        assert_eq!(
            Adam::load_all(&c, "critic_opts", 2).expect("load"),
            [a.clone(), b.clone()]
        );
        assert_eq!(Adam::load(&c, "old_opt").expect("legacy"), a);
        assert_eq!(Adam::load_all(&c, "old_opts", 2).expect("legacy"), [a, b]);
        assert!(
            Adam::load_all(&c, "old_opts", 3).is_err(),
            "a wrong count is refused"
        );
    }
}

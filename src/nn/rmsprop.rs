//! RMSprop, computed exactly as PyTorch's `torch.optim.RMSprop` (single-tensor CPU path, no
//! momentum, not centred, no weight decay): Stable-Baselines3's A2C optimiser.

use serde::{Deserialize, Serialize};

use super::adam::flush_subnormal;
use super::error::NnError;
use super::mlp::Mlp;
use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter};

/// RMSprop's hyperparameters; defaults are SB3's A2C (`alpha` 0.99, `eps` 1e-5, lr 7e-4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RmspropConfig {
    /// Step size; may change between steps (linear schedules). Default 7e-4.
    pub learning_rate: f32,
    /// Decay of the squared-gradient average (PyTorch's `alpha`). Default 0.99.
    pub alpha: f32,
    /// Added to the root of the average, outside it (PyTorch's placement). Default 1e-5.
    pub eps: f32,
}

impl Default for RmspropConfig {
    fn default() -> Self {
        Self {
            learning_rate: 7e-4,
            alpha: 0.99,
            eps: 1e-5,
        }
    }
}

/// RMSprop's state for one flat parameter vector: the squared-gradient average and the step
/// count (kept for the record; PyTorch's RMSprop has no bias correction).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rmsprop {
    /// Hyperparameters; `learning_rate` may be changed between steps.
    pub config: RmspropConfig,
    /// PyTorch's `square_avg`.
    square_avg: Vec<f32>,
    /// Steps taken so far, PyTorch's `step`.
    step: u64,
}

/// What a checkpoint keeps of an RMSprop state as metadata; its average is a tensor beside it.
#[derive(Serialize, Deserialize)]
struct RmspropMeta {
    config: RmspropConfig,
    step: u64,
}

impl Rmsprop {
    /// Fresh state for `num_params` parameters.
    pub fn new(num_params: usize, config: RmspropConfig) -> Self {
        Self {
            config,
            square_avg: vec![0.0; num_params],
            step: 0,
        }
    }

    /// Rebuilds a state from its parts (e.g. a checkpoint).
    pub fn from_state(config: RmspropConfig, square_avg: Vec<f32>, step: u64) -> Self {
        Self {
            config,
            square_avg,
            step,
        }
    }

    /// Bytes the state for `num_params` parameters holds (its one average vector).
    pub fn bytes_for(num_params: usize) -> u64 {
        4 * num_params as u64
    }

    /// Writes this state into a checkpoint as `name`: the average as the tensor
    /// `name.square_avg`, the configuration and step count as the metadata entry `name`.
    pub fn save(&self, w: &mut CheckpointWriter, name: &str) -> Result<(), CheckpointError> {
        w.f32(&format!("{name}.square_avg"), &self.square_avg);
        let meta = RmspropMeta {
            config: self.config,
            step: self.step,
        };
        w.meta(name, &meta)
    }

    /// Reads a state [`Rmsprop::save`] wrote as `name`.
    pub fn load(c: &Checkpoint, name: &str) -> Result<Rmsprop, CheckpointError> {
        let meta: RmspropMeta = c.meta(name)?;
        let square_avg = c.f32(&format!("{name}.square_avg"))?;
        Ok(Rmsprop::from_state(meta.config, square_avg, meta.step))
    }

    /// Sets the learning rate for the following steps.
    pub fn set_learning_rate(&mut self, learning_rate: f32) {
        self.config.learning_rate = learning_rate;
    }

    /// Number of parameters this state is for.
    pub fn num_params(&self) -> usize {
        self.square_avg.len()
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The squared-gradient average (`square_avg`).
    pub fn square_avg(&self) -> &[f32] {
        &self.square_avg
    }

    /// One update of `net`'s parameters from its gradients, then the repacking of its weights.
    ///
    /// # Panics
    ///
    /// If this state was made for another number of parameters.
    pub fn step_mlp(&mut self, net: &mut Mlp) {
        let (mut params, grads) = net.params_and_grads_mut();
        self.step(&mut params, grads);
    }

    /// One update of `params` from `grads`, in PyTorch's order of operations:
    /// `v = alpha v + (1 - alpha) g^2`, `p -= lr g / (sqrt(v) + eps)`.
    ///
    /// As in [`super::Adam::step`], an average that falls below f32's smallest normal number
    /// is set to 0 (a dead unit's average decays by `alpha` per step and would otherwise reach
    /// the slow subnormal path); the parameter change this drops is below 1e-30.
    ///
    /// # Panics
    ///
    /// If `params` or `grads` do not have the length this state was made for.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        let n = self.square_avg.len();
        assert!(
            params.len() == n && grads.len() == n,
            "Rmsprop::step: state has {n} parameters, got {} params and {} grads",
            params.len(),
            grads.len()
        );
        self.step += 1;
        let RmspropConfig {
            learning_rate,
            alpha,
            eps,
        } = self.config;
        let weight = 1.0 - alpha;
        let square_avg = &mut self.square_avg;
        super::simd::vectorized(
            #[inline(always)]
            || {
                for ((p, &g), v) in params.iter_mut().zip(grads).zip(square_avg.iter_mut()) {
                    // square_avg.mul_(alpha).addcmul_(grad, grad, value=1 - alpha)
                    *v = flush_subnormal(*v * alpha + weight * g * g);
                    // param.addcdiv_(grad, square_avg.sqrt().add_(eps), value=-lr)
                    let avg = v.sqrt() + eps;
                    *p += -learning_rate * g / avg;
                }
            },
        );
    }

    /// Checks that this state fits `num_params` parameters (a checkpoint's against its network).
    pub fn check_len(&self, num_params: usize) -> Result<(), NnError> {
        if self.square_avg.len() == num_params {
            Ok(())
        } else {
            Err(NnError::ParamCountMismatch {
                expected: num_params,
                found: self.square_avg.len(),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_first_step_moves_ten_learning_rates_against_the_gradient() {
        // v = 0.01 g^2, so g / sqrt(v) = 10 sign(g) (up to eps).
        let mut opt = Rmsprop::new(2, RmspropConfig::default());
        let mut p = [1.0f32, -1.0];
        opt.step(&mut p, &[3.0, -0.5]);
        assert!((p[0] - (1.0 - 7e-3)).abs() < 1e-5, "{p:?}");
        assert!((p[1] - (-1.0 + 7e-3)).abs() < 1e-4, "{p:?}");
        assert_eq!(opt.steps(), 1);
    }

    #[test]
    fn states_round_trip_through_a_checkpoint() {
        let mut a = Rmsprop::new(3, RmspropConfig::default());
        a.step(&mut [0.0; 3], &[1.0, -2.0, 0.5]);
        let mut w = CheckpointWriter::new();
        a.save(&mut w, "opt").expect("save");
        let c = Checkpoint::from_bytes(&w.into_bytes().expect("bytes")).expect("parse");
        assert_eq!(Rmsprop::load(&c, "opt").expect("load"), a);
        assert!(a.check_len(3).is_ok() && a.check_len(4).is_err());
    }
}

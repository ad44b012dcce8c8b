//! Exploration noise for deterministic policies, and the Gaussian sampler every learner uses.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// The learners' random number generator: small, fast, and serialisable for checkpoints.
pub type LearnRng = rand_pcg::Pcg64Mcg;

/// One standard normal draw (Box-Muller from two uniforms). Stateless apart from the generator,
/// so a checkpoint of the generator is a checkpoint of the sampler.
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    // 1 - u keeps the logarithm's argument in (0, 1].
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Which noise to add to a deterministic policy's action (zoo's `noise_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseType {
    /// No exploration noise.
    None,
    /// Independent Gaussian noise each step, `N(0, noise_std^2)`.
    Normal,
    /// Ornstein-Uhlenbeck noise: temporally correlated, as in the DDPG paper and the handbook.
    Ou,
}

/// The state of an action-noise process over `dim` action components, in the policy's
/// scaled action space `[-1, 1]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionNoise {
    kind: NoiseType,
    sigma: f32,
    theta: f32,
    dt: f32,
    state: Vec<f32>,
}

impl ActionNoise {
    /// A noise process; `theta` and `dt` only matter for OU (the handbook uses 0.15 and 1e-2).
    pub fn new(kind: NoiseType, dim: usize, sigma: f32, theta: f32, dt: f32) -> Self {
        Self {
            kind,
            sigma,
            theta,
            dt,
            state: vec![0.0; dim],
        }
    }

    /// Adds one noise sample to `action` in place.
    pub fn add_to<R: Rng + ?Sized>(&mut self, action: &mut [f32], rng: &mut R) {
        match self.kind {
            NoiseType::None => {}
            NoiseType::Normal => {
                for a in action.iter_mut() {
                    *a += self.sigma * standard_normal(rng);
                }
            }
            NoiseType::Ou => {
                // x += theta (mu - x) dt + sigma sqrt(dt) N(0, 1), with mu = 0 (SB3's form).
                let scale = self.sigma * self.dt.sqrt();
                for (a, x) in action.iter_mut().zip(&mut self.state) {
                    *x += -self.theta * *x * self.dt + scale * standard_normal(rng);
                    *a += *x;
                }
            }
        }
    }

    /// The noise's standard deviation (OU: its diffusion scale).
    pub fn sigma(&self) -> f32 {
        self.sigma
    }

    /// Changes the standard deviation for the following samples (UpdateJob's `noise_std`); an
    /// OU process keeps its state, so the noise changes scale without a jump.
    pub fn set_sigma(&mut self, sigma: f32) {
        self.sigma = sigma;
    }

    /// Restarts the process at the start of an episode (the handbook forgets this; SB3 does it).
    pub fn reset(&mut self) {
        self.state.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn normal_draws_have_unit_variance() {
        let mut rng = LearnRng::seed_from_u64(0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| f64::from(standard_normal(&mut rng)))
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.01,
            "mean {mean} var {var}"
        );
    }

    #[test]
    fn ou_noise_is_correlated_and_resets() {
        let mut rng = LearnRng::seed_from_u64(1);
        let mut noise = ActionNoise::new(NoiseType::Ou, 1, 0.2, 0.15, 1e-2);
        let mut prev = 0.0;
        let mut same_sign = 0;
        for _ in 0..1000 {
            let mut a = [0.0];
            noise.add_to(&mut a, &mut rng);
            same_sign += usize::from(a[0] * prev > 0.0);
            prev = a[0];
        }
        assert!(
            same_sign > 900,
            "OU steps should mostly keep their sign: {same_sign}"
        );
        noise.reset();
        assert_eq!(noise.state, [0.0]);
    }
}

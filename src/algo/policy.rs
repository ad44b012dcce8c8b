//! The networks the off-policy learners share: Q critics, deterministic and squashed-Gaussian
//! actors, and the action scaling between a policy's `[-1, 1]` and the environment's units;
//! and [`Policy`], a trained policy of any learner on its own.

use dojo_envs::{ActionSpace, BoxSpace};

use crate::nn::{Activation, Adam, Init, Mlp, NnError, Precision};

use super::noise::{LearnRng, standard_normal};

/// SAC's clamp on the policy's log standard deviation (SB3's LOG_STD_MIN / LOG_STD_MAX).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp on the log standard deviation.
pub const LOG_STD_MAX: f32 = 2.0;
/// Keeps `log(1 - tanh(u)^2)` finite at saturation (SB3's TanhBijector epsilon).
pub const TANH_EPS: f32 = 1e-6;

/// `[input, net_arch..., output]`.
pub fn sizes(input: usize, net_arch: &[usize], output: usize) -> Vec<usize> {
    let mut s = vec![input];
    s.extend_from_slice(net_arch);
    s.push(output);
    s
}

/// Hidden layers a network may have. The zoo's presets use two or three; sixteen leaves room
/// for deep experiments while keeping a spec from asking for a network that takes minutes to
/// build or to run one step.
pub const MAX_HIDDEN_LAYERS: usize = 16;

/// Widest hidden layer a network may have.
pub const MAX_WIDTH: usize = 4096;

/// Multiply-add FLOPs (two per multiply-add) of a forward pass of `rows` rows through a network
/// of layer sizes `sizes`. Its backward pass costs about twice this (weight and input
/// gradients), so a gradient step costs about three forward passes.
pub fn forward_flops(sizes: &[usize], rows: usize) -> f64 {
    sizes
        .windows(2)
        .map(|w| 2.0 * rows as f64 * w[0] as f64 * w[1] as f64)
        .sum()
}

/// Bytes a network of layer sizes `sizes` takes with its Adam state, for sizing a learner
/// before building it.
pub fn trained_bytes(sizes: &[usize], precision: Precision) -> u64 {
    Mlp::bytes_for(sizes, false, precision) + Adam::bytes_for(Mlp::num_params_for(sizes))
}

/// A Q network on `[obs, action]` -> 1, ReLU hidden layers, as SB3's ContinuousCritic.
pub fn q_network(
    obs: usize,
    act: usize,
    net_arch: &[usize],
    rng: &mut LearnRng,
) -> Result<Mlp, NnError> {
    Mlp::new(
        &sizes(obs + act, net_arch, 1),
        Activation::Relu,
        Activation::Identity,
        Init::TorchDefault,
        rng,
    )
}

/// A deterministic actor obs -> action in `[-1, 1]` (tanh output), as SB3's TD3 Actor.
pub fn deterministic_actor(
    obs: usize,
    act: usize,
    net_arch: &[usize],
    rng: &mut LearnRng,
) -> Result<Mlp, NnError> {
    Mlp::new(
        &sizes(obs, net_arch, act),
        Activation::Relu,
        Activation::Tanh,
        Init::TorchDefault,
        rng,
    )
}

/// A Gaussian actor obs -> `[mean (act), log_std (act)]`. SB3 has two linear heads on the last
/// hidden layer; one linear layer of twice the width is the same function.
pub fn gaussian_actor(
    obs: usize,
    act: usize,
    net_arch: &[usize],
    rng: &mut LearnRng,
) -> Result<Mlp, NnError> {
    Mlp::new(
        &sizes(obs, net_arch, 2 * act),
        Activation::Relu,
        Activation::Identity,
        Init::TorchDefault,
        rng,
    )
}

/// Writes rows `[obs_i, act_i]` into `out` (the critic's input).
pub fn concat_rows(
    obs: &[f32],
    obs_dim: usize,
    act: &[f32],
    act_dim: usize,
    batch: usize,
    out: &mut [f32],
) {
    let w = obs_dim + act_dim;
    for b in 0..batch {
        out[b * w..b * w + obs_dim].copy_from_slice(&obs[b * obs_dim..(b + 1) * obs_dim]);
        out[b * w + obs_dim..(b + 1) * w].copy_from_slice(&act[b * act_dim..(b + 1) * act_dim]);
    }
}

/// A reparameterised draw from the squashed Gaussian, kept for the backward pass.
#[derive(Debug, Clone, Default)]
pub struct SquashedSample {
    /// Standard normal noise `eps`, `[batch, act]`.
    pub eps: Vec<f32>,
    /// Standard deviation after the clamp, `[batch, act]`.
    pub std: Vec<f32>,
    /// Whether log_std was inside the clamp (gradient passes) per component.
    pub unclamped: Vec<bool>,
    /// `a = tanh(mean + std * eps)`, `[batch, act]`.
    pub actions: Vec<f32>,
    /// `log pi(a|s)` per row, `[batch]`.
    pub log_prob: Vec<f32>,
}

impl SquashedSample {
    /// Buffers for `batch` rows of `act` components.
    pub fn new(batch: usize, act: usize) -> Self {
        Self {
            eps: vec![0.0; batch * act],
            std: vec![0.0; batch * act],
            unclamped: vec![false; batch * act],
            actions: vec![0.0; batch * act],
            log_prob: vec![0.0; batch],
        }
    }

    /// Draws fresh standard normal noise for `n` components.
    pub fn fill_noise(&mut self, rng: &mut LearnRng, n: usize) {
        self.eps[..n]
            .iter_mut()
            .for_each(|e| *e = standard_normal(rng));
    }

    /// Zero noise: `squash` then gives the deterministic action `tanh(mean)`.
    pub fn zero_noise(&mut self, n: usize) {
        self.eps[..n].fill(0.0);
    }

    /// Computes actions and log-probabilities from the actor's output `[batch, 2 act]` and the
    /// noise in `eps`.
    pub fn squash(&mut self, head: &[f32], act: usize, batch: usize) {
        let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
        for b in 0..batch {
            let row = &head[b * 2 * act..(b + 1) * 2 * act];
            let mut log_prob = 0.0;
            for j in 0..act {
                let k = b * act + j;
                let raw = row[act + j];
                let log_std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX);
                self.unclamped[k] = raw == log_std;
                let std = log_std.exp();
                self.std[k] = std;
                let eps = self.eps[k];
                let a = (row[j] + std * eps).tanh();
                self.actions[k] = a;
                // Normal log-density of u at its own mean and std, then the tanh change of variables.
                log_prob += -0.5 * eps * eps - log_std - half_log_2pi;
                log_prob -= (1.0 - a * a + TANH_EPS).ln();
            }
            self.log_prob[b] = log_prob;
        }
    }

    /// Gradient of a loss with respect to the actor head `[mean, log_std]`, given
    /// `d_action` = dL/da `[batch, act]` and `d_log_prob` = dL/d(log pi) `[batch]`.
    ///
    /// With `u = mean + std eps` and `a = tanh(u)`: `log pi = sum(-eps^2/2 - log_std - c) -
    /// sum(log(1 - a^2 + e))`. Holding eps fixed (the reparameterisation), d(log pi)/d(mean) comes
    /// only through the squash term, and d(log pi)/d(log_std) is `-1` plus that term times
    /// `std eps`.
    pub fn head_grad(
        &self,
        d_action: &[f32],
        d_log_prob: &[f32],
        act: usize,
        batch: usize,
        d_head: &mut [f32],
    ) {
        for b in 0..batch {
            for j in 0..act {
                let k = b * act + j;
                let a = self.actions[k];
                let one_minus = 1.0 - a * a;
                // d(-log(1 - a^2 + e))/du = 2 a (1 - a^2) / (1 - a^2 + e)
                let dsquash_du = 2.0 * a * one_minus / (one_minus + TANH_EPS);
                let d_u = d_action[k] * one_minus + d_log_prob[b] * dsquash_du;
                d_head[b * 2 * act + j] = d_u;
                d_head[b * 2 * act + act + j] = if self.unclamped[k] {
                    d_u * self.std[k] * self.eps[k] - d_log_prob[b]
                } else {
                    0.0
                };
            }
        }
    }
}

/// Maps a policy action in `[-1, 1]` to the environment's box, as SB3's `unscale_action`.
pub fn unscale_action(space: &BoxSpace, scaled: &[f32], out: &mut [f32]) {
    for (o, (s, (lo, hi))) in out
        .iter_mut()
        .zip(scaled.iter().zip(space.low.iter().zip(&space.high)))
    {
        *o = lo + 0.5 * (s + 1.0) * (hi - lo);
    }
}

/// How a policy network's output becomes an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyHead {
    /// The output is the action in `[-1, 1]` (TD3, DDPG: the network ends in tanh).
    Deterministic,
    /// The output is `[mean, log_std]`; the action is `tanh(mean + std * eps)`, and
    /// `tanh(mean)` when deterministic (SAC).
    SquashedGaussian,
    /// The output is `[mean, log_std]`; the action is `mean + std * eps` clipped to `[-1, 1]`,
    /// and the clipped mean when deterministic (PPO: SB3 clips to the box, it does not squash).
    Gaussian,
    /// Discrete actions: the outputs are the actions' Q-values and the action is the index of
    /// the largest, whether deterministic or not (DQN: exploration is the learner's, not the
    /// policy's, as SB3's `QNetwork._predict`).
    Greedy,
    /// Discrete actions: the outputs are the logits of a categorical distribution; the action
    /// is the index of the largest when deterministic, a draw from `softmax(logits)` otherwise
    /// (A2C, REINFORCE).
    Categorical,
}

impl PolicyHead {
    /// Whether the head chooses among discrete actions.
    pub fn is_discrete(self) -> bool {
        matches!(self, Self::Greedy | Self::Categorical)
    }
}

/// The index of the largest value, the first of equal ones (as `torch.argmax` and
/// `numpy.argmax`); NaN is never chosen over a number.
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] || values[best].is_nan() {
            best = i;
        }
    }
    best
}

/// A trained policy on its own: the actor network and what is needed to turn an observation
/// into an environment action. Cheap to clone, so a job can keep its best one.
#[derive(Debug, Clone)]
pub struct Policy {
    /// Algorithm that trained it.
    pub algo: super::Algo,
    /// Environment id.
    pub env_id: String,
    /// Output interpretation.
    pub head: PolicyHead,
    /// The actor network.
    pub net: Mlp,
    /// Observation size.
    pub obs_dim: usize,
    /// The environment's action space: the box continuous actions are scaled into, or the
    /// number of discrete actions.
    pub action_space: ActionSpace,
    /// Observation statistics the network expects its input normalised with.
    pub normalizer: Option<super::normalize::ObsNormalizer>,
}

impl Policy {
    /// The action for one observation, in environment units. `rng` supplies the exploration noise
    /// of a stochastic policy when `deterministic` is false.
    pub fn act(
        &self,
        observation: &[f32],
        deterministic: bool,
        rng: &mut LearnRng,
    ) -> Result<Vec<f32>, super::LearnError> {
        if observation.len() != self.obs_dim {
            return Err(super::LearnError::Observation {
                got: observation.len(),
                expected: self.obs_dim,
            });
        }
        if let Some((index, &value)) = observation.iter().enumerate().find(|(_, x)| !x.is_finite())
        {
            return Err(super::LearnError::NonFiniteObservation { index, value });
        }
        let out = match &self.normalizer {
            Some(norm) => {
                let mut x = vec![0.0; self.obs_dim];
                norm.normalize(observation, &mut x);
                self.net.predict(&x)
            }
            None => self.net.predict(observation),
        };
        let space = match (&self.action_space, self.head) {
            (ActionSpace::Discrete(_), PolicyHead::Greedy) => {
                return Ok(vec![argmax(&out) as f32]);
            }
            (ActionSpace::Discrete(_), PolicyHead::Categorical) => {
                let k = if deterministic {
                    argmax(&out)
                } else {
                    // The sampler training draws with, so a seed gives the same action.
                    let mut log_probs = vec![0.0; out.len()];
                    super::categorical::log_softmax(&out, &mut log_probs);
                    super::categorical::sample(&log_probs, rng)
                };
                return Ok(vec![k as f32]);
            }
            (ActionSpace::Box(space), head) if !head.is_discrete() => space,
            (space, head) => {
                return Err(super::LearnError::Incompatible {
                    algo: self.algo.name(),
                    env: self.env_id.clone(),
                    reason: format!("a {head:?} policy head cannot act in {}", space.describe()),
                });
            }
        };
        let a = space.dim();
        let scaled = match self.head {
            PolicyHead::Deterministic => out,
            PolicyHead::SquashedGaussian => {
                let mut sample = SquashedSample::new(1, a);
                if deterministic {
                    sample.zero_noise(a);
                } else {
                    sample.fill_noise(rng, a);
                }
                sample.squash(&out, a, 1);
                sample.actions
            }
            PolicyHead::Gaussian => (0..a)
                .map(|j| {
                    let noise = if deterministic {
                        0.0
                    } else {
                        out[a + j].exp() * standard_normal(rng)
                    };
                    (out[j] + noise).clamp(-1.0, 1.0)
                })
                .collect(),
            PolicyHead::Greedy | PolicyHead::Categorical => unreachable!("matched above"),
        };
        let mut action = vec![0.0; a];
        unscale_action(space, &scaled, &mut action);
        Ok(action)
    }

    /// The policy as safetensors (a PyTorch `nn.Sequential` state_dict) and a JSON description of
    /// how to use it: spaces, layers, activations, output head and action scaling.
    pub fn export(&self) -> Result<(Vec<u8>, serde_json::Value), super::LearnError> {
        let weights = self.net.to_safetensors("")?;
        let layers: Vec<_> = self
            .net
            .layers()
            .iter()
            .map(|l| {
                serde_json::json!({
                    "in": l.in_features,
                    "out": l.out_features,
                    "activation": l.activation.torch_name(),
                })
            })
            .collect();
        let a = self.action_space.dim();
        let output = match self.head {
            PolicyHead::Deterministic => "the network's output is the action in [-1, 1]".to_owned(),
            PolicyHead::SquashedGaussian => format!(
                "outputs [0, {a}) are the mean and [{a}, {}) the log standard deviation (clamp to \
                 [{LOG_STD_MIN}, {LOG_STD_MAX}]) of a Gaussian; the action in [-1, 1] is \
                 tanh(mean) (deterministic) or tanh(mean + exp(log_std) * N(0, 1))",
                2 * a
            ),
            PolicyHead::Gaussian => format!(
                "outputs [0, {a}) are the mean and [{a}, {}) the log standard deviation of a \
                 Gaussian; the action in [-1, 1] is clip(mean, -1, 1) (deterministic) or \
                 clip(mean + exp(log_std) * N(0, 1), -1, 1)",
                2 * a
            ),
            PolicyHead::Greedy => "the outputs are the Q-values of the actions; the action is \
                                   the index of the largest (the first of equal ones)"
                .to_owned(),
            PolicyHead::Categorical => "the outputs are the logits of a categorical \
                                        distribution over the actions; the action is the index \
                                        of the largest (deterministic) or a draw from \
                                        softmax(logits)"
                .to_owned(),
        };
        let action_scaling = match self.action_space {
            ActionSpace::Box(_) => Some("env_action = low + (action + 1) / 2 * (high - low)"),
            ActionSpace::Discrete(_) => None,
        };
        let description = serde_json::json!({
            "format": "dojo-policy-v1",
            "algo": self.algo,
            "env_id": self.env_id,
            "head": self.head,
            "module": self.net.torch_repr(),
            "layers": layers,
            "observation_dim": self.obs_dim,
            "action_space": self.action_space,
            "output": output,
            "action_scaling": action_scaling,
            "observation_normalization": self.normalizer.as_ref().map(|n| {
                let (mean, var) = n.stats();
                serde_json::json!({
                    "mean": mean,
                    "var": var,
                    "formula": "x = clip((obs - mean) / sqrt(var + 1e-8), -10, 10)",
                })
            }),
        });
        Ok((weights, description))
    }
}

//! A policy as an ONNX model: the deterministic action Act returns, with everything inside the
//! graph (observation normalisation, the network, the squashing or clipping, the scaling to
//! the action box), so a deployment runtime needs nothing but the file.
//!
//! The graph, for an observation batch `x` of shape `[batch, observation_dim]`:
//!
//! ```text
//! x -> [Sub mean, Div sqrt(var + 1e-8), Clip -10..10]        (with observation normalisation)
//!   -> Gemm (+ Relu | Tanh) per layer                          (the actor network)
//!   -> Tanh (SAC) | Clip -1..1 (PPO) | nothing (TD3, DDPG: the network ends in tanh)
//!   -> Add 1, Mul (high - low) / 2, Add low                    -> action [batch, action_dim]
//! ```
//!
//! A discrete policy (DQN's Q-values, A2C's logits) ends instead in `ArgMax` over the outputs
//! (the first of equal ones) cast to float: `action` is `[batch, 1]`, the index as Act gives it.
//!
//! Gaussian heads (SAC, PPO) output `[mean, log_std]`; the deterministic action needs the
//! mean only, so the last layer is written with its first `action_dim` outputs (each output is
//! its own dot product, so this is the same function on them).

use dojo_envs::ActionSpace;

use crate::nn::Activation;
use crate::onnx::{Dim, Graph, int_attribute};

use super::policy::{Policy, PolicyHead};

/// The normalisation's epsilon and clip (`normalize.rs`; SB3's VecNormalize defaults).
const NORM_EPSILON: f64 = 1e-8;
const NORM_CLIP: f32 = 10.0;

impl Policy {
    /// The deterministic policy as a serialised ONNX `ModelProto` (IR version 8, opset 17):
    /// input `observation` `[batch, obs_dim]`, output `action` `[batch, action_dim]`, both
    /// float32, in environment units (what [`Policy::act`] gives with `deterministic`).
    pub fn to_onnx(&self) -> Vec<u8> {
        let a = self.action_space.dim();
        let mut g = Graph::new();
        let mut x = "observation".to_owned();
        if let Some(norm) = &self.normalizer {
            let (mean, var) = norm.stats();
            let d = mean.len() as i64;
            let mean = g.constant("obs_mean", &[d], mean.iter().map(|&m| m as f32).collect());
            let std = var
                .iter()
                .map(|&v| (v + NORM_EPSILON).sqrt() as f32)
                .collect();
            let std = g.constant("obs_std", &[d], std);
            let (lo, hi) = (
                g.constant("obs_clip_low", &[], vec![-NORM_CLIP]),
                g.constant("obs_clip_high", &[], vec![NORM_CLIP]),
            );
            let centred = g.node("Sub", &[&x, &mean], vec![], None);
            let scaled = g.node("Div", &[&centred, &std], vec![], None);
            x = g.node("Clip", &[&scaled, &lo, &hi], vec![], None);
        }
        let layers = self.net.layers();
        for (l, layer) in layers.iter().enumerate() {
            let params = &self.net.params()[self.net.layer_range(l)];
            let (w, b) = params.split_at(layer.weight_len());
            let rows = layer.weights_to_rows(w);
            let (n_in, n_out) = (layer.in_features, layer.out_features);
            // The Gaussian heads' last layer: the mean outputs only.
            let keep = match self.head {
                PolicyHead::SquashedGaussian | PolicyHead::Gaussian if l + 1 == layers.len() => a,
                _ => n_out,
            };
            let weights: Vec<f32> = rows
                .chunks_exact(n_out)
                .flat_map(|row| row[..keep].iter().copied())
                .collect();
            let w = g.constant(
                &format!("layer{l}_weight"),
                &[n_in as i64, keep as i64],
                weights,
            );
            let b = g.constant(
                &format!("layer{l}_bias"),
                &[keep as i64],
                b[..keep].to_vec(),
            );
            x = g.node("Gemm", &[&x, &w, &b], vec![], None);
            x = match layer.activation {
                Activation::Identity => x,
                Activation::Relu => g.node("Relu", &[&x], vec![], None),
                Activation::Tanh => g.node("Tanh", &[&x], vec![], None),
            };
        }
        x = match self.head {
            PolicyHead::Greedy | PolicyHead::Categorical => {
                let index = g.node(
                    "ArgMax",
                    &[&x],
                    vec![int_attribute("axis", 1), int_attribute("keepdims", 1)],
                    None,
                );
                // TensorProto.DataType FLOAT = 1.
                g.node(
                    "Cast",
                    &[&index],
                    vec![int_attribute("to", 1)],
                    Some("action"),
                );
                return self.finish(g, a);
            }
            PolicyHead::Deterministic => x,
            PolicyHead::SquashedGaussian => g.node("Tanh", &[&x], vec![], None),
            PolicyHead::Gaussian => {
                let lo = g.constant("action_clip_low", &[], vec![-1.0]);
                let hi = g.constant("action_clip_high", &[], vec![1.0]);
                g.node("Clip", &[&x, &lo, &hi], vec![], None)
            }
        };
        // env_action = low + (action + 1) / 2 * (high - low), as `unscale_action`.
        let ActionSpace::Box(space) = &self.action_space else {
            unreachable!("Policy::act refuses a continuous head on a discrete space")
        };
        let one = g.constant("one", &[], vec![1.0]);
        let half_range = space
            .low
            .iter()
            .zip(&space.high)
            .map(|(lo, hi)| 0.5 * (hi - lo))
            .collect();
        let half_range = g.constant("action_half_range", &[a as i64], half_range);
        let low = g.constant("action_low", &[a as i64], space.low.clone());
        let shifted = g.node("Add", &[&x, &one], vec![], None);
        let stretched = g.node("Mul", &[&shifted, &half_range], vec![], None);
        g.node("Add", &[&stretched, &low], vec![], Some("action"));
        self.finish(g, a)
    }

    /// The model around graph `g`, whose output `action` has `a` values per row.
    fn finish(&self, g: Graph, a: usize) -> Vec<u8> {
        let doc = format!(
            "dojo {} policy for {}: the deterministic action (in environment units) for a batch \
             of observations",
            self.algo, self.env_id
        );
        let metadata = [
            ("dojo.algo", self.algo.to_string()),
            ("dojo.env_id", self.env_id.clone()),
            ("dojo.head", format!("{:?}", self.head)),
        ];
        g.into_model(
            "dojo_policy",
            (
                "observation",
                &[Dim::Named("batch"), Dim::Fixed(self.obs_dim as i64)],
            ),
            ("action", &[Dim::Named("batch"), Dim::Fixed(a as i64)]),
            &doc,
            &metadata,
        )
    }
}

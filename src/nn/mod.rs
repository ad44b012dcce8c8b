//! Small dense networks on the CPU with explicit backward passes, Adam and RMSprop,
//! initialisation and safetensors (de)serialisation.
//!
//! Design choices:
//! - One [`Mlp`] keeps all its parameters in one flat `Vec<f32>` with a same-shaped
//!   gradient vector, so optimiser steps, target updates and clipping are flat loops.
//! - Activations live in an [`MlpCache`], outside the network, so one network can be run
//!   several times per update and target networks share nothing.
//! - Matrix products run on AVX-512 kernels of our own (`kernel.rs`). Weights are stored in
//!   the kernels' panel form (see [`Dense`]), read there by forward passes and written there by
//!   weight gradients; only `W^T` for input gradients is repacked, once per change rather than
//!   once per product. Bias, ReLU and activation derivatives are applied as results are
//!   stored. Without AVX-512 the products go through the `gemm` crate, one call per panel.
//! - After buffers are built, forward, backward and Adam allocate nothing (without AVX-512,
//!   except the per-call packing scratch of `gemm`'s general kernel; see `tests/nn_alloc.rs`).
//! - Every gradient is checked against finite differences in `tests/nn_gradcheck.rs`.
//!
//! One DDPG-style update, critic then actor through the critic:
//!
//! ```
//! use dojo::nn::{Activation, Adam, AdamConfig, Init, Mlp, MlpCache};
//! use rand::SeedableRng;
//!
//! # fn main() -> Result<(), dojo::nn::NnError> {
//! let (obs_dim, act_dim, batch) = (3, 1, 4);
//! let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
//! let mut actor = Mlp::new(&[obs_dim, 64, 64, act_dim], Activation::Relu, Activation::Tanh,
//!                          Init::TorchDefault, &mut rng)?;
//! let mut critic = Mlp::new(&[obs_dim + act_dim, 64, 64, 1], Activation::Relu,
//!                           Activation::Identity, Init::TorchDefault, &mut rng)?;
//! let (mut actor_opt, mut critic_opt) = (
//!     Adam::new(actor.num_params(), AdamConfig::default()),
//!     Adam::new(critic.num_params(), AdamConfig::default()),
//! );
//! let (mut actor_cache, mut critic_cache) = (MlpCache::new(&actor, batch), MlpCache::new(&critic, batch));
//!
//! // Critic: minimise mean((Q(s, a) - y)^2); dL/dQ = 2 (Q - y) / batch.
//! let obs_act = vec![0.1f32; batch * (obs_dim + act_dim)];
//! let y = vec![0.5f32; batch];
//! critic.zero_grad();
//! let q = critic.forward(&mut critic_cache, &obs_act, batch);
//! let d_q: Vec<f32> = q.iter().zip(&y).map(|(q, y)| 2.0 * (q - y) / batch as f32).collect();
//! critic.backward(&mut critic_cache, &d_q);
//! critic_opt.step_mlp(&mut critic);
//!
//! // Actor: maximise mean Q(s, pi(s)); back-propagate through the critic without its
//! // weight gradients, take dL/da from the critic's input gradient.
//! let obs = vec![0.1f32; batch * obs_dim];
//! let a = actor.forward(&mut actor_cache, &obs, batch);
//! let mut s_pi = Vec::with_capacity(batch * (obs_dim + act_dim));
//! for (s, a) in obs.chunks(obs_dim).zip(a.chunks(act_dim)) {
//!     s_pi.extend_from_slice(s);
//!     s_pi.extend_from_slice(a);
//! }
//! critic.forward(&mut critic_cache, &s_pi, batch);
//! let d_loss_d_q = vec![-1.0 / batch as f32; batch];
//! let d_input = critic.input_grad(&mut critic_cache, &d_loss_d_q);
//! let d_a: Vec<f32> = d_input.chunks(obs_dim + act_dim).flat_map(|row| row[obs_dim..].to_vec()).collect();
//! actor.zero_grad();
//! actor.backward(&mut actor_cache, &d_a);
//! actor_opt.step_mlp(&mut actor);
//! # Ok(())
//! # }
//! ```

mod activation;
mod adam;
mod amx;
pub mod bench;
mod dense;
mod error;
mod flat;
mod gemm;
mod init;
mod kernel;
mod mlp;
mod portable;
mod precision;
mod rmsprop;
pub mod safetensors;
mod simd;

pub use activation::Activation;
pub use adam::{Adam, AdamConfig};
pub use amx::{AmxToken, AmxUnavailable, detect as detect_amx};
pub use dense::Dense;
pub use error::NnError;
pub use flat::{clip_grad_norm, clip_grad_norm_many, grad_norm, polyak_update};
pub use init::{Init, orthogonal};
pub use mlp::{Mlp, MlpCache, ParamsMut};
pub use precision::Precision;
pub use rmsprop::{Rmsprop, RmspropConfig};

/// `len` deterministic values in [-1, 1), varied by `seed`: operands for the product tests.
#[cfg(test)]
fn filled(len: usize, seed: u32) -> Vec<f32> {
    (0..len)
        .map(|i| {
            ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) % 1000) as f32 / 500.0 - 1.0
        })
        .collect()
}

//! Parameter initialisation: PyTorch's `nn.Linear` default and SB3's orthogonal scheme.

use nalgebra::DMatrix;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::dense::Dense;

/// How an [`crate::nn::Mlp`]'s weights and biases are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Init {
    /// PyTorch's `nn.Linear` default: weights and biases ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
    /// What SB3 uses for SAC, TD3 and DDPG.
    TorchDefault,
    /// `torch.nn.init.orthogonal_` with `hidden_gain` on hidden layers and `output_gain` on
    /// the last; biases 0. What SB3 uses for PPO (`ortho_init=True`).
    Orthogonal {
        /// Gain of every layer but the last; SB3 uses sqrt(2).
        hidden_gain: f32,
        /// Gain of the last layer; SB3 uses 0.01 for the policy and 1 for the value.
        output_gain: f32,
    },
}

impl Init {
    /// SB3's PPO policy network: gain sqrt(2) hidden, 0.01 on the action mean.
    pub fn sb3_policy() -> Self {
        Init::Orthogonal {
            hidden_gain: std::f32::consts::SQRT_2,
            output_gain: 0.01,
        }
    }

    /// SB3's PPO value network: gain sqrt(2) hidden, 1 on the value output.
    pub fn sb3_value() -> Self {
        Init::Orthogonal {
            hidden_gain: std::f32::consts::SQRT_2,
            output_gain: 1.0,
        }
    }

    /// Fills one layer's `[W | b]` (W in the layer's panel form, see [`Dense`]).
    pub(crate) fn fill_layer<R: Rng + ?Sized>(
        self,
        layer: &Dense,
        is_output: bool,
        params: &mut [f32],
        rng: &mut R,
    ) {
        let (n_in, n_out) = (layer.in_features, layer.out_features);
        let (w, b) = params[..layer.num_params()].split_at_mut(layer.weight_len());
        match self {
            Init::TorchDefault => {
                // kaiming_uniform_(a = sqrt(5)) works out to exactly 1/sqrt(fan_in).
                let bound = 1.0 / (n_in as f32).sqrt();
                // Drawn in `[in, out]` row order, then the bias, whatever the stored form.
                let rows: Vec<f32> = (0..w.len())
                    .map(|_| rng.random_range(-bound..bound))
                    .collect();
                layer.weights_from_rows(&rows, w);
                for v in b.iter_mut() {
                    *v = rng.random_range(-bound..bound);
                }
            }
            Init::Orthogonal {
                hidden_gain,
                output_gain,
            } => {
                let gain = if is_output { output_gain } else { hidden_gain };
                // PyTorch draws the [out, in] weight; store its transpose.
                let torch_w = orthogonal(n_out, n_in, gain, rng);
                for o in 0..n_out {
                    for i in 0..n_in {
                        w[layer.weight_index(i, o)] = torch_w[o * n_in + i];
                    }
                }
                b.fill(0.0);
            }
        }
    }
}

/// A `rows x cols` row-major matrix with orthonormal rows or columns (whichever are fewer),
/// times `gain`: the algorithm of `torch.nn.init.orthogonal_`.
///
/// A Gaussian matrix, made tall if needed, is QR-factorised and Q's columns are given the
/// signs of R's diagonal, which makes the result Haar-distributed (uniform over orthogonal
/// matrices) rather than biased by the QR routine's sign convention.
pub fn orthogonal<R: Rng + ?Sized>(rows: usize, cols: usize, gain: f32, rng: &mut R) -> Vec<f32> {
    let (tall, short) = (rows.max(cols), rows.min(cols));
    let a = DMatrix::<f64>::from_fn(tall, short, |_, _| standard_normal(rng));
    let qr = a.qr();
    let mut q = qr.q();
    let r = qr.r();
    for j in 0..short {
        if r[(j, j)] < 0.0 {
            q.column_mut(j).neg_mut();
        }
    }
    let mut out = vec![0.0; rows * cols];
    for i in 0..rows {
        for j in 0..cols {
            let v = if rows >= cols { q[(i, j)] } else { q[(j, i)] };
            out[i * cols + j] = gain * v as f32;
        }
    }
    out
}

/// One N(0, 1) draw by Box-Muller (the `rand` crate itself has no normal distribution).
pub(crate) fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    // 1 - u lies in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

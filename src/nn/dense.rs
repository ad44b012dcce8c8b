//! One fully connected layer, `y = f(x W + b)`, with an explicit backward pass.
//!
//! Layout:
//! - a batch of inputs `x` is `[batch, in]`, outputs `y` are `[batch, out]`, row-major;
//! - the layer's parameters are one slice `[W | b]`: `W` (`[in, out]`, the transpose of
//!   PyTorch's `nn.Linear.weight`) in the kernels' panel form, then `b` `[out]`.
//!
//! The panel form cuts `W`'s columns into panels of 32 (the last one narrower when `out` is
//! not a multiple of 32), each stored as `in` rows of its width, panel after panel; for
//! `out <= 32` that is plain row-major. It is the form the matrix kernels read their vector
//! operand in, so a forward pass reads the weights where they are stored, and a weight-gradient
//! product writes `dW` straight into it. Keeping `W` row-major instead cost a repacking sweep
//! of every layer after each optimiser step and Polyak update; without it, the zoo's SAC run on
//! Pendulum-v1 (`dojo train`, 20k steps) took 81.3 s instead of 83.6 s (three runs each,
//! alternated). [`Dense::weight_index`] says where `W[i, o]`
//! lies; [`Dense::weights_from_rows`] and [`Dense::weights_to_rows`] convert at the edges
//! (initialisation, safetensors). The form does not depend on the CPU, so checkpoints move
//! between machines with and without the kernels.
//!
//! Two paths compute the same products:
//! - the public methods below take only caller slices and call the `gemm` crate, one call per
//!   panel;
//! - the `*_packed` methods, which [`crate::nn::Mlp`] uses, run the kernels of `kernel.rs`
//!   (AVX-512, or their portable form with the same arithmetic on other CPUs) and fuse the
//!   bias, ReLU and the derivative of the layer below into the products. They take a
//!   [`DensePack`]: the few rearrangements of the weights that the stored form does not serve
//!   (`W^T` for input gradients, rebuilt after each change of the weights).
//! - in bf16 precision (`Mlp::set_precision`), a layer at least 16 wide on both sides runs
//!   its three products on the AMX tiles (`amx.rs`): its pack then holds `W` and `W^T` in
//!   bf16, repacked from the f32 master weights after each change, and the products convert
//!   their other operand (`x`, `dz`) into the cache's bf16 scratch. Narrower layers (a
//!   critic's single output, a 3-wide observation) stay f32: their products are cheap, and
//!   padding them to tiles would cost more than it saves.
//!
//! The layer holds only its shape; parameters, gradients and activations live in caller
//! slices, so an [`crate::nn::Mlp`] can keep all of them in flat vectors.

use serde::{Deserialize, Serialize};

use super::activation::Activation;
use super::amx::{self, AmxToken, PackedA, PackedB, Source};
use super::gemm::{Mat, matmul, parallelism};
use super::kernel::{self, Aligned, Epilogue, Layout, NR, Strided};

/// Whether a dimension is too narrow for the panel kernels (a critic's single output, a 3-wide
/// observation): those products go through dot products instead.
fn narrow(n: usize) -> bool {
    n < 16
}

/// The rearranged weights one layer's kernels need besides the stored panels.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct DensePack {
    /// `W^T` (`[out, in]`) for a narrow output's dot products; empty for a wide output, whose
    /// forward product reads the stored panels.
    forward: Aligned,
    /// For the input gradient: `W^T` in panel form for a wide input, `W` row-major for a narrow
    /// input's dot products; empty for a network without backward passes.
    input_grad: Aligned,
    /// The weights in bf16 when the layer's products run on the AMX tiles.
    bf16: Option<Bf16Weights>,
}

/// A layer's weights in bf16 for the AMX products, packed from the f32 master weights.
#[derive(Clone, Debug, PartialEq)]
struct Bf16Weights {
    token: AmxToken,
    /// `W` (`in x out`): the forward product's right operand.
    w: PackedB,
    /// `W^T` (`out x in`) for input gradients; `None` for a network without backward passes.
    w_t: Option<PackedB>,
}

/// The bf16 operands a cache converts activations and gradients into for a network's AMX
/// products: allocated once with the cache, refilled by every product.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Bf16Scratch {
    /// `x` of a forward product, `dz` of an input gradient (`[batch, width]`).
    pub rows: PackedA,
    /// `x^T` of a weight gradient (`[width, batch]`).
    pub x_t: PackedA,
    /// `dz` of a weight gradient, as the right operand (`[batch, width]`).
    pub dz: PackedB,
}

impl Bf16Scratch {
    /// Room for `max_batch` rows of layers up to `widest` wide.
    pub fn new(max_batch: usize, widest: usize) -> Self {
        Self {
            rows: PackedA::new(max_batch, widest),
            x_t: PackedA::new(widest, max_batch),
            dz: PackedB::new(max_batch, widest),
        }
    }

    /// Bytes [`Bf16Scratch::new`] allocates.
    pub fn bytes_for(max_batch: usize, widest: usize) -> u64 {
        PackedA::bytes_for(max_batch, widest)
            + PackedA::bytes_for(widest, max_batch)
            + PackedB::bytes_for(max_batch, widest)
    }
}

/// The activation derivative fused into an input gradient: that of the layer below, whose
/// output `y` is this layer's input.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Below<'a> {
    /// The layer below's activation.
    pub activation: Activation,
    /// Its output, `[batch, in]`.
    pub y: &'a [f32],
}

/// The shape and activation of one dense layer; its parameters live elsewhere.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dense {
    /// Number of input features (`fan_in`).
    pub in_features: usize,
    /// Number of output features (`fan_out`).
    pub out_features: usize,
    /// The activation applied after the affine map.
    pub activation: Activation,
}

impl Dense {
    /// A layer mapping `in_features` to `out_features`, followed by `activation`.
    pub fn new(in_features: usize, out_features: usize, activation: Activation) -> Self {
        Self {
            in_features,
            out_features,
            activation,
        }
    }

    /// Number of weights, `in * out`; the bias follows them in the parameter slice.
    pub fn weight_len(&self) -> usize {
        self.in_features * self.out_features
    }

    /// Number of parameters, `in * out + out`.
    pub fn num_params(&self) -> usize {
        self.weight_len() + self.out_features
    }

    /// Where weight `W[i, o]` (input `i`, output `o`) lies in this layer's parameter slice.
    pub fn weight_index(&self, i: usize, o: usize) -> usize {
        kernel::panel_index(self.in_features, self.out_features, i, o)
    }

    /// Stores `rows` (`W` row-major, `[in, out]`) into `w`, the weights' part of this layer's
    /// parameter slice.
    pub fn weights_from_rows(&self, rows: &[f32], w: &mut [f32]) {
        let n_out = self.out_features;
        for (i, row) in rows[..self.weight_len()].chunks_exact(n_out).enumerate() {
            for (o, &v) in row.iter().enumerate() {
                w[self.weight_index(i, o)] = v;
            }
        }
    }

    /// `W` row-major (`[in, out]`) from `w`, the weights' part of this layer's parameter slice.
    pub fn weights_to_rows(&self, w: &[f32]) -> Vec<f32> {
        let mut rows = vec![0.0; self.weight_len()];
        self.weights_into_rows(w, &mut rows);
        rows
    }

    /// [`Dense::weights_to_rows`] into `rows` (at least `in * out` long).
    fn weights_into_rows(&self, w: &[f32], rows: &mut [f32]) {
        let n_out = self.out_features;
        for (i, row) in rows[..self.weight_len()]
            .chunks_exact_mut(n_out)
            .enumerate()
        {
            for (o, v) in row.iter_mut().enumerate() {
                *v = w[self.weight_index(i, o)];
            }
        }
    }

    /// The panels of `W`: each one's first column and width.
    fn panels(&self) -> impl Iterator<Item = (usize, usize)> {
        let n = self.out_features;
        (0..n.div_ceil(NR)).map(move |j| (j * NR, kernel::panel_width(n, j)))
    }

    /// Whether this layer's products run in bf16 when its network's precision is bf16: both
    /// sides at least 16 wide.
    pub(crate) fn runs_bf16(&self) -> bool {
        !narrow(self.in_features) && !narrow(self.out_features)
    }

    /// A pack for this layer, with what input gradients need if `backward`; with `bf16` (and
    /// [`Dense::runs_bf16`]) the bf16 weights instead of the f32 rearrangements.
    pub(crate) fn new_pack(&self, backward: bool, bf16: Option<AmxToken>) -> DensePack {
        let (n_in, n_out) = (self.in_features, self.out_features);
        if let Some(token) = bf16.filter(|_| self.runs_bf16()) {
            return DensePack {
                bf16: Some(Bf16Weights {
                    token,
                    w: PackedB::new(n_in, n_out),
                    w_t: backward.then(|| PackedB::new(n_out, n_in)),
                }),
                ..DensePack::default()
            };
        }
        let (forward, input_grad) = self.pack_lens(backward);
        DensePack {
            forward: Aligned::zeros(forward),
            input_grad: Aligned::zeros(input_grad),
            bf16: None,
        }
    }

    /// Bytes of this layer's pack: [`Dense::pack_lens`] in f32, or the bf16 weights.
    pub(crate) fn pack_bytes(&self, backward: bool, bf16: bool) -> u64 {
        let (n_in, n_out) = (self.in_features, self.out_features);
        if bf16 && self.runs_bf16() {
            let w_t = if backward {
                PackedB::bytes_for(n_out, n_in)
            } else {
                0
            };
            return PackedB::bytes_for(n_in, n_out) + w_t;
        }
        let (forward, input_grad) = self.pack_lens(backward);
        4 * (forward + input_grad) as u64
    }

    /// Floats in this layer's pack where the kernels run: `W^T` for a narrow output, and the
    /// input-gradient operand if `backward`.
    pub(crate) fn pack_lens(&self, backward: bool) -> (usize, usize) {
        let forward = if narrow(self.out_features) {
            self.weight_len()
        } else {
            0
        };
        let input_grad = if backward { self.weight_len() } else { 0 };
        (forward, input_grad)
    }

    /// Rewrites `pack` from `params` (this layer's `[W | b]`).
    pub(crate) fn repack(&self, params: &[f32], pack: &mut DensePack) {
        let (n_in, n_out) = (self.in_features, self.out_features);
        let w = &params[..self.weight_len()];
        if let Some(bf16) = &mut pack.bf16 {
            let token = Some(bf16.token);
            bf16.w.fill(token, w, Source::Panels, n_in, n_out);
            if let Some(w_t) = &mut bf16.w_t {
                w_t.fill(token, w, Source::PanelsTransposed, n_out, n_in);
            }
            return;
        }
        if !pack.forward.is_empty() {
            // A narrow output is a single panel: `w` is row-major.
            for (o, row) in pack.forward.chunks_exact_mut(n_in).enumerate() {
                for (i, v) in row.iter_mut().enumerate() {
                    *v = w[i * n_out + o];
                }
            }
        }
        if pack.input_grad.is_empty() {
            return;
        }
        if narrow(n_in) {
            self.weights_into_rows(w, &mut pack.input_grad);
        } else {
            // B[o, i] = W[i, o], gathered from the stored panels.
            kernel::pack_transposed(&mut pack.input_grad, w, Layout::Panels, n_out, n_in);
        }
    }

    /// [`Dense::forward`] through the pack, with the bias and ReLU fused into the product;
    /// `bf16` is the cache's scratch, needed when the pack holds bf16 weights.
    pub(crate) fn forward_packed(
        &self,
        params: &[f32],
        pack: &DensePack,
        input: &[f32],
        output: &mut [f32],
        batch: usize,
        bf16: Option<&mut PackedA>,
    ) {
        let (n_in, n_out) = (self.in_features, self.out_features);
        let b = &params[self.weight_len()..self.num_params()];
        let y = &mut output[..batch * n_out];
        let epilogue = match self.activation {
            Activation::Relu => Epilogue::BiasRelu(b),
            Activation::Identity | Activation::Tanh => Epilogue::Bias(b),
        };
        if let Some(weights) = &pack.bf16 {
            let x = bf16.expect("a bf16 network's cache has bf16 scratch (MlpCache::new)");
            let token = weights.token;
            x.fill(Some(token), input, Source::Rows { ld: n_in }, batch, n_in);
            amx::gemm_bf16(
                token,
                y,
                Layout::Rows { ld: n_out },
                x,
                &weights.w,
                epilogue,
            );
        } else if narrow(n_out) {
            kernel::dot_rows(
                y,
                n_out,
                input,
                n_in,
                &pack.forward,
                n_in,
                batch,
                n_in,
                n_out,
                epilogue,
            );
        } else {
            let x = Strided {
                data: &input[..batch * n_in],
                rs: n_in,
                cs: 1,
            };
            let w = &params[..self.weight_len()];
            let y_layout = Layout::Rows { ld: n_out };
            kernel::gemm_packed(y, y_layout, x, w, batch, n_in, n_out, epilogue);
        }
        self.activation.apply_tanh_in_place(y);
    }

    /// [`Dense::accumulate_param_grads`] with the kernels, or with `overwrite` the gradients
    /// of this pass alone (saving the zeroing sweep and the read of the old values); `scratch`
    /// holds the packed `dz` (at least `kernel::packed_len(batch, out)` long), and `bf16` the
    /// bf16 `x^T` and `dz` of a layer with bf16 weights.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn param_grads_packed(
        &self,
        grads: &mut [f32],
        pack: &DensePack,
        input: &[f32],
        d_pre: &[f32],
        batch: usize,
        scratch: &mut [f32],
        bf16: Option<(&mut PackedA, &mut PackedB)>,
        overwrite: bool,
    ) {
        let (n_in, n_out) = (self.in_features, self.out_features);
        let grads = &mut grads[..self.num_params()];
        let (d_w, d_b) = grads.split_at_mut(self.weight_len());
        let d_pre = &d_pre[..batch * n_out];
        if overwrite {
            d_b.fill(0.0);
        }
        if let Some(weights) = &pack.bf16 {
            let (x_t, dz) = bf16.expect("a bf16 network's cache has bf16 scratch (MlpCache::new)");
            let token = Some(weights.token);
            x_t.fill(token, input, Source::Transposed { ld: n_in }, n_in, batch);
            dz.fill(token, d_pre, Source::Rows { ld: n_out }, batch, n_out);
            let epilogue = if overwrite {
                Epilogue::Store
            } else {
                Epilogue::Accumulate
            };
            amx::gemm_bf16(weights.token, d_w, Layout::Panels, x_t, dz, epilogue);
            column_sums(d_pre, d_b);
        } else if narrow(n_out) {
            // The dot-product path only adds; a narrow output's `dW` is row-major.
            if overwrite {
                d_w.fill(0.0);
            }
            kernel::weight_grad_narrow(d_w, input, n_in, d_pre, n_out, batch, n_in, n_out);
            column_sums(d_pre, d_b);
        } else {
            // The bias gradient is summed while dz is packed, which reads it anyway.
            kernel::pack_rows(scratch, d_pre, n_out, batch, n_out, Some(d_b));
            let x = Strided {
                data: &input[..batch * n_in],
                rs: 1,
                cs: n_in,
            };
            let epilogue = if overwrite {
                Epilogue::Store
            } else {
                Epilogue::Accumulate
            };
            kernel::gemm_packed(
                d_w,
                Layout::Panels,
                x,
                scratch,
                n_in,
                batch,
                n_out,
                epilogue,
            );
        }
    }

    /// `dL/dx = dz W^T`, times the derivative of `below` when given (then it is the layer
    /// below's `dL/dz`), through the pack; `bf16` is the cache's scratch for `dz` in bf16.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn input_grad_packed(
        &self,
        params: &[f32],
        pack: &DensePack,
        d_pre: &[f32],
        d_input: &mut [f32],
        batch: usize,
        below: Option<Below<'_>>,
        bf16: Option<&mut PackedA>,
    ) {
        let (n_in, n_out) = (self.in_features, self.out_features);
        let d_x = &mut d_input[..batch * n_in];
        let bf16_weights = pack
            .bf16
            .as_ref()
            .and_then(|b| Some((b.token, b.w_t.as_ref()?)));
        if bf16_weights.is_none() && pack.input_grad.is_empty() {
            self.input_grad(params, d_pre, d_x, batch, 1);
            if let Some(below) = below {
                below
                    .activation
                    .backward_in_place(&below.y[..batch * n_in], d_x);
            }
            return;
        }
        let epilogue = match below {
            None => Epilogue::Store,
            Some(Below { activation, y }) => match activation {
                Activation::Identity => Epilogue::Store,
                Activation::Relu => Epilogue::ReluGrad { y, ld: n_in },
                Activation::Tanh => Epilogue::TanhGrad { y, ld: n_in },
            },
        };
        let d_pre = &d_pre[..batch * n_out];
        if let Some((token, w_t)) = bf16_weights {
            let dz = bf16.expect("a bf16 network's cache has bf16 scratch (MlpCache::new)");
            dz.fill(Some(token), d_pre, Source::Rows { ld: n_out }, batch, n_out);
            amx::gemm_bf16(token, d_x, Layout::Rows { ld: n_in }, dz, w_t, epilogue);
        } else if narrow(n_in) {
            let w = &pack.input_grad;
            kernel::dot_rows(
                d_x, n_in, d_pre, n_out, w, n_out, batch, n_out, n_in, epilogue,
            );
        } else {
            let dz = Strided {
                data: d_pre,
                rs: n_out,
                cs: 1,
            };
            kernel::gemm_packed(
                d_x,
                Layout::Rows { ld: n_in },
                dz,
                &pack.input_grad,
                batch,
                n_out,
                n_in,
                epilogue,
            );
        }
    }

    /// `y = f(x W + b)` for `batch` rows; `params` is this layer's `[W | b]`.
    ///
    /// `output` is fully overwritten (it need not be zeroed).
    ///
    /// # Panics
    ///
    /// If a slice is shorter than the shapes say.
    pub fn forward(
        &self,
        params: &[f32],
        input: &[f32],
        output: &mut [f32],
        batch: usize,
        threads: usize,
    ) {
        let (n_in, n_out) = (self.in_features, self.out_features);
        let (w, b) = params[..self.num_params()].split_at(self.weight_len());
        let y = &mut output[..batch * n_out];
        let x = Mat::row_major(&input[..batch * n_in], batch, n_in);
        for (c0, width) in self.panels() {
            let panel = Mat::row_major(&w[c0 * n_in..(c0 + width) * n_in], n_in, width);
            matmul(&mut y[c0..], n_out, x, panel, false, parallelism(threads));
        }
        self.activation.apply_with_bias(y, b);
    }

    /// `dL/dz = dL/dy * f'(z)` from the layer's own `output` (`y`) and `d_output` (`dL/dy`).
    ///
    /// `d_pre` (`dL/dz`, `[batch, out]`) feeds both [`Dense::accumulate_param_grads`] and
    /// [`Dense::input_grad`].
    pub fn backward_activation(
        &self,
        output: &[f32],
        d_output: &[f32],
        d_pre: &mut [f32],
        batch: usize,
    ) {
        let len = batch * self.out_features;
        self.activation
            .backward(&output[..len], &d_output[..len], &mut d_pre[..len]);
    }

    /// `dW += x^T dz` and `db += sum over rows of dz`; `grads` is this layer's `[dW | db]`.
    pub fn accumulate_param_grads(
        &self,
        grads: &mut [f32],
        input: &[f32],
        d_pre: &[f32],
        batch: usize,
        threads: usize,
    ) {
        let (n_in, n_out) = (self.in_features, self.out_features);
        let (d_w, d_b) = grads[..self.num_params()].split_at_mut(self.weight_len());
        let d_pre = &d_pre[..batch * n_out];
        let x_t = Mat::row_major(&input[..batch * n_in], batch, n_in).t();
        for (c0, width) in self.panels() {
            let dz = Mat::columns(d_pre, n_out, batch, c0, width);
            let d_panel = &mut d_w[c0 * n_in..(c0 + width) * n_in];
            matmul(d_panel, width, x_t, dz, true, parallelism(threads));
        }
        column_sums(d_pre, d_b);
    }

    /// `dL/dx = dz W^T` (`[batch, in]`, overwritten); `params` is this layer's `[W | b]`.
    pub fn input_grad(
        &self,
        params: &[f32],
        d_pre: &[f32],
        d_input: &mut [f32],
        batch: usize,
        threads: usize,
    ) {
        let (n_in, n_out) = (self.in_features, self.out_features);
        let w = &params[..self.weight_len()];
        let d_x = &mut d_input[..batch * n_in];
        // dz W^T, summed over W's panels.
        for (c0, width) in self.panels() {
            let dz = Mat::columns(&d_pre[..batch * n_out], n_out, batch, c0, width);
            let panel_t = Mat::row_major(&w[c0 * n_in..(c0 + width) * n_in], n_in, width).t();
            matmul(d_x, n_in, dz, panel_t, c0 > 0, parallelism(threads));
        }
    }
}

/// `sums[j] += sum over rows of m[., j]` for row-major `m` with `sums.len()` columns, row by
/// row: contiguous adds that vectorise, unlike a strided sum.
fn column_sums(m: &[f32], sums: &mut [f32]) {
    let width = sums.len();
    super::simd::vectorized(
        #[inline(always)]
        || {
            for row in m.chunks_exact(width) {
                for (g, d) in sums.iter_mut().zip(row) {
                    *g += d;
                }
            }
        },
    );
}

//! A multi-layer perceptron over one flat parameter vector, and the cache its passes use.
//!
//! All weights and biases of an [`Mlp`] live in one `Vec<f32>` (layer by layer, each
//! `[W | b]` as described in [`Dense`]), with a gradient vector of the same shape. Adam,
//! Polyak averaging, gradient clipping, copying and serialisation are then flat loops.
//!
//! Activations live outside the network, in an [`MlpCache`]: a forward pass fills one, the
//! backward pass reads it. So one critic can be evaluated on (s, a) and on (s, pi(s)) in the
//! same update with two caches, and a target network shares nothing with its source.
//!
//! The weights are stored in the matrix kernels' panel form (see [`Dense`]), which forward
//! passes and weight gradients use in place. The network also keeps `W^T` in panels for input
//! gradients (see `kernel.rs`); every way of changing the parameters rebuilds them:
//! [`ParamsMut`] does when it is dropped, so an optimiser step costs one packing pass instead
//! of one per product.
//!
//! [`Mlp::set_precision`] switches the products of its wide layers to bf16 on the AMX tiles
//! (see [`Dense`]); the parameters, gradients and every element-wise pass stay f32, and the
//! caches made for the network afterwards carry the bf16 scratch those products convert into.

use std::ops::{Deref, DerefMut};

use rand::Rng;

use super::activation::Activation;
use super::amx::{AmxToken, AmxUnavailable, detect};
use super::dense::{Below, Bf16Scratch, Dense, DensePack};
use super::error::NnError;
use super::init::Init;
use super::kernel::Aligned;
use super::precision::Precision;

/// A stack of dense layers, `sizes = [in, h1, ..., out]` (SB3's `net_arch` plus the ends).
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    layers: Vec<Dense>,
    /// Start of each layer's `[W | b]` in `params` and `grads`.
    offsets: Vec<usize>,
    /// Aligned to a cache line, because the kernels read the weights' panels from here.
    params: Aligned,
    grads: Vec<f32>,
    /// Each layer's weights for the kernels, always in step with `params`.
    packs: Vec<DensePack>,
    /// Threads of a backward pass (dW and dX side by side); 1 = the calling thread only.
    threads: usize,
    /// With bf16 precision, the proof that the AMX products may run.
    bf16: Option<AmxToken>,
    /// Whether the packs hold what backward passes need (not after [`Mlp::forward_only`]).
    backward: bool,
}

/// Mutable access to an [`Mlp`]'s parameters; repacks the weights for the kernels when dropped.
pub struct ParamsMut<'a> {
    params: &'a mut Aligned,
    layers: &'a [Dense],
    offsets: &'a [usize],
    packs: &'a mut [DensePack],
}

impl Deref for ParamsMut<'_> {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        self.params
    }
}

impl DerefMut for ParamsMut<'_> {
    fn deref_mut(&mut self) -> &mut [f32] {
        self.params
    }
}

impl Drop for ParamsMut<'_> {
    fn drop(&mut self) {
        repack(self.layers, self.offsets, self.params, self.packs);
    }
}

/// Rewrites every layer's pack from `params`.
fn repack(layers: &[Dense], offsets: &[usize], params: &[f32], packs: &mut [DensePack]) {
    for ((layer, &start), pack) in layers.iter().zip(offsets).zip(packs) {
        layer.repack(&params[start..start + layer.num_params()], pack);
    }
}

impl Mlp {
    /// A network with layer sizes `sizes` (input first), `hidden` after every layer but the
    /// last and `output` after the last, initialised by `init` from `rng`.
    pub fn new<R: Rng + ?Sized>(
        sizes: &[usize],
        hidden: Activation,
        output: Activation,
        init: Init,
        rng: &mut R,
    ) -> Result<Self, NnError> {
        if sizes.len() < 2 {
            return Err(NnError::InvalidArch {
                sizes: sizes.to_vec(),
                reason: "need at least an input and an output size",
            });
        }
        if sizes.contains(&0) {
            return Err(NnError::InvalidArch {
                sizes: sizes.to_vec(),
                reason: "every size must be at least 1",
            });
        }
        let n_layers = sizes.len() - 1;
        let layers: Vec<Dense> = sizes
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                let act = if l + 1 == n_layers { output } else { hidden };
                Dense::new(w[0], w[1], act)
            })
            .collect();
        let mut offsets = Vec::with_capacity(n_layers);
        let mut total = 0;
        for layer in &layers {
            offsets.push(total);
            total += layer.num_params();
        }
        let packs = layers.iter().map(|l| l.new_pack(true, None)).collect();
        let mut mlp = Self {
            layers,
            offsets,
            params: Aligned::zeros(total),
            grads: vec![0.0; total],
            packs,
            threads: 1,
            bf16: None,
            backward: true,
        };
        let mut params = mlp.params_mut();
        for l in 0..n_layers {
            let layer = params.layers[l];
            let start = params.offsets[l];
            let range = start..start + layer.num_params();
            init.fill_layer(&layer, l + 1 == n_layers, &mut params[range], rng);
        }
        drop(params);
        Ok(mlp)
    }

    /// Number of parameters of a network with layer sizes `sizes`, without building it.
    pub fn num_params_for(sizes: &[usize]) -> usize {
        sizes
            .windows(2)
            .map(|w| Dense::new(w[0], w[1], Activation::Identity).num_params())
            .sum()
    }

    /// Bytes a network with layer sizes `sizes` holds once built: parameters, gradients and
    /// the packed weights (counted as on a CPU with the kernels; `forward_only` as for
    /// [`Mlp::forward_only`]; `precision` as for [`Mlp::set_precision`], resolved). For sizing
    /// a learner before allocating it.
    pub fn bytes_for(sizes: &[usize], forward_only: bool, precision: Precision) -> u64 {
        let bf16 = precision == Precision::Bf16;
        sizes
            .windows(2)
            .map(|w| {
                let layer = Dense::new(w[0], w[1], Activation::Identity);
                8 * layer.num_params() as u64
                    + layer.pack_bytes(!forward_only, bf16).next_multiple_of(64)
            })
            .sum()
    }

    /// The layers, input side first.
    pub fn layers(&self) -> &[Dense] {
        &self.layers
    }

    /// Layer sizes `[in, h1, ..., out]`, as given to [`Mlp::new`].
    pub fn sizes(&self) -> Vec<usize> {
        let mut sizes = vec![self.in_features()];
        sizes.extend(self.layers.iter().map(|l| l.out_features));
        sizes
    }

    /// The equivalent PyTorch module, e.g. `Sequential(Linear(4, 256), ReLU(), Linear(256, 1))`.
    pub fn torch_repr(&self) -> String {
        let mut parts = Vec::new();
        for layer in &self.layers {
            parts.push(format!(
                "Linear({}, {})",
                layer.in_features, layer.out_features
            ));
            if layer.activation != Activation::Identity {
                parts.push(format!("{}()", layer.activation.torch_name()));
            }
        }
        format!("Sequential({})", parts.join(", "))
    }

    /// Width of the input.
    pub fn in_features(&self) -> usize {
        self.layers[0].in_features
    }

    /// Width of the output.
    pub fn out_features(&self) -> usize {
        self.layers[self.layers.len() - 1].out_features
    }

    /// Total number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// The index range of layer `l`'s `[W | b]` in [`Mlp::params`] and [`Mlp::grads`].
    pub fn layer_range(&self, l: usize) -> std::ops::Range<usize> {
        let start = self.offsets[l];
        start..start + self.layers[l].num_params()
    }

    /// All parameters, layer by layer, each `[W | b]` with `W` in panel form (see [`Dense`];
    /// [`Dense::weight_index`] finds `W[i, o]`).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// All parameters, mutable (the weights are repacked when the guard is dropped).
    pub fn params_mut(&mut self) -> ParamsMut<'_> {
        ParamsMut {
            params: &mut self.params,
            layers: &self.layers,
            offsets: &self.offsets,
            packs: &mut self.packs,
        }
    }

    /// Accumulated gradients, same layout as [`Mlp::params`].
    pub fn grads(&self) -> &[f32] {
        &self.grads
    }

    /// Accumulated gradients, mutable (for scaling or clipping).
    pub fn grads_mut(&mut self) -> &mut [f32] {
        &mut self.grads
    }

    /// Parameters and gradients at once, for an optimiser step (the weights are repacked
    /// when the parameter guard is dropped).
    pub fn params_and_grads_mut(&mut self) -> (ParamsMut<'_>, &[f32]) {
        let params = ParamsMut {
            params: &mut self.params,
            layers: &self.layers,
            offsets: &self.offsets,
            packs: &mut self.packs,
        };
        (params, &self.grads)
    }

    /// Sets all gradients to zero; backward passes add to them, like PyTorch's.
    pub fn zero_grad(&mut self) {
        self.grads.fill(0.0);
    }

    /// This network for forward passes only (a target network): it keeps no input-gradient
    /// panels, so a change of its weights (a Polyak update) repacks nothing but the transpose
    /// of a narrow output layer. Backward passes still work, through the portable (slower) path.
    pub fn forward_only(mut self) -> Self {
        self.backward = false;
        self.rebuild_packs();
        self
    }

    /// Makes the products of the wide layers bf16 on the AMX tiles ([`Precision::Bf16`]), or
    /// f32 again ([`Precision::F32`]); [`Precision::Auto`] picks as [`Precision::resolve`].
    /// Caches made for the network before this do not fit it afterwards.
    ///
    /// # Errors
    ///
    /// For bf16 on a machine without usable AMX-BF16; the network is then unchanged.
    pub fn set_precision(&mut self, precision: Precision) -> Result<(), AmxUnavailable> {
        self.bf16 = match precision {
            Precision::F32 => None,
            Precision::Bf16 => Some(detect()?),
            Precision::Auto => detect().ok(),
        };
        self.rebuild_packs();
        Ok(())
    }

    /// A copy computing in f32 from the same parameters: what leaves training (evaluations,
    /// served and exported policies) is the f32 network, whatever the products trained in.
    pub fn f32_copy(&self) -> Mlp {
        let mut copy = self.clone();
        if copy.bf16.take().is_some() {
            copy.rebuild_packs();
        }
        copy
    }

    /// The precision of the products: [`Precision::Bf16`] or [`Precision::F32`].
    pub fn precision(&self) -> Precision {
        match self.bf16 {
            Some(_) => Precision::Bf16,
            None => Precision::F32,
        }
    }

    /// New packs for the current precision and backward flag, filled from the parameters.
    fn rebuild_packs(&mut self) {
        for (layer, pack) in self.layers.iter().zip(&mut self.packs) {
            *pack = layer.new_pack(self.backward, self.bf16);
        }
        let (layers, offsets, params) = (&self.layers, &self.offsets, &self.params);
        repack(layers, offsets, params, &mut self.packs);
    }

    /// Threads of a backward pass (default 1). With 2 or more, each layer's weight gradient and
    /// input gradient are computed side by side on the current rayon pool; each matrix product
    /// stays on one thread, because splitting a 256-wide product costs more than it gains.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Threads of a backward pass.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Copies all parameters from `source` (a hard target update).
    pub fn copy_params_from(&mut self, source: &Mlp) -> Result<(), NnError> {
        self.check_same_shape(source)?;
        self.params_mut().copy_from_slice(&source.params);
        Ok(())
    }

    /// Polyak (soft) target update: `self = tau * source + (1 - tau) * self`.
    pub fn soft_update_from(&mut self, source: &Mlp, tau: f32) -> Result<(), NnError> {
        self.check_same_shape(source)?;
        super::flat::polyak_update(&mut self.params_mut(), &source.params, tau);
        Ok(())
    }

    fn check_same_shape(&self, other: &Mlp) -> Result<(), NnError> {
        // Compared layer by layer rather than through `sizes()`, which would allocate in
        // every target update.
        let same =
            self.layers.len() == other.layers.len()
                && self.layers.iter().zip(&other.layers).all(|(a, b)| {
                    (a.in_features, a.out_features) == (b.in_features, b.out_features)
                });
        if !same {
            return Err(NnError::ArchMismatch {
                expected: self.sizes(),
                found: other.sizes(),
            });
        }
        Ok(())
    }

    /// Forward pass over `batch` rows of `input` (`[batch, in]`), filling `cache`; returns
    /// the output `[batch, out]`, which stays in the cache for a backward pass.
    ///
    /// # Panics
    ///
    /// If `cache` was made for another shape or a smaller batch, or `input` is too short.
    pub fn forward<'c>(&self, cache: &'c mut MlpCache, input: &[f32], batch: usize) -> &'c [f32] {
        self.check_cache(cache, batch);
        let n_in = self.in_features();
        cache.batch = batch;
        cache.input[..batch * n_in].copy_from_slice(&input[..batch * n_in]);
        for (l, layer) in self.layers.iter().enumerate() {
            let params = &self.params[self.layer_range(l)];
            // Layer l reads output l-1 and writes output l: split the vector between them.
            let (before, rest) = cache.outputs.split_at_mut(l);
            let x = if l == 0 {
                &cache.input[..]
            } else {
                &before[l - 1][..]
            };
            let bf16 = cache.bf16.as_mut().map(|s| &mut s.rows);
            layer.forward_packed(params, &self.packs[l], x, &mut rest[0], batch, bf16);
        }
        let out = batch * self.out_features();
        &cache.outputs[self.layers.len() - 1][..out]
    }

    /// Inference on one observation into `output`, using a cache for batch 1 (which this
    /// call does not allocate; see [`Mlp::predict`] for a convenience that does).
    pub fn forward_one(&self, cache: &mut MlpCache, input: &[f32], output: &mut [f32]) {
        let y = self.forward(cache, input, 1);
        output[..y.len()].copy_from_slice(y);
    }

    /// Inference on one observation, returning a new vector (allocates; for serving and
    /// evaluation, not for a training loop).
    pub fn predict(&self, input: &[f32]) -> Vec<f32> {
        let mut cache = MlpCache::new(self, 1);
        self.forward(&mut cache, input, 1).to_vec()
    }

    /// Backward pass from `d_output` = dL/d(output) (`[batch, out]`) of the last
    /// [`Mlp::forward`] into `cache`: adds dL/d(params) to [`Mlp::grads`].
    ///
    /// The cache is left as the forward pass filled it, so several backward passes may
    /// follow one forward pass.
    ///
    /// # Panics
    ///
    /// If `cache` was made for another shape or `d_output` is shorter than `[batch, out]`.
    pub fn backward(&mut self, cache: &mut MlpCache, d_output: &[f32]) {
        self.backward_into_grads(cache, d_output, false, false);
    }

    /// [`Mlp::zero_grad`] then [`Mlp::backward`], in one pass: the gradients are overwritten
    /// rather than zeroed and added to, which saves two sweeps over them.
    pub fn backward_fresh(&mut self, cache: &mut MlpCache, d_output: &[f32]) {
        self.backward_into_grads(cache, d_output, true, false);
    }

    /// As [`Mlp::backward`], and also returns dL/d(input) (`[batch, in]`).
    pub fn backward_with_input_grad<'c>(
        &mut self,
        cache: &'c mut MlpCache,
        d_output: &[f32],
    ) -> &'c [f32] {
        self.backward_into_grads(cache, d_output, false, true)
    }

    /// The backward passes that write [`Mlp::grads`]: overwriting or adding to them, with
    /// or without the input gradient.
    fn backward_into_grads<'c>(
        &mut self,
        cache: &'c mut MlpCache,
        d_output: &[f32],
        overwrite: bool,
        want_input_grad: bool,
    ) -> &'c [f32] {
        self.check_cache(cache, cache.batch);
        backward_pass(
            &self.layers,
            &self.offsets,
            &self.params,
            &self.packs,
            Some((&mut self.grads, overwrite)),
            self.threads,
            cache,
            d_output,
            want_input_grad,
        )
    }

    /// dL/d(input) only, leaving [`Mlp::grads`] alone: for training an actor through a
    /// critic, whose own weight gradients are not wanted.
    pub fn input_grad<'c>(&self, cache: &'c mut MlpCache, d_output: &[f32]) -> &'c [f32] {
        self.check_cache(cache, cache.batch);
        backward_pass(
            &self.layers,
            &self.offsets,
            &self.params,
            &self.packs,
            None,
            self.threads,
            cache,
            d_output,
            true,
        )
    }

    fn check_cache(&self, cache: &MlpCache, batch: usize) {
        assert!(
            cache.sizes.len() == self.layers.len() + 1
                && cache.sizes[0] == self.in_features()
                && self
                    .layers
                    .iter()
                    .zip(&cache.sizes[1..])
                    .all(|(l, &s)| l.out_features == s),
            "MlpCache was made for another network shape"
        );
        assert!(
            batch <= cache.max_batch,
            "batch {batch} exceeds the cache's max_batch {}",
            cache.max_batch
        );
        assert!(
            self.bf16.is_none() || cache.bf16.is_some(),
            "MlpCache was made before its network's precision became bf16"
        );
    }
}

/// The shared backward loop. A free function so the parameter gradients can be borrowed
/// mutably while the parameters are read, and so [`Mlp::input_grad`] can take `&Mlp`.
///
/// dL/dz of layer `l` lives in `d_z[l % 2]`; the input gradient of layer `l` writes layer
/// `l - 1`'s dL/dz into the other buffer, with that layer's activation derivative applied in
/// the same pass.
#[allow(clippy::too_many_arguments)]
fn backward_pass<'c>(
    layers: &[Dense],
    offsets: &[usize],
    params: &[f32],
    packs: &[DensePack],
    mut grads: Option<(&mut Vec<f32>, bool)>,
    threads: usize,
    cache: &'c mut MlpCache,
    d_output: &[f32],
    want_input_grad: bool,
) -> &'c [f32] {
    let batch = cache.batch;
    let n_layers = layers.len();
    let top = n_layers - 1;
    let n_out = layers[top].out_features;
    assert!(
        d_output.len() >= batch * n_out,
        "d_output shorter than [batch, out]"
    );
    let MlpCache {
        input,
        outputs,
        d_z,
        d_input,
        packed_dz,
        bf16,
        ..
    } = cache;
    // The weight gradient converts into `x_t` and `dz`, the input gradient into `rows`, so
    // the two can run side by side.
    let (mut bf16_rows, mut bf16_grads) = match bf16 {
        Some(Bf16Scratch { rows, x_t, dz }) => (Some(rows), Some((x_t, dz))),
        None => (None, None),
    };
    layers[top].backward_activation(&outputs[top], d_output, &mut d_z[top % 2], batch);
    for l in (0..n_layers).rev() {
        let (layer, pack) = (&layers[l], &packs[l]);
        let range = offsets[l]..offsets[l] + layer.num_params();
        let [even, odd] = &mut *d_z;
        let (d_pre, other) = if l % 2 == 0 {
            (&even[..], odd)
        } else {
            (&odd[..], even)
        };
        let x = if l == 0 {
            &input[..]
        } else {
            &outputs[l - 1][..]
        };
        // Where dL/d(input) of this layer goes: the layer below's dL/dz, or the caller's.
        let d_x = if l > 0 {
            let below = Below {
                activation: layers[l - 1].activation,
                y: &outputs[l - 1],
            };
            Some((&mut other[..], Some(below)))
        } else if want_input_grad {
            Some((&mut d_input[..], None))
        } else {
            None
        };
        let p = &params[range.clone()];
        let bf16_grads = bf16_grads.as_mut().map(|(x_t, dz)| (&mut **x_t, &mut **dz));
        let bf16_rows = bf16_rows.as_deref_mut();
        let param_grads = |g: &mut [f32], overwrite: bool, scratch: &mut [f32]| {
            layer.param_grads_packed(g, pack, x, d_pre, batch, scratch, bf16_grads, overwrite)
        };
        let input_grad = |dst: &mut [f32], below: Option<Below<'_>>| {
            layer.input_grad_packed(p, pack, d_pre, dst, batch, below, bf16_rows)
        };
        match (grads.as_mut().map(|(g, o)| (&mut g[..], *o)), d_x) {
            // dW and dX of a layer read the same dL/dz and write different buffers: with more
            // than one thread they run side by side, each product on one thread (splitting a
            // 256-wide product itself costs more than it gains).
            (Some((grads, overwrite)), Some((dst, below))) if threads > 1 => {
                let g = &mut grads[range];
                rayon::join(
                    || param_grads(g, overwrite, packed_dz),
                    || input_grad(dst, below),
                );
            }
            (grads, d_x) => {
                if let Some((grads, overwrite)) = grads {
                    param_grads(&mut grads[range], overwrite, packed_dz);
                }
                if let Some((dst, below)) = d_x {
                    input_grad(dst, below);
                }
            }
        }
    }
    if want_input_grad {
        &d_input[..batch * layers[0].in_features]
    } else {
        &[]
    }
}

/// Activations of one forward pass, kept for the backward pass, plus its scratch space.
#[derive(Clone, Debug)]
pub struct MlpCache {
    /// `[in, h1, ..., out]` of the network this cache fits.
    sizes: Vec<usize>,
    max_batch: usize,
    /// Rows in the last forward pass.
    batch: usize,
    /// Copy of the last input, `[max_batch, in]` (the first layer's weight gradient needs it).
    input: Vec<f32>,
    /// Output of each layer after its activation, `[max_batch, width]`.
    outputs: Vec<Vec<f32>>,
    /// dL/dz of the layers being back-propagated, alternating, `[max_batch, max width]` each.
    d_z: [Vec<f32>; 2],
    /// dL/d(input), `[max_batch, in]`.
    d_input: Vec<f32>,
    /// dL/dz packed for a weight-gradient product.
    packed_dz: super::kernel::Aligned,
    /// The bf16 operands of a bf16 network's products.
    bf16: Option<Bf16Scratch>,
}

impl MlpCache {
    /// A cache for `mlp` holding up to `max_batch` rows.
    pub fn new(mlp: &Mlp, max_batch: usize) -> Self {
        let sizes = mlp.sizes();
        let widest = sizes.iter().copied().max().unwrap_or(0);
        Self {
            input: vec![0.0; max_batch * sizes[0]],
            outputs: sizes[1..]
                .iter()
                .map(|&s| vec![0.0; max_batch * s])
                .collect(),
            d_z: [vec![0.0; max_batch * widest], vec![0.0; max_batch * widest]],
            d_input: vec![0.0; max_batch * sizes[0]],
            packed_dz: super::kernel::Aligned::zeros(super::kernel::packed_len(max_batch, widest)),
            bf16: mlp
                .bf16
                .map(|_| Bf16Scratch::new(max_batch, bf16_widest(mlp.layers()))),
            sizes,
            max_batch,
            batch: 0,
        }
    }

    /// Bytes [`MlpCache::new`] allocates for a network with layer sizes `sizes` and
    /// `max_batch` rows, in `precision` (resolved).
    pub fn bytes_for(sizes: &[usize], max_batch: usize, precision: Precision) -> u64 {
        let bf16 = if precision == Precision::Bf16 {
            let layers: Vec<Dense> = sizes
                .windows(2)
                .map(|w| Dense::new(w[0], w[1], Activation::Identity))
                .collect();
            Bf16Scratch::bytes_for(max_batch, bf16_widest(&layers))
        } else {
            0
        };
        let widest = sizes.iter().copied().max().unwrap_or(0);
        let (input, hidden_and_output): (usize, usize) = match sizes.split_first() {
            Some((&input, rest)) => (input, rest.iter().sum()),
            None => (0, 0),
        };
        let floats = max_batch * (2 * input + hidden_and_output + 2 * widest)
            + super::kernel::packed_len(max_batch, widest).next_multiple_of(16);
        4 * floats as u64 + bf16
    }

    /// The largest batch this cache holds.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Rows in the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Keeps only the rows `rows` (ascending) of the last forward pass, moved to the front in
    /// that order, so that the next backward pass covers just them.
    ///
    /// Back-propagation keeps rows apart, so each kept row's input gradient is exactly the one
    /// the whole batch would give it; parameter gradients become those of the kept rows alone.
    /// SAC's actor loss uses this to send each row back through only the critic that is its
    /// minimum.
    ///
    /// # Panics
    ///
    /// If `rows` is not strictly ascending or names a row past the last forward pass.
    pub fn retain_rows(&mut self, rows: &[usize]) {
        assert!(
            rows.windows(2).all(|w| w[0] < w[1]) && rows.last().is_none_or(|&r| r < self.batch),
            "retain_rows needs ascending rows below the batch {}",
            self.batch
        );
        // Ascending rows only ever move towards the front, so compacting in place is safe.
        let compact = |buf: &mut [f32], width: usize| {
            for (j, &i) in rows.iter().enumerate() {
                if i != j {
                    buf.copy_within(i * width..(i + 1) * width, j * width);
                }
            }
        };
        compact(&mut self.input, self.sizes[0]);
        for (output, &width) in self.outputs.iter_mut().zip(&self.sizes[1..]) {
            compact(output, width);
        }
        self.batch = rows.len();
    }

    /// The output of layer `l` (after its activation) from the last forward pass.
    pub fn layer_output(&self, l: usize) -> &[f32] {
        &self.outputs[l][..self.batch * self.sizes[l + 1]]
    }

    /// dL/d(input) from the last [`Mlp::input_grad`] or [`Mlp::backward_with_input_grad`],
    /// `[batch, in]`, for callers that need it after the call's borrow has ended.
    pub fn input_gradient(&self) -> &[f32] {
        &self.d_input[..self.batch * self.sizes[0]]
    }

    /// The network output from the last forward pass, `[batch, out]`.
    pub fn output(&self) -> &[f32] {
        self.layer_output(self.outputs.len() - 1)
    }
}

/// The widest side of the layers whose products run in bf16 (0 when none does): what a
/// cache's bf16 scratch must hold.
fn bf16_widest(layers: &[Dense]) -> usize {
    layers
        .iter()
        .filter(|l| l.runs_bf16())
        .map(|l| l.in_features.max(l.out_features))
        .max()
        .unwrap_or(0)
}

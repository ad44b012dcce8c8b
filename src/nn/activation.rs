//! Element-wise activations and their derivatives.

use serde::{Deserialize, Serialize};

/// An element-wise activation applied after a dense layer's affine map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// `f(z) = z`: the output layer of critics and of Gaussian policies' means.
    Identity,
    /// `f(z) = max(z, 0)`: SB3's default for off-policy algorithms.
    Relu,
    /// `f(z) = tanh(z)` (a vectorised rational approximation, abs. error <= 3.4e-7): SB3's
    /// default for PPO, and the squashing of deterministic actors.
    Tanh,
}

impl Activation {
    /// The PyTorch module name, as it would appear in `nn.Sequential`.
    pub fn torch_name(self) -> &'static str {
        match self {
            Activation::Identity => "Identity",
            Activation::Relu => "ReLU",
            Activation::Tanh => "Tanh",
        }
    }

    /// `y = f(z + bias)` in place over a row-major `[batch, bias.len()]` block.
    ///
    /// Fusing the bias into the activation pass saves one sweep over the output, and lets
    /// the GEMM before it write `z` without reading the destination (no zero-fill needed).
    pub(crate) fn apply_with_bias(self, y: &mut [f32], bias: &[f32]) {
        let width = bias.len();
        super::simd::vectorized(
            #[inline(always)]
            || match self {
                Activation::Identity => {
                    for row in y.chunks_exact_mut(width) {
                        for (v, b) in row.iter_mut().zip(bias) {
                            *v += b;
                        }
                    }
                }
                Activation::Relu => {
                    for row in y.chunks_exact_mut(width) {
                        for (v, b) in row.iter_mut().zip(bias) {
                            *v = (*v + b).max(0.0);
                        }
                    }
                }
                Activation::Tanh => {
                    for row in y.chunks_exact_mut(width) {
                        for (v, b) in row.iter_mut().zip(bias) {
                            *v = tanh(*v + b);
                        }
                    }
                }
            },
        )
    }

    /// `y = tanh(y)` in place when this is `Tanh` (the kernels fuse only bias and ReLU into
    /// their store, so tanh layers take this one extra pass); other activations do nothing.
    pub(crate) fn apply_tanh_in_place(self, y: &mut [f32]) {
        if self == Activation::Tanh {
            super::simd::vectorized(
                #[inline(always)]
                || {
                    for v in y.iter_mut() {
                        *v = tanh(*v);
                    }
                },
            )
        }
    }

    /// `d = d * f'(z)` in place, from the output `y = f(z)`: [`Activation::backward`] for a
    /// gradient that is already where it has to go.
    pub(crate) fn backward_in_place(self, y: &[f32], d: &mut [f32]) {
        debug_assert!(y.len() == d.len());
        super::simd::vectorized(
            #[inline(always)]
            || match self {
                Activation::Identity => {}
                Activation::Relu => {
                    for (d, &y) in d.iter_mut().zip(y) {
                        *d = if y > 0.0 { *d } else { 0.0 };
                    }
                }
                Activation::Tanh => {
                    for (d, &y) in d.iter_mut().zip(y) {
                        *d *= 1.0 - y * y;
                    }
                }
            },
        )
    }

    /// `dL/dz = dL/dy * f'(z)`, with `f'` written in terms of the output `y = f(z)`, so the
    /// cache only has to keep outputs: ReLU' = [y > 0], tanh' = 1 - y^2.
    pub(crate) fn backward(self, y: &[f32], d_y: &[f32], d_z: &mut [f32]) {
        debug_assert!(y.len() == d_y.len() && d_y.len() == d_z.len());
        super::simd::vectorized(
            #[inline(always)]
            || match self {
                Activation::Identity => d_z.copy_from_slice(d_y),
                Activation::Relu => {
                    for ((dz, &dy), &y) in d_z.iter_mut().zip(d_y).zip(y) {
                        *dz = if y > 0.0 { dy } else { 0.0 };
                    }
                }
                Activation::Tanh => {
                    for ((dz, &dy), &y) in d_z.iter_mut().zip(d_y).zip(y) {
                        *dz = dy * (1.0 - y * y);
                    }
                }
            },
        )
    }
}

/// tanh by a rational approximation that vectorises (libm's `tanhf` is a scalar call, and
/// made a 64x64 tanh network 11x slower than the same network with ReLU).
///
/// The odd degree-13 / even degree-6 rational function and the clamp at +-7.9053 are those
/// of Eigen's `generic_fast_tanh_float` (also what XLA uses on CPU). Measured against f64
/// tanh: absolute error <= 3.4e-7 everywhere (tested below), exact 0 at 0, saturates to +-1.
/// The backward pass uses 1 - y^2 of this y, which the gradient checks confirm is accurate.
// The coefficients are kept as published (in f64 digits); the compiler rounds them.
#[allow(clippy::excessive_precision)]
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_558_917_86e-3;
    const A3: f32 = 6.372_619_288_754_36e-4;
    const A5: f32 = 1.485_722_357_179_79e-5;
    const A7: f32 = 5.122_297_090_371_14e-8;
    const A9: f32 = -8.604_671_522_137_35e-11;
    const A11: f32 = 2.000_187_904_824_77e-13;
    const A13: f32 = -2.760_768_477_423_55e-16;
    const B0: f32 = 4.893_525_185_543_85e-3;
    const B2: f32 = 2.268_434_632_439_00e-3;
    const B4: f32 = 1.185_347_056_866_54e-4;
    const B6: f32 = 1.198_258_394_667_02e-6;
    // Below this, tanh(x) rounds to x in f32, and the ratio would lose relative accuracy.
    const TINY: f32 = 4e-4;
    let xc = x.clamp(-CLAMP, CLAMP);
    let x2 = xc * xc;
    let p = xc * (A1 + x2 * (A3 + x2 * (A5 + x2 * (A7 + x2 * (A9 + x2 * (A11 + x2 * A13))))));
    let q = B0 + x2 * (B2 + x2 * (B4 + x2 * B6));
    if x.abs() < TINY { x } else { p / q }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_is_accurate() {
        let mut worst = 0.0f64;
        let mut x = -12.0f32;
        while x < 12.0 {
            let err = (f64::from(tanh(x)) - f64::from(x).tanh()).abs();
            worst = worst.max(err);
            x += 1.37e-4;
        }
        assert!(worst <= 3.4e-7, "max abs error {worst}");
        for x in [1e-7f32, 1e-5, 3.9e-4, 4.1e-4, 1e-3, 0.1] {
            let rel = (f64::from(tanh(x)) / f64::from(x).tanh() - 1.0).abs();
            assert!(rel < 1e-6, "relative error at {x}: {rel}");
            assert_eq!(tanh(-x), -tanh(x));
        }
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(20.0), 1.0);
        assert_eq!(tanh(-1e30), -1.0);
    }
}

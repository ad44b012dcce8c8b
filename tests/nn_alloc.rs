//! Forward, backward and the optimiser do not allocate once their buffers exist.
//!
//! A counting global allocator records allocations made by the current thread (so tests
//! running in parallel do not disturb each other).
//!
//! With AVX-512, `nn` runs its own kernels and a batched pass allocates nothing at all. Without
//! it, products go through gemm 0.19, whose general kernel allocates one or two small scratch
//! buffers per call (packing space and a flag vector, in gemm-common's `gemm.rs`), freed
//! before it returns; its crate offers no way to pass them in. There the test asserts that
//! `nn` allocates exactly what the same gemm calls allocate when made directly, i.e. nothing
//! of its own. Batch-1 inference, Adam (with the repacking after it), zero_grad, Polyak and
//! clipping allocate nothing on either path.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use dojo::nn::{self, Activation, Adam, AdamConfig, Init, Mlp, MlpCache};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: defers to the system allocator; only adds a thread-local counter, which needs
// no allocation itself (const-initialised Cell).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_in(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(Cell::get);
    f();
    ALLOCATIONS.with(Cell::get) - before
}

fn critic(hidden: usize) -> Mlp {
    let mut rng = Pcg64Mcg::seed_from_u64(0);
    Mlp::new(
        &[4, hidden, hidden, 1],
        Activation::Relu,
        Activation::Identity,
        Init::TorchDefault,
        &mut rng,
    )
    .unwrap()
}

/// Row-major strides (row, column) of an operand as `nn`'s gemm front end passes them.
#[derive(Clone, Copy)]
struct Strides(usize, usize);

/// Allocations of one direct `gemm::gemm` call of this shape (data values do not matter).
fn raw_gemm_allocations(
    m: usize,
    n: usize,
    k: usize,
    lhs: Strides,
    rhs: Strides,
    accumulate: bool,
) -> usize {
    let a = vec![0.5f32; m * k];
    let b = vec![0.5f32; k * n];
    let mut c = vec![0.0f32; m * n];
    allocations_in(|| {
        // SAFETY: strides describe the m x k and k x n matrices inside `a` and `b` (as the
        // callers below construct them) and `c` is m x n row-major.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                accumulate,
                a.as_ptr(),
                lhs.1 as isize,
                lhs.0 as isize,
                b.as_ptr(),
                rhs.1 as isize,
                rhs.0 as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    })
}

/// What the products of one forward + backward (with input gradient) of `mlp` allocate
/// inside gemm when called directly, with the shapes and strides `Dense` uses.
fn gemm_allocations_of_pass(mlp: &Mlp, batch: usize) -> usize {
    let mut total = 0;
    for layer in mlp.layers() {
        let (i, o) = (layer.in_features, layer.out_features);
        // y = x W: x [batch, in], W [in, out].
        total += raw_gemm_allocations(batch, o, i, Strides(i, 1), Strides(o, 1), false);
        // dW += x^T dz: x^T is a transposed view of x, dz [batch, out].
        total += raw_gemm_allocations(i, o, batch, Strides(1, i), Strides(o, 1), true);
        // dx = dz W^T: W^T is a transposed view of W.
        total += raw_gemm_allocations(batch, i, o, Strides(o, 1), Strides(1, o), false);
    }
    total
}

/// What one forward + backward pass may allocate: nothing with the AVX-512 kernels, else
/// gemm's own scratch.
fn allowed_allocations(mlp: &Mlp, batch: usize) -> usize {
    if std::arch::is_x86_feature_detected!("avx512f") {
        0
    } else {
        gemm_allocations_of_pass(mlp, batch)
    }
}

#[test]
fn batched_passes_allocate_nothing_of_their_own() {
    for (hidden, batch) in [(256, 256), (64, 64), (16, 8)] {
        let mut q = critic(hidden);
        let mut cache = MlpCache::new(&q, batch);
        let x = vec![0.1f32; batch * 4];
        let d = vec![0.1f32; batch];
        // The first call sets up gemm's thread-local cache; measure from the second.
        q.forward(&mut cache, &x, batch);
        q.backward_with_input_grad(&mut cache, &d);
        let expected = allowed_allocations(&q, batch);
        for _ in 0..3 {
            let ours = allocations_in(|| {
                q.forward(&mut cache, &x, batch);
                q.backward_with_input_grad(&mut cache, &d);
            });
            assert_eq!(ours, expected, "hidden {hidden} batch {batch}");
            let fresh = allocations_in(|| {
                q.forward(&mut cache, &x, batch);
                q.backward_fresh(&mut cache, &d);
            });
            assert!(fresh <= expected, "hidden {hidden} batch {batch}");
        }
        let mut cache2 = MlpCache::new(&q, batch);
        q.forward(&mut cache2, &x, batch);
        let critic_only = allocations_in(|| {
            q.input_grad(&mut cache2, &d);
        });
        assert!(critic_only <= expected);
    }
}

#[test]
fn single_observation_inference_allocates_nothing() {
    for hidden in [16, 64, 256] {
        let q = critic(hidden);
        let mut cache = MlpCache::new(&q, 1);
        let mut out = [0.0f32];
        q.forward_one(&mut cache, &[0.1, 0.2, 0.3, 0.4], &mut out);
        let n = allocations_in(|| q.forward_one(&mut cache, &[0.1, 0.2, 0.3, 0.4], &mut out));
        assert_eq!(n, 0, "hidden {hidden}");
    }
}

#[test]
fn optimiser_and_flat_updates_allocate_nothing() {
    let mut q = critic(256);
    let target_src = critic(256);
    let mut adam = Adam::new(q.num_params(), AdamConfig::default());
    q.grads_mut().fill(0.5);
    let n = allocations_in(|| {
        for _ in 0..3 {
            adam.step_mlp(&mut q);
            adam.set_learning_rate(1e-4);
            nn::clip_grad_norm(q.grads_mut(), 0.5);
            let _ = nn::grad_norm(&[q.grads()]);
            q.zero_grad();
        }
        q.soft_update_from(&target_src, 0.005).unwrap();
        q.copy_params_from(&target_src).unwrap();
    });
    assert_eq!(n, 0);
}

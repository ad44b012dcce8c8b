//! Forward, backward and the optimiser do not allocate once their buffers exist.
//!
//! A counting global allocator records allocations made by the current thread (so tests
//! running in parallel do not disturb each other).
//!
//! A batched pass allocates nothing on any CPU: `nn` runs its own kernels (AVX-512, or their
//! portable form elsewhere), with every buffer in the network's cache. Batch-1 inference, Adam
//! (with the repacking after it), zero_grad, Polyak and clipping allocate nothing either.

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

#[test]
fn batched_passes_allocate_nothing_of_their_own() {
    for (hidden, batch) in [(256, 256), (64, 64), (16, 8)] {
        let mut q = critic(hidden);
        let mut cache = MlpCache::new(&q, batch);
        let x = vec![0.1f32; batch * 4];
        let d = vec![0.1f32; batch];
        for _ in 0..3 {
            let ours = allocations_in(|| {
                q.forward(&mut cache, &x, batch);
                q.backward_with_input_grad(&mut cache, &d);
            });
            assert_eq!(ours, 0, "hidden {hidden} batch {batch}");
            let fresh = allocations_in(|| {
                q.forward(&mut cache, &x, batch);
                q.backward_fresh(&mut cache, &d);
            });
            assert_eq!(fresh, 0, "hidden {hidden} batch {batch}");
        }
        let mut cache2 = MlpCache::new(&q, batch);
        q.forward(&mut cache2, &x, batch);
        let critic_only = allocations_in(|| {
            q.input_grad(&mut cache2, &d);
        });
        assert_eq!(critic_only, 0, "hidden {hidden} batch {batch}");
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

//! Learner micro-benchmarks, reported by `dojo bench learn --json`.
//!
//! Two figures: the raw single-core GEMM rate (the ceiling), and the time of one critic
//! update (forward, MSE backward with weight gradients, Adam step) as an off-policy learner
//! does it, with the GFLOP/s it achieves counting 2*m*n*k per matrix product.

use std::hint::black_box;
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use super::gemm::{Mat, matmul, parallelism};
use super::{Activation, Adam, AdamConfig, Init, Mlp, MlpCache, NnError};

/// Wall time spent measuring each figure (after warm-up).
pub const DEFAULT_MEASURE_TIME: Duration = Duration::from_millis(500);

/// The raw matrix-product rate.
#[derive(Clone, Debug, Serialize)]
pub struct GemmBench {
    /// Size of the square product (m = n = k).
    pub size: usize,
    /// Threads used.
    pub threads: usize,
    /// Median time of one product, microseconds.
    pub us: f64,
    /// Achieved rate, 2 * size^3 / median time.
    pub gflops: f64,
    /// Rate of the fastest block of products.
    pub gflops_best: f64,
}

/// One critic update timed: `[obs_dim + act_dim, hidden, hidden, 1]`, ReLU, batch `batch`.
#[derive(Clone, Debug, Serialize)]
pub struct CriticUpdateBench {
    /// Observation width (3 for Pendulum).
    pub obs_dim: usize,
    /// Action width (1 for Pendulum).
    pub act_dim: usize,
    /// Width of both hidden layers.
    pub hidden: usize,
    /// Rows per update.
    pub batch: usize,
    /// Threads per matrix product.
    pub threads: usize,
    /// Median time of one update, milliseconds.
    pub ms: f64,
    /// Time of one update in the fastest block, milliseconds.
    pub ms_best: f64,
    /// Multiply-add FLOPs of the update's products (2*m*n*k each).
    pub flops: f64,
    /// `flops / median time`.
    pub gflops: f64,
    /// `flops / best time`.
    pub gflops_best: f64,
}

/// One single-observation forward pass timed (acting in the environment).
#[derive(Clone, Debug, Serialize)]
pub struct InferenceBench {
    /// Layer sizes, input first.
    pub sizes: Vec<usize>,
    /// Median time of one forward pass, microseconds.
    pub us: f64,
}

/// Everything `dojo bench learn` reports.
#[derive(Clone, Debug, Serialize)]
pub struct LearnBench {
    /// 256 x 256 x 256 product on one core.
    pub gemm: GemmBench,
    /// Critic updates at 256x256 / batch 256 and 64x64 / batch 64.
    pub critic_updates: Vec<CriticUpdateBench>,
    /// Actor forward passes on one observation, 256x256 and 64x64 (Pendulum sizes).
    pub inference: Vec<InferenceBench>,
}

/// Seconds per call: the median over blocks of calls, and the fastest block.
#[derive(Clone, Copy, Debug)]
struct Timing {
    median: f64,
    min: f64,
}

/// Runs `f` repeatedly: warm-up, then blocks of iterations for about `measure`. The median
/// is robust to a stray interrupt; the minimum shows what an unshared core does (other
/// processes on a 2-core machine move the median by tens of percent).
fn time_per_call(measure: Duration, mut f: impl FnMut()) -> Timing {
    let warm = Instant::now();
    let mut calls = 0u64;
    while warm.elapsed() < measure / 5 || calls < 3 {
        f();
        calls += 1;
    }
    // Blocks of roughly measure/20 each.
    let per_call = warm.elapsed().as_secs_f64() / calls as f64;
    let block = ((measure.as_secs_f64() / 20.0 / per_call).ceil() as u64).max(1);
    let mut samples = Vec::new();
    let start = Instant::now();
    while start.elapsed() < measure || samples.len() < 5 {
        let t = Instant::now();
        for _ in 0..block {
            f();
        }
        samples.push(t.elapsed().as_secs_f64() / block as f64);
    }
    samples.sort_by(f64::total_cmp);
    Timing {
        median: samples[samples.len() / 2],
        min: samples[0],
    }
}

/// The rate of `size^3` f32 products through dojo's kernel as the layers use it (the right
/// operand packed once, outside the timing): its AVX-512 form, or its portable form on CPUs
/// without AVX-512. `Option` because reports of older dojos have none.
pub fn kernel_rate(size: usize, measure: Duration) -> Option<GemmBench> {
    let (a, b, mut c) = square_operands(size);
    let mut packed = super::kernel::Aligned::zeros(super::kernel::packed_len(size, size));
    super::kernel::pack_rows(&mut packed, &b, size, size, size, None);
    let timing = time_per_call(measure, || {
        let a = super::kernel::Strided {
            data: black_box(&a),
            rs: size,
            cs: 1,
        };
        let epilogue = super::kernel::Epilogue::Store;
        super::kernel::gemm_packed(
            &mut c,
            super::kernel::Layout::Rows { ld: size },
            a,
            &packed,
            size,
            size,
            size,
            epilogue,
        );
        black_box(&mut c);
    });
    Some(square_product_bench(size, 1, timing))
}

/// bf16 product rates on the AMX tiles (f32 accumulation), next to the f32 kernel's.
#[derive(Clone, Debug, Serialize)]
pub struct AmxBench {
    /// From operands already in bf16 (`A` converted and `B` packed outside the timing).
    pub packed: GemmBench,
    /// Converting `A` from f32 on every call, `B` packed once: how a forward pass would run.
    pub converting: GemmBench,
}

/// The rates of `size^3` bf16 products on the AMX tiles, or why this machine has none.
///
/// # Errors
///
/// [`AmxUnavailable`](super::AmxUnavailable) from detection.
pub fn amx_rates(size: usize, measure: Duration) -> Result<AmxBench, super::AmxUnavailable> {
    use super::amx::{PackedA, PackedB, Source, gemm_bf16};
    let token = super::amx::detect()?;
    let (a, b, mut c) = square_operands(size);
    let rows = Source::Rows { ld: size };
    let (mut pa, mut pb) = (PackedA::new(size, size), PackedB::new(size, size));
    pa.fill(Some(token), &a, rows, size, size);
    pb.fill(Some(token), &b, rows, size, size);
    let store = super::kernel::Epilogue::Store;
    let layout = super::kernel::Layout::Rows { ld: size };
    let packed = time_per_call(measure, || {
        gemm_bf16(token, &mut c, layout, black_box(&pa), black_box(&pb), store);
        black_box(&mut c);
    });
    let converting = time_per_call(measure, || {
        pa.fill(Some(token), black_box(&a), rows, size, size);
        gemm_bf16(token, &mut c, layout, &pa, black_box(&pb), store);
        black_box(&mut c);
    });
    Ok(AmxBench {
        packed: square_product_bench(size, 1, packed),
        converting: square_product_bench(size, 1, converting),
    })
}

/// The rate of `size^3` f32 products through the `gemm` crate (the layers' path without
/// AVX-512).
pub fn gemm_rate(size: usize, threads: usize, measure: Duration) -> GemmBench {
    let (a, b, mut c) = square_operands(size);
    let timing = time_per_call(measure, || {
        matmul(
            &mut c,
            size,
            Mat::row_major(black_box(&a), size, size),
            Mat::row_major(black_box(&b), size, size),
            false,
            parallelism(threads),
        );
        black_box(&mut c);
    });
    square_product_bench(size, threads, timing)
}

/// Two `size x size` operands and a result buffer for the GEMM rates.
fn square_operands(size: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let a = (0..size * size).map(|i| (i % 7) as f32 * 0.1).collect();
    let b = (0..size * size).map(|i| (i % 5) as f32 * 0.1).collect();
    (a, b, vec![0.0; size * size])
}

/// The figures of a timed `size^3` product (`2 size^3` FLOPs).
fn square_product_bench(size: usize, threads: usize, timing: Timing) -> GemmBench {
    let flops = 2.0 * (size as f64).powi(3);
    GemmBench {
        size,
        threads,
        us: timing.median * 1e6,
        gflops: flops / timing.median / 1e9,
        gflops_best: flops / timing.min / 1e9,
    }
}

/// Multiply-add FLOPs of one update of `mlp` at `batch`: forward and weight gradient for
/// every layer, input gradient for every layer but the first (not needed for a critic).
pub fn update_flops(mlp: &Mlp, batch: usize) -> f64 {
    let per_layer = |l: &super::Dense| 2.0 * (batch * l.in_features * l.out_features) as f64;
    let all: f64 = mlp.layers().iter().map(per_layer).sum();
    let first = per_layer(&mlp.layers()[0]);
    3.0 * all - first
}

/// Times one critic update: forward on a batch of (s, a), MSE loss against fixed targets,
/// backward with weight gradients, Adam step.
pub fn critic_update(
    obs_dim: usize,
    act_dim: usize,
    hidden: usize,
    batch: usize,
    threads: usize,
    measure: Duration,
) -> Result<CriticUpdateBench, NnError> {
    let mut rng = Pcg64Mcg::seed_from_u64(0);
    let sizes = [obs_dim + act_dim, hidden, hidden, 1];
    let mut critic = Mlp::new(
        &sizes,
        Activation::Relu,
        Activation::Identity,
        Init::TorchDefault,
        &mut rng,
    )?;
    critic.set_threads(threads);
    let mut cache = MlpCache::new(&critic, batch);
    let mut adam = Adam::new(critic.num_params(), AdamConfig::default());
    // Distinct minibatches with random targets, cycled, as a replay buffer would supply:
    // on one fixed batch the critic would fit it, the residuals would shrink into f32
    // subnormals, and the timing would measure the CPU's slow subnormal path instead.
    const BATCHES: usize = 16;
    let inputs: Vec<Vec<f32>> = (0..BATCHES)
        .map(|_| {
            (0..batch * sizes[0])
                .map(|_| rng.random_range(-1.0..1.0))
                .collect()
        })
        .collect();
    let targets: Vec<Vec<f32>> = (0..BATCHES)
        .map(|_| (0..batch).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    let mut d_q = vec![0.0f32; batch];
    let mut next = 0;

    let timing = time_per_call(measure, || {
        let (x, y) = (&inputs[next], &targets[next]);
        next = (next + 1) % BATCHES;
        critic.zero_grad();
        let q = critic.forward(&mut cache, x, batch);
        // L = mean((q - y)^2)  =>  dL/dq = 2 (q - y) / batch.
        for ((d, &q), &y) in d_q.iter_mut().zip(q).zip(y) {
            *d = 2.0 * (q - y) / batch as f32;
        }
        critic.backward(&mut cache, &d_q);
        adam.step_mlp(&mut critic);
    });
    let flops = update_flops(&critic, batch);
    Ok(CriticUpdateBench {
        obs_dim,
        act_dim,
        hidden,
        batch,
        threads,
        ms: timing.median * 1e3,
        ms_best: timing.min * 1e3,
        flops,
        gflops: flops / timing.median / 1e9,
        gflops_best: flops / timing.min / 1e9,
    })
}

/// Times [`Mlp::forward_one`] for a tanh-output actor of layer sizes `sizes`.
pub fn inference(sizes: &[usize], measure: Duration) -> Result<InferenceBench, NnError> {
    let mut rng = Pcg64Mcg::seed_from_u64(0);
    let actor = Mlp::new(
        sizes,
        Activation::Relu,
        Activation::Tanh,
        Init::TorchDefault,
        &mut rng,
    )?;
    let mut cache = MlpCache::new(&actor, 1);
    let obs: Vec<f32> = (0..actor.in_features())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut action = vec![0.0f32; actor.out_features()];
    let timing = time_per_call(measure, || {
        actor.forward_one(&mut cache, black_box(&obs), &mut action);
        black_box(&mut action);
    });
    Ok(InferenceBench {
        sizes: sizes.to_vec(),
        us: timing.median * 1e6,
    })
}

/// The standard set, all on one thread: 256^3 GEMM, Pendulum-sized critic updates
/// (obs 3 + act 1) at 256x256 / batch 256 and 64x64 / batch 64, and actor inference.
pub fn learn_bench(measure: Duration) -> Result<LearnBench, NnError> {
    Ok(LearnBench {
        gemm: gemm_rate(256, 1, measure),
        critic_updates: vec![
            critic_update(3, 1, 256, 256, 1, measure)?,
            critic_update(3, 1, 64, 64, 1, measure)?,
        ],
        inference: vec![
            inference(&[3, 256, 256, 1], measure)?,
            inference(&[3, 64, 64, 1], measure)?,
        ],
    })
}

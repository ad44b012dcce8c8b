//! Learner speed: one SAC update at two sizes, and at 256x256 in each precision, against the
//! product rates measured in the same run.

use std::time::{Duration, Instant};

use dojo_envs::Params;
use serde::Serialize;
use serde_json::json;

use crate::algo::sac::Sac;
use crate::algo::{Algo, LearnerSpec, VecSink};
use crate::nn::Precision;
use crate::nn::bench::{AmxBench, GemmBench, amx_rates, gemm_rate, kernel_rate};

/// Timing of one SAC update configuration.
#[derive(Debug, Clone, Serialize)]
pub struct SacUpdateBench {
    /// Hidden widths of actor and critics.
    pub net_arch: Vec<usize>,
    /// Minibatch size.
    pub batch_size: usize,
    /// Threads per matrix product.
    pub threads: usize,
    /// Arithmetic of the products ("f32" or "bf16").
    pub precision: Precision,
    /// Median milliseconds per update (forward, backward and Adam of actor, twin critics and
    /// temperature, and the target update).
    pub ms: f64,
    /// Fastest block's milliseconds per update.
    pub ms_best: f64,
    /// Floating-point operations of the matrix products of one update (2 m n k each).
    pub flops: f64,
    /// GFLOP/s implied by the median time.
    pub gflops: f64,
    /// That rate as a fraction of the best single-core product rate of its precision measured
    /// in this run: for f32 the `gemm` crate's or dojo's kernel's, whichever is higher; for
    /// bf16 the AMX rate from packed operands.
    pub fraction_of_gemm: f64,
}

/// A whole PPO run with the zoo settings for Pendulum-v1 (4 envs, n_steps 1024, 10 epochs).
#[derive(Debug, Clone, Serialize)]
pub struct PpoRunBench {
    /// Environment steps taken (whole rollouts, so slightly over the budget).
    pub steps: u64,
    /// Wall-clock seconds, rollouts and updates together.
    pub wall_s: f64,
    /// `steps / wall_s`.
    pub steps_per_sec: f64,
}

/// `dojo bench learn`: the GEMM rate, SAC update timings and PPO throughput.
#[derive(Debug, Clone, Serialize)]
pub struct LearnBench {
    /// Single-core f32 GEMM rate on 256x256x256 products through the `gemm` crate.
    pub gemm: GemmBench,
    /// The same through dojo's kernel (AVX-512, or its portable form) with the right operand
    /// packed, as the layers
    /// run it (absent without AVX-512).
    pub kernel: Option<GemmBench>,
    /// The same product in bf16 on the AMX tiles, f32 accumulation (what `precision = "bf16"`
    /// runs); absent where AMX-BF16 is unavailable, with the reason below.
    pub amx: Option<AmxBench>,
    /// Why `amx` is absent.
    pub amx_unavailable: Option<String>,
    /// SAC updates at 256x256 / batch 256 and 64x64 / batch 64 in f32 (and with threads where
    /// asked), and at 256x256 / batch 256 in bf16 where AMX-BF16 is available.
    pub sac_updates: Vec<SacUpdateBench>,
    /// PPO on Pendulum-v1 with the zoo settings, 100k steps.
    pub ppo_pendulum: PpoRunBench,
}

/// Times PPO's zoo configuration on Pendulum-v1 over 100k steps.
pub fn ppo_pendulum() -> anyhow::Result<PpoRunBench> {
    let spec = LearnerSpec {
        algo: Algo::Ppo,
        env_id: "Pendulum-v1".to_owned(),
        env_params: Params::new(),
        hyperparams: Default::default(),
        seed: 0,
        total_steps: 100_000,
    };
    let mut learner = crate::algo::build(spec)?;
    let mut sink = VecSink::default();
    let start = Instant::now();
    while learner.total_steps() < 100_000 {
        learner.step(&mut sink)?;
    }
    let wall_s = start.elapsed().as_secs_f64();
    let steps = learner.total_steps();
    Ok(PpoRunBench {
        steps,
        wall_s,
        steps_per_sec: steps as f64 / wall_s,
    })
}

fn sac_update(
    net_arch: &[usize],
    batch_size: usize,
    threads: usize,
    precision: Precision,
    measure: Duration,
    gemm_gflops: f64,
) -> anyhow::Result<SacUpdateBench> {
    let hyperparams = [
        ("net_arch", json!(net_arch)),
        ("batch_size", json!(batch_size)),
        ("learning_starts", json!(batch_size)),
        ("buffer_size", json!(10_000)),
        ("threads", json!(threads)),
        ("precision", json!(precision)),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    let spec = LearnerSpec {
        algo: Algo::Sac,
        env_id: "Pendulum-v1".to_owned(),
        env_params: Params::new(),
        hyperparams,
        seed: 0,
        total_steps: 1_000_000,
    };
    let mut sac = Sac::new(spec)?;
    let mut sink = VecSink::default();
    for _ in 0..2 * batch_size {
        crate::algo::Learner::step(&mut sac, &mut sink)?;
    }
    // Blocks of updates, long enough to time, until the budget is spent; the median block wins.
    let block = if batch_size >= 256 { 20 } else { 200 };
    sac.train_steps(block)?;
    let mut times = Vec::new();
    let start = Instant::now();
    while start.elapsed() < measure || times.len() < 5 {
        let t = Instant::now();
        sac.train_steps(block)?;
        times.push(t.elapsed().as_secs_f64() * 1e3 / f64::from(block));
    }
    times.sort_by(f64::total_cmp);
    let ms = times[times.len() / 2];
    let flops = Sac::update_flops(sac.config(), 3, 1);
    let gflops = flops / (ms * 1e-3) / 1e9;
    Ok(SacUpdateBench {
        net_arch: net_arch.to_vec(),
        batch_size,
        threads,
        precision,
        ms,
        ms_best: times[0],
        flops,
        gflops,
        fraction_of_gemm: gflops / gemm_gflops,
    })
}

/// Runs the learner benchmark, spending about `measure` per figure.
pub fn run(measure: Duration, threads: &[usize]) -> anyhow::Result<LearnBench> {
    let gemm = gemm_rate(256, 1, measure);
    let kernel = kernel_rate(256, measure);
    let (amx, amx_unavailable) = match amx_rates(256, measure) {
        Ok(rates) => (Some(rates), None),
        Err(reason) => (None, Some(reason.to_string())),
    };
    let best = kernel
        .as_ref()
        .map_or(gemm.gflops, |k| k.gflops.max(gemm.gflops));
    let mut sac_updates = Vec::new();
    let f32 = Precision::F32;
    for &t in threads {
        sac_updates.push(sac_update(&[256, 256], 256, t, f32, measure, best)?);
    }
    if let Some(amx) = &amx {
        let bf16 = Precision::Bf16;
        let rate = amx.packed.gflops;
        sac_updates.push(sac_update(&[256, 256], 256, 1, bf16, measure, rate)?);
    }
    sac_updates.push(sac_update(&[64, 64], 64, 1, f32, measure, best)?);
    Ok(LearnBench {
        gemm,
        kernel,
        amx,
        amx_unavailable,
        sac_updates,
        ppo_pendulum: ppo_pendulum()?,
    })
}

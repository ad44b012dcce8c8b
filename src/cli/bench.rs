//! `dojo bench`: the speed figures that are part of the product, as tables or JSON.

use std::time::Duration;

use clap::Subcommand;

/// What to measure.
#[derive(Subcommand)]
pub enum Bench {
    /// Environment steps per second on one core, single and vectorised.
    Envs {
        /// Print the figures as one JSON object.
        #[arg(long)]
        json: bool,
        /// Copies in the vectorised form.
        #[arg(long, default_value_t = 64)]
        vec_n: usize,
        /// Seconds of timing per measurement.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
    },
    /// SAC update time at 256x256 / batch 256 and 64x64 / batch 64 against the GEMM rate, and
    /// PPO's throughput on Pendulum-v1 with the zoo settings.
    Learn {
        /// Print the figures as one JSON object.
        #[arg(long)]
        json: bool,
        /// Seconds of timing per figure.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Time the 256x256 update with this many threads per product (repeatable).
        #[arg(long = "threads", default_values_t = [1])]
        threads: Vec<usize>,
    },
}

fn duration(seconds: f64) -> anyhow::Result<Duration> {
    anyhow::ensure!(
        seconds > 0.0 && seconds.is_finite(),
        "--seconds must be positive"
    );
    Ok(Duration::from_secs_f64(seconds))
}

/// Runs `dojo bench ...`.
pub fn run(what: Bench) -> anyhow::Result<()> {
    match what {
        Bench::Envs {
            json,
            vec_n,
            seconds,
        } => {
            anyhow::ensure!(vec_n >= 1, "--vec-n must be at least 1");
            let figures = dojo::bench::envs::measure_all(vec_n, duration(seconds)?)?;
            if json {
                println!("{}", serde_json::to_string(&figures)?);
                return Ok(());
            }
            println!(
                "{:<28} {:>14} {:>14} {:>6}",
                "env", "single/s", "vec/s", "vec_n"
            );
            for (id, f) in &figures {
                println!(
                    "{id:<28} {:>14.0} {:>14.0} {:>6}",
                    f.single_steps_per_sec, f.vec_steps_per_sec, f.vec_n
                );
            }
        }
        Bench::Learn {
            json,
            seconds,
            threads,
        } => {
            anyhow::ensure!(
                threads.iter().all(|t| (1..=64).contains(t)),
                "--threads must be in [1, 64]"
            );
            let figures = dojo::bench::learn::run(duration(seconds)?, &threads)?;
            if json {
                println!("{}", serde_json::to_string(&figures)?);
                return Ok(());
            }
            println!(
                "GEMM 256^3, one core, gemm crate: {:.1} GFLOP/s",
                figures.gemm.gflops
            );
            if let Some(kernel) = &figures.kernel {
                println!(
                    "GEMM 256^3, one core, dojo kernel (packed weights): {:.1} GFLOP/s",
                    kernel.gflops
                );
            }
            for u in &figures.sac_updates {
                println!(
                    "SAC update {:?} batch {} threads {}: {:.3} ms, {:.1} GFLOP/s ({:.0}% of the best GEMM)",
                    u.net_arch,
                    u.batch_size,
                    u.threads,
                    u.ms,
                    u.gflops,
                    100.0 * u.fraction_of_gemm
                );
            }
            let ppo = &figures.ppo_pendulum;
            println!(
                "PPO Pendulum-v1 zoo settings: {} steps in {:.2} s, {:.0} steps/s",
                ppo.steps, ppo.wall_s, ppo.steps_per_sec
            );
        }
    }
    Ok(())
}

//! `dojo bench`: the speed figures that are part of the product, as tables or JSON, and the
//! learning results against rl-baselines3-zoo (`dojo bench zoo`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Subcommand;
use dojo::algo::Algo;
use dojo::bench::zoo::{self, ZooOptions};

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
    /// rl-baselines3-zoo's results table: each environment x algorithm at the zoo's budget
    /// with dojo's zoo preset, over seeds, locally or as jobs on servers; writes a markdown
    /// table, the curves as CSV and an SVG plot.
    Zoo(ZooArgs),
}

/// Arguments of `dojo bench zoo`.
#[derive(clap::Args)]
pub struct ZooArgs {
    /// Only these environments (comma-separated; default: every cell's).
    #[arg(long, value_delimiter = ',')]
    envs: Option<Vec<String>>,
    /// Only these algorithms (comma-separated: ddpg, td3, sac, ppo; default: all).
    #[arg(long, value_delimiter = ',')]
    algos: Option<Vec<String>>,
    /// Seeds of each cell (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    seeds: Vec<u64>,
    /// Submit the runs as jobs to this `dojo serve` (repeatable, round-robin); without it
    /// the runs train in this process.
    #[arg(long = "address", value_name = "URL")]
    addresses: Vec<String>,
    /// Runs at a time (per server with --address; default: the cores available here).
    #[arg(long)]
    jobs: Option<usize>,
    /// Tiny budgets (2,000 off-policy steps, one PPO rollout) with the same output, to check
    /// the benchmark runs.
    #[arg(long)]
    quick: bool,
    /// The markdown table.
    #[arg(long, default_value = "docs/benchmark.md")]
    out: PathBuf,
    /// Directory of curves.csv, curves.svg and runs.csv.
    #[arg(long, default_value = "docs/benchmark/")]
    data: PathBuf,
}

/// The command line as typed, for the table's header (arguments with spaces quoted).
fn command_line() -> String {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .map(|a| {
            if a.contains(char::is_whitespace) {
                format!("{a:?}")
            } else {
                a
            }
        })
        .collect();
    format!("dojo {}", args.join(" "))
}

fn zoo(args: ZooArgs) -> anyhow::Result<()> {
    let algos = args
        .algos
        .map(|names| {
            names
                .iter()
                .map(|n| n.parse::<Algo>())
                .collect::<Result<Vec<_>, _>>()
        })
        .transpose()
        .context("--algos")?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let options = ZooOptions {
        envs: args.envs,
        algos,
        seeds: args.seeds,
        addresses: args.addresses,
        jobs,
        quick: args.quick,
        out: args.out,
        data: args.data,
        command: command_line(),
    };
    let outcome = zoo::run(&options, &mut std::io::stdout(), &mut std::io::stderr())?;
    for path in &outcome.written {
        eprintln!("wrote {}", path.display());
    }
    anyhow::ensure!(
        outcome.failed == 0,
        "{} of {} runs failed (listed in {})",
        outcome.failed,
        outcome.runs,
        options.out.display()
    );
    Ok(())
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
            match (&figures.amx, &figures.amx_unavailable) {
                (Some(amx), _) => println!(
                    "GEMM 256^3, one core, bf16 on AMX: {:.1} GFLOP/s packed, {:.1} converting A",
                    amx.packed.gflops, amx.converting.gflops
                ),
                (None, Some(reason)) => println!("no bf16 products: {reason}"),
                (None, None) => {}
            }
            for u in &figures.sac_updates {
                println!(
                    "SAC update {:?} batch {} threads {} {}: {:.3} ms, {:.1} GFLOP/s ({:.0}% of the best product rate)",
                    u.net_arch,
                    u.batch_size,
                    u.threads,
                    u.precision,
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
        Bench::Zoo(args) => zoo(args)?,
    }
    Ok(())
}

//! `dojo bench zoo`: rl-baselines3-zoo's results table for dojo's environments and algorithms.
//!
//! Each cell (environment x algorithm, [`cells::CELLS`]) is trained for each seed at the zoo's
//! budget with dojo's zoo preset, evaluated periodically and at the end, and summarised in a
//! markdown table beside the zoo's figure, with the curves as CSV and SVG. Runs go either to
//! threads of this process (`--jobs` at a time, one thread each) or, with `--address`, as
//! jobs to one or more `dojo serve`s (round-robin, `--jobs` at a time per server); both give
//! the same [`run::RunResult`], evaluated on the same episodes, so the files have one shape
//! and, for a seed, the same evaluation figures.

pub mod cells;
pub mod plot;
pub mod report;
pub mod run;

use std::io::Write;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

use thiserror::Error;

use crate::algo::{Algo, LearnError};
use crate::server::pb::dojo_service_client::DojoServiceClient;
use cells::RunPlan;
use report::{CellSummary, Finished, Provenance};

/// What can stop the benchmark (a failed run does not: it is reported in the table).
#[derive(Debug, Error)]
pub enum ZooError {
    /// The options select no cell, or name an environment no cell has.
    #[error("{0}")]
    NoCell(String),
    /// An option out of range.
    #[error("{0}")]
    Options(String),
    /// A resolved configuration lacks a value the plan needs.
    #[error("the resolved configuration has no usable {0}")]
    Config(String),
    /// Building, training or evaluating a learner.
    #[error(transparent)]
    Learn(#[from] LearnError),
    /// Making or stepping an environment.
    #[error(transparent)]
    Env(#[from] dojo_envs::EnvError),
    /// A call to a server failed.
    #[error("server call failed: {0}")]
    Rpc(String),
    /// A server could not be reached.
    #[error("cannot connect to {address}: {message}")]
    Connect {
        /// The address given.
        address: String,
        /// Why.
        message: String,
    },
    /// A job ended other than SUCCEEDED.
    #[error("{job_id} ended {state}: {reason}")]
    Job {
        /// The job.
        job_id: String,
        /// Its end state.
        state: String,
        /// Its reason.
        reason: String,
    },
    /// Drawing the plot.
    #[error("drawing the curves: {0}")]
    Plot(String),
    /// Writing an output file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

impl From<tonic::Status> for ZooError {
    fn from(s: tonic::Status) -> Self {
        ZooError::Rpc(format!("{:?}: {}", s.code(), s.message()))
    }
}

/// What to run and where to write it.
#[derive(Debug, Clone)]
pub struct ZooOptions {
    /// Only these environments (None: all).
    pub envs: Option<Vec<String>>,
    /// Only these algorithms (None: all).
    pub algos: Option<Vec<Algo>>,
    /// Seeds of each cell.
    pub seeds: Vec<u64>,
    /// Servers to submit jobs to (empty: run in this process).
    pub addresses: Vec<String>,
    /// Runs at a time (per server with `addresses`).
    pub jobs: usize,
    /// Tiny budgets of the same shape ([`RunPlan::new`]).
    pub quick: bool,
    /// The markdown table.
    pub out: PathBuf,
    /// The directory of `curves.csv`, `curves.svg` and `runs.csv`.
    pub data: PathBuf,
    /// The command line, for the table's header.
    pub command: String,
}

/// What a benchmark run did.
#[derive(Debug, Clone)]
pub struct ZooOutcome {
    /// Files written.
    pub written: Vec<PathBuf>,
    /// Runs made.
    pub runs: usize,
    /// Of which failed.
    pub failed: usize,
}

/// Runs the benchmark: the table's rows go to `table` as cells complete, a line per run to
/// `progress`, and the files are written at the end (also when runs failed).
pub fn run(
    opts: &ZooOptions,
    table: &mut dyn Write,
    progress: &mut dyn Write,
) -> Result<ZooOutcome, ZooError> {
    if opts.jobs == 0 {
        return Err(ZooError::Options("--jobs must be at least 1".to_owned()));
    }
    let mut seeds = opts.seeds.clone();
    seeds.sort_unstable();
    seeds.dedup();
    if seeds.is_empty() || seeds.len() != opts.seeds.len() {
        return Err(ZooError::Options(
            "--seeds must list at least one seed, each once".to_owned(),
        ));
    }
    let cells = cells::select(opts.envs.as_deref(), opts.algos.as_deref())?;
    let mut plans = Vec::new();
    for &cell in &cells {
        for &seed in &opts.seeds {
            plans.push(RunPlan::new(cell, seed, opts.quick)?);
        }
    }
    // Longest first (by budget): with runs of 20k beside runs of 1M steps, this keeps the
    // long ones from starting last and running on alone.
    let mut order: Vec<usize> = (0..plans.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(plans[i].budget));
    let runner = if opts.addresses.is_empty() {
        format!("Runs in-process, {} at a time, one thread each", opts.jobs)
    } else {
        format!(
            "Runs as jobs on {}, at most {} at a time per server",
            opts.addresses.join(", "),
            opts.jobs
        )
    };
    let provenance = Provenance::detect(
        opts.command.clone(),
        runner.clone(),
        opts.quick,
        opts.data.display().to_string(),
    );
    let _ = writeln!(
        progress,
        "dojo bench zoo: {} runs ({} cells x {} seeds). {runner}.",
        plans.len(),
        cells.len(),
        opts.seeds.len()
    );
    // Flushed line by line: the rows are the live view of a run that takes hours.
    let _ = writeln!(table, "{}", report::TABLE_HEADER);
    let _ = table.flush();
    let mut finished: Vec<Finished> = Vec::new();
    let mut on_finished = |k: usize, outcome: Result<run::RunResult, String>| {
        let f = Finished {
            plan: plans[k].clone(),
            outcome,
        };
        let _ = writeln!(progress, "{}", report::run_line(&f));
        let cell = f.plan.cell;
        finished.push(f);
        let done = finished
            .iter()
            .filter(|f| std::ptr::eq(f.plan.cell, cell))
            .count();
        if done == opts.seeds.len() {
            let _ = writeln!(table, "{}", CellSummary::of(cell, &finished).row());
            let _ = table.flush();
        }
    };
    if opts.addresses.is_empty() {
        execute_local(&plans, &order, opts.jobs, &mut on_finished);
    } else {
        execute_remote(&plans, &order, opts, &mut on_finished)?;
    }
    // The table in cell order, whatever order the runs finished in.
    finished.sort_by_key(|f| {
        let cell = cells.iter().position(|c| std::ptr::eq(*c, f.plan.cell));
        (cell, f.plan.seed)
    });
    let data = &opts.data;
    let files = [
        (
            opts.out.clone(),
            report::markdown(&provenance, &cells, &finished),
        ),
        (data.join("curves.csv"), report::curves_csv(&finished)),
        (data.join("runs.csv"), report::runs_csv(&finished)),
        (
            data.join("curves.svg"),
            plot::curves_svg(&cells, &finished)?,
        ),
    ];
    for (path, text) in &files {
        report::write_file(path, text)?;
    }
    Ok(ZooOutcome {
        written: files.into_iter().map(|(p, _)| p).collect(),
        runs: finished.len(),
        failed: finished.iter().filter(|f| f.outcome.is_err()).count(),
    })
}

/// What a panic in a run says, so that it fails that run and not the benchmark.
fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    let what = panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".to_owned());
    format!("the run panicked: {what}")
}

/// Runs the plans on `jobs` threads of this process, taking them in `order`.
fn execute_local(
    plans: &[RunPlan],
    order: &[usize],
    jobs: usize,
    on_finished: &mut dyn FnMut(usize, Result<run::RunResult, String>),
) {
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel();
    std::thread::scope(|s| {
        for _ in 0..jobs.min(plans.len()) {
            let (tx, next) = (tx.clone(), &next);
            s.spawn(move || {
                while let Some(&k) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let plan = &plans[k];
                    let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| run::local(plan)))
                        .map_err(|p| panic_text(&*p))
                        .and_then(|r| r.map_err(|e| e.to_string()));
                    if tx.send((k, outcome)).is_err() {
                        return;
                    }
                }
            });
        }
        drop(tx);
        for (k, outcome) in rx {
            on_finished(k, outcome);
        }
    });
}

/// `host:port` as a URL tonic connects to.
fn url(address: &str) -> String {
    if address.contains("://") {
        address.to_owned()
    } else {
        format!("http://{address}")
    }
}

/// Submits the plans as jobs, round-robin over the servers in `order`, at most `opts.jobs`
/// at a time on each, and reports each as its job ends.
fn execute_remote(
    plans: &[RunPlan],
    order: &[usize],
    opts: &ZooOptions,
    on_finished: &mut dyn FnMut(usize, Result<run::RunResult, String>),
) -> Result<(), ZooError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| ZooError::Options(format!("cannot start the async runtime: {e}")))?;
    let mut clients = Vec::new();
    for address in &opts.addresses {
        let connect = DojoServiceClient::connect(url(address));
        let client = runtime.block_on(connect).map_err(|e| ZooError::Connect {
            address: address.clone(),
            message: e.to_string(),
        })?;
        let slots = Arc::new(tokio::sync::Semaphore::new(opts.jobs));
        clients.push((client, slots));
    }
    let (tx, rx) = mpsc::channel();
    for (i, &k) in order.iter().enumerate() {
        let (client, slots) = clients[i % clients.len()].clone();
        let (plan, tx) = (plans[k].clone(), tx.clone());
        runtime.spawn(async move {
            let outcome = match slots.acquire_owned().await {
                Ok(_slot) => run::remote(client, &plan).await.map_err(|e| e.to_string()),
                Err(e) => Err(e.to_string()),
            };
            let _ = tx.send((k, outcome));
        });
    }
    drop(tx);
    // A task that panicked drops its sender without sending: the run is reported as lost.
    let mut seen = vec![false; plans.len()];
    for (k, outcome) in rx {
        seen[k] = true;
        on_finished(k, outcome);
    }
    for k in order.iter().copied().filter(|&k| !seen[k]) {
        on_finished(k, Err("the run's task ended without a result".to_owned()));
    }
    Ok(())
}

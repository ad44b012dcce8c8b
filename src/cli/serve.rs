//! `dojo serve`: the gRPC training server, with gRPC-Web and the web dashboard on its port.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use dojo::job::Limits;
use dojo::server::{ServeConfig, serve};

/// Arguments of `dojo serve`.
#[derive(clap::Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0 picks a free port, printed at start).
    #[arg(long, default_value = "127.0.0.1:50051")]
    addr: SocketAddr,
    /// Directory of the SQLite store and checkpoints (created if missing).
    #[arg(long, default_value = "./dojo-data")]
    data_dir: PathBuf,
    /// Jobs training at once; the rest wait PENDING (default: number of cores).
    #[arg(long)]
    max_jobs: Option<usize>,
    /// Memory running jobs may take together, in MB, by their estimate (replay buffer,
    /// networks, optimiser state, batch activations); default: half of the machine's memory.
    #[arg(long)]
    memory_limit_mb: Option<u64>,
    /// Require `authorization: Bearer <TOKEN>` on every RPC except health (also read from
    /// the DOJO_TOKEN environment variable).
    #[arg(long, env = "DOJO_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// PEM certificate chain, to serve TLS (with --tls-key).
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// PEM private key, to serve TLS (with --tls-cert).
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
}

/// Half of `MemTotal` from /proc/meminfo, or 4 GiB where that cannot be read.
fn default_memory_bytes() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|text| {
            let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
            let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
            Some(kb * 1024 / 2)
        })
        .unwrap_or(4 << 30)
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
    eprintln!("dojo: shutting down: checkpointing running jobs");
}

/// Runs `dojo serve` until SIGINT or SIGTERM.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let max_jobs = match args.max_jobs {
        Some(0) => anyhow::bail!("--max-jobs must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let memory_bytes = match args.memory_limit_mb {
        Some(0) => anyhow::bail!("--memory-limit-mb must be at least 1"),
        Some(mb) => mb.saturating_mul(1 << 20),
        None => default_memory_bytes(),
    };
    if matches!(&args.token, Some(t) if t.is_empty()) {
        anyhow::bail!("--token must not be empty");
    }
    let tls = args.tls_cert.zip(args.tls_key);
    let config = ServeConfig {
        data_dir: args.data_dir.clone(),
        limits: Limits {
            max_jobs,
            memory_bytes,
        },
        token: args.token,
        tls: tls.clone(),
    };
    // Two runtime threads are plenty: handlers are short, training is on its own threads.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.addr)
            .await
            .with_context(|| format!("listening on {}", args.addr))?;
        let local = listener.local_addr().context("reading the bound address")?;
        let ready = || {
            let scheme = if tls.is_some() { "https" } else { "http" };
            let banner = format!(
                "dojo listening on {local} ({}), data in {}, at most {max_jobs} jobs at once\n\
                 dojo dashboard at {scheme}://{local}/\n",
                if tls.is_some() { "TLS" } else { "plaintext" },
                args.data_dir.display()
            );
            // Both lines in one write: scripts and tests read the first line and may close the
            // pipe, and a second write would then fail (EPIPE). Serving does not need stdout,
            // so a failed write of the banner is no reason to stop.
            let mut out = std::io::stdout().lock();
            let _ = out.write_all(banner.as_bytes()).and_then(|()| out.flush());
        };
        serve(config, listener, ready, shutdown_signal())
            .await
            .with_context(|| format!("serving with data in {}", args.data_dir.display()))?;
        eprintln!("dojo: stopped");
        anyhow::Ok(())
    })
}

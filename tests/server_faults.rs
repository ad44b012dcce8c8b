//! Kill -9 at twenty moments of a job's life, restarting each time, for a SAC job, a PPO job
//! and a SAC+HER job: the history the job ends with has every event any stream acknowledged,
//! once and unchanged, no gap, and the same episodes and evaluations as an uninterrupted run.
//!
//! The moments are drawn from a seeded generator among: during StartJob (before its answer),
//! a random delay after the job made progress, while a checkpoint file is being written (its
//! temporary file exists), and right after the episode that makes an evaluation due (while it
//! runs). A kill during a checkpoint write or an evaluation is counted as having landed there
//! only when it demonstrably did (the temporary file existed at the kill; the evaluation was
//! recorded only after the restart), and the counts are printed.

mod server_common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use dojo::server::pb::{self, metric_event::Event as E};
use rand::{RngExt, SeedableRng};
use server_common::*;

/// Kills per job, the one during StartJob included.
const KILLS: usize = 20;

/// Where a kill is aimed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Moment {
    /// A random delay (in ms) after the job's first new event since the restart.
    Delay(u64),
    /// While a checkpoint's temporary file (`checkpoints/step-<step>.tmp`) exists.
    CheckpointWrite,
    /// Right after the episode that makes an evaluation due (and a delay in ms, for learners
    /// that report more episodes of the same unit before they evaluate).
    Evaluation(u64),
}

/// What the kills hit.
#[derive(Debug, Default)]
struct Tally {
    start_job: usize,
    delays: usize,
    checkpoint_writes: usize,
    checkpoint_writes_landed: usize,
    evaluations: usize,
    evaluations_landed: usize,
}

fn sac_job(steps: u64) -> pb::JobSpec {
    let mut spec = sac_pendulum(steps);
    spec.eval_every_steps = 1000;
    spec.eval_episodes = 10;
    spec.checkpoint_every_steps = 500;
    spec
}

fn ppo_job() -> pb::JobSpec {
    pb::JobSpec {
        name: "faults-ppo".into(),
        env_id: "Pendulum-v1".into(),
        algo: "ppo".into(),
        seed: 5,
        // Units of 4096 steps; 30 of them.
        total_steps: 122_880,
        eval_every_steps: 8192,
        eval_episodes: 100,
        checkpoint_every_steps: 4096,
        ..Default::default()
    }
}

fn her_job() -> pb::JobSpec {
    let hyperparams = [
        ("net_arch", list(&[64.0, 64.0])),
        ("batch_size", num(64.0)),
        ("learning_starts", num(200.0)),
        ("buffer_size", num(20_000.0)),
    ];
    pb::JobSpec {
        name: "faults-her".into(),
        env_id: "FetchReach-v4".into(),
        algo: "sac".into(),
        hyperparams: hyperparams
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .collect(),
        seed: 9,
        total_steps: 5000,
        eval_every_steps: 500,
        eval_episodes: 10,
        checkpoint_every_steps: 250,
        ..Default::default()
    }
}

/// The parts of an event a rerun reproduces: all but the time and the measured speed.
fn reproducible(e: &pb::MetricEvent) -> Option<String> {
    match &e.event {
        Some(E::Episode(m)) => {
            let mut m = m.clone();
            m.steps_per_sec = 0.0;
            let losses: BTreeMap<_, _> = std::mem::take(&mut m.losses).into_iter().collect();
            Some(format!("{m:?} {losses:?}"))
        }
        Some(E::Evaluation(m)) => Some(format!("{m:?}")),
        _ => None,
    }
}

fn is_terminal(e: &pb::MetricEvent) -> bool {
    matches!(&e.event, Some(E::StateChange(s))
        if s.state != pb::JobState::Running as i32 && s.state != pb::JobState::Pending as i32)
}

/// Reads the job's stream after `after` into `acked` until the stream breaks (the server was
/// killed) or the job ends (`true`). Signals `armed` at the first event, and `eval_due` at the
/// first episode of a learner unit (of `unit` steps) whose end crosses a multiple of
/// `eval_every`: the evaluation runs once the unit's episodes are recorded.
async fn follow(
    client: &mut pb::dojo_service_client::DojoServiceClient<tonic::transport::Channel>,
    id: &str,
    after: u64,
    (unit, eval_every): (u64, u64),
    acked: &mut BTreeMap<u64, pb::MetricEvent>,
    armed: mpsc::Sender<()>,
    eval_due: mpsc::Sender<u64>,
) -> bool {
    let request = pb::StreamMetricsRequest {
        job_id: id.into(),
        from_episode: 0,
        after_sequence: after,
    };
    let Ok(stream) = client.stream_metrics(request).await else {
        return false;
    };
    let mut stream = stream.into_inner();
    let unit_end = |steps: u64| steps.div_ceil(unit) * unit;
    let mut last_end = acked
        .values()
        .filter_map(|e| match &e.event {
            Some(E::Episode(m)) => Some(unit_end(m.total_steps)),
            _ => None,
        })
        .max()
        .unwrap_or(0);
    while let Ok(Some(event)) = stream.message().await {
        let _ = armed.send(());
        if let Some(E::Episode(m)) = &event.event {
            let end = unit_end(m.total_steps);
            if end / eval_every > last_end / eval_every {
                let _ = eval_due.send(end / eval_every * eval_every);
            }
            last_end = end;
        }
        let terminal = is_terminal(&event);
        if let Some(seen) = acked.get(&event.sequence) {
            assert_eq!(seen, &event, "an acknowledged event changed");
        }
        acked.insert(event.sequence, event);
        if terminal {
            return true;
        }
    }
    false
}

/// Whether a checkpoint is being written in `checkpoints` (a job's checkpoint directory): its
/// temporary file, named by the step it holds, exists.
fn writing(checkpoints: &Path) -> bool {
    std::fs::read_dir(checkpoints).is_ok_and(|entries| {
        entries
            .flatten()
            .any(|e| e.path().extension().is_some_and(|x| x == "tmp"))
    })
}

/// Kills `server` at `moment`: the thread waits for `armed`, then for the moment, then SIGKILLs.
/// Returns whether the moment demonstrably landed (for a checkpoint write) and the evaluation
/// step aimed at (for an evaluation).
fn killer(
    server: Server,
    moment: Moment,
    checkpoints: PathBuf,
    armed: mpsc::Receiver<()>,
    eval_due: mpsc::Receiver<u64>,
) -> std::thread::JoinHandle<(bool, Option<u64>)> {
    std::thread::spawn(move || {
        let mut server = server;
        let _ = armed.recv_timeout(Duration::from_secs(30));
        let mut landed = false;
        let mut aimed = None;
        match moment {
            Moment::Delay(ms) => std::thread::sleep(Duration::from_millis(ms)),
            Moment::CheckpointWrite => {
                let give_up = Instant::now() + Duration::from_secs(5);
                while Instant::now() < give_up {
                    if writing(&checkpoints) {
                        landed = true;
                        break;
                    }
                    std::thread::sleep(Duration::from_micros(50));
                }
            }
            Moment::Evaluation(ms) => {
                aimed = eval_due.recv_timeout(Duration::from_secs(5)).ok();
                std::thread::sleep(Duration::from_millis(ms));
            }
        }
        server.child.kill().expect("kill");
        server.child.wait().expect("wait");
        // The process is gone: a temporary file still there is a write it cut short (the
        // server removes leftovers when the job starts again).
        landed &= writing(&checkpoints);
        (landed, aimed)
    })
}

/// The job's whole history (the server up, the job ended).
async fn history(server: &Server, id: &str) -> Vec<pb::MetricEvent> {
    let mut client = server.client().await;
    wait_for(&mut client, id, Duration::from_secs(120), |j| {
        j.state != pb::JobState::Running as i32 && j.state != pb::JobState::Pending as i32
    })
    .await;
    stream_all(&mut client, id, 0).await
}

/// Runs `spec` uninterrupted, then again through `KILLS` kills, and compares. `unit` is the
/// learner's unit in steps; `eval_delay_ms` how long after the first episode of the unit that
/// makes an evaluation due the evaluation starts.
async fn survive_kills(spec: pb::JobSpec, seed: u64, unit: u64, eval_delay_ms: u64) {
    let reference = {
        let dir = tempfile::tempdir().unwrap();
        let server = Server::start(dir.path(), &[]);
        let mut client = server.client().await;
        let id = start(&mut client, spec.clone()).await;
        history(&server, &id).await
    };
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let dir = tempfile::tempdir().unwrap();
    let mut tally = Tally::default();

    // Kill 1: during StartJob, before its answer. The retry with the same key must find the
    // job if it was created, or create it once.
    let request = pb::StartJobRequest {
        spec: Some(spec.clone()),
        request_id: format!("faults-{seed}"),
    };
    let mut server = Server::start(dir.path(), &[]);
    {
        let url = server.url.clone();
        let request = request.clone();
        let call = tokio::spawn(async move {
            let mut c = pb::dojo_service_client::DojoServiceClient::connect(url).await?;
            c.start_job(request).await.map_err(Into::into)
        });
        let wait_us = rng.random_range(0..3000);
        tokio::time::sleep(Duration::from_micros(wait_us)).await;
        server.kill9();
        let _: Result<_, Box<dyn std::error::Error + Send + Sync>> = call.await.unwrap();
        tally.start_job += 1;
        server = Server::start(dir.path(), &[]);
    }
    let mut client = server.client().await;
    let id = client
        .start_job(request.clone())
        .await
        .expect("retried start")
        .into_inner()
        .job_id;
    let listed = client
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .expect("list")
        .into_inner()
        .jobs;
    assert_eq!(listed.len(), 1, "one job however the kill fell");
    let checkpoints = dir
        .path()
        .join("jobs")
        .join(id.trim_start_matches("job-"))
        .join("checkpoints");

    let mut acked = BTreeMap::new();
    let mut aimed_evals = Vec::new();
    let mut ended = false;
    for _ in 1..KILLS {
        let moment = match rng.random_range(0..3) {
            0 => Moment::Delay(rng.random_range(0..150)),
            1 => Moment::CheckpointWrite,
            _ => Moment::Evaluation(eval_delay_ms),
        };
        let (armed_tx, armed_rx) = mpsc::channel();
        let (eval_tx, eval_rx) = mpsc::channel();
        let after = acked.keys().next_back().copied().unwrap_or(0);
        let mut client = server.client().await;
        let data_dir = server.data_dir.clone();
        let kill = killer(server, moment, checkpoints.clone(), armed_rx, eval_rx);
        ended = follow(
            &mut client,
            &id,
            after,
            (unit, spec.eval_every_steps),
            &mut acked,
            armed_tx,
            eval_tx,
        )
        .await;
        let (landed, aimed) = tokio::task::spawn_blocking(move || kill.join().unwrap())
            .await
            .unwrap();
        let max_acked = acked.keys().next_back().copied().unwrap_or(0);
        match moment {
            Moment::Delay(_) => tally.delays += 1,
            Moment::CheckpointWrite => {
                tally.checkpoint_writes += 1;
                tally.checkpoint_writes_landed += usize::from(landed);
            }
            Moment::Evaluation(_) => {
                tally.evaluations += 1;
                if let Some(step) = aimed {
                    aimed_evals.push((step, max_acked));
                }
            }
        }
        server = Server::start(&data_dir, &[]);
        if ended {
            break;
        }
    }
    assert!(!ended, "the job ended before {KILLS} kills; lengthen it");
    let kills = tally.start_job + tally.delays + tally.checkpoint_writes + tally.evaluations;
    assert_eq!(kills, KILLS);

    let fin = history(&server, &id).await;
    for (i, e) in fin.iter().enumerate() {
        assert_eq!(e.sequence, i as u64 + 1, "no gap, no duplicate");
    }
    for (seq, seen) in &acked {
        assert_eq!(
            fin.get(*seq as usize - 1),
            Some(seen),
            "acknowledged event {seq} is in the final history, unchanged"
        );
    }
    let same: Vec<String> = fin.iter().filter_map(reproducible).collect();
    let want: Vec<String> = reference.iter().filter_map(reproducible).collect();
    assert_eq!(same.len(), want.len(), "as many episodes and evaluations");
    for (i, (got, want)) in same.iter().zip(&want).enumerate() {
        assert_eq!(got, want, "event {i} of the uninterrupted run");
    }
    let last = |h: &[pb::MetricEvent]| match h.last().and_then(|e| e.event.clone()) {
        Some(E::StateChange(s)) => (s.state, s.reason),
        other => panic!("the history ends with {other:?}"),
    };
    assert_eq!(last(&fin), last(&reference));
    // An evaluation aimed at landed when it was recorded after the kill.
    for (step, max_acked) in aimed_evals {
        let recorded = fin.iter().find(|e| {
            matches!(&e.event, Some(E::Evaluation(m)) if m.total_steps >= step
                && m.total_steps < step + spec.eval_every_steps)
        });
        if recorded.is_some_and(|e| e.sequence > max_acked) {
            tally.evaluations_landed += 1;
        }
    }
    let episodes = fin
        .iter()
        .filter(|e| matches!(e.event, Some(E::Episode(_))))
        .count();
    println!(
        "{} {}: {KILLS} kills survived ({tally:?}); {} events, {episodes} episodes, all {} \
         acknowledged events kept",
        spec.algo,
        spec.env_id,
        fin.len(),
        acked.len()
    );
    server.kill9();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sac_job_survives_twenty_kills_with_the_history_of_an_uninterrupted_run() {
    survive_kills(sac_job(8000), 1, 1, 0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ppo_job_survives_twenty_kills_with_the_history_of_an_uninterrupted_run() {
    // A unit of 4 x 1024 steps reports its twenty episodes (a millisecond or two) before it
    // evaluates; the evaluation of 100 episodes takes tens of milliseconds.
    survive_kills(ppo_job(), 2, 4096, 5).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_her_job_survives_twenty_kills_with_the_history_of_an_uninterrupted_run() {
    survive_kills(her_job(), 3, 1, 0).await;
}

//! Early stopping and checkpoint retention over real gRPC (issue 13): a job whose evaluations
//! cannot improve ends SUCCEEDED at evaluation patience + 1 with the reason, also across a
//! kill -9 (the count is restored, not restarted); bad specs are refused naming the field;
//! retention keeps exactly the latest N plus the best, ListCheckpoints and the files on disk
//! agree, and a job killed mid-run resumes from its latest kept checkpoint.

mod server_common;

use std::collections::BTreeSet;
use std::time::Duration;

use dojo::server::pb::{self, metric_event::Event as E};
use server_common::*;
use tonic::Code;
use tonic::transport::Channel;

type Client = pb::dojo_service_client::DojoServiceClient<Channel>;

/// An improvement no Pendulum return can make (returns are within [-16.3 * 200, 0]).
const UNBEATABLE: f64 = 1e9;

/// The evaluations of a stream as (step, mean).
fn evaluations(events: &[pb::MetricEvent]) -> Vec<(u64, f64)> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::Evaluation(v)) => Some((v.total_steps, v.mean_return)),
            _ => None,
        })
        .collect()
}

async fn list_checkpoints(
    client: &mut Client,
    id: &str,
) -> Result<Vec<pb::Checkpoint>, tonic::Status> {
    let request = pb::ListCheckpointsRequest { job_id: id.into() };
    let reply = client.list_checkpoints(request).await?;
    Ok(reply.into_inner().checkpoints)
}

/// A SAC Pendulum job evaluated every 500 steps (one episode each) whose evaluations can
/// never improve: it ends at evaluation `patience + 1`, step `500 * (patience + 1)`.
fn hopeless(patience: u32) -> pb::JobSpec {
    let mut spec = sac_pendulum(100_000);
    spec.eval_every_steps = 500;
    spec.eval_episodes = 1;
    spec.patience = patience;
    spec.min_delta = UNBEATABLE;
    spec
}

/// What the job's reason must be when `hopeless(patience)` ends, given its first evaluation.
fn hopeless_reason(patience: u32, first: (u64, f64)) -> String {
    format!(
        "no improvement in {patience} evaluations (none beat {:.2}, the evaluation mean at step \
         {}, by more than 1000000000)",
        first.1, first.0
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_without_improvement_ends_succeeded_at_evaluation_patience_plus_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let id = start(&mut client, hopeless(3)).await;
    let events = stream_all(&mut client, &id, 0).await;
    let job = state(&mut client, &id).await;
    assert!(is(&job, pb::JobState::Succeeded), "{job:?}");
    let evals = evaluations(&events);
    let steps: Vec<u64> = evals.iter().map(|e| e.0).collect();
    assert_eq!(
        steps,
        [500, 1000, 1500, 2000],
        "four evaluations, then the end"
    );
    assert_eq!(
        job.steps_done, 2000,
        "it ended at the fourth evaluation's step"
    );
    assert_eq!(job.checkpoint_step, 2000, "and checkpointed there");
    assert_eq!(job.reason, hopeless_reason(3, evals[0]));
    assert_eq!(reasons(&events).last(), Some(&job.reason));
    let progress = job.early_stop.expect("early stopping's progress");
    assert_eq!(progress.evaluations, 4);
    assert_eq!(progress.without_improvement, 3);
    assert_eq!(progress.reference_step, 500);
    assert_eq!(progress.reference_mean_return, Some(evals[0].1));

    // min_delta 0: an improvement is any increase, so the job goes on while evaluations rise
    // and ends only after `patience` without a new best.
    let mut spec = hopeless(2);
    spec.min_delta = 0.0;
    spec.total_steps = 6000;
    let id = start(&mut client, spec).await;
    let events = stream_all(&mut client, &id, 0).await;
    let job = state(&mut client, &id).await;
    let evals = evaluations(&events);
    // What the rule says of these evaluations, worked out here from the stream.
    let (mut best, mut best_step, mut without, mut end) = (f64::NEG_INFINITY, 0, 0, None);
    for &(step, mean) in &evals {
        if mean > best {
            (best, best_step, without) = (mean, step, 0);
        } else {
            without += 1;
            if without == 2 {
                end = Some(step);
                break;
            }
        }
    }
    match end {
        Some(step) => {
            assert_eq!(job.steps_done, step, "{job:?}");
            assert_eq!(
                job.reason,
                format!(
                    "no improvement in 2 evaluations (best evaluation mean {best:.2} at step \
                     {best_step})"
                )
            );
            assert_eq!(evals.last().map(|e| e.0), Some(step));
        }
        None => assert_eq!(job.reason, "budget of 6000 steps spent", "{evals:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_early_stopping_and_retention_fields_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut no_evaluations = hopeless(5);
    no_evaluations.eval_every_steps = 0;
    let mut negative = hopeless(5);
    negative.min_delta = -1.0;
    let mut nan = hopeless(5);
    nan.min_delta = f64::NAN;
    let mut delta_alone = sac_pendulum(1000);
    delta_alone.min_delta = 1.0;
    let mut warmup_alone = sac_pendulum(1000);
    warmup_alone.patience_warmup_evals = 2;
    let mut too_many = sac_pendulum(1000);
    too_many.keep_checkpoints = 1001;
    for (spec, start) in [
        (
            no_evaluations,
            "spec.patience: patience 5 counts evaluations, and this spec has none",
        ),
        (
            negative,
            "spec.min_delta: -1 is out of range; allowed: a number >= 0",
        ),
        (nan, "spec.min_delta: NaN is out of range"),
        (
            delta_alone,
            "spec.min_delta: has no effect without spec.patience > 0",
        ),
        (
            warmup_alone,
            "spec.patience_warmup_evals: has no effect without spec.patience",
        ),
        (
            too_many,
            "spec.keep_checkpoints: 1001 is out of range; allowed: 0 (only the latest) to 1000",
        ),
    ] {
        let refused = client
            .start_job(pb::StartJobRequest {
                spec: Some(spec),
                ..Default::default()
            })
            .await
            .expect_err("refused");
        assert_eq!(refused.code(), Code::InvalidArgument, "{refused:?}");
        assert!(
            refused.message().starts_with(start),
            "{start:?}: {refused:?}"
        );
    }
    let missing = list_checkpoints(&mut client, "job-1")
        .await
        .expect_err("no job");
    assert_eq!(missing.code(), Code::NotFound, "{missing:?}");
    let bad = list_checkpoints(&mut client, "job-01")
        .await
        .expect_err("bad id");
    assert_eq!(bad.code(), Code::InvalidArgument, "{bad:?}");
    assert!(bad.message().starts_with("job_id: "), "{bad:?}");
}

/// Killed after its second evaluation, with its checkpoint (step 700) before it: the resumed
/// job does not redo the recorded evaluations, and counts on from the recorded count, so it
/// ends at the fifth evaluation as an uninterrupted run does (counting afresh would end it at
/// the seventh).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_count_of_evaluations_without_improvement_survives_kill9() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut spec = hopeless(4);
    spec.checkpoint_every_steps = 700;
    let id = start(&mut client, spec.clone()).await;
    let before = wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.early_stop.as_ref().is_some_and(|p| p.evaluations >= 2)
    })
    .await;
    server.kill9();
    let counted = before.early_stop.expect("progress");
    assert!(
        counted.evaluations < 5,
        "killed before the end: {counted:?}"
    );

    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let restored = state(&mut client, &id).await.early_stop.expect("progress");
    assert!(
        restored.evaluations >= counted.evaluations
            && restored.without_improvement >= counted.without_improvement,
        "restored {restored:?}, had {counted:?}"
    );
    let events = stream_all(&mut client, &id, 0).await;
    let job = state(&mut client, &id).await;
    assert!(is(&job, pb::JobState::Succeeded), "{job:?}");
    let evals = evaluations(&events);
    let steps: Vec<u64> = evals.iter().map(|e| e.0).collect();
    assert_eq!(steps, [500, 1000, 1500, 2000, 2500], "each evaluation once");
    assert_eq!(job.steps_done, 2500);
    assert_eq!(job.reason, hopeless_reason(4, evals[0]));
    let resumed = reasons(&events)
        .into_iter()
        .filter(|r| r.starts_with("resumed from checkpoint at step"))
        .count();
    assert_eq!(resumed, 1, "{:?}", reasons(&events));

    // The same spec, never interrupted: the same evaluations and the same end.
    let reference = start(&mut client, spec).await;
    let reference_events = stream_all(&mut client, &reference, 0).await;
    assert_eq!(evaluations(&reference_events), evals);
    assert_eq!(state(&mut client, &reference).await.reason, job.reason);
}

/// What retention must keep of a job whose checkpoints were at `written` (ascending, as the
/// stream and restarts show them) and whose evaluations are `evals`: the latest `keep` and
/// the first of the highest evaluation mean.
fn expected_kept(written: &[u64], evals: &[(u64, f64)], keep: usize) -> (BTreeSet<u64>, u64) {
    let mut best = evals[0];
    for &e in evals {
        if e.1 > best.1 {
            best = e;
        }
    }
    let mut kept: BTreeSet<u64> = written.iter().rev().take(keep).copied().collect();
    kept.insert(best.0);
    (kept, best.0)
}

/// Checks ListCheckpoints against the files on disk and the rule: `keep` latest plus best.
async fn check_retention(
    client: &mut Client,
    dir: &std::path::Path,
    id: &str,
    keep: usize,
    events: &[pb::MetricEvent],
) -> Vec<pb::Checkpoint> {
    let kept = list_checkpoints(client, id)
        .await
        .expect("list checkpoints");
    let number: u64 = id.trim_start_matches("job-").parse().expect("an id");
    let on_disk = checkpoint_files(dir, number);
    let listed: Vec<u64> = kept.iter().map(|c| c.total_steps).collect();
    let files: Vec<u64> = on_disk.iter().map(|f| f.0).collect();
    assert_eq!(listed, files, "ListCheckpoints lists the files on disk");
    for (c, (_, path)) in kept.iter().zip(&on_disk) {
        let len = std::fs::metadata(path).expect("metadata").len();
        assert_eq!(c.bytes, len, "{path:?}");
        assert!(c.time.is_some(), "{c:?}");
    }
    let mut written = checkpoint_steps(events);
    written.sort_unstable();
    written.dedup();
    let evals = evaluations(events);
    let (expected, best) = expected_kept(&written, &evals, keep);
    assert_eq!(
        listed,
        expected.iter().copied().collect::<Vec<_>>(),
        "the latest {keep} of {written:?} and the best of {evals:?}"
    );
    let latest: Vec<u64> = kept
        .iter()
        .filter(|c| c.latest)
        .map(|c| c.total_steps)
        .collect();
    assert_eq!(latest, [*written.last().expect("a checkpoint")]);
    let bests: Vec<u64> = kept
        .iter()
        .filter(|c| c.best)
        .map(|c| c.total_steps)
        .collect();
    assert_eq!(bests, [best]);
    for c in &kept {
        let at = evals
            .iter()
            .rev()
            .find(|e| e.0 == c.total_steps)
            .map(|e| e.1);
        assert_eq!(c.eval_mean_return, at, "{c:?}");
    }
    kept
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn retention_keeps_the_latest_n_and_the_best_and_a_killed_job_resumes_from_the_latest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(5000);
    spec.eval_every_steps = 500;
    spec.eval_episodes = 1;
    // Off the evaluation cadence, so a best is checkpointed at its own step.
    spec.checkpoint_every_steps = 1000;
    spec.keep_checkpoints = 2;
    let id = start(&mut client, spec.clone()).await;
    let before = wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.checkpoint_step >= 2000
    })
    .await;
    server.kill9();
    let files = checkpoint_files(dir.path(), 1);
    assert!(
        (2..=3).contains(&files.len()),
        "at most the latest 2 and the best (plus one a kill interrupted pruning for): {files:?}"
    );
    let latest_before = files.last().expect("a checkpoint").0;
    assert!(latest_before >= before.checkpoint_step);

    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let events = stream_all(&mut client, &id, 0).await;
    let job = state(&mut client, &id).await;
    assert!(is(&job, pb::JobState::Succeeded), "{job:?}");
    assert_eq!(job.reason, "budget of 5000 steps spent");
    let resumed = format!("resumed from checkpoint at step {latest_before}");
    assert!(
        reasons(&events).contains(&resumed),
        "{resumed:?} in {:?}",
        reasons(&events)
    );
    // The first evaluation is a new best: its checkpoint was written though 500 is off the
    // checkpoint cadence.
    assert!(checkpoint_steps(&events).contains(&500));
    let mut events_and_resume = events.clone();
    events_and_resume.push(pb::MetricEvent {
        event: Some(E::Checkpoint(pb::CheckpointEvent {
            total_steps: latest_before,
            ..Default::default()
        })),
        ..Default::default()
    });
    let kept = check_retention(&mut client, dir.path(), &id, 2, &events_and_resume).await;
    assert_eq!(kept.last().map(|c| c.total_steps), Some(5000));

    // The same spec, never killed: the same evaluations, so the same kept steps.
    let reference = start(&mut client, spec).await;
    let reference_events = stream_all(&mut client, &reference, 0).await;
    assert_eq!(evaluations(&reference_events), evaluations(&events));
    let reference_kept =
        check_retention(&mut client, dir.path(), &reference, 2, &reference_events).await;
    let steps = |k: &[pb::Checkpoint]| k.iter().map(|c| c.total_steps).collect::<Vec<_>>();
    assert_eq!(steps(&reference_kept), steps(&kept));

    // By default only the latest is kept, as before retention; it is the best only if its
    // step holds the best evaluation.
    let mut default = sac_pendulum(1500);
    default.eval_every_steps = 500;
    default.eval_episodes = 1;
    default.checkpoint_every_steps = 500;
    let plain = start(&mut client, default).await;
    let plain_events = stream_all(&mut client, &plain, 0).await;
    assert_eq!(checkpoint_steps(&plain_events), [500, 1000, 1500]);
    let kept = list_checkpoints(&mut client, &plain).await.expect("list");
    assert_eq!(steps(&kept), [1500]);
    assert!(kept[0].latest);
    let evals = evaluations(&plain_events);
    let (_, best) = expected_kept(&[1500], &evals, 1);
    assert_eq!(kept[0].best, best == 1500, "{evals:?}");
}

/// A data directory of a dojo before retention has `jobs/<id>/checkpoint.safetensors`: the job
/// resumes from it, and the file moves to its step's name.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_checkpoint_of_an_older_dojo_is_resumed_from_and_moved_under_its_step() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(3000);
    spec.checkpoint_every_steps = 1000;
    let id = start(&mut client, spec).await;
    wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.checkpoint_step >= 1000
    })
    .await;
    // SIGTERM: the job checkpoints and stays RUNNING.
    tokio::task::spawn_blocking(move || server.terminate())
        .await
        .expect("terminate");
    let (step, path) = checkpoint_files(dir.path(), 1).pop().expect("a checkpoint");
    let legacy = dir.path().join("jobs/1/checkpoint.safetensors");
    std::fs::rename(&path, &legacy).expect("make it an older dojo's");
    std::fs::remove_dir_all(dir.path().join("jobs/1/checkpoints")).expect("remove the rest");

    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let kept = list_checkpoints(&mut client, &id).await.expect("list");
    assert!(kept.len() <= 1, "{kept:?}");
    let events = stream_all(&mut client, &id, 0).await;
    let job = state(&mut client, &id).await;
    assert!(ended(&job) && is(&job, pb::JobState::Succeeded), "{job:?}");
    let resumed = format!("resumed from checkpoint at step {step}");
    assert!(
        reasons(&events).contains(&resumed),
        "{:?}",
        reasons(&events)
    );
    assert!(!legacy.exists(), "moved under its step");
    let steps: Vec<u64> = checkpoint_files(dir.path(), 1)
        .iter()
        .map(|f| f.0)
        .collect();
    assert_eq!(steps, [3000]);
}

//! StartJob's `init_from` over real gRPC (issue 13): a job started from a finished job's
//! checkpoint takes its weights (the same exported policy, the same evaluation at the
//! checkpoint's step) and its counts (episodes and steps follow on), with or without the
//! replay buffer; the checkpoint is kept with the new job, so it starts from it after the
//! source's retention has deleted it and after a kill -9; specs that cannot start from the
//! checkpoint are refused naming what differs.

mod server_common;

use std::time::Duration;

use dojo::server::pb::{self, metric_event::Event as E};
use server_common::*;
use tonic::Code;
use tonic::transport::Channel;

type Client = pb::dojo_service_client::DojoServiceClient<Channel>;

/// A job evaluated every 1000 steps (two episodes each), checkpointed every 500.
fn evaluated(steps: u64) -> pb::JobSpec {
    let mut spec = sac_pendulum(steps);
    spec.eval_every_steps = 1000;
    spec.eval_episodes = 2;
    spec.checkpoint_every_steps = 500;
    spec
}

/// `spec`, started from `source`'s checkpoint chosen by `checkpoint` (and `step`).
fn from(
    mut spec: pb::JobSpec,
    source: &str,
    checkpoint: pb::CheckpointSelector,
    step: u64,
    replay_buffer: bool,
) -> pb::JobSpec {
    spec.init_from = Some(pb::InitFrom {
        job_id: source.into(),
        checkpoint: checkpoint as i32,
        step,
        replay_buffer,
    });
    spec
}

fn latest(spec: pb::JobSpec, source: &str, replay_buffer: bool) -> pb::JobSpec {
    from(
        spec,
        source,
        pb::CheckpointSelector::Unspecified,
        0,
        replay_buffer,
    )
}

fn with_hyperparam(mut spec: pb::JobSpec, name: &str, value: prost_types::Value) -> pb::JobSpec {
    spec.hyperparams.insert(name.into(), value);
    spec
}

/// The evaluations of a stream as (step, mean, std).
fn evaluations(events: &[pb::MetricEvent]) -> Vec<(u64, f64, f64)> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::Evaluation(v)) => Some((v.total_steps, v.mean_return, v.std_return)),
            _ => None,
        })
        .collect()
}

async fn export(client: &mut Client, id: &str) -> pb::ExportPolicyResponse {
    client
        .export_policy(pb::ExportPolicyRequest {
            job_id: id.into(),
            policy: pb::PolicyChoice::Current as i32,
            ..Default::default()
        })
        .await
        .expect("export policy")
        .into_inner()
}

async fn try_start(client: &mut Client, spec: pb::JobSpec) -> Result<pb::Job, tonic::Status> {
    let request = pb::StartJobRequest {
        spec: Some(spec),
        ..Default::default()
    };
    Ok(client.start_job(request).await?.into_inner())
}

/// Runs `spec` to its end and returns the job and its stream.
async fn run(client: &mut Client, spec: pb::JobSpec) -> (pb::Job, Vec<pb::MetricEvent>) {
    let id = start(client, spec).await;
    let events = stream_all(client, &id, 0).await;
    let job = state(client, &id).await;
    assert!(is(&job, pb::JobState::Succeeded), "{job:?}");
    (job, events)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_started_from_a_finished_one_takes_its_weights_and_counts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let (source, source_events) = run(&mut client, evaluated(2000)).await;
    let source_evals = evaluations(&source_events);
    assert_eq!(source_evals.len(), 2, "{source_evals:?}");
    let source_policy = export(&mut client, &source.job_id).await;
    assert_eq!(source_policy.policy_step, 2000);

    // Without the buffer, learning_starts counts from the start of the fresh one: 10^6 keeps
    // this job from training at all, so its networks stay the source's.
    let frozen = with_hyperparam(evaluated(3000), "learning_starts", num(1e6));
    let (job, events) = run(&mut client, latest(frozen, &source.job_id, false)).await;
    assert_eq!(job.init_from_step, 2000);
    let spec = job.spec.as_ref().expect("spec");
    let init = spec
        .init_from
        .as_ref()
        .expect("init_from is kept in the spec");
    assert_eq!(init.job_id, source.job_id);
    assert_eq!(init.checkpoint, pb::CheckpointSelector::Latest as i32);
    assert_eq!(
        reasons(&events)[1],
        format!(
            "started from the checkpoint of {} at step 2000 (networks and optimiser state)",
            source.job_id
        )
    );
    let policy = export(&mut client, &job.job_id).await;
    assert_eq!(policy.policy_step, 3000);
    assert_eq!(
        policy.safetensors, source_policy.safetensors,
        "the same weights as the source's at its checkpoint"
    );
    // It first evaluates what it takes over, on the episodes the source evaluated at that
    // step (the same seed): the same policy gives the same returns.
    let evals = evaluations(&events);
    assert_eq!(evals[0], source_evals[1], "{evals:?} vs {source_evals:?}");
    assert_eq!(evals.iter().map(|e| e.0).collect::<Vec<_>>(), [2000, 3000]);
    assert_eq!(checkpoint_steps(&events)[0], 2000, "checkpointed at once");
    // The counts follow on: its first episode is the source's 11th.
    let eps = episodes(&events);
    assert_eq!(eps[0].episode, source.episodes_done + 1);
    assert_eq!(eps[0].total_steps, 2200);
    assert_eq!(job.episodes_done, 15);
    assert!(eps.iter().all(|e| e.losses.is_empty()), "it never trained");

    // With the buffer, training goes on at once (the buffer holds 2000 steps, more than
    // learning_starts); without it, it waits for learning_starts (500) steps of its own.
    let (_, with_buffer) = run(&mut client, latest(evaluated(2400), &source.job_id, true)).await;
    let first = &episodes(&with_buffer)[0];
    assert!(
        first.losses.keys().any(|k| k.starts_with("losses/")),
        "trained from its first episode: {first:?}"
    );
    let (job, without) = run(&mut client, latest(evaluated(2800), &source.job_id, false)).await;
    let eps = episodes(&without);
    assert!(
        eps[0].losses.is_empty() && eps[1].losses.is_empty(),
        "{eps:?}"
    );
    assert!(eps[2].losses.keys().any(|k| k.starts_with("losses/")));
    assert!(
        reasons(&with_buffer)[1].ends_with("(networks, optimiser state and replay buffer)"),
        "{:?}",
        reasons(&with_buffer)
    );
    assert_eq!(job.steps_done, 2800);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_checkpoint_is_kept_with_the_new_job_through_retention_and_kill_9() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    // The source runs on, checkpointing every 500 steps and keeping only the latest.
    let mut long = evaluated(6000);
    long.eval_every_steps = 0;
    let source = start(&mut client, long).await;
    let at_1000 = wait_for(&mut client, &source, Duration::from_secs(120), |j| {
        j.checkpoint_step >= 1000
    })
    .await
    .checkpoint_step;
    // Waiting for the slot, it holds the source's checkpoint of that moment.
    let spec = from(
        evaluated(at_1000 + 2000),
        &source,
        pb::CheckpointSelector::Step,
        at_1000,
        true,
    );
    let job = try_start(&mut client, spec).await.expect("start");
    assert!(is(&job, pb::JobState::Pending), "{job:?}");
    assert_eq!(job.init_from_step, at_1000);
    let done = wait_for(&mut client, &source, Duration::from_secs(300), ended).await;
    assert!(is(&done, pb::JobState::Succeeded), "{done:?}");
    let source_file = dir
        .path()
        .join(format!("jobs/{}/checkpoints", &source[4..]))
        .join(format!("step-{at_1000:012}.safetensors"));
    assert!(!source_file.exists(), "the source's retention removed it");

    // It runs, from that checkpoint, and drops its copy once it has checkpoints of its own;
    // killed halfway, it resumes from its own.
    let half = wait_for(&mut client, &job.job_id, Duration::from_secs(120), |j| {
        j.checkpoint_step >= at_1000 + 1000
    })
    .await;
    assert!(is(&half, pb::JobState::Running), "{half:?}");
    let init = dir
        .path()
        .join(format!("jobs/{}/init.safetensors", &job.job_id[4..]));
    assert!(!init.exists(), "{init:?} kept after its own checkpoints");
    server.kill9();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let events = stream_all(&mut client, &job.job_id, 0).await;
    let end = state(&mut client, &job.job_id).await;
    assert!(is(&end, pb::JobState::Succeeded), "{end:?}");
    assert_eq!(end.steps_done, at_1000 + 2000);
    let reasons = reasons(&events);
    assert_eq!(
        reasons[1],
        format!(
            "started from the checkpoint of {source} at step {at_1000} (networks, optimiser \
             state and replay buffer)"
        )
    );
    assert!(
        reasons
            .iter()
            .any(|r| r.starts_with("resumed from checkpoint at step")),
        "{reasons:?}"
    );
    // Its first evaluation, at the step it started from, is recorded once.
    let evals = evaluations(&events);
    assert_eq!(evals[0].0, at_1000);
    assert_eq!(evals.iter().filter(|e| e.0 == at_1000).count(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn specs_that_cannot_start_from_the_checkpoint_are_refused_naming_what_differs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    // No evaluations: so no best checkpoint.
    let mut unevaluated = evaluated(1000);
    unevaluated.eval_every_steps = 0;
    let (source, _) = run(&mut client, unevaluated).await;
    let src = source.job_id.as_str();
    let refused = |r: Result<pb::Job, tonic::Status>, code: Code, words: &[&str]| {
        let status = r.expect_err("refused");
        assert_eq!(status.code(), code, "{status:?}");
        for w in words {
            assert!(status.message().contains(w), "{w:?} in {status:?}");
        }
    };
    let base = || evaluated(2000);
    let r = try_start(&mut client, latest(base(), "job-99", false)).await;
    refused(r, Code::NotFound, &["job-99"]);
    let r = try_start(&mut client, latest(evaluated(1000), src, false)).await;
    refused(
        r,
        Code::InvalidArgument,
        &["spec.total_steps", "1000 must exceed", "(1000 of job-1)"],
    );
    let wider = with_hyperparam(base(), "net_arch", list(&[32.0, 32.0]));
    let r = try_start(&mut client, latest(wider, src, false)).await;
    refused(
        r,
        Code::InvalidArgument,
        &["spec.init_from", "net_arch is [64,64], this spec's [32,32]"],
    );
    let smaller = with_hyperparam(base(), "buffer_size", num(10_000.0));
    let r = try_start(&mut client, latest(smaller.clone(), src, true)).await;
    refused(r, Code::InvalidArgument, &["buffer_size is 20000"]);
    // Without the buffer, its size is the new job's own.
    assert!(
        try_start(&mut client, latest(smaller, src, false))
            .await
            .is_ok()
    );
    let mut td3 = base();
    td3.algo = "td3".into();
    let r = try_start(&mut client, latest(td3, src, false)).await;
    refused(
        r,
        Code::InvalidArgument,
        &["written by sac", "algorithm is td3"],
    );
    let mut cartpole = base();
    cartpole.env_id = "CartPole-v1".into();
    let r = try_start(&mut client, latest(cartpole, src, false)).await;
    refused(
        r,
        Code::InvalidArgument,
        &["3 observation and 1 action values"],
    );
    let step = from(base(), src, pb::CheckpointSelector::Step, 700, false);
    let r = try_start(&mut client, step).await;
    refused(
        r,
        Code::FailedPrecondition,
        &["no checkpoint at step 700", "those of steps 1000"],
    );
    let best = from(base(), src, pb::CheckpointSelector::Best, 0, false);
    let r = try_start(&mut client, best).await;
    refused(
        r,
        Code::FailedPrecondition,
        &["no checkpoint of its best evaluation"],
    );
    let stray = from(base(), src, pb::CheckpointSelector::Latest, 1000, false);
    let r = try_start(&mut client, stray).await;
    refused(r, Code::InvalidArgument, &["spec.init_from.step"]);
    let r = try_start(&mut client, latest(base(), "job-01", false)).await;
    refused(r, Code::InvalidArgument, &["spec.init_from.job_id"]);
    // Changed hyperparameters that shape nothing are the new job's own.
    let faster = with_hyperparam(base(), "learning_rate", num(1e-3));
    let job = try_start(&mut client, latest(faster, src, true))
        .await
        .expect("start");
    let job = wait_for(&mut client, &job.job_id, Duration::from_secs(120), ended).await;
    assert!(is(&job, pb::JobState::Succeeded), "{job:?}");
    let resolved = job.resolved_hyperparams.expect("resolved");
    assert_eq!(resolved.fields["learning_rate"], num(1e-3));
}

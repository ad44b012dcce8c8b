//! PauseJob and ResumeJob over real gRPC: a paused job frees its slot, survives kill -9 as
//! PAUSED, and once resumed learns exactly what a job never paused learns; each state answers
//! pause, resume and stop as the API says.

mod server_common;

use std::time::Duration;

use dojo::server::pb::{self, metric_event::Event as E};
use server_common::*;
use tonic::Code;
use tonic::transport::Channel;

type Client = pb::dojo_service_client::DojoServiceClient<Channel>;

async fn pause(client: &mut Client, id: &str) -> Result<pb::Job, tonic::Status> {
    let request = pb::PauseJobRequest { job_id: id.into() };
    client.pause_job(request).await.map(|r| r.into_inner())
}

async fn resume(client: &mut Client, id: &str) -> Result<pb::Job, tonic::Status> {
    let request = pb::ResumeJobRequest { job_id: id.into() };
    client.resume_job(request).await.map(|r| r.into_inner())
}

async fn stop(client: &mut Client, id: &str) -> Result<pb::Job, tonic::Status> {
    let request = pb::StopJobRequest { job_id: id.into() };
    client.stop_job(request).await.map(|r| r.into_inner())
}

/// The state changes of a job's history, as (state, reason).
fn state_changes(events: &[pb::MetricEvent]) -> Vec<(i32, String)> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::StateChange(s)) => Some((s.state, s.reason.clone())),
            _ => None,
        })
        .collect()
}

/// What a run learned, as the stream shows it: each episode's return and losses, and each
/// evaluation's step and mean.
fn learned(events: &[pb::MetricEvent]) -> (Vec<String>, Vec<(u64, f64)>) {
    let episodes = episodes(events)
        .iter()
        .map(|e| {
            let losses: std::collections::BTreeMap<_, _> = e.losses.iter().collect();
            format!("{} {losses:?}", e.episode_return)
        })
        .collect();
    let evaluations = events
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::Evaluation(v)) => Some((v.total_steps, v.mean_return)),
            _ => None,
        })
        .collect();
    (episodes, evaluations)
}

fn spec() -> pb::JobSpec {
    let mut spec = sac_pendulum(5000);
    spec.eval_every_steps = 1000;
    spec.eval_episodes = 2;
    spec
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_paused_job_survives_kill9_and_resumed_learns_what_an_unpaused_job_learns() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let id = start(&mut client, spec()).await;
    wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.steps_done >= 1500
    })
    .await;

    let paused = pause(&mut client, &id).await.expect("pause");
    assert!(is(&paused, pb::JobState::Paused), "{paused:?}");
    let at = paused.checkpoint_step;
    assert!(at >= 1500, "checkpointed where it paused: {paused:?}");
    assert_eq!(paused.reason, format!("paused by request at step {at}"));
    assert!(paused.ended_at.is_none(), "a pause is not an end");
    // Its slot is free: a second job runs while it is paused.
    let other = start(&mut client, sac_pendulum(400)).await;
    wait_for(&mut client, &other, Duration::from_secs(60), |j| {
        is(j, pb::JobState::Succeeded)
    })
    .await;
    let again = pause(&mut client, &id).await.expect("pause a paused job");
    assert_eq!((again.state, again.steps_done), (paused.state, at));
    let listed = client
        .list_jobs(pb::ListJobsRequest {
            state: pb::JobState::Paused as i32,
            ..Default::default()
        })
        .await
        .expect("list")
        .into_inner();
    let listed: Vec<_> = listed.jobs.iter().map(|j| j.job_id.clone()).collect();
    assert_eq!(listed, std::slice::from_ref(&id));

    server.kill9();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let after = state(&mut client, &id).await;
    assert!(
        is(&after, pb::JobState::Paused),
        "still PAUSED after kill -9: {after:?}"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(
        state(&mut client, &id).await.steps_done,
        at,
        "a paused job does not train"
    );

    // A stream of a paused job waits for it rather than ending.
    let mut follower = client.clone();
    let follow_id = id.clone();
    let followed = tokio::spawn(async move { stream_all(&mut follower, &follow_id, 0).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        !followed.is_finished(),
        "the stream of a paused job stays open"
    );

    let resumed = resume(&mut client, &id).await.expect("resume");
    assert!(
        is(&resumed, pb::JobState::Pending) || is(&resumed, pb::JobState::Running),
        "{resumed:?}"
    );
    let done = wait_for(&mut client, &id, Duration::from_secs(120), |j| {
        is(j, pb::JobState::Succeeded)
    })
    .await;
    assert_eq!(done.steps_done, 5000);
    let events = followed.await.expect("stream task");
    let changes = state_changes(&events);
    let reasons: Vec<&str> = changes.iter().map(|(_, r)| r.as_str()).collect();
    let paused_at = format!("paused by request at step {at}");
    let resumed_at = format!("resumed from checkpoint at step {at}");
    for expected in [
        paused_at.as_str(),
        "resumed by request; waiting for a slot",
        resumed_at.as_str(),
    ] {
        assert!(reasons.contains(&expected), "{expected:?} in {reasons:?}");
    }

    // The same spec, never paused.
    let reference = start(&mut client, spec()).await;
    let reference = stream_all(&mut client, &reference, 0).await;
    let (episodes, evaluations) = learned(&events);
    assert_eq!(episodes.len(), 25);
    assert_eq!(evaluations.len(), 5);
    assert_eq!((episodes, evaluations), learned(&reference));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_resume_and_stop_answer_each_state() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let busy = start(&mut client, sac_pendulum(1_000_000)).await;
    wait_for(&mut client, &busy, Duration::from_secs(30), |j| {
        is(j, pb::JobState::Running)
    })
    .await;
    let queued = start(&mut client, sac_pendulum(400)).await;

    // PENDING: paused at once, without running; resumed back into the queue.
    let paused = pause(&mut client, &queued).await.expect("pause pending");
    assert!(is(&paused, pb::JobState::Paused), "{paused:?}");
    assert_eq!(paused.reason, "paused by request before it ran");
    let resumed = resume(&mut client, &queued).await.expect("resume");
    assert!(is(&resumed, pb::JobState::Pending), "{resumed:?}");
    let again = resume(&mut client, &queued)
        .await
        .expect("resume a pending job");
    assert!(is(&again, pb::JobState::Pending), "returned as it is");

    // PAUSED, then stopped: an end, which neither pause nor resume undoes.
    pause(&mut client, &queued).await.expect("pause");
    let stopped = stop(&mut client, &queued).await.expect("stop paused");
    assert!(is(&stopped, pb::JobState::Stopped), "{stopped:?}");
    assert_eq!(stopped.reason, "stopped by request while paused");
    assert!(stopped.ended_at.is_some());
    for status in [
        pause(&mut client, &queued)
            .await
            .expect_err("pause stopped"),
        resume(&mut client, &queued)
            .await
            .expect_err("resume stopped"),
    ] {
        assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
        assert!(
            status.message().contains("already ended STOPPED"),
            "{status:?}"
        );
    }

    // RUNNING: resume leaves it alone; pause waits for its checkpoint and frees the slot.
    let running = resume(&mut client, &busy).await.expect("resume running");
    assert!(is(&running, pb::JobState::Running));
    let paused = pause(&mut client, &busy).await.expect("pause running");
    assert!(is(&paused, pb::JobState::Paused), "{paused:?}");
    let resumed = resume(&mut client, &busy).await.expect("resume at once");
    assert!(!is(&resumed, pb::JobState::Paused), "{resumed:?}");
    wait_for(&mut client, &busy, Duration::from_secs(30), |j| {
        is(j, pb::JobState::Running) && j.steps_done > paused.steps_done
    })
    .await;
    // A job that ran, resumed while another holds the slot, waits in the queue: a pause or a
    // stop there says so, not "before it ran" (found by api_fuzz).
    pause(&mut client, &busy).await.expect("pause running");
    let holder = start(&mut client, sac_pendulum(1_000_000)).await;
    wait_for(&mut client, &holder, Duration::from_secs(30), |j| {
        is(j, pb::JobState::Running)
    })
    .await;
    let waiting = resume(&mut client, &busy)
        .await
        .expect("resume into the queue");
    assert!(is(&waiting, pb::JobState::Pending), "{waiting:?}");
    let paused = pause(&mut client, &busy).await.expect("pause queued");
    assert_eq!(paused.reason, "paused by request while waiting to resume");
    resume(&mut client, &busy).await.expect("resume again");
    let stopped = stop(&mut client, &busy).await.expect("stop");
    assert!(is(&stopped, pb::JobState::Stopped), "{stopped:?}");
    assert_eq!(stopped.reason, "stopped by request while waiting to resume");
    stop(&mut client, &holder).await.expect("stop the holder");

    let missing = pause(&mut client, "job-999")
        .await
        .expect_err("unknown job");
    assert_eq!(missing.code(), Code::NotFound);
    let bad = resume(&mut client, "nonsense").await.expect_err("bad id");
    assert_eq!(bad.code(), Code::InvalidArgument);
}

/// A resumed job waits PENDING while its runner restores the checkpoint, already out of the
/// queue; a pause then waits for it to be PAUSED, as for a RUNNING job. (Found by api_fuzz:
/// the pause was answered PENDING at once with the pause under way, and a ResumeJob after
/// it was refused "still pausing".)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pause_of_a_job_restoring_its_checkpoint_answers_once_paused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    // Wide networks, so that the restore takes a while; paused before its first gradient step.
    let mut spec = sac_pendulum(1_000_000);
    spec.hyperparams
        .insert("net_arch".into(), list(&[1024.0, 1024.0]));
    let id = start(&mut client, spec).await;
    wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        is(j, pb::JobState::Running) && j.steps_done > 0
    })
    .await;
    let first = pause(&mut client, &id).await.expect("pause running");
    assert!(is(&first, pb::JobState::Paused), "{first:?}");
    for round in 0..3 {
        let resumed = resume(&mut client, &id).await.expect("resume");
        assert!(is(&resumed, pb::JobState::Pending), "{round}: {resumed:?}");
        // Out of the queue once the last runner has freed the slot; the restore takes longer.
        tokio::time::sleep(Duration::from_millis(10)).await;
        let paused = pause(&mut client, &id).await.expect("pause restoring");
        assert!(is(&paused, pb::JobState::Paused), "{round}: {paused:?}");
        assert!(paused.reason.starts_with("paused by request"), "{paused:?}");
    }
    let resumed = resume(&mut client, &id).await.expect("resume once paused");
    assert!(!is(&resumed, pb::JobState::Paused), "{resumed:?}");
    let stopped = stop(&mut client, &id).await.expect("stop");
    assert!(is(&stopped, pb::JobState::Stopped), "{stopped:?}");
}

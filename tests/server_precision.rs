//! `precision` over real gRPC: `"auto"` resolves by the CPU in `resolved_hyperparams`; on a
//! server without AMX-BF16 (`DOJO_AMX=off` makes one of this machine) `"bf16"` is
//! INVALID_ARGUMENT naming why, and a job whose checkpoint was written in bf16 fails at its
//! resume with that reason rather than going on in f32.

mod server_common;

use std::time::Duration;

use dojo::nn::detect_amx;
use dojo::server::pb;
use prost_types::value::Kind;
use server_common::*;
use tonic::Code;

/// The small SAC spec with `precision` set.
fn spec(precision: &str, steps: u64) -> pb::JobSpec {
    let mut spec = sac_pendulum(steps);
    spec.hyperparams.insert("precision".into(), text(precision));
    spec
}

/// The job's resolved `precision`.
fn precision(job: &pb::Job) -> String {
    match resolved(job, "precision") {
        Kind::StringValue(p) => p,
        other => panic!("precision of {}: {other:?}", job.job_id),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_amx_bf16_is_refused_by_name_and_auto_is_f32() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start_with_env(dir.path(), &[], &[("DOJO_AMX", "off")]);
    let mut client = server.client().await;
    let refused = client
        .start_job(pb::StartJobRequest {
            spec: Some(spec("bf16", 1000)),
            ..Default::default()
        })
        .await
        .expect_err("bf16 without AMX");
    assert_eq!(refused.code(), Code::InvalidArgument, "{refused:?}");
    let message = refused.message();
    for needle in ["precision", "\"bf16\"", "AMX-BF16", "DOJO_AMX=off"] {
        assert!(message.contains(needle), "{needle} not in {message:?}");
    }
    let id = start(&mut client, spec("auto", 1000)).await;
    assert_eq!(precision(&state(&mut client, &id).await), "f32");
    server.terminate();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bf16_job_resumes_in_bf16_or_fails_saying_why() {
    if let Err(reason) = detect_amx() {
        println!("SKIPPED a_bf16_job_resumes_in_bf16_or_fails_saying_why: {reason}");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let id = start(&mut client, spec("auto", 200_000)).await;
    let job = wait_for(&mut client, &id, Duration::from_secs(120), |j| {
        j.checkpoint_step > 0
    })
    .await;
    assert_eq!(precision(&job), "bf16");
    server.kill9();

    // The same data on a server without AMX: the job cannot go on in the precision its
    // checkpoint was written in, and says so instead of silently training in f32.
    let server = Server::start_with_env(dir.path(), &[], &[("DOJO_AMX", "off")]);
    let mut client = server.client().await;
    let job = wait_for(&mut client, &id, Duration::from_secs(60), ended).await;
    assert!(is(&job, pb::JobState::Failed), "{job:?}");
    for needle in ["precision", "bf16", "DOJO_AMX=off"] {
        assert!(
            job.reason.contains(needle),
            "{needle} not in {:?}",
            job.reason
        );
    }
    server.terminate();
}

//! End to end over real gRPC: a checkpoint or a served policy file changed on disk after it was
//! written is refused with its file named, and no other job is affected.
//!
//! The damage is a few flipped bits in the tensor data, which leaves the file well formed: only
//! the checksum in its header can tell.

mod server_common;

use std::path::Path;
use std::time::Duration;

use dojo::server::pb;
use server_common::*;
use tonic::Code;

/// Where the tensor data of the safetensors file starting at `at` of `bytes` begins.
fn tensor_data(bytes: &[u8], at: usize) -> usize {
    let len: [u8; 8] = bytes[at..at + 8].try_into().unwrap();
    at + 8 + usize::try_from(u64::from_le_bytes(len)).unwrap()
}

/// Flips one bit in the middle of the file's tensor data and one in its last byte.
fn flip_bits(path: &Path, data: impl Fn(&[u8]) -> usize) {
    let mut bytes = std::fs::read(path).unwrap();
    let start = data(&bytes);
    assert!(start < bytes.len(), "{} has tensor data", path.display());
    let middle = start + (bytes.len() - start) / 2;
    bytes[middle] ^= 0x10;
    *bytes.last_mut().unwrap() ^= 0x01;
    std::fs::write(path, bytes).unwrap();
}

fn ended(job: &pb::Job) -> bool {
    job.state != pb::JobState::Running as i32 && job.state != pb::JobState::Pending as i32
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupted_checkpoint_fails_its_job_and_the_other_job_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--max-jobs", "2"]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(12_000);
    spec.checkpoint_every_steps = 1000;
    let doomed = start(&mut client, spec.clone()).await;
    let healthy = start(&mut client, spec).await;
    for id in [&doomed, &healthy] {
        wait_for(&mut client, id, Duration::from_secs(60), |j| {
            j.checkpoint_step >= 1000
        })
        .await;
    }
    // SIGTERM: both jobs checkpoint and stay RUNNING, to resume at the next start.
    tokio::task::spawn_blocking(move || server.terminate())
        .await
        .unwrap();
    let ckpt = latest_checkpoint(dir.path(), 1);
    flip_bits(&ckpt, |b| tensor_data(b, 0));
    let name = ckpt
        .strip_prefix(dir.path())
        .expect("in the data directory")
        .display()
        .to_string();

    let server = Server::start(dir.path(), &["--max-jobs", "2"]);
    let mut client = server.client().await;
    let failed = wait_for(&mut client, &doomed, Duration::from_secs(60), ended).await;
    assert_eq!(failed.state, pb::JobState::Failed as i32, "{failed:?}");
    for word in [name.as_str(), "corrupt", "checksum"] {
        assert!(
            failed.reason.contains(word),
            "{word:?} in {:?}",
            failed.reason
        );
    }

    let done = wait_for(&mut client, &healthy, Duration::from_secs(120), ended).await;
    assert_eq!(done.state, pb::JobState::Succeeded as i32, "{done:?}");
    let events = stream_all(&mut client, &healthy, 0).await;
    let resumed = events.iter().any(|e| {
        matches!(&e.event, Some(pb::metric_event::Event::StateChange(s))
            if s.reason.starts_with("resumed from checkpoint at step"))
    });
    assert!(resumed, "the healthy job resumed from its checkpoint");
    check_episodes(&episodes(&events), 60);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupted_policy_file_makes_act_internal_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let id = start(&mut client, sac_pendulum(1000)).await;
    let job = wait_for(&mut client, &id, Duration::from_secs(60), ended).await;
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
    tokio::task::spawn_blocking(move || server.terminate())
        .await
        .unwrap();
    // `[u64 JSON length][JSON][safetensors]`: the weights follow the two headers.
    let policy = dir.path().join("jobs/1/current.policy");
    flip_bits(&policy, |b| tensor_data(b, tensor_data(b, 0)));

    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let status = client
        .act(pb::ActRequest {
            job_id: id.clone(),
            observation: vec![0.0, 1.0, 0.5],
            policy: pb::PolicyChoice::Current as i32,
            ..Default::default()
        })
        .await
        .expect_err("a corrupt policy file");
    assert_eq!(status.code(), Code::Internal, "{status:?}");
    for word in ["jobs/1/current.policy", "corrupt", "checksum"] {
        assert!(status.message().contains(word), "{word:?} in {status:?}");
    }
}

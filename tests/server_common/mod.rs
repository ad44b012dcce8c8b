//! Shared helpers of the end-to-end server tests: a real `dojo serve` process on loopback
//! and a client for it.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use dojo::server::pb::{self, dojo_service_client::DojoServiceClient};
use prost_types::{Value, value::Kind};
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::transport::Channel;

/// A `dojo serve` child process.
pub struct Server {
    /// The process.
    pub child: Child,
    /// `http://127.0.0.1:PORT`.
    pub url: String,
    /// `127.0.0.1:PORT`.
    pub addr: String,
    /// Its data directory.
    pub data_dir: PathBuf,
}

impl Server {
    /// Starts `dojo serve` on a free port with `data_dir` and extra arguments.
    pub fn start(data_dir: &Path, extra: &[&str]) -> Server {
        Self::start_with_env(data_dir, extra, &[])
    }

    /// [`Server::start`] with environment variables set for the server process.
    pub fn start_with_env(data_dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_dojo"))
            .args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
            .arg(data_dir)
            .args(extra)
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn dojo serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("read banner");
        let addr = line
            .split_whitespace()
            .nth(3)
            .unwrap_or_else(|| panic!("unexpected banner {line:?}"))
            .to_owned();
        Server {
            child,
            url: format!("http://{addr}"),
            addr,
            data_dir: data_dir.to_owned(),
        }
    }

    /// A client connected to the server.
    pub async fn client(&self) -> DojoServiceClient<Channel> {
        DojoServiceClient::connect(self.url.clone())
            .await
            .expect("connect")
    }

    /// SIGKILL, and wait for the process to be gone.
    pub fn kill9(mut self) {
        self.child.kill().expect("kill");
        self.child.wait().expect("wait");
    }

    /// SIGTERM, and wait for a clean exit.
    pub fn terminate(mut self) {
        let pid = self.child.id().to_string();
        let status = Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .expect("kill -TERM");
        assert!(status.success());
        let status = self.child.wait().expect("wait");
        assert!(status.success(), "dojo serve exited with {status}");
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A number Value.
pub fn num(x: f64) -> Value {
    Value {
        kind: Some(Kind::NumberValue(x)),
    }
}

/// A string Value.
pub fn text(s: &str) -> Value {
    Value {
        kind: Some(Kind::StringValue(s.to_owned())),
    }
}

/// A boolean Value.
pub fn boolean(b: bool) -> Value {
    Value {
        kind: Some(Kind::BoolValue(b)),
    }
}

/// A list of numbers Value.
pub fn list(xs: &[f64]) -> Value {
    Value {
        kind: Some(Kind::ListValue(prost_types::ListValue {
            values: xs.iter().map(|&x| num(x)).collect(),
        })),
    }
}

/// A small SAC Pendulum job (64x64 networks, batch 64) of `steps` steps.
pub fn sac_pendulum(steps: u64) -> pb::JobSpec {
    pb::JobSpec {
        name: "test".into(),
        env_id: "Pendulum-v1".into(),
        algo: "sac".into(),
        hyperparams: [
            ("net_arch".to_owned(), list(&[64.0, 64.0])),
            ("batch_size".to_owned(), num(64.0)),
            ("learning_starts".to_owned(), num(500.0)),
            ("buffer_size".to_owned(), num(20_000.0)),
        ]
        .into_iter()
        .collect(),
        seed: 7,
        total_steps: steps,
        ..Default::default()
    }
}

/// Starts a job and returns its id.
pub async fn start(client: &mut DojoServiceClient<Channel>, spec: pb::JobSpec) -> String {
    client
        .start_job(pb::StartJobRequest {
            spec: Some(spec),
            ..Default::default()
        })
        .await
        .expect("start job")
        .into_inner()
        .job_id
}

/// Every event of a job's stream from `from_episode` to its end.
pub async fn stream_all(
    client: &mut DojoServiceClient<Channel>,
    job_id: &str,
    from_episode: u64,
) -> Vec<pb::MetricEvent> {
    try_stream_all(client, job_id, from_episode)
        .await
        .expect("stream")
}

/// [`stream_all`], or the status the stream ended with.
pub async fn try_stream_all(
    client: &mut DojoServiceClient<Channel>,
    job_id: &str,
    from_episode: u64,
) -> Result<Vec<pb::MetricEvent>, tonic::Status> {
    let request = pb::StreamMetricsRequest {
        job_id: job_id.into(),
        from_episode,
        after_sequence: 0,
    };
    let mut stream = client.stream_metrics(request).await?.into_inner();
    let mut out = Vec::new();
    while let Some(e) = stream.message().await? {
        out.push(e);
    }
    Ok(out)
}

/// A resolved hyperparameter of `job`.
pub fn resolved(job: &pb::Job, name: &str) -> Kind {
    job.resolved_hyperparams
        .as_ref()
        .and_then(|s| s.fields.get(name))
        .and_then(|v| v.kind.clone())
        .unwrap_or_else(|| panic!("{name} in {job:?}"))
}

/// Whether `job` is in `state`.
pub fn is(job: &pb::Job, state: pb::JobState) -> bool {
    job.state == state as i32
}

/// Whether `job` has ended: SUCCEEDED, STOPPED or FAILED (a PAUSED job has not).
pub fn ended(job: &pb::Job) -> bool {
    [
        pb::JobState::Succeeded,
        pb::JobState::Stopped,
        pb::JobState::Failed,
    ]
    .iter()
    .any(|&s| is(job, s))
}

/// The steps of the checkpoint events among `events`.
pub fn checkpoint_steps(events: &[pb::MetricEvent]) -> Vec<u64> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(pb::metric_event::Event::Checkpoint(c)) => Some(c.total_steps),
            _ => None,
        })
        .collect()
}

/// The reasons of the state changes among `events`, in order.
pub fn reasons(events: &[pb::MetricEvent]) -> Vec<String> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(pb::metric_event::Event::StateChange(s)) => Some(s.reason.clone()),
            _ => None,
        })
        .collect()
}

/// The episode events among `events`.
pub fn episodes(events: &[pb::MetricEvent]) -> Vec<pb::EpisodeEvent> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(pb::metric_event::Event::Episode(m)) => Some(m.clone()),
            _ => None,
        })
        .collect()
}

/// The job's state.
pub async fn state(client: &mut DojoServiceClient<Channel>, job_id: &str) -> pb::Job {
    client
        .get_job(pb::GetJobRequest {
            job_id: job_id.into(),
        })
        .await
        .expect("get job")
        .into_inner()
}

/// Polls until `done(job)` or `timeout`.
pub async fn wait_for(
    client: &mut DojoServiceClient<Channel>,
    job_id: &str,
    timeout: Duration,
    done: impl Fn(&pb::Job) -> bool,
) -> pb::Job {
    let t0 = Instant::now();
    loop {
        let job = state(client, job_id).await;
        if done(&job) {
            return job;
        }
        assert!(
            t0.elapsed() < timeout,
            "timed out waiting on {job_id}: {job:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Checks that episodes are 1..=n, once each, in order, with their fields filled.
pub fn check_episodes(eps: &[pb::EpisodeEvent], n: u64) {
    assert_eq!(eps.len() as u64, n, "episode count");
    for (i, e) in eps.iter().enumerate() {
        assert_eq!(e.episode, i as u64 + 1, "episode order");
        assert_eq!(e.length, 200, "Pendulum episodes are 200 steps");
        assert_eq!(e.total_steps, 200 * e.episode);
        assert!(e.episode_return.is_finite() && e.episode_return < 0.0);
        assert!(e.mean_100.is_finite() && e.best_return >= e.episode_return);
        assert!(e.steps_per_sec > 0.0);
        if e.total_steps > 600 {
            assert!(
                e.losses.keys().any(|k| k.starts_with("losses/")),
                "losses filled once learning started: {e:?}"
            );
        }
    }
}

/// Raw request bytes in, raw reply bytes out: a client that can send what no generated
/// client would (with `tonic::client::Grpc`).
#[derive(Clone, Copy, Default)]
pub struct RawCodec;

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;

    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }

    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;

    fn encode(&mut self, item: Vec<u8>, buf: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        use prost::bytes::BufMut;
        buf.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        use prost::bytes::Buf;
        let mut out = vec![0; buf.remaining()];
        buf.copy_to_slice(&mut out);
        Ok(Some(out))
    }
}

/// The checkpoint files of job number `job` in `data_dir`, by step, oldest first.
pub fn checkpoint_files(data_dir: &Path, job: u64) -> Vec<(u64, PathBuf)> {
    let dir = data_dir.join(format!("jobs/{job}/checkpoints"));
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<(u64, PathBuf)> = entries
        .map(|e| e.expect("a directory entry").path())
        .filter_map(|path| {
            let name = path.file_name()?.to_str()?;
            let step = name.strip_prefix("step-")?.strip_suffix(".safetensors")?;
            Some((step.parse().ok()?, path))
        })
        .collect();
    files.sort();
    files
}

/// The latest checkpoint file of job number `job` in `data_dir`.
pub fn latest_checkpoint(data_dir: &Path, job: u64) -> PathBuf {
    checkpoint_files(data_dir, job)
        .pop()
        .unwrap_or_else(|| panic!("job {job} has no checkpoint in {}", data_dir.display()))
        .1
}

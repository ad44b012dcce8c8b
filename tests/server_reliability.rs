//! End to end over real gRPC, one test per defect an outside probe of `dojo serve` found
//! (issue 12): cadences that multi-step units skipped, stops that could not reach inside a long
//! unit or evaluation, streams of ended jobs that hung, jobs that hung when the disk filled,
//! submissions that started out of order, and retried submissions that created a job twice.

mod server_common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use dojo::server::pb;
use server_common::*;
use tonic::Code;

/// The stop bound for a job whose unit outlasts the grace: the 1 s grace, one interruption
/// interval (well under a second at the 64 GFLOP step bound), the checkpoint, and margin for a
/// loaded CI machine.
const STOP_BOUND: Duration = Duration::from_secs(4);

fn ended(job: &pb::Job) -> bool {
    !is(job, pb::JobState::Pending) && !is(job, pb::JobState::Running)
}

fn evaluation_steps(events: &[pb::MetricEvent]) -> Vec<u64> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(pb::metric_event::Event::Evaluation(m)) => Some(m.total_steps),
            _ => None,
        })
        .collect()
}

/// A Pendulum-v1 job of `algo` with `hyperparams`, for `total_steps`.
fn pendulum(
    algo: &str,
    hyperparams: &[(&str, prost_types::Value)],
    total_steps: u64,
) -> pb::JobSpec {
    pb::JobSpec {
        env_id: "Pendulum-v1".into(),
        algo: algo.into(),
        hyperparams: hyperparams
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect(),
        total_steps,
        ..Default::default()
    }
}

/// StopJob, timed: the job it returns and how long the call took.
async fn stop_timed(
    client: &mut pb::dojo_service_client::DojoServiceClient<tonic::transport::Channel>,
    id: &str,
) -> (pb::Job, Duration) {
    let t0 = Instant::now();
    let job = client
        .stop_job(pb::StopJobRequest { job_id: id.into() })
        .await
        .expect("stop")
        .into_inner();
    (job, t0.elapsed())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ppo_job_evaluates_and_checkpoints_whenever_a_unit_crosses_the_cadence() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    // The Pendulum preset: 4 envs x 1024 steps, so units end at multiples of 4096, which
    // land on a multiple of 10000 only at 2,560,000.
    let spec = pb::JobSpec {
        seed: 3,
        eval_every_steps: 10_000,
        eval_episodes: 2,
        checkpoint_every_steps: 10_000,
        ..pendulum("ppo", &[], 45_000)
    };
    let id = start(&mut client, spec).await;
    let events = stream_all(&mut client, &id, 0).await;
    assert_eq!(
        evaluation_steps(&events),
        [12_288, 20_480, 32_768, 40_960],
        "one evaluation per crossed multiple of 10000"
    );
    // The same crossings, then the checkpoint of the budget's end.
    assert_eq!(
        checkpoint_steps(&events),
        [12_288, 20_480, 32_768, 40_960, 45_056]
    );
    let job = state(&mut client, &id).await;
    assert!(is(&job, pb::JobState::Succeeded), "{job:?}");
    assert_eq!(job.last_evaluation.map(|e| e.total_steps), Some(40_960));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_and_sigterm_reach_inside_a_long_ppo_unit() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    // One unit is 8192 rollout steps and 20 epochs of 4 minibatches of 2048 rows through
    // 1024x1024 networks: some 25 GFLOP a minibatch, tens of seconds a unit.
    let spec = pendulum(
        "ppo",
        &[
            ("net_arch", list(&[1024.0, 1024.0])),
            ("n_steps", num(2048.0)),
            ("batch_size", num(2048.0)),
            ("n_epochs", num(20.0)),
        ],
        1_000_000,
    );
    let id = start(&mut client, spec.clone()).await;
    wait_for(&mut client, &id, Duration::from_secs(30), |j| {
        is(j, pb::JobState::Running)
    })
    .await;
    // Well past building the learner (milliseconds, or a second on a loaded machine), well
    // inside the first unit.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let (job, took) = stop_timed(&mut client, &id).await;
    println!("stop inside a long PPO unit took {took:?}");
    assert!(is(&job, pb::JobState::Stopped), "{job:?}");
    assert!(took < STOP_BOUND, "StopJob took {took:?}");
    assert!(job.reason.contains("abandoned"), "{}", job.reason);
    assert_eq!(job.steps_done, 0, "the unit never finished");
    // Act still answers, from the policy published when the job started.
    let act = client
        .act(pb::ActRequest {
            job_id: id.clone(),
            observation: vec![1.0, 0.0, 0.0],
            ..Default::default()
        })
        .await
        .expect("act");
    assert_eq!(act.into_inner().action.len(), 1);

    // SIGTERM during such a unit: the server exits within the bound, and the job resumes.
    let second = start(&mut client, spec).await;
    wait_for(&mut client, &second, Duration::from_secs(30), |j| {
        is(j, pb::JobState::Running)
    })
    .await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let t0 = Instant::now();
    tokio::task::spawn_blocking(move || server.terminate())
        .await
        .unwrap();
    let took = t0.elapsed();
    println!("SIGTERM inside a long PPO unit took {took:?}");
    assert!(took < STOP_BOUND, "shutdown took {took:?}");
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    // Until its runner records the restart, the job shows the RUNNING record it was stored
    // with ("started"): wait for the runner's own.
    let job = wait_for(&mut client, &second, Duration::from_secs(30), |j| {
        is(j, pb::JobState::Running) && j.reason != "started"
    })
    .await;
    assert!(job.reason.contains("restarted"), "{}", job.reason);
    let (job, took) = stop_timed(&mut client, &second).await;
    assert!(is(&job, pb::JobState::Stopped) && took < STOP_BOUND);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_while_a_wide_learner_is_built_ends_the_job_within_the_bound() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    // PPO's orthogonal initialisation of two 1536x1536 layers takes seconds, inside Mlp::new
    // where no interruption point reaches.
    let spec = pendulum("ppo", &[("net_arch", list(&[1536.0, 1536.0]))], 100_000);
    let id = start(&mut client, spec).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    let (job, took) = stop_timed(&mut client, &id).await;
    println!("stop while building a wide learner took {took:?}");
    assert!(is(&job, pb::JobState::Stopped), "{job:?}");
    assert!(took < STOP_BOUND, "StopJob took {took:?}");
    assert!(job.reason.contains("being built"), "{}", job.reason);
    // It never had a policy, and says so.
    let act = client
        .act(pb::ActRequest {
            job_id: id.clone(),
            observation: vec![1.0, 0.0, 0.0],
            ..Default::default()
        })
        .await
        .expect_err("no policy");
    assert_eq!(act.code(), Code::FailedPrecondition, "{act:?}");
    assert!(act.message().contains("no policy"), "{act:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_during_a_long_evaluation_checkpoints_the_untouched_learner() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    // 1000 episodes of 200 steps through a 1024x1024 actor: tens of seconds.
    let hyperparams = [
        ("net_arch", list(&[1024.0, 1024.0])),
        ("learning_starts", num(1000.0)),
        ("buffer_size", num(2000.0)),
    ];
    let spec = pb::JobSpec {
        eval_every_steps: 200,
        eval_episodes: 1000,
        ..pendulum("sac", &hyperparams, 2000)
    };
    let id = start(&mut client, spec).await;
    wait_for(&mut client, &id, Duration::from_secs(30), |j| {
        j.steps_done >= 200
    })
    .await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let (job, took) = stop_timed(&mut client, &id).await;
    println!("stop during a long evaluation took {took:?}");
    assert!(is(&job, pb::JobState::Stopped), "{job:?}");
    assert!(took < STOP_BOUND, "StopJob took {took:?}");
    assert_eq!(job.reason, "stopped by request");
    // The evaluation was abandoned; the learner it left untouched is the checkpoint.
    assert_eq!(job.checkpoint_step, 200);
    let events = stream_all(&mut client, &id, 0).await;
    assert_eq!(evaluation_steps(&events), Vec::<u64>::new());
    assert_eq!(checkpoint_steps(&events), [200]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_resumed_at_or_past_the_end_of_an_ended_job_ends_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let id = start(&mut client, sac_pendulum(400)).await;
    let events = stream_all(&mut client, &id, 0).await;
    let last = events.last().expect("events").sequence;
    for after in [last, last + 1, u64::MAX] {
        let request = pb::StreamMetricsRequest {
            job_id: id.clone(),
            from_episode: 0,
            after_sequence: after,
        };
        let read = async {
            let mut stream = client.stream_metrics(request).await?.into_inner();
            let mut n = 0;
            while stream.message().await?.is_some() {
                n += 1;
            }
            Ok::<_, tonic::Status>(n)
        };
        let sent = tokio::time::timeout(Duration::from_secs(2), read)
            .await
            .unwrap_or_else(|_| panic!("the stream after {after} did not end"))
            .expect("stream");
        assert_eq!(sent, 0, "after_sequence {after}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_submissions_run_in_id_order() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let url = server.url.clone();
    // Thirty clients at once; with one slot, the jobs must run one after another by id.
    let calls = (0..30).map(|i| {
        let url = url.clone();
        tokio::spawn(async move {
            let mut c = pb::dojo_service_client::DojoServiceClient::connect(url)
                .await
                .expect("connect");
            let mut spec = sac_pendulum(1000);
            spec.name = format!("order-{i}");
            // No learning (learning_starts past the budget): a few milliseconds each.
            spec.hyperparams
                .insert("learning_starts".into(), num(5000.0));
            start(&mut c, spec).await
        })
    });
    let mut ids = Vec::new();
    for call in calls {
        ids.push(call.await.expect("task"));
    }
    let mut client = server.client().await;
    let mut jobs = Vec::new();
    for id in &ids {
        jobs.push(wait_for(&mut client, id, Duration::from_secs(60), ended).await);
    }
    jobs.sort_by_key(|j| j.job_id.trim_start_matches("job-").parse::<u64>().unwrap());
    let ms = |t: &Option<prost_types::Timestamp>| {
        let t = t.as_ref().expect("timestamp");
        t.seconds * 1000 + i64::from(t.nanos) / 1_000_000
    };
    for pair in jobs.windows(2) {
        assert!(
            ms(&pair[1].started_at) >= ms(&pair[0].ended_at),
            "{} started before {} ended",
            pair[1].job_id,
            pair[0].job_id
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_id_creates_one_job_however_often_it_is_sent() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let request = pb::StartJobRequest {
        spec: Some(sac_pendulum(400)),
        request_id: "2f1c9a7e-retry".into(),
    };
    let calls = (0..8).map(|_| {
        let (url, request) = (server.url.clone(), request.clone());
        tokio::spawn(async move {
            let mut c = pb::dojo_service_client::DojoServiceClient::connect(url)
                .await
                .expect("connect");
            c.start_job(request)
                .await
                .expect("start")
                .into_inner()
                .job_id
        })
    });
    let mut ids = Vec::new();
    for call in calls {
        ids.push(call.await.expect("task"));
    }
    assert!(ids.iter().all(|id| *id == ids[0]), "{ids:?}");
    let mut client = server.client().await;
    let all = client
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .expect("list")
        .into_inner();
    assert_eq!(all.jobs.len(), 1);
    // The key survives a restart (it is in the job's record), and another spec is refused.
    server.kill9();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let again = client.start_job(request.clone()).await.expect("start");
    assert_eq!(again.into_inner().job_id, ids[0]);
    let mut other = request;
    other.spec.as_mut().unwrap().seed = 8;
    let refused = client.start_job(other).await.expect_err("another spec");
    assert_eq!(refused.code(), Code::AlreadyExists, "{refused:?}");
    assert!(refused.message().contains(&ids[0]), "{}", refused.message());
    for bad in ["", " ", "a b", &"k".repeat(129), "\u{e9}"] {
        let request = pb::StartJobRequest {
            spec: Some(sac_pendulum(400)),
            request_id: bad.into(),
        };
        let result = client.start_job(request).await;
        if bad.is_empty() {
            result.expect("an empty request_id means none");
        } else {
            let status = result.expect_err("a malformed request_id");
            assert_eq!(status.code(), Code::InvalidArgument, "{bad:?}: {status:?}");
            assert!(status.message().starts_with("request_id"), "{status:?}");
        }
    }
}

/// A tmpfs of `mb` megabytes mounted at `dir` (unmounted on drop), or why not.
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, mb: u32) -> Result<Tmpfs, String> {
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mb}m"), "tmpfs"])
            .arg(dir)
            .output()
            .map_err(|e| format!("cannot run mount: {e}"))?;
        if out.status.success() {
            Ok(Tmpfs(dir.to_owned()))
        } else {
            Err(String::from_utf8_lossy(&out.stderr).trim().to_owned())
        }
    }

    /// Fills the file system: a file grown until the disk refuses more.
    fn fill(&self) -> std::path::PathBuf {
        use std::io::Write;
        let path = self.0.join("filler");
        let mut f = std::fs::File::create(&path).expect("filler");
        let block = vec![0u8; 64 << 10];
        while f.write_all(&block).is_ok() {}
        // Whatever partial block fits.
        while f.write_all(&block[..4096]).is_ok() {}
        let _ = f.write_all(&[0]);
        path
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_fails_the_running_job_at_once_and_records_it_when_space_returns() {
    let mount_point = tempfile::tempdir().unwrap();
    let disk = match Tmpfs::mount(mount_point.path(), 16) {
        Ok(disk) => disk,
        Err(why) => {
            println!(
                "SKIPPED a_full_disk_fails_the_running_job_at_once_and_records_it_when_space_\
                 returns: cannot mount a tmpfs here ({why}); it needs root or CAP_SYS_ADMIN"
            );
            return;
        }
    };
    let data = mount_point.path().join("data");
    let server = Server::start(&data, &[]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(10_000_000);
    spec.checkpoint_every_steps = 1000;
    let id = start(&mut client, spec).await;
    wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.checkpoint_step >= 1000
    })
    .await;
    let mut watcher = client
        .stream_metrics(pb::StreamMetricsRequest {
            job_id: id.clone(),
            from_episode: 0,
            after_sequence: 0,
        })
        .await
        .expect("stream")
        .into_inner();
    let filler = disk.fill();

    // In memory and in the open stream: FAILED at once, INTERNAL naming the store.
    let job = wait_for(&mut client, &id, Duration::from_secs(30), ended).await;
    assert!(is(&job, pb::JobState::Failed), "{job:?}");
    assert!(job.reason.contains("store"), "{}", job.reason);
    let end = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            match watcher.message().await {
                Ok(Some(_)) => continue,
                Ok(None) => return None,
                Err(status) => return Some(status),
            }
        }
    })
    .await
    .expect("the stream ends");
    let status = end.expect("the stream ends with an error, not a recorded end");
    assert_eq!(status.code(), Code::Internal, "{status:?}");
    assert!(status.message().contains("store"), "{status:?}");
    // Reads still work.
    client
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .expect("list on a full disk");

    // Space returns: the end is recorded, and a new stream replays it from the store.
    std::fs::remove_file(&filler).unwrap();
    let recorded = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            // Until then, a stream ends with the store's error after the recorded history.
            if let Ok(events) = try_stream_all(&mut client, &id, 0).await
                && let Some(pb::metric_event::Event::StateChange(s)) =
                    events.last().and_then(|e| e.event.clone())
                && s.state == pb::JobState::Failed as i32
            {
                return s.reason;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    })
    .await
    .expect("the end is recorded once space returns");
    assert!(recorded.contains("could not record"), "{recorded}");

    // A server started on a full disk serves reads (and refuses writes by naming the store).
    server.terminate();
    let filler = disk.fill();
    let server = Server::start(&data, &[]);
    let mut client = server.client().await;
    let job = state(&mut client, &id).await;
    assert!(is(&job, pb::JobState::Failed), "{job:?}");
    let events = stream_all(&mut client, &id, 0).await;
    assert!(!events.is_empty());
    let refused = client
        .start_job(pb::StartJobRequest {
            spec: Some(sac_pendulum(400)),
            ..Default::default()
        })
        .await
        .expect_err("no space for a job");
    assert_eq!(refused.code(), Code::Internal, "{refused:?}");
    assert!(refused.message().contains("store"), "{refused:?}");
    server.kill9();
    let _ = std::fs::remove_file(filler);
}

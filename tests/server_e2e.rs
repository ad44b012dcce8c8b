//! End to end: a real `dojo serve` on loopback, driven over gRPC.

mod server_common;

use std::time::{Duration, Instant};

use dojo::server::pb::{self, metric_event::Event as E};
use server_common::*;
use tonic::Code;

fn state_changes(events: &[pb::MetricEvent]) -> Vec<(i32, String)> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::StateChange(s)) => Some((s.state, s.reason.clone())),
            _ => None,
        })
        .collect()
}

fn check_sequences(events: &[pb::MetricEvent]) {
    for (i, e) in events.iter().enumerate() {
        assert_eq!(e.sequence, i as u64 + 1, "sequence numbers without gaps");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_streams_to_succeeded_and_replays_identically() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(4000);
    spec.eval_every_steps = 2000;
    spec.eval_episodes = 2;
    spec.checkpoint_every_steps = 2000;
    let id = start(&mut client, spec).await;

    let live = stream_all(&mut client, &id, 0).await;
    check_sequences(&live);
    check_episodes(&episodes(&live), 20);
    let evals: Vec<_> = live
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::Evaluation(v)) => Some(*v),
            _ => None,
        })
        .collect();
    assert_eq!(
        evals.iter().map(|v| v.total_steps).collect::<Vec<_>>(),
        [2000, 4000]
    );
    assert!(evals.iter().all(|v| v.episodes == 2 && v.mean_return < 0.0));
    let checkpoints = live
        .iter()
        .filter(|e| matches!(e.event, Some(E::Checkpoint(_))))
        .count();
    assert_eq!(checkpoints, 2, "at 2000 and 4000 steps");
    let states = state_changes(&live);
    assert_eq!(states.first().unwrap().0, pb::JobState::Pending as i32);
    assert_eq!(states[1], (pb::JobState::Running as i32, "started".into()));
    assert_eq!(
        states.last().unwrap(),
        &(
            pb::JobState::Succeeded as i32,
            "budget of 4000 steps spent".into()
        )
    );

    let replay = stream_all(&mut client, &id, 0).await;
    assert_eq!(replay, live, "the replay is identical");
    let from_five = stream_all(&mut client, &id, 5).await;
    assert_eq!(episodes(&from_five).first().unwrap().episode, 5);
    assert_eq!(episodes(&from_five).len(), 16);

    let job = state(&mut client, &id).await;
    assert_eq!(job.state, pb::JobState::Succeeded as i32);
    assert_eq!((job.steps_done, job.episodes_done), (4000, 20));
    assert_eq!(job.checkpoint_step, 4000);
    assert!(job.ended_at.is_some() && job.started_at.is_some());
    let resolved = job.resolved_hyperparams.unwrap();
    assert!(
        resolved.fields.contains_key("learning_rate"),
        "defaults resolved"
    );

    for policy in [pb::PolicyChoice::Current, pb::PolicyChoice::Best] {
        let act = client
            .act(pb::ActRequest {
                job_id: id.clone(),
                observation: vec![1.0, 0.0, 0.0],
                policy: policy as i32,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(act.action.len(), 1);
        assert!((-2.0..=2.0).contains(&act.action[0]));
    }
    let export = client
        .export_policy(pb::ExportPolicyRequest {
            job_id: id.clone(),
            policy: 0,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(export.policy_step, 4000);
    let description: serde_json::Value = serde_json::from_str(&export.description_json).unwrap();
    assert_eq!(description["env_id"], "Pendulum-v1");
    let header_len = u64::from_le_bytes(export.safetensors[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value =
        serde_json::from_slice(&export.safetensors[8..8 + header_len]).unwrap();
    assert!(
        header.get("0.weight").is_some(),
        "a torch state_dict: {header}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_score_ends_the_job_solved() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(100_000);
    // Any return clears this: the job is solved at its first episode.
    spec.stop_score = Some(-1e9);
    let id = start(&mut client, spec).await;
    let events = stream_all(&mut client, &id, 0).await;
    assert_eq!(episodes(&events).len(), 1);
    let job = state(&mut client, &id).await;
    assert_eq!(job.state, pb::JobState::Succeeded as i32);
    assert_eq!(job.reason, "solved in 1 episode");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_diverging_job_fails_with_the_loss_in_its_reason() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(100_000);
    for (key, value) in [
        ("learning_rate", 1.0),
        ("gamma", 1.0),
        ("tau", 1.0),
        ("learning_starts", 100.0),
    ] {
        spec.hyperparams.insert(key.to_owned(), num(value));
    }
    let id = start(&mut client, spec).await;
    let job = wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.state != pb::JobState::Running as i32 && j.state != pb::JobState::Pending as i32
    })
    .await;
    assert_eq!(job.state, pb::JobState::Failed as i32, "{job:?}");
    assert!(
        job.reason.contains("diverged") && job.reason.contains("qf_loss"),
        "{}",
        job.reason
    );
    // The failure is the last event of the stream, which then ends.
    let events = stream_all(&mut client, &id, 0).await;
    let last = state_changes(&events).pop().expect("state events");
    assert_eq!(last, (pb::JobState::Failed as i32, job.reason));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stopped_job_is_stopped_within_a_second_with_a_checkpoint_and_still_acts() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let id = start(&mut client, sac_pendulum(1_000_000)).await;
    wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.episodes_done >= 3
    })
    .await;
    let t0 = Instant::now();
    let job = client
        .stop_job(pb::StopJobRequest { job_id: id.clone() })
        .await
        .unwrap()
        .into_inner();
    let took = t0.elapsed();
    assert_eq!(job.state, pb::JobState::Stopped as i32, "{job:?}");
    assert!(took < Duration::from_secs(1), "stopping took {took:?}");
    assert_eq!(job.reason, "stopped by request");
    assert!(job.checkpoint_step >= 600, "{job:?}");
    assert_eq!(
        checkpoint_files(dir.path(), 1)
            .iter()
            .map(|(step, _)| *step)
            .collect::<Vec<_>>(),
        [job.checkpoint_step],
        "the latest checkpoint only, by default"
    );
    let events = stream_all(&mut client, &id, 0).await;
    let n = events.len();
    assert!(
        matches!(events[n - 2].event, Some(E::Checkpoint(_))),
        "checkpoint before the end"
    );
    let act = client
        .act(pb::ActRequest {
            job_id: id.clone(),
            observation: vec![0.0, 1.0, 0.5],
            stochastic: true,
            seed: 3,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(act.policy_step, job.checkpoint_step);
    assert_eq!(act.action.len(), 1);
    let again = client
        .stop_job(pb::StopJobRequest { job_id: id.clone() })
        .await
        .unwrap_err();
    assert_eq!(again.code(), Code::FailedPrecondition, "{again:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_max_jobs_1_the_second_job_waits_then_runs() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let a = start(&mut client, sac_pendulum(4000)).await;
    let b = start(&mut client, sac_pendulum(1000)).await;
    // The scheduler takes the first job on its own thread; on a loaded machine it may not have
    // yet, and then both are pending. Wait until it has: the point is that b is not taken.
    wait_for(&mut client, &a, Duration::from_secs(30), |j| {
        j.state != pb::JobState::Pending as i32
    })
    .await;
    let b_now = state(&mut client, &b).await;
    assert_eq!(b_now.state, pb::JobState::Pending as i32);
    let listed = client
        .list_jobs(pb::ListJobsRequest {
            state: pb::JobState::Pending as i32,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        listed
            .jobs
            .iter()
            .map(|j| j.job_id.clone())
            .collect::<Vec<_>>(),
        std::slice::from_ref(&b)
    );
    let b_events = stream_all(&mut client, &b, 0).await;
    let job_a = state(&mut client, &a).await;
    let job_b = state(&mut client, &b).await;
    assert_eq!(job_a.state, pb::JobState::Succeeded as i32);
    assert_eq!(job_b.state, pb::JobState::Succeeded as i32);
    let ms = |t: Option<prost_types::Timestamp>| {
        let t = t.unwrap();
        t.seconds * 1000 + i64::from(t.nanos) / 1_000_000
    };
    assert!(
        ms(job_b.started_at) >= ms(job_a.ended_at),
        "b ran after a ended"
    );
    check_episodes(&episodes(&b_events), 5);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_sigkill_a_restart_resumes_from_the_checkpoint_without_gap_or_duplicate() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(8000);
    spec.checkpoint_every_steps = 1000;
    let id = start(&mut client, spec.clone()).await;
    // A second job whose checkpoint will be corrupted: it must fail alone.
    let doomed = start(&mut client, spec).await;

    let mut stream = client
        .stream_metrics(pb::StreamMetricsRequest {
            job_id: id.clone(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let mut acknowledged = Vec::new();
    while let Some(e) = stream.message().await.unwrap() {
        let episode = match &e.event {
            Some(E::Episode(m)) => m.episode,
            _ => 0,
        };
        acknowledged.push(e);
        // Mid-checkpoint-interval: episode 13 ends at step 2600.
        if episode == 13 {
            break;
        }
    }
    drop(stream);
    wait_for(&mut client, &doomed, Duration::from_secs(60), |j| {
        j.checkpoint_step >= 1000
    })
    .await;
    server.kill9();
    std::fs::write(latest_checkpoint(dir.path(), 2), b"garbage").unwrap();

    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let all = stream_all(&mut client, &id, 0).await;
    check_sequences(&all);
    assert_eq!(
        &all[..acknowledged.len()],
        &acknowledged[..],
        "every acknowledged event is kept as it was"
    );
    check_episodes(&episodes(&all), 40);
    let resumed = state_changes(&all)
        .into_iter()
        .find(|(_, r)| r.starts_with("resumed from checkpoint at step"))
        .expect("a resume event");
    assert_eq!(resumed.0, pb::JobState::Running as i32);
    let job = state(&mut client, &id).await;
    assert_eq!(job.state, pb::JobState::Succeeded as i32);

    // The interrupted run learned exactly what an uninterrupted one learns.
    let mut spec = sac_pendulum(8000);
    spec.checkpoint_every_steps = 1000;
    let uninterrupted = start(&mut client, spec).await;
    let returns = |events: &[pb::MetricEvent]| -> Vec<f64> {
        episodes(events).iter().map(|e| e.episode_return).collect()
    };
    let reference = stream_all(&mut client, &uninterrupted, 0).await;
    assert_eq!(returns(&all), returns(&reference));

    let failed = wait_for(&mut client, &doomed, Duration::from_secs(60), |j| {
        j.state != pb::JobState::Running as i32 && j.state != pb::JobState::Pending as i32
    })
    .await;
    assert_eq!(failed.state, pb::JobState::Failed as i32, "{failed:?}");
    assert!(failed.reason.contains("checkpoint"), "{}", failed.reason);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_checkpoints_and_the_next_start_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let id = start(&mut client, sac_pendulum(6000)).await;
    let mut stream = client
        .stream_metrics(pb::StreamMetricsRequest {
            job_id: id.clone(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let mut last = 0;
    while let Some(e) = stream.message().await.unwrap() {
        last = e.sequence;
        if matches!(&e.event, Some(E::Episode(m)) if m.episode == 4) {
            break;
        }
    }
    let terminated = tokio::task::spawn_blocking(move || server.terminate());
    // The open stream ends with UNAVAILABLE, saying where to resume.
    let ended = loop {
        match stream.message().await {
            Ok(Some(e)) => last = e.sequence,
            Ok(None) => panic!("the stream ended without a status"),
            Err(status) => break status,
        }
    };
    assert_eq!(ended.code(), Code::Unavailable, "{ended:?}");
    assert!(
        ended
            .message()
            .contains(&format!("after_sequence = {last}")),
        "{ended:?}"
    );
    terminated.await.unwrap();

    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let all = stream_all(&mut client, &id, 0).await;
    check_sequences(&all);
    check_episodes(&episodes(&all), 30);
    let resumed = state_changes(&all)
        .into_iter()
        .find(|(_, r)| r.starts_with("resumed from checkpoint at step"));
    assert!(resumed.is_some(), "{:?}", state_changes(&all));
}

fn assert_status(result: Result<impl std::fmt::Debug, tonic::Status>, code: Code, field: &str) {
    let status = result.expect_err("an error");
    assert_eq!(status.code(), code, "{status:?}");
    assert!(
        status.message().contains(field),
        "message {:?} names {field:?}",
        status.message()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_input_error_has_its_status_code() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--memory-limit-mb", "64"]);
    let mut c = server.client().await;
    let start_with = |f: &dyn Fn(&mut pb::JobSpec)| {
        let mut spec = sac_pendulum(1);
        f(&mut spec);
        pb::StartJobRequest {
            spec: Some(spec),
            ..Default::default()
        }
    };
    let invalid = Code::InvalidArgument;
    assert_status(
        c.start_job(pb::StartJobRequest::default()).await,
        invalid,
        "spec",
    );
    type Mutate = Box<dyn Fn(&mut pb::JobSpec)>;
    let cases: Vec<(Mutate, &str, &str)> = vec![
        (
            Box::new(|s| s.env_id = "Nope-v0".into()),
            "spec.env_id",
            "Pendulum-v1",
        ),
        (Box::new(|s| s.env_id.clear()), "spec.env_id", "Pendulum-v1"),
        (Box::new(|s| s.algo = "rainbow".into()), "spec.algo", "sac"),
        (
            Box::new(|s| s.env_id = "MountainCar-v0".into()),
            "spec.algo",
            "sac cannot run on MountainCar-v0: its actions are Discrete(3)",
        ),
        (
            Box::new(|s| {
                s.env_id = "CartPole-v1".into();
                s.env_params.insert("continuous".into(), boolean(false));
            }),
            "spec.algo",
            "Discrete(2)",
        ),
        (Box::new(|s| s.total_steps = 0), "spec.total_steps", "[1, "),
        (
            Box::new(|s| s.total_steps = u64::MAX),
            "spec.total_steps",
            "[1, ",
        ),
        (
            Box::new(|s| s.stop_score = Some(f64::NAN)),
            "spec.stop_score",
            "finite",
        ),
        (
            Box::new(|s| s.eval_episodes = 5000),
            "spec.eval_episodes",
            "1000",
        ),
        (
            Box::new(|s| {
                s.labels.insert("Bad Key".into(), "x".into());
            }),
            "spec.labels",
            "a-z",
        ),
        (
            Box::new(|s| {
                s.env_params.insert("g".into(), num(1000.0));
            }),
            "spec.env_params.g",
            "[0, 50]",
        ),
        (
            Box::new(|s| {
                s.env_params.insert("g".into(), list(&[1.0]));
            }),
            "spec.env_params.g",
            "number",
        ),
        (
            Box::new(|s| {
                s.env_params.insert("mass".into(), num(1.0));
            }),
            "spec.env_params.mass",
            "g, m, l",
        ),
        (
            Box::new(|s| {
                s.hyperparams.insert("n_epochs".into(), num(3.0));
            }),
            "spec.hyperparams.n_epochs",
            "batch_size",
        ),
        (
            Box::new(|s| {
                s.hyperparams.insert("batch_size".into(), num(-3.0));
            }),
            "spec.hyperparams.batch_size",
            "a whole number from 1 to 65536",
        ),
        (
            Box::new(|s| {
                s.hyperparams.insert("learning_rate".into(), text("fast"));
            }),
            "spec.hyperparams.learning_rate",
            "lin_",
        ),
        (
            Box::new(|s| {
                s.hyperparams.insert("tau".into(), num(f64::INFINITY));
            }),
            "spec.hyperparams.tau",
            "finite",
        ),
    ];
    for (mutate, field, allowed) in &cases {
        let status = c.start_job(start_with(mutate.as_ref())).await.unwrap_err();
        assert_eq!(status.code(), invalid, "{field}: {status:?}");
        assert!(
            status.message().starts_with(field),
            "{field}: {:?}",
            status.message()
        );
        assert!(
            status.message().contains(allowed),
            "{allowed} in {:?}",
            status.message()
        );
    }
    let huge = start_with(&|s| {
        s.hyperparams
            .insert("buffer_size".into(), num(10_000_000.0));
    });
    assert_status(
        c.start_job(huge).await,
        Code::ResourceExhausted,
        "memory limit",
    );
    let wide = start_with(&|s| {
        s.hyperparams
            .insert("net_arch".into(), list(&[4096.0, 4096.0, 4096.0]));
        s.hyperparams.insert("batch_size".into(), num(65536.0));
    });
    assert_status(c.start_job(wide).await, Code::ResourceExhausted, "GFLOP");
    // Deep enough to take minutes per step at any width: refused by its depth.
    let deep = start_with(&|s| {
        s.hyperparams
            .insert("net_arch".into(), list(&[64.0; 10_000]));
    });
    assert_status(
        c.start_job(deep).await,
        invalid,
        "a list of 1 to 16 whole numbers",
    );
    for id in ["job-+1", "job-01", "job-0", "job--1", "job-1 ", "job-٣"] {
        assert_status(
            c.get_job(pb::GetJobRequest { job_id: id.into() }).await,
            invalid,
            "job_id",
        );
    }

    let get = |id: &str| pb::GetJobRequest { job_id: id.into() };
    assert_status(c.get_job(get("job-999")).await, Code::NotFound, "job-999");
    assert_status(c.get_job(get("nope")).await, invalid, "job_id");
    assert_status(c.get_job(get("")).await, invalid, "job_id");
    let stream = pb::StreamMetricsRequest {
        job_id: "job-42".into(),
        ..Default::default()
    };
    assert_status(
        c.stream_metrics(stream).await.map(|_| ()),
        Code::NotFound,
        "job-42",
    );
    let act = |id: &str, obs: Vec<f32>, policy: i32| pb::ActRequest {
        job_id: id.into(),
        observation: obs,
        policy,
        ..Default::default()
    };
    assert_status(
        c.act(act("job-7", vec![0.0; 3], 0)).await,
        Code::NotFound,
        "job-7",
    );
    assert_status(
        c.list_jobs(pb::ListJobsRequest {
            page_size: 5000,
            ..Default::default()
        })
        .await,
        invalid,
        "page_size",
    );
    assert_status(
        c.list_jobs(pb::ListJobsRequest {
            page_token: "zz".into(),
            ..Default::default()
        })
        .await,
        invalid,
        "page_token",
    );
    assert_status(
        c.list_jobs(pb::ListJobsRequest {
            state: 9,
            ..Default::default()
        })
        .await,
        invalid,
        "state",
    );

    // A finished job: stop is a precondition failure, bad observations are invalid.
    let id = start(&mut c, sac_pendulum(1)).await;
    wait_for(&mut c, &id, Duration::from_secs(30), |j| {
        j.state == pb::JobState::Succeeded as i32
    })
    .await;
    assert_status(
        c.stop_job(pb::StopJobRequest { job_id: id.clone() }).await,
        Code::FailedPrecondition,
        "already ended",
    );
    assert_status(
        c.act(act(&id, vec![0.0; 2], 0)).await,
        invalid,
        "observation",
    );
    assert_status(
        c.act(act(&id, vec![f32::NAN; 3], 0)).await,
        invalid,
        "observation",
    );
    assert_status(c.act(act(&id, vec![0.0; 3], 7)).await, invalid, "policy");
    assert_status(
        c.export_policy(pb::ExportPolicyRequest {
            job_id: id.clone(),
            policy: -1,
            ..Default::default()
        })
        .await,
        invalid,
        "policy",
    );
    assert!(c.act(act(&id, vec![0.0; 3], 2)).await.is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listing_filters_by_state_and_label_and_paginates() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut ids = Vec::new();
    for i in 0..5 {
        let mut spec = sac_pendulum(1);
        spec.labels.insert(
            "parity".into(),
            if i % 2 == 0 { "even" } else { "odd" }.into(),
        );
        ids.push(start(&mut c, spec).await);
    }
    for id in &ids {
        wait_for(&mut c, id, Duration::from_secs(30), |j| {
            j.state == pb::JobState::Succeeded as i32
        })
        .await;
    }
    let mut seen = Vec::new();
    let mut token = String::new();
    loop {
        let page = c
            .list_jobs(pb::ListJobsRequest {
                page_size: 2,
                page_token: token.clone(),
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert!(page.jobs.len() <= 2);
        seen.extend(page.jobs.into_iter().map(|j| j.job_id));
        if page.next_page_token.is_empty() {
            break;
        }
        token = page.next_page_token;
    }
    let newest_first: Vec<_> = ids.iter().rev().cloned().collect();
    assert_eq!(seen, newest_first);
    let even = c
        .list_jobs(pb::ListJobsRequest {
            labels: [("parity".to_owned(), "even".to_owned())]
                .into_iter()
                .collect(),
            state: pb::JobState::Succeeded as i32,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let even: Vec<_> = even.jobs.into_iter().map(|j| j.job_id).collect();
    assert_eq!(even, [ids[4].clone(), ids[2].clone(), ids[0].clone()]);

    let envs = c
        .list_environments(pb::ListEnvironmentsRequest {})
        .await
        .unwrap()
        .into_inner();
    let pendulum = envs
        .environments
        .iter()
        .find(|e| e.id == "Pendulum-v1")
        .unwrap();
    assert_eq!(pendulum.observation_space.as_ref().unwrap().shape, [3]);
    assert_eq!(pendulum.action_space.as_ref().unwrap().high, [2.0]);
    assert_eq!(pendulum.action_space.as_ref().unwrap().n, None);
    let mountain_car = envs
        .environments
        .iter()
        .find(|e| e.id == "MountainCar-v0")
        .unwrap();
    let discrete = mountain_car.action_space.as_ref().unwrap();
    assert_eq!(
        (discrete.n, &discrete.shape, &discrete.low, &discrete.high),
        (Some(3), &vec![1], &vec![0.0], &vec![2.0])
    );
    let g = pendulum.parameters.iter().find(|p| p.name == "g").unwrap();
    assert!(matches!(
        g.kind,
        Some(pb::parameter::Kind::Float(pb::FloatParameter {
            default: 10.0,
            min: 0.0,
            max: 50.0
        }))
    ));
    let algos = c
        .list_algorithms(pb::ListAlgorithmsRequest {})
        .await
        .unwrap()
        .into_inner();
    let names: Vec<_> = algos.algorithms.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(
        names,
        ["ddpg", "td3", "sac", "ppo", "dqn", "a2c", "reinforce"]
    );
    let sac = &algos.algorithms[2];
    assert!(
        sac.defaults
            .as_ref()
            .unwrap()
            .fields
            .contains_key("ent_coef")
    );
    assert!(sac.presets.iter().any(|p| p.env_id == "Pendulum-v1"));
    assert_eq!(sac.action_spaces, ["box"]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_token_guards_every_rpc_but_health() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--token", "s3cret"]);
    let channel = tonic::transport::Channel::from_shared(server.url.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut anonymous = pb::dojo_service_client::DojoServiceClient::new(channel.clone());
    let status = anonymous
        .list_environments(pb::ListEnvironmentsRequest {})
        .await
        .unwrap_err();
    assert_eq!(
        status.code(),
        Code::Unauthenticated,
        "missing token: {status:?}"
    );

    let bearer = |token: &'static str| {
        move |mut req: tonic::Request<()>| {
            req.metadata_mut()
                .insert("authorization", format!("Bearer {token}").parse().unwrap());
            Ok(req)
        }
    };
    let mut wrong = pb::dojo_service_client::DojoServiceClient::with_interceptor(
        channel.clone(),
        bearer("guess"),
    );
    let status = wrong
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .unwrap_err();
    assert_eq!(
        status.code(),
        Code::Unauthenticated,
        "bad token: {status:?}"
    );
    let mut right = pb::dojo_service_client::DojoServiceClient::with_interceptor(
        channel.clone(),
        bearer("s3cret"),
    );
    assert!(
        right
            .list_jobs(pb::ListJobsRequest::default())
            .await
            .is_ok()
    );

    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let reply = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        reply.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_with_the_given_certificate_and_refuses_plaintext() {
    let dir = tempfile::tempdir().unwrap();
    let certified = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let (cert_pem, key_pem) = (certified.cert.pem(), certified.signing_key.serialize_pem());
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, &cert_pem).unwrap();
    std::fs::write(&key, &key_pem).unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        &[
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
        ],
    );
    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(&cert_pem))
        .domain_name("localhost");
    let channel = tonic::transport::Channel::from_shared(format!("https://{}", server.addr))
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut client = pb::dojo_service_client::DojoServiceClient::new(channel);
    let envs = client
        .list_environments(pb::ListEnvironmentsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(!envs.environments.is_empty());

    let plaintext =
        match pb::dojo_service_client::DojoServiceClient::connect(server.url.clone()).await {
            Ok(mut c) => c
                .list_environments(pb::ListEnvironmentsRequest {})
                .await
                .is_err(),
            Err(_) => true,
        };
    assert!(plaintext, "a plaintext client is refused");
}

#[test]
fn a_second_server_on_the_same_data_directory_refuses_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let _first = Server::start(dir.path(), &[]);
    let second = std::process::Command::new(env!("CARGO_BIN_EXE_dojo"))
        .args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path())
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!second.status.success());
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(stderr.contains("in use by another dojo serve"), "{stderr}");
    assert!(second.stdout.is_empty(), "no listening banner");
}

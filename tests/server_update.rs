//! UpdateJob over real gRPC: a change of a paused job is in force once it resumes (it then
//! learns exactly what a learner changed at that step in-process learns, and runs past its old
//! budget); a change of a running job takes effect at its next unit and survives kill -9; a
//! change before a job ran equals starting with it; bad changes and ended jobs are refused.

mod server_common;

use std::time::Duration;

use dojo::algo::{self, Algo, LearnerSpec, VecSink};
use dojo::server::pb::{self, metric_event::Event as E};
use prost_types::value::Kind;
use server_common::*;
use tonic::Code;
use tonic::transport::Channel;

type Client = pb::dojo_service_client::DojoServiceClient<Channel>;

async fn update(
    client: &mut Client,
    request: pb::UpdateJobRequest,
) -> Result<pb::Job, tonic::Status> {
    client.update_job(request).await.map(|r| r.into_inner())
}

/// An UpdateJob of `id` setting `hyperparams`.
fn set(id: &str, hyperparams: &[(&str, prost_types::Value)]) -> pb::UpdateJobRequest {
    pb::UpdateJobRequest {
        job_id: id.into(),
        hyperparams: hyperparams
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect(),
        ..Default::default()
    }
}

fn updates(events: &[pb::MetricEvent]) -> Vec<pb::UpdateEvent> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::Update(u)) => Some(u.clone()),
            _ => None,
        })
        .collect()
}

/// Episode returns and losses, as the stream shows them.
fn learned(events: &[pb::MetricEvent]) -> Vec<String> {
    episodes(events)
        .iter()
        .map(|e| {
            let losses: std::collections::BTreeMap<_, _> = e.losses.iter().collect();
            format!("{} {} {losses:?}", e.episode, e.episode_return)
        })
        .collect()
}

/// Reads `id`'s stream until it holds `n` update events (or the stream ends); every event read.
async fn until_updates(client: &mut Client, id: &str, n: usize) -> Vec<pb::MetricEvent> {
    let request = pb::StreamMetricsRequest {
        job_id: id.into(),
        ..Default::default()
    };
    let mut stream = client
        .stream_metrics(request)
        .await
        .expect("stream")
        .into_inner();
    let mut events = Vec::new();
    let read = async {
        while let Some(e) = stream.message().await.expect("event") {
            events.push(e);
            if updates(&events).len() == n {
                break;
            }
        }
    };
    tokio::time::timeout(Duration::from_secs(60), read)
        .await
        .expect("the update events in time");
    events
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_paused_job_updated_resumes_with_the_change_past_its_old_budget_and_through_kill9() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let mut spec = sac_pendulum(3000);
    spec.hyperparams
        .insert("learning_rate".into(), text("lin_1e-3"));
    let id = start(&mut client, spec.clone()).await;
    wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.steps_done >= 1000
    })
    .await;
    let paused = client
        .pause_job(pb::PauseJobRequest { job_id: id.clone() })
        .await
        .expect("pause")
        .into_inner();
    assert!(is(&paused, pb::JobState::Paused), "{paused:?}");
    let at = paused.checkpoint_step;

    // Refused, naming the field and, for a name, those that can change.
    for (request, field, says) in [
        (
            set(&id, &[("net_arch", list(&[8.0]))]),
            "hyperparams.net_arch",
            "those that can: learning_rate, tau, ent_coef, target_entropy",
        ),
        (
            set(&id, &[("zzz", num(1.0))]),
            "hyperparams.zzz",
            "sac has no hyperparameter \"zzz\"; those that can change during a run: learning_rate",
        ),
        (
            set(&id, &[("tau", num(0.0))]),
            "hyperparams.tau",
            "allowed: a number in [1e-6, 1]",
        ),
        (
            set(&id, &[("ent_coef", num(0.1))]),
            "hyperparams.ent_coef",
            "a tuned one cannot change",
        ),
        (
            pb::UpdateJobRequest {
                total_steps: Some(0),
                ..set(&id, &[])
            },
            "total_steps",
            "allowed: an integer in [1, 10000000000]",
        ),
        (
            pb::UpdateJobRequest {
                stop_score: Some(f64::NAN),
                ..set(&id, &[])
            },
            "stop_score",
            "NaN is not a finite number",
        ),
        (
            pb::UpdateJobRequest {
                stop_score: Some(-200.0),
                clear_stop_score: true,
                ..set(&id, &[])
            },
            "clear_stop_score",
            "not both",
        ),
    ] {
        let status = update(&mut client, request).await.expect_err(field);
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(
            status.message().starts_with(&format!("{field}: ")),
            "{status:?}"
        );
        assert!(status.message().contains(says), "{status:?}");
    }

    let request = pb::UpdateJobRequest {
        total_steps: Some(4000),
        eval_every_steps: Some(1000),
        eval_episodes: Some(2),
        ..set(
            &id,
            &[("learning_rate", text("lin_5e-4")), ("tau", num(0.01))],
        )
    };
    let updated = update(&mut client, request).await.expect("update");
    assert!(is(&updated, pb::JobState::Paused), "{updated:?}");
    let check = |job: &pb::Job| {
        let spec = job.spec.as_ref().expect("spec");
        assert_eq!((spec.total_steps, spec.eval_every_steps), (4000, 1000));
        assert_eq!(
            resolved(job, "learning_rate"),
            Kind::StringValue("lin_0.0005".into())
        );
        assert_eq!(resolved(job, "tau"), Kind::NumberValue(0.01));
        assert_eq!(
            resolved(job, "batch_size"),
            Kind::NumberValue(64.0),
            "the rest stays"
        );
    };
    check(&updated);

    // Stored before the reply: a kill -9 keeps it.
    server.kill9();
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let after = state(&mut client, &id).await;
    assert!(is(&after, pb::JobState::Paused), "{after:?}");
    check(&after);

    client
        .resume_job(pb::ResumeJobRequest { job_id: id.clone() })
        .await
        .expect("resume");
    let events = stream_all(&mut client, &id, 0).await;
    let done = state(&mut client, &id).await;
    assert!(is(&done, pb::JobState::Succeeded), "{done:?}");
    assert_eq!(done.steps_done, 4000, "past the old budget of 3000");
    assert_eq!(done.reason, "budget of 4000 steps spent");
    let [u] = updates(&events).try_into().expect("one update event");
    assert_eq!(u.total_steps, at);
    assert_eq!(
        u.summary,
        format!(
            "hyperparameters changed at step {at}: learning_rate lin_0.001 -> lin_0.0005, tau \
             0.005 -> 0.01, total_steps 3000 -> 4000, eval_every_steps 0 -> 1000, eval_episodes \
             0 -> 2"
        )
    );
    let names: Vec<_> = u.changes.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "learning_rate",
            "tau",
            "total_steps",
            "eval_every_steps",
            "eval_episodes"
        ]
    );
    let evaluations: Vec<u64> = events
        .iter()
        .filter_map(|e| match &e.event {
            Some(E::Evaluation(v)) => Some(v.total_steps),
            _ => None,
        })
        .collect();
    assert!(
        evaluations.contains(&4000) && evaluations.iter().all(|&t| t >= at),
        "{evaluations:?}"
    );

    // The same learner changed at the same step in-process learns the same, bit for bit:
    // the schedule follows the new budget from there, as the API says.
    let mut learner = algo::build(LearnerSpec {
        algo: Algo::Sac,
        env_id: spec.env_id.clone(),
        env_params: Default::default(),
        // sac_pendulum's hyperparameters with this test's schedule.
        hyperparams: dojo::algo::hyper::params([
            ("net_arch", serde_json::json!([64, 64])),
            ("batch_size", serde_json::json!(64)),
            ("learning_starts", serde_json::json!(500)),
            ("buffer_size", serde_json::json!(20_000)),
            ("learning_rate", serde_json::json!("lin_1e-3")),
        ]),
        seed: spec.seed,
        total_steps: spec.total_steps,
    })
    .expect("build");
    let mut sink = VecSink::default();
    while learner.total_steps() < at {
        learner.step(&mut sink).expect("step");
    }
    let changes = [
        ("learning_rate".to_owned(), serde_json::json!("lin_5e-4")),
        ("tau".to_owned(), serde_json::json!(0.01)),
    ];
    learner
        .update_hyperparams(&changes.into_iter().collect())
        .expect("update");
    learner.set_total_steps(4000);
    while learner.total_steps() < 4000 {
        learner.step(&mut sink).expect("step");
    }
    let in_process: Vec<String> = sink
        .0
        .iter()
        .map(|m| {
            let losses: std::collections::BTreeMap<_, _> = m.losses.iter().collect();
            format!("{} {} {losses:?}", m.episode, m.episode_return)
        })
        .collect();
    assert_eq!(learned(&events), in_process);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_job_takes_a_change_at_its_next_unit_and_keeps_it_through_kill9() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let id = start(&mut client, sac_pendulum(1_000_000)).await;
    wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        j.steps_done >= 700
    })
    .await;

    let request = pb::UpdateJobRequest {
        total_steps: Some(2_000_000),
        ..set(&id, &[("learning_rate", num(5e-4))])
    };
    let reply = update(&mut client, request).await.expect("update");
    assert!(is(&reply, pb::JobState::Running), "{reply:?}");
    assert_eq!(reply.spec.as_ref().expect("spec").total_steps, 2_000_000);
    assert_eq!(resolved(&reply, "learning_rate"), Kind::NumberValue(5e-4));
    let events = until_updates(&mut client, &id, 1).await;
    let [first] = updates(&events).try_into().expect("one update");
    let s = first.total_steps;
    assert!(
        s >= reply.steps_done,
        "in force after the reply's step: {s}"
    );
    assert_eq!(
        first.summary,
        format!(
            "hyperparameters changed at step {s}: learning_rate 0.001 -> 0.0005, total_steps \
             1000000 -> 2000000"
        )
    );
    // Checkpointed with the change at the step it took effect.
    match &events[events.len() - 2].event {
        Some(E::Checkpoint(c)) => assert_eq!(c.total_steps, s),
        other => panic!("a checkpoint before the update: {other:?}"),
    }

    // A second change, and a kill -9 straight after the reply: in force after the restart,
    // recorded once, whether or not the runner got to it before the kill.
    let reply = update(&mut client, set(&id, &[("tau", num(0.02))]))
        .await
        .expect("update");
    assert_eq!(resolved(&reply, "tau"), Kind::NumberValue(0.02));
    server.kill9();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let after = state(&mut client, &id).await;
    assert_eq!(resolved(&after, "tau"), Kind::NumberValue(0.02));
    assert_eq!(resolved(&after, "learning_rate"), Kind::NumberValue(5e-4));
    assert_eq!(after.spec.as_ref().expect("spec").total_steps, 2_000_000);
    let events = until_updates(&mut client, &id, 2).await;
    let second = &updates(&events)[1];
    assert_eq!(second.changes.len(), 1);
    assert_eq!(second.changes[0].name, "tau");
    let resumed = wait_for(&mut client, &id, Duration::from_secs(60), |j| {
        is(j, pb::JobState::Running) && j.steps_done > second.total_steps + 400
    })
    .await;
    assert!(
        resumed.reason.starts_with("resumed from checkpoint"),
        "{resumed:?}"
    );
    client
        .stop_job(pb::StopJobRequest { job_id: id.clone() })
        .await
        .expect("stop");
    let events = stream_all(&mut client, &id, 0).await;
    assert_eq!(updates(&events).len(), 2, "each change recorded once");
    let status = update(&mut client, set(&id, &[("tau", num(0.03))]))
        .await
        .expect_err("stopped");
    assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
    assert!(
        status.message().contains("already ended STOPPED"),
        "{status:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_change_before_a_job_ran_equals_starting_with_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &["--max-jobs", "1"]);
    let mut client = server.client().await;
    let busy = start(&mut client, sac_pendulum(1_000_000)).await;
    wait_for(&mut client, &busy, Duration::from_secs(30), |j| {
        is(j, pb::JobState::Running)
    })
    .await;
    let change = || pb::UpdateJobRequest {
        total_steps: Some(1000),
        stop_score: Some(1.0),
        ..set("", &[("learning_rate", num(5e-4))])
    };
    // Queued: changed where it is.
    let queued = start(&mut client, sac_pendulum(800)).await;
    let reply = update(
        &mut client,
        pb::UpdateJobRequest {
            job_id: queued.clone(),
            ..change()
        },
    )
    .await
    .expect("update queued");
    assert!(is(&reply, pb::JobState::Pending), "{reply:?}");
    // Paused before it ran: changed, and changed again to the same values (nothing recorded).
    let paused = start(&mut client, sac_pendulum(800)).await;
    client
        .pause_job(pb::PauseJobRequest {
            job_id: paused.clone(),
        })
        .await
        .expect("pause");
    for _ in 0..2 {
        let reply = update(
            &mut client,
            pb::UpdateJobRequest {
                job_id: paused.clone(),
                ..change()
            },
        )
        .await
        .expect("update paused");
        assert!(is(&reply, pb::JobState::Paused), "{reply:?}");
    }
    client
        .resume_job(pb::ResumeJobRequest {
            job_id: paused.clone(),
        })
        .await
        .expect("resume");
    // Started with the change.
    let mut spec = sac_pendulum(1000);
    spec.stop_score = Some(1.0);
    spec.hyperparams.insert("learning_rate".into(), num(5e-4));
    let fresh = start(&mut client, spec).await;
    client
        .stop_job(pb::StopJobRequest {
            job_id: busy.clone(),
        })
        .await
        .expect("stop");

    let mut runs = Vec::new();
    for id in [&queued, &paused, &fresh] {
        let events = stream_all(&mut client, id, 0).await;
        let done = state(&mut client, id).await;
        assert!(is(&done, pb::JobState::Succeeded), "{done:?}");
        assert_eq!(done.steps_done, 1000);
        let summaries: Vec<_> = updates(&events).into_iter().map(|u| u.summary).collect();
        if id != &fresh {
            assert_eq!(
                summaries,
                [
                    "hyperparameters changed at step 0: learning_rate 0.001 -> 0.0005, \
                  total_steps 800 -> 1000, stop_score null -> 1.0"
                ]
            );
        }
        runs.push(learned(&events));
    }
    assert_eq!(runs[0].len(), 5);
    assert_eq!(runs[0], runs[2]);
    assert_eq!(runs[1], runs[2]);

    // A StartJob retried after an UpdateJob of its job is still the same request.
    let request = pb::StartJobRequest {
        spec: Some(sac_pendulum(800)),
        request_id: "retried-after-an-update".into(),
    };
    let first = client
        .start_job(request.clone())
        .await
        .expect("start")
        .into_inner();
    update(
        &mut client,
        pb::UpdateJobRequest {
            job_id: first.job_id.clone(),
            ..change()
        },
    )
    .await
    .expect("update");
    let retried = client.start_job(request).await.expect("retry").into_inner();
    assert_eq!(retried.job_id, first.job_id);
    assert_eq!(
        retried.spec.expect("spec").total_steps,
        1000,
        "the job as it is now"
    );
    client
        .stop_job(pb::StopJobRequest {
            job_id: first.job_id.clone(),
        })
        .await
        .expect("stop");

    let status = update(
        &mut client,
        pb::UpdateJobRequest {
            job_id: fresh.clone(),
            ..change()
        },
    )
    .await
    .expect_err("ended");
    assert_eq!(status.code(), Code::FailedPrecondition);
    assert!(
        status.message().contains("already ended SUCCEEDED"),
        "{status:?}"
    );
    let missing = update(&mut client, set("job-999", &[]))
        .await
        .expect_err("unknown");
    assert_eq!(missing.code(), Code::NotFound);
    let bad = update(&mut client, set("nonsense", &[]))
        .await
        .expect_err("bad id");
    assert_eq!(bad.code(), Code::InvalidArgument);
}

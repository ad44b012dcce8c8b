//! What an outside client learns from an error (issue 12): messages that stay short whatever
//! it sent, malformed bodies that are INVALID_ARGUMENT, and messages that say what is allowed.
//! A real `dojo serve` on loopback, driven over gRPC.

mod server_common;

use std::time::Duration;

use dojo::server::pb;
use prost_types::{Struct, Value, value::Kind};
use server_common::*;
use tonic::Code;
use tonic::codegen::http::uri::PathAndQuery;
use tonic::transport::Channel;

/// A message quotes at most 200 characters of any value, twice at most (the field's path and
/// the message), beside its own text.
const SHORT: usize = 1000;

fn huge(n: usize) -> String {
    "x".repeat(n)
}

fn nan() -> Value {
    num(f64::NAN)
}

fn boolean(b: bool) -> Value {
    Value {
        kind: Some(Kind::BoolValue(b)),
    }
}

fn object(key: &str, value: Value) -> Value {
    Value {
        kind: Some(Kind::StructValue(Struct {
            fields: [(key.to_owned(), value)].into_iter().collect(),
        })),
    }
}

/// What is wrong with `result`, unless it is an INVALID_ARGUMENT whose message starts with
/// `field`, stays short and contains `part`. Tests collect these, so one run lists every case.
fn check(
    result: Result<impl std::fmt::Debug, tonic::Status>,
    field: &str,
    part: &str,
) -> Option<String> {
    let status = match result {
        Ok(reply) => return Some(format!("{field}: no error: {reply:?}")),
        Err(status) => status,
    };
    let message = status.message();
    let head: String = message.chars().take(300).collect();
    let n = message.chars().count();
    if status.code() != Code::InvalidArgument {
        Some(format!("{field}: {:?}: {head}", status.code()))
    } else if !message.starts_with(field) {
        Some(format!("{field}: does not start with the field: {head}"))
    } else if !message.contains(part) {
        Some(format!("{field}: no {part:?} in {head}"))
    } else if n > SHORT {
        Some(format!("{field}: {n} characters: {head}..."))
    } else {
        None
    }
}

fn assert_none(failures: Vec<Option<String>>) {
    let failures: Vec<String> = failures.into_iter().flatten().collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

fn start_with(f: impl FnOnce(&mut pb::JobSpec)) -> pb::StartJobRequest {
    let mut spec = sac_pendulum(1);
    f(&mut spec);
    pb::StartJobRequest {
        spec: Some(spec),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_quote_at_most_200_characters_of_a_value() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut failures = Vec::new();
    // 100 kB and 1 MB made the message too large for a header; 10 kB failed intermittently.
    for n in [10_000, 100_000] {
        let long = huge(n);
        let cases: Vec<(pb::StartJobRequest, &str, &str)> = vec![
            (
                start_with(|s| {
                    s.hyperparams.insert("net_arch".into(), text(&long));
                }),
                "spec.hyperparams.net_arch",
                "xxx...",
            ),
            (
                start_with(|s| {
                    s.hyperparams.insert("learning_rate".into(), text(&long));
                }),
                "spec.hyperparams.learning_rate",
                "xxx...",
            ),
            (
                start_with(|s| {
                    s.hyperparams.insert(long.clone(), num(1.0));
                }),
                "spec.hyperparams.xxx",
                "has no hyperparameter",
            ),
            (
                start_with(|s| {
                    s.hyperparams
                        .insert("net_arch".into(), object(&long, num(f64::NAN)));
                }),
                "spec.hyperparams.net_arch.xxx",
                "finite",
            ),
            (
                start_with(|s| {
                    s.labels.insert(long.clone(), "v".into());
                }),
                "spec.labels",
                "a-z",
            ),
            (
                start_with(|s| {
                    s.env_params.insert(long.clone(), num(1.0));
                }),
                "spec.env_params.xxx",
                "has no parameter",
            ),
            (
                start_with(|s| {
                    s.env_params.insert("g".into(), text(&long));
                }),
                "spec.env_params.g",
                "xxx...",
            ),
            (
                start_with(|s| s.env_id = long.clone()),
                "spec.env_id",
                "Pendulum-v1",
            ),
            (start_with(|s| s.algo = long.clone()), "spec.algo", "sac"),
        ];
        for (request, field, part) in cases {
            failures.push(check(c.start_job(request).await, field, part));
        }
        let list = pb::ListJobsRequest {
            page_token: long.clone(),
            ..Default::default()
        };
        failures.push(check(
            c.list_jobs(list).await,
            "page_token",
            "next_page_token",
        ));
    }
    let id = huge(1 << 20);
    let get = pb::GetJobRequest { job_id: id.clone() };
    failures.push(check(c.get_job(get).await, "job_id", "xxx..."));
    let stop = pb::StopJobRequest { job_id: id.clone() };
    failures.push(check(c.stop_job(stop).await, "job_id", "xxx..."));
    let stream = pb::StreamMetricsRequest {
        job_id: id.clone(),
        ..Default::default()
    };
    failures.push(check(
        c.stream_metrics(stream).await.map(|_| ()),
        "job_id",
        "xxx...",
    ));
    let act = pb::ActRequest {
        job_id: id.clone(),
        observation: vec![0.0; 3],
        ..Default::default()
    };
    failures.push(check(c.act(act).await, "job_id", "xxx..."));
    let export = pb::ExportPolicyRequest {
        job_id: id,
        policy: 0,
        ..Default::default()
    };
    failures.push(check(c.export_policy(export).await, "job_id", "xxx..."));
    assert_none(failures);
}

fn hex(text: &str) -> Vec<u8> {
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex"))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_bodies_are_invalid_argument() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let channel = Channel::from_shared(server.url.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    let path =
        |rpc: &str| PathAndQuery::try_from(format!("/dojo.v1.DojoService/{rpc}")).expect("path");

    // spec { env_id: "\xff" }: a string field that is not UTF-8.
    grpc.ready().await.unwrap();
    let status = grpc
        .unary(
            tonic::Request::new(hex("0a031a01ff")),
            path("StartJob"),
            RawCodec,
        )
        .await
        .expect_err("a malformed StartJob");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status
            .message()
            .starts_with("the request body is not a valid dojo.v1.StartJobRequest: "),
        "{status:?}"
    );

    // job_id: a varint where a string belongs, then a length running past the end.
    for body in ["08", "0a05"] {
        grpc.ready().await.unwrap();
        let status = grpc
            .unary(tonic::Request::new(hex(body)), path("GetJob"), RawCodec)
            .await
            .expect_err("a malformed GetJob");
        assert_eq!(status.code(), Code::InvalidArgument, "{body}: {status:?}");
        assert!(
            status.message().contains("dojo.v1.GetJobRequest"),
            "{status:?}"
        );
    }

    // job_id: "\xff", on the streaming RPC: the error comes with the response or as its end.
    grpc.ready().await.unwrap();
    let status = match grpc
        .server_streaming(
            tonic::Request::new(hex("0a01ff")),
            path("StreamMetrics"),
            RawCodec,
        )
        .await
    {
        Err(status) => status,
        Ok(response) => response
            .into_inner()
            .message()
            .await
            .expect_err("a malformed StreamMetrics"),
    };
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status
            .message()
            .starts_with("the request body is not a valid dojo.v1.StreamMetricsRequest: "),
        "{status:?}"
    );

    // The same connection still serves well-formed requests.
    grpc.ready().await.unwrap();
    let reply = grpc
        .unary(
            tonic::Request::new(Vec::new()),
            path("ListAlgorithms"),
            RawCodec,
        )
        .await
        .expect("ListAlgorithms");
    assert!(!reply.into_inner().is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_say_what_is_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let with_algo = |algo: &str, name: &str, value: Value| {
        start_with(|s| {
            s.algo = algo.into();
            s.hyperparams.clear();
            s.hyperparams.insert(name.into(), value);
        })
    };
    let cases: Vec<(pb::StartJobRequest, &str, &str)> = vec![
        // Type errors name the range that the range check enforces.
        (
            with_algo("sac", "buffer_size", num(1e18)),
            "spec.hyperparams.buffer_size",
            "allowed: a whole number from 1 to 100000000",
        ),
        (
            with_algo("sac", "buffer_size", num(0.0)),
            "spec.hyperparams.buffer_size",
            "allowed: a whole number from 1 to 100000000",
        ),
        (
            with_algo("sac", "batch_size", num(2.5)),
            "spec.hyperparams.batch_size",
            "allowed: a whole number from 1 to 65536",
        ),
        (
            with_algo("td3", "train_freq", text("often")),
            "spec.hyperparams.train_freq",
            "allowed: a whole number from 1 to 1000000",
        ),
        (
            with_algo("sac", "learning_starts", num(-1.0)),
            "spec.hyperparams.learning_starts",
            "allowed: a whole number from 0 to",
        ),
        (
            with_algo("sac", "tau", text("slow")),
            "spec.hyperparams.tau",
            "allowed: a number in [1e-6, 1]",
        ),
        (
            with_algo("ppo", "gamma", boolean(true)),
            "spec.hyperparams.gamma",
            "allowed: a number in [0, 1]",
        ),
        (
            with_algo("ppo", "n_steps", num(0.0)),
            "spec.hyperparams.n_steps",
            "allowed: a whole number from 1 to 1000000",
        ),
        // The untagged and custom deserialisers say which forms they take.
        (
            with_algo("ppo", "clip_range_vf", boolean(true)),
            "spec.hyperparams.clip_range_vf",
            "\"lin_<start>\"",
        ),
        (
            with_algo("ppo", "clip_range", text("lin_x")),
            "spec.hyperparams.clip_range",
            "\"lin_<start>\"",
        ),
        (
            with_algo("sac", "learning_rate", list(&[1.0])),
            "spec.hyperparams.learning_rate",
            "a number in [1e-8, 1], or \"lin_<start>\"",
        ),
        (
            with_algo("sac", "ent_coef", text("fast")),
            "spec.hyperparams.ent_coef",
            "\"auto_<x>\"",
        ),
        (
            with_algo("sac", "target_entropy", text("low")),
            "spec.hyperparams.target_entropy",
            "\"auto\" (-dim(action)) or a number in [-1000, 1000]",
        ),
        (
            with_algo("ddpg", "noise_type", text("pink")),
            "spec.hyperparams.noise_type",
            "one of \"none\", \"normal\", \"ou\"",
        ),
        (
            with_algo("ppo", "activation_fn", num(1.0)),
            "spec.hyperparams.activation_fn",
            "one of \"tanh\", \"relu\"",
        ),
        (
            with_algo("sac", "normalize", num(1.0)),
            "spec.hyperparams.normalize",
            "true or false",
        ),
        (
            with_algo("td3", "net_arch", text("64,64")),
            "spec.hyperparams.net_arch",
            "a list of 1 to 16 whole numbers from 1 to 4096",
        ),
        // An unknown name is what is wrong, whatever its value.
        (
            start_with(|s| {
                s.env_params.insert("nope".into(), list(&[1.0]));
            }),
            "spec.env_params.nope",
            "Pendulum-v1 has no parameter \"nope\"",
        ),
        (
            start_with(|s| {
                s.hyperparams.insert("nope".into(), nan());
            }),
            "spec.hyperparams.nope",
            "sac has no hyperparameter \"nope\"",
        ),
        (
            start_with(|s| {
                s.hyperparams.insert("nope".into(), num(1.0));
                s.hyperparams.insert("batch_size".into(), text("big"));
            }),
            "spec.hyperparams.nope",
            "sac has no hyperparameter \"nope\"",
        ),
        (
            start_with(|s| {
                s.env_params.insert("g".into(), list(&[1.0]));
                s.hyperparams.insert("nope".into(), num(1.0));
            }),
            "spec.hyperparams.nope",
            "sac has no hyperparameter \"nope\"",
        ),
        // A bad value of a known name still names the value's problem.
        (
            start_with(|s| {
                s.hyperparams.insert("tau".into(), nan());
            }),
            "spec.hyperparams.tau",
            "finite",
        ),
        (
            start_with(|s| {
                s.env_params.insert("g".into(), list(&[1.0]));
            }),
            "spec.env_params.g",
            "a finite number, a boolean or a string",
        ),
    ];
    let mut failures = Vec::new();
    for (request, field, part) in cases {
        failures.push(check(c.start_job(request).await, field, part));
    }

    // The algorithm's name is stored as its canonical lowercase name.
    let id = start(
        &mut c,
        pb::JobSpec {
            algo: "Sac".into(),
            ..sac_pendulum(1)
        },
    )
    .await;
    let job = wait_for(&mut c, &id, Duration::from_secs(30), |j| {
        j.state == pb::JobState::Succeeded as i32
    })
    .await;
    let listed = c
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .expect("list")
        .into_inner();
    for (rpc, algo) in [
        ("GetJob", job.spec.expect("spec").algo),
        ("ListJobs", listed.jobs[0].spec.clone().expect("spec").algo),
    ] {
        if algo != "sac" {
            failures.push(Some(format!("{rpc} shows algo {algo:?}, not \"sac\"")));
        }
    }

    // Act: a wrong length says so; a non-finite value is named with its index.
    let act = |observation: Vec<f32>| pb::ActRequest {
        job_id: id.clone(),
        observation,
        ..Default::default()
    };
    failures.push(check(
        c.act(act(vec![0.0, f32::NAN, 0.0])).await,
        "observation",
        "observation[1] is NaN",
    ));
    failures.push(check(
        c.act(act(vec![0.0, 0.0, f32::INFINITY])).await,
        "observation",
        "observation[2] is inf",
    ));
    failures.push(check(
        c.act(act(vec![0.0; 2])).await,
        "observation",
        "observation has 2 values; the observation space has 3",
    ));
    assert_none(failures);
}

//! A property-based fuzz test of the gRPC API against a real `dojo serve` (issue 12).
//!
//! proptest generates requests for every RPC of `dojo.v1.DojoService` and for
//! `grpc.health.v1.Health/Check`: valid small jobs, valid jobs with one field broken, specs
//! assembled from any names and any `google.protobuf.Value`s, job ids canonical, near-canonical and
//! garbage, observations of every length and with non-finite values, enums out of range,
//! RenderEpisodes of a few steps at small sizes (now and then a whole episode, or `max_steps` and
//! `width` at and past their limits), and raw bodies (random bytes, truncated or retyped encodings,
//! crafted wire errors, one body past the 4 MiB message limit). Every request is sent as bytes
//! (`RawCodec`), so typed requests and malformed ones go through one path, and a raw body that
//! decodes is judged by the rules of the message it decodes to.
//!
//! The oracle is a model of the documented rules (the proto, docs/API.md), not of the code: for
//! each request it lists what may come back, OK or the codes and, for INVALID_ARGUMENT, the field
//! paths that are actually wrong, so "the message names the field" is checked as "the message
//! starts with the path of a field that is wrong". Where the docs leave an outcome open the model
//! allows each reading. On every reply it also checks: never INTERNAL, UNKNOWN, UNIMPLEMENTED or
//! UNAVAILABLE; every non-OK reply within 100 ms (300 ms for a body past the 4 MiB limit, whose
//! upload is counted); messages at most 2048 bytes, quoting at most 200 characters of any value
//! sent; well-formed OK replies (listing order and filters, stream sequence numbers, finite
//! actions, the spec as submitted, a rendered episode's frames or GIF, rewards and actions matching
//! its steps and its return their sum), and that a job fails only by diverging. A GIF's height
//! follows its width by the view's aspect, so the model builds each job's environment here to know
//! it. Every accepted job is stopped by the worker that started it a few requests later, and
//! StopJob must return it ended within its bound: 3 s, plus the time to write a checkpoint of the
//! job's estimated size, plus one large gradient step for a job the model cannot call small. One
//! job in three is paused by its worker before (at once, or after it ran), and two of those are
//! resumed before the stop: PauseJob must return the job PAUSED (at its checkpoint's step) or ended
//! within the same bound, the job must hold still until the resume (PAUSED, steps and checkpoint
//! unchanged), ResumeJob must queue it again, and a stop of a PAUSED job ends it "while paused";
//! the same rules judge every PauseJob, ResumeJob and StopJob the fuzzer sends to any job, except
//! where another state change of that job was under way meanwhile and may have undone the effect.
//! At the end no job may be PENDING, RUNNING or PAUSED, and the server must still be alive and
//! answer.
//!
//! A defect the suite finds is fixed in the server, not tolerated here: the eight it found
//! first (label values counted in bytes, tonic's own codes for oversized and malformed bodies,
//! ListJobs walking every record, a wide learner's build outlasting a stop, optimiser moments
//! overflowing the checkpoint header, whole numbers past 2^53) are, and so is the first in
//! PauseJob (a job out of the queue but not yet RUNNING was answered PENDING at once).
//! UpdateJobs go to any job with any settings: a field wrong whatever the job (a budget out
//! of range, a non-finite stop score, both setting and clearing it) must be refused naming it,
//! and an accepted one must have named only hyperparameters the job's algorithm can change.
//! Half the jobs are also updated by their owner (a `learning_rate` every algorithm can take),
//! which must be taken and shown in `resolved_hyperparams` unless the job has ended or is
//! being stopped or paused; the owner then forks the job, a StartJob of its spec from its
//! latest checkpoint (`init_from`), which the model judges like any StartJob and the owner
//! stops like its other jobs. StartJobs also carry random `init_from`s: a malformed one must
//! be refused naming its field; a well-formed one is the source's to decide.
//!
//! proptest's `TestRunner` runs each worker's cases from a fixed ChaCha seed, so the requests
//! are the same on every run (the replies depend on timing, which four concurrent workers make
//! vary); a failing request is shrunk by proptest and printed. The property is over a live
//! server rather than a pure function, so a shrunk case is re-sent to the same server: it is
//! the smallest request that still fails there. `DOJO_FUZZ_SEED=<u64>` picks another seed.
//!
//! `cargo test --release --test api_fuzz -- --show-output` runs 10,000 requests and prints the
//! seed and the counts per RPC and per status code; `-- --ignored` runs the 100,000-request
//! long mode.

mod server_common;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use dojo::server::pb;
use proptest::collection::{btree_map, vec};
use proptest::prelude::*;
use proptest::sample::{Index, select};
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use prost::Message;
use prost_types::{ListValue, Struct, Value, value::Kind};
use server_common::{RawCodec, Server, num, text};
use tonic::Code;
use tonic::client::Grpc;
use tonic::codegen::http::uri::PathAndQuery;
use tonic::transport::Channel;
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse, health_check_response};

/// Requests of the normal mode (issue 12: at least 10,000).
const NORMAL_REQUESTS: u32 = 10_000;
/// The long mode runs this many times the requests.
const LONG_FACTOR: u32 = 10;
/// Concurrent workers, each with its own seeded runner, over two connections.
const WORKERS: usize = 4;
/// The seed when `DOJO_FUZZ_SEED` is not set.
const DEFAULT_SEED: u64 = 0x0064_6f6a_6f2d_3132;
/// Longest time a non-OK reply may take (issue 12).
const REJECT_BOUND: Duration = Duration::from_millis(100);
/// What a rejection of a body past the 4 MiB limit may take beyond [`REJECT_BOUND`]: the
/// client's upload of the body over loopback.
const OVERSIZED_TRANSFER: Duration = Duration::from_millis(200);
/// Longest StopJob of a small job: its unit (or the 1 s grace and one interruption point)
/// plus its checkpoint.
const STOP_BOUND: Duration = Duration::from_secs(3);
/// Longest StopJob of a job the test knows nothing of: the server's own 30 s wait, plus
/// slack; past it the job is reported RUNNING with the stop under way.
const BIG_STOP_BOUND: Duration = Duration::from_secs(35);
/// Bytes per second a checkpoint is written at, fsync included, on a disk shared with builds.
const CHECKPOINT_RATE: f64 = 50e6;
/// One gradient step of up to 64 GFLOP on a core shared with other work.
const BIG_STEP: Duration = Duration::from_secs(2);
/// How long a stream of a job that has not ended is read before it is dropped.
const LIVE_STREAM_READ: Duration = Duration::from_millis(200);
/// How long a stream of an ended job may take to end on its own.
const ENDED_STREAM_END: Duration = Duration::from_secs(5);
/// Events read from one stream at most.
const MAX_STREAM_EVENTS: usize = 400;
/// Any one reply, so that nothing hangs the suite.
const CALL_TIMEOUT: Duration = Duration::from_secs(40);
/// Longest status message (docs/API.md).
const MAX_MESSAGE_BYTES: usize = 2048;
/// The default limit of a message in tonic, grpcio and grpcurl: of a request the server
/// takes, and of a reply a client takes.
const MAX_REQUEST_BYTES: usize = 4 << 20;
/// Most characters of a value a message may quote (docs/API.md).
const QUOTE_LIMIT: usize = 200;
/// The server's limits, kept small so the queue and RESOURCE_EXHAUSTED are exercised.
const SERVER_ARGS: [&str; 4] = ["--max-jobs", "2", "--memory-limit-mb", "1024"];
/// A job whose estimated memory or FLOPs per gradient step pass these is not "small" to the
/// model: the server may refuse it (RESOURCE_EXHAUSTED at 1024 MB or 64 GFLOP), and its stop
/// bound allows a large gradient step. Far below the server's limits: the estimate is rough.
const SMALL_BYTES: f64 = 64e6;
const SMALL_FLOPS: f64 = 1e9;
/// The last JobState value: ListJobs filters on 0 (any) to this, and refuses the rest.
const LAST_STATE: i32 = pb::JobState::Paused as i32;
/// Whole numbers past this are sent as doubles, not integers (2^53).
const EXACT_INTEGERS: f64 = 9_007_199_254_740_992.0;
/// RenderEpisode: the most steps of one episode, a GIF's width and height in pixels (the
/// default width), and its most pixels, width x height x images (docs/API.md).
const MAX_RENDER_STEPS: u32 = 10_000;
const GIF_SIDES: (u32, u32) = (16, 800);
const GIF_DEFAULT_WIDTH: u32 = 400;
const MAX_GIF_PIXELS: f64 = 300e6;
/// RenderEpisodes a server runs at once; one more may be RESOURCE_EXHAUSTED.
const MAX_RENDERS: u64 = 4;

#[test]
fn api_fuzz() {
    fuzz(NORMAL_REQUESTS);
}

#[test]
#[ignore = "long mode, 10x the requests: cargo test --release --test api_fuzz -- --ignored"]
fn api_fuzz_long() {
    fuzz(NORMAL_REQUESTS * LONG_FACTOR);
}

// ---------------------------------------------------------------------------------------------
// The RPCs and the requests.

/// An RPC the fuzzer calls.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
enum Rpc {
    StartJob,
    GetJob,
    ListJobs,
    StopJob,
    PauseJob,
    ResumeJob,
    UpdateJob,
    ListCheckpoints,
    StreamMetrics,
    Act,
    ExportPolicy,
    RenderEpisode,
    ListEnvironments,
    ListAlgorithms,
    Health,
}

impl Rpc {
    const ALL: [Rpc; 15] = [
        Rpc::StartJob,
        Rpc::GetJob,
        Rpc::ListJobs,
        Rpc::StopJob,
        Rpc::PauseJob,
        Rpc::ResumeJob,
        Rpc::UpdateJob,
        Rpc::ListCheckpoints,
        Rpc::StreamMetrics,
        Rpc::Act,
        Rpc::ExportPolicy,
        Rpc::RenderEpisode,
        Rpc::ListEnvironments,
        Rpc::ListAlgorithms,
        Rpc::Health,
    ];

    fn path(self) -> &'static str {
        match self {
            Rpc::StartJob => "/dojo.v1.DojoService/StartJob",
            Rpc::GetJob => "/dojo.v1.DojoService/GetJob",
            Rpc::ListJobs => "/dojo.v1.DojoService/ListJobs",
            Rpc::StopJob => "/dojo.v1.DojoService/StopJob",
            Rpc::PauseJob => "/dojo.v1.DojoService/PauseJob",
            Rpc::ResumeJob => "/dojo.v1.DojoService/ResumeJob",
            Rpc::UpdateJob => "/dojo.v1.DojoService/UpdateJob",
            Rpc::ListCheckpoints => "/dojo.v1.DojoService/ListCheckpoints",
            Rpc::StreamMetrics => "/dojo.v1.DojoService/StreamMetrics",
            Rpc::Act => "/dojo.v1.DojoService/Act",
            Rpc::ExportPolicy => "/dojo.v1.DojoService/ExportPolicy",
            Rpc::RenderEpisode => "/dojo.v1.DojoService/RenderEpisode",
            Rpc::ListEnvironments => "/dojo.v1.DojoService/ListEnvironments",
            Rpc::ListAlgorithms => "/dojo.v1.DojoService/ListAlgorithms",
            Rpc::Health => "/grpc.health.v1.Health/Check",
        }
    }

    /// The request message's full name, as a malformed-body message gives it.
    fn request_type(self) -> &'static str {
        match self {
            Rpc::StartJob => "dojo.v1.StartJobRequest",
            Rpc::GetJob => "dojo.v1.GetJobRequest",
            Rpc::ListJobs => "dojo.v1.ListJobsRequest",
            Rpc::StopJob => "dojo.v1.StopJobRequest",
            Rpc::PauseJob => "dojo.v1.PauseJobRequest",
            Rpc::ResumeJob => "dojo.v1.ResumeJobRequest",
            Rpc::UpdateJob => "dojo.v1.UpdateJobRequest",
            Rpc::ListCheckpoints => "dojo.v1.ListCheckpointsRequest",
            Rpc::StreamMetrics => "dojo.v1.StreamMetricsRequest",
            Rpc::Act => "dojo.v1.ActRequest",
            Rpc::ExportPolicy => "dojo.v1.ExportPolicyRequest",
            Rpc::RenderEpisode => "dojo.v1.RenderEpisodeRequest",
            Rpc::ListEnvironments => "dojo.v1.ListEnvironmentsRequest",
            Rpc::ListAlgorithms => "dojo.v1.ListAlgorithmsRequest",
            Rpc::Health => "grpc.health.v1.HealthCheckRequest",
        }
    }
}

/// One generated request.
#[derive(Clone, Debug)]
enum Call {
    /// StartJob; an accepted job is paused, resumed and stopped by its worker as `plan` says.
    Start {
        request: Box<pb::StartJobRequest>,
        plan: Plan,
    },
    Get(pb::GetJobRequest),
    List(pb::ListJobsRequest),
    Stop(pb::StopJobRequest),
    Pause(pb::PauseJobRequest),
    Resume(pb::ResumeJobRequest),
    Update(pb::UpdateJobRequest),
    Checkpoints(pb::ListCheckpointsRequest),
    Stream(pb::StreamMetricsRequest),
    Act(pb::ActRequest),
    Export(pb::ExportPolicyRequest),
    Render(pb::RenderEpisodeRequest),
    ListEnvironments,
    ListAlgorithms,
    /// Health/Check of a service name.
    Health(String),
    /// Bytes as the body of an RPC.
    Raw {
        rpc: Rpc,
        body: Vec<u8>,
    },
    /// A body of `bytes` bytes (made when sent, so shrinking does not copy megabytes).
    Oversized {
        rpc: Rpc,
        bytes: usize,
    },
}

impl Call {
    fn rpc(&self) -> Rpc {
        match self {
            Call::Start { .. } => Rpc::StartJob,
            Call::Get(_) => Rpc::GetJob,
            Call::List(_) => Rpc::ListJobs,
            Call::Stop(_) => Rpc::StopJob,
            Call::Pause(_) => Rpc::PauseJob,
            Call::Resume(_) => Rpc::ResumeJob,
            Call::Update(_) => Rpc::UpdateJob,
            Call::Checkpoints(_) => Rpc::ListCheckpoints,
            Call::Stream(_) => Rpc::StreamMetrics,
            Call::Act(_) => Rpc::Act,
            Call::Export(_) => Rpc::ExportPolicy,
            Call::Render(_) => Rpc::RenderEpisode,
            Call::ListEnvironments => Rpc::ListEnvironments,
            Call::ListAlgorithms => Rpc::ListAlgorithms,
            Call::Health(_) => Rpc::Health,
            Call::Raw { rpc, .. } | Call::Oversized { rpc, .. } => *rpc,
        }
    }

    fn body(&self) -> Vec<u8> {
        match self {
            Call::Start { request, .. } => request.encode_to_vec(),
            Call::Get(r) => r.encode_to_vec(),
            Call::List(r) => r.encode_to_vec(),
            Call::Stop(r) => r.encode_to_vec(),
            Call::Pause(r) => r.encode_to_vec(),
            Call::Resume(r) => r.encode_to_vec(),
            Call::Update(r) => r.encode_to_vec(),
            Call::Checkpoints(r) => r.encode_to_vec(),
            Call::Stream(r) => r.encode_to_vec(),
            Call::Act(r) => r.encode_to_vec(),
            Call::Export(r) => r.encode_to_vec(),
            Call::Render(r) => r.encode_to_vec(),
            Call::ListEnvironments | Call::ListAlgorithms => Vec::new(),
            Call::Health(service) => HealthCheckRequest {
                service: service.clone(),
            }
            .encode_to_vec(),
            Call::Raw { body, .. } => body.clone(),
            Call::Oversized { bytes, .. } => oversized_body(*bytes),
        }
    }

    /// The state change a request asks for, and of which job.
    fn control(&self) -> Option<(Control, &str)> {
        match self {
            Call::Stop(r) => Some((Control::Stop, &r.job_id)),
            Call::Pause(r) => Some((Control::Pause, &r.job_id)),
            Call::Resume(r) => Some((Control::Resume, &r.job_id)),
            _ => None,
        }
    }
}

/// The RPCs that change a job's state: the fuzzer sends them to any job, and the worker that
/// started a job sends them to it as its `Plan` says, in this order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
enum Control {
    Pause,
    Resume,
    Stop,
}

impl Control {
    const ALL: [Control; 3] = [Control::Pause, Control::Resume, Control::Stop];

    fn call(self, job_id: String) -> Call {
        match self {
            Control::Pause => Call::Pause(pb::PauseJobRequest { job_id }),
            Control::Resume => Call::Resume(pb::ResumeJobRequest { job_id }),
            Control::Stop => Call::Stop(pb::StopJobRequest { job_id }),
        }
    }

    /// What a FAILED_PRECONDITION of it may say: a job that has ended, or (ResumeJob) one
    /// whose pause is still under way. A job between its submission and its place in the
    /// queue is PENDING, and takes all three.
    fn refusals(self) -> &'static [&'static str] {
        match self {
            Control::Pause | Control::Stop => &["already ended"],
            Control::Resume => &["already ended", "still pausing"],
        }
    }

    /// Longest OK reply for a job known as `info`: a stop or a pause waits for the job's
    /// checkpoint, a resume only queues it.
    fn bound(self, info: Option<&JobInfo>) -> Duration {
        match self {
            Control::Pause | Control::Stop => info.map_or(BIG_STOP_BOUND, |j| j.stop_bound),
            Control::Resume => STOP_BOUND,
        }
    }
}

/// When the worker that started a job pauses, resumes and stops it: after this many more of
/// its requests (the pause and resume only if set; each at or after the one before).
#[derive(Clone, Copy, Debug, Default)]
struct Plan {
    pause_after: Option<u8>,
    resume_after: Option<u8>,
    stop_after: u8,
    /// An UpdateJob of a changeable hyperparameter, before the stop.
    update_after: Option<u8>,
}

impl Plan {
    fn after(&self, control: Control) -> Option<u8> {
        match control {
            Control::Pause => self.pause_after,
            Control::Resume => self.resume_after,
            Control::Stop => Some(self.stop_after),
        }
    }
}

/// A well-formed ActRequest of about `bytes` bytes: a packed observation of `bytes / 4` floats.
fn oversized_body(bytes: usize) -> Vec<u8> {
    pb::ActRequest {
        job_id: "job-1".into(),
        observation: vec![0.5; bytes / 4],
        ..Default::default()
    }
    .encode_to_vec()
}

/// What the server decodes `body` to, for an RPC: the same prost types, so a body decodes here
/// exactly when it decodes there.
fn decode(rpc: Rpc, body: &[u8]) -> Result<Call, prost::DecodeError> {
    Ok(match rpc {
        Rpc::StartJob => Call::Start {
            request: Box::new(pb::StartJobRequest::decode(body)?),
            plan: Plan::default(),
        },
        Rpc::GetJob => Call::Get(pb::GetJobRequest::decode(body)?),
        Rpc::ListJobs => Call::List(pb::ListJobsRequest::decode(body)?),
        Rpc::StopJob => Call::Stop(pb::StopJobRequest::decode(body)?),
        Rpc::PauseJob => Call::Pause(pb::PauseJobRequest::decode(body)?),
        Rpc::ResumeJob => Call::Resume(pb::ResumeJobRequest::decode(body)?),
        Rpc::UpdateJob => Call::Update(pb::UpdateJobRequest::decode(body)?),
        Rpc::ListCheckpoints => Call::Checkpoints(pb::ListCheckpointsRequest::decode(body)?),
        Rpc::StreamMetrics => Call::Stream(pb::StreamMetricsRequest::decode(body)?),
        Rpc::Act => Call::Act(pb::ActRequest::decode(body)?),
        Rpc::ExportPolicy => Call::Export(pb::ExportPolicyRequest::decode(body)?),
        Rpc::RenderEpisode => Call::Render(pb::RenderEpisodeRequest::decode(body)?),
        Rpc::ListEnvironments => {
            pb::ListEnvironmentsRequest::decode(body)?;
            Call::ListEnvironments
        }
        Rpc::ListAlgorithms => {
            pb::ListAlgorithmsRequest::decode(body)?;
            Call::ListAlgorithms
        }
        Rpc::Health => Call::Health(HealthCheckRequest::decode(body)?.service),
    })
}

/// A generated case; its Debug form is cut, since proptest prints it on failure.
#[derive(Clone)]
struct Case(Call);

impl fmt::Debug for Case {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&cut(&format!("{:#?}", self.0), 6000))
    }
}

/// `text` for a reader: runs of one character shown as `c{n}`, then cut to about `max`
/// bytes on a character boundary.
fn cut(text: &str, max: usize) -> String {
    let mut squeezed = String::new();
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        let mut n = 1;
        while chars.peek() == Some(&c) {
            chars.next();
            n += 1;
        }
        if n >= 16 {
            squeezed.push_str(&format!("{c}{{{n}}}"));
        } else {
            squeezed.extend(std::iter::repeat_n(c, n));
        }
    }
    if squeezed.len() <= max {
        return squeezed;
    }
    let mut end = max;
    while !squeezed.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}... ({} bytes in all)", &squeezed[..end], text.len())
}

// ---------------------------------------------------------------------------------------------
// What the server offers, read from ListEnvironments and ListAlgorithms at the start.

/// An environment as ListEnvironments describes it.
#[derive(Clone, Debug)]
struct EnvInfo {
    id: String,
    obs: usize,
    act: usize,
    /// The number of actions of a discrete action space (at the default parameters).
    discrete: Option<u32>,
    goal: bool,
    params: Vec<pb::Parameter>,
}

impl EnvInfo {
    /// Whether a spec's environment parameters give a discrete action space: ListEnvironments'
    /// space, or where the environment takes Gymnasium's `continuous` flag, the flag's word
    /// (its doc: false is the discrete form). `None` when the flag's value is not a boolean
    /// (refused as an environment parameter).
    fn discrete_with(&self, env_params: &BTreeMap<String, Value>) -> Option<bool> {
        let has_flag = self.params.iter().any(|p| {
            p.name == "continuous" && matches!(p.kind, Some(pb::parameter::Kind::Bool(_)))
        });
        match env_params.get("continuous").map(|v| &v.kind) {
            Some(Some(Kind::BoolValue(c))) if has_flag => Some(!c),
            Some(_) if has_flag => None,
            _ => Some(self.discrete.is_some()),
        }
    }
}

/// An algorithm as ListAlgorithms describes it.
#[derive(Clone, Debug)]
struct AlgoInfo {
    name: String,
    /// The kinds of action space it runs on ("box", "discrete").
    action_spaces: Vec<String>,
    defaults: BTreeMap<String, Value>,
    presets: BTreeMap<String, BTreeMap<String, Value>>,
}

/// Everything the model and the generators need to know about the server's offer.
#[derive(Clone, Debug)]
struct Catalog {
    envs: Vec<EnvInfo>,
    algos: Vec<AlgoInfo>,
    /// The replies, which every later ListEnvironments / ListAlgorithms must repeat.
    envs_reply: Vec<u8>,
    algos_reply: Vec<u8>,
}

impl Catalog {
    fn env(&self, id: &str) -> Option<&EnvInfo> {
        self.envs.iter().find(|e| e.id == id)
    }

    fn algo(&self, name: &str) -> Option<&AlgoInfo> {
        self.algos.iter().find(|a| a.name == name)
    }

    /// Every hyperparameter name of every algorithm.
    fn all_hyperparams(&self) -> Vec<String> {
        let names: BTreeSet<&String> = self.algos.iter().flat_map(|a| a.defaults.keys()).collect();
        names.into_iter().cloned().collect()
    }

    /// Every parameter name of every environment.
    fn all_env_params(&self) -> Vec<String> {
        let names: BTreeSet<&String> = self
            .envs
            .iter()
            .flat_map(|e| e.params.iter().map(|p| &p.name))
            .collect();
        names.into_iter().cloned().collect()
    }
}

// ---------------------------------------------------------------------------------------------
// Values.

fn boolean(b: bool) -> Value {
    Value {
        kind: Some(Kind::BoolValue(b)),
    }
}

fn null() -> Value {
    Value {
        kind: Some(Kind::NullValue(0)),
    }
}

fn list(values: Vec<Value>) -> Value {
    Value {
        kind: Some(Kind::ListValue(ListValue { values })),
    }
}

fn object(fields: BTreeMap<String, Value>) -> Value {
    Value {
        kind: Some(Kind::StructValue(Struct {
            fields: fields.into_iter().collect(),
        })),
    }
}

/// `value` inside `depth` one-element lists.
fn nest(value: Value, depth: usize) -> Value {
    (0..depth).fold(value, |v, _| list(vec![v]))
}

/// Numbers a parser gets wrong: boundaries of the API's ranges, of integer types and of
/// exact doubles, non-finite values, subnormals.
const SPECIAL_NUMBERS: [f64; 30] = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    2.5,
    1e-9,
    1e-300,
    5e-324,
    16.0,
    64.0,
    4096.0,
    4097.0,
    65_536.0,
    65_537.0,
    1e8,
    100_000_001.0,
    4_294_967_296.0,
    1e10,
    10_000_000_001.0,
    EXACT_INTEGERS,
    1e17,
    1.8446744073709552e19,
    1e300,
    -1e300,
    f64::MAX,
    f64::MIN,
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
];

fn any_number() -> BoxedStrategy<f64> {
    prop_oneof![
        4 => (-1000i32..=100_000).prop_map(f64::from),
        2 => -10.0..10.0f64,
        3 => select(SPECIAL_NUMBERS.to_vec()),
        1 => any::<f64>(),
    ]
    .boxed()
}

/// Words the hyperparameters and parameters take, and near misses.
const WORDS: [&str; 24] = [
    "auto", "auto_0.1", "auto_0", "auto_x", "lin_1e-3", "lin_0.2", "lin_x", "lin_", "lin_NaN",
    "lin_inf", "none", "normal", "ou", "pink", "tanh", "relu", "Tanh", "future", "final",
    "episode", "sparse", "dense", "true", "64",
];

/// A repeated character (not '.', so a quote cut with "..." never extends the run).
fn long_text(min: usize, max: usize) -> BoxedStrategy<String> {
    (
        min..=max,
        select(vec!["x", "\u{e9}", "\u{65e5}", "\u{1f980}", "y"]),
    )
        .prop_map(|(n, c)| c.repeat(n))
        .boxed()
}

fn any_text() -> BoxedStrategy<String> {
    prop_oneof![
        3 => select(WORDS.to_vec()).prop_map(String::from),
        2 => "[a-z_]{0,12}",
        3 => ".{0,24}",
        1 => long_text(150, 260),
        1 => long_text(1000, 5000),
    ]
    .boxed()
}

fn any_value() -> BoxedStrategy<Value> {
    let leaf = prop_oneof![
        1 => Just(Value { kind: None }),
        1 => Just(null()),
        5 => any_number().prop_map(num),
        3 => any_text().prop_map(|s| text(&s)),
        1 => any::<bool>().prop_map(boolean),
        1 => vec(any_number(), 0..2000).prop_map(|xs| list(xs.into_iter().map(num).collect())),
        1 => (0usize..=130).prop_map(|d| nest(num(64.0), d)),
    ];
    leaf.prop_recursive(3, 24, 6, |inner| {
        prop_oneof![
            vec(inner.clone(), 0..6).prop_map(list),
            btree_map(any_text(), inner, 0..4).prop_map(object),
        ]
    })
    .boxed()
}

// ---------------------------------------------------------------------------------------------
// The hyperparameters' documented rules (ListAlgorithms gives the names and defaults; the
// ranges are those the messages and docs state).

/// What a hyperparameter allows.
#[derive(Clone, Copy, Debug)]
enum Rule {
    /// A whole number in [lo, hi].
    Whole(f64, f64),
    /// A number in [lo, hi].
    Number(f64, f64),
    /// A number in [lo, hi], or "lin_<start>" with start in [lo, hi].
    Schedule(f64, f64),
    /// null, or a number in [lo, hi].
    OptNumber(f64, f64),
    /// null, or a schedule in [lo, hi].
    OptSchedule(f64, f64),
    /// true or false.
    Flag,
    /// One of these words.
    OneOf(&'static [&'static str]),
    /// 1 to 16 whole numbers from 1 to 4096.
    Widths,
    /// "auto", "auto_<x>" or a number x, with x in (0, 1000].
    EntCoef,
    /// "auto" or a number in [-1000, 1000].
    TargetEntropy,
    /// -1, or a whole number in [lo, hi] (DQN's gradient_steps, as SB3's).
    WholeOrAll(f64, f64),
}

const GOAL_STRATEGIES: &[&str] = &["future", "final", "episode"];

/// The algorithms whose hyperparameter rules and costs this model has.
const MODELLED_ALGOS: &[&str] = &["ddpg", "td3", "sac", "ppo", "dqn", "a2c", "reinforce"];

/// The algorithms that learn from a replay buffer.
const OFF_POLICY: &[&str] = &["ddpg", "td3", "sac", "dqn"];

/// The rule of `name` for `algo`, and the part of its range a small job keeps to.
fn rule(algo: &str, name: &str) -> Option<(Rule, (f64, f64))> {
    use Rule::*;
    let full = |r: Rule| match r {
        Whole(lo, hi) | Number(lo, hi) | Schedule(lo, hi) => Some((r, (lo, hi))),
        OptNumber(lo, hi) | OptSchedule(lo, hi) => Some((r, (lo, hi))),
        _ => Some((r, (0.0, 0.0))),
    };
    let cheap = |r: Rule, lo: f64, hi: f64| Some((r, (lo, hi)));
    let off_policy = OFF_POLICY.contains(&algo);
    match (name, off_policy) {
        ("learning_rate", _) => full(Schedule(1e-8, 1.0)),
        ("batch_size", _) => cheap(Whole(1.0, 65_536.0), 2.0, 64.0),
        ("gamma", _) => full(Number(0.0, 1.0)),
        ("net_arch", _) => full(Widths),
        ("threads", _) => cheap(Whole(1.0, 64.0), 1.0, 2.0),
        // "bf16" is refused (INVALID_ARGUMENT, naming what the CPU lacks) without AMX-BF16.
        ("precision", _) if dojo::nn::detect_amx().is_ok() => full(OneOf(&["f32", "bf16", "auto"])),
        ("precision", _) => full(OneOf(&["f32", "auto"])),
        ("buffer_size", true) => cheap(Whole(1.0, 1e8), 1.0, 5000.0),
        ("learning_starts", true) => cheap(Whole(0.0, u64::MAX as f64), 0.0, 1e6),
        ("tau", true) => full(Number(1e-6, 1.0)),
        ("train_freq", true) => cheap(Whole(1.0, 1e6), 1.0, 1e6),
        // DQN also takes SB3's -1 (one per environment step of a round).
        ("gradient_steps", true) if algo == "dqn" => cheap(WholeOrAll(1.0, 1e4), 1.0, 4.0),
        ("gradient_steps", true) => cheap(Whole(1.0, 1e4), 1.0, 4.0),
        ("n_sampled_goal", true) => full(Whole(0.0, 64.0)),
        ("goal_selection_strategy", true) => full(OneOf(GOAL_STRATEGIES)),
        ("normalize", true) => full(Flag),
        _ if algo == "dqn" => match name {
            "target_update_interval" => full(Whole(1.0, 1e8)),
            "exploration_fraction" | "exploration_initial_eps" | "exploration_final_eps" => {
                full(Number(0.0, 1.0))
            }
            "prioritized_replay_alpha" | "prioritized_replay_beta0" => full(Number(0.0, 1.0)),
            "prioritized_replay_eps" => full(Number(1e-12, 1.0)),
            "max_grad_norm" => full(Number(1e-8, 1e6)),
            "double_q" | "dueling" | "prioritized_replay" => full(Flag),
            _ => None,
        },
        _ if algo == "sac" => match name {
            "ent_coef" => full(EntCoef),
            "target_update_interval" => full(Whole(1.0, 1e6)),
            "target_entropy" => full(TargetEntropy),
            "use_value_network" => full(Flag),
            _ => None,
        },
        _ if off_policy => match name {
            "policy_delay" => full(Whole(1.0, 1000.0)),
            "target_policy_noise" | "target_noise_clip" | "noise_std" => full(Number(0.0, 10.0)),
            "n_critics" => cheap(Whole(1.0, 10.0), 1.0, 3.0),
            "noise_type" => full(OneOf(&["none", "normal", "ou"])),
            "ou_theta" => full(Number(0.0, 100.0)),
            "ou_dt" => full(Number(1e-6, 1.0)),
            _ => None,
        },
        _ if algo == "a2c" => match name {
            "n_steps" => cheap(Whole(1.0, 1e6), 1.0, 32.0),
            "gae_lambda" => full(Number(0.0, 1.0)),
            "ent_coef" => full(Number(0.0, 10.0)),
            "vf_coef" => full(Number(0.0, 100.0)),
            "max_grad_norm" => full(Number(1e-8, 1e6)),
            "rms_prop_eps" => full(Number(1e-12, 1.0)),
            "use_rms_prop" | "normalize_advantage" | "ortho_init" | "normalize" => full(Flag),
            "n_envs" => cheap(Whole(1.0, 1024.0), 1.0, 4.0),
            "activation_fn" => full(OneOf(&["tanh", "relu"])),
            "workers" => cheap(Whole(1.0, 64.0), 1.0, 2.0),
            _ => None,
        },
        _ if algo == "reinforce" => match name {
            "n_envs" => cheap(Whole(1.0, 1024.0), 1.0, 2.0),
            "vf_coef" => full(Number(0.0, 100.0)),
            "ent_coef" => full(Number(0.0, 10.0)),
            "max_grad_norm" => full(OptNumber(1e-8, 1e6)),
            "baseline" | "normalize_advantage" | "ortho_init" => full(Flag),
            "activation_fn" => full(OneOf(&["tanh", "relu"])),
            _ => None,
        },
        _ => match name {
            "n_steps" => cheap(Whole(1.0, 1e6), 2.0, 256.0),
            "n_epochs" => cheap(Whole(1.0, 1000.0), 1.0, 4.0),
            "gae_lambda" => full(Number(0.0, 1.0)),
            "clip_range" => full(Schedule(1e-6, 10.0)),
            "normalize_advantage" | "ortho_init" => full(Flag),
            "ent_coef" => full(Number(0.0, 10.0)),
            "vf_coef" => full(Number(0.0, 100.0)),
            "clip_range_vf" => full(OptSchedule(1e-6, 1e6)),
            "max_grad_norm" => full(Number(1e-8, 1e6)),
            "kl_target" | "target_kl" => full(OptNumber(1e-8, 10.0)),
            "kl_beta" => full(Number(1e-8, 1e6)),
            "n_envs" => cheap(Whole(1.0, 1024.0), 1.0, 4.0),
            "activation_fn" => full(OneOf(&["tanh", "relu"])),
            "log_std_init" => full(Number(-20.0, 5.0)),
            _ => None,
        },
    }
}

fn number_of(v: &Value) -> Option<f64> {
    match v.kind {
        Some(Kind::NumberValue(x)) => Some(x),
        _ => None,
    }
}

fn is_null(v: &Value) -> bool {
    matches!(v.kind, None | Some(Kind::NullValue(_)))
}

fn in_range(x: f64, lo: f64, hi: f64) -> bool {
    x >= lo && x <= hi
}

/// A whole number in [lo, hi]; `u64::MAX as f64` (2^64) as `hi` stands for u64::MAX.
fn whole_in(x: f64, lo: f64, hi: f64) -> bool {
    x.fract() == 0.0 && x >= lo && (x <= hi && x < 1.8446744073709552e19 || x < hi)
}

fn schedule_ok(v: &Value, lo: f64, hi: f64) -> bool {
    match &v.kind {
        Some(Kind::NumberValue(x)) => in_range(*x, lo, hi),
        Some(Kind::StringValue(s)) => s
            .strip_prefix("lin_")
            .and_then(|x| x.parse::<f64>().ok())
            .is_some_and(|x| in_range(x, lo, hi)),
        _ => false,
    }
}

/// Whether `v` is a value `rule` allows.
fn rule_allows(rule: Rule, v: &Value) -> bool {
    let number = number_of(v);
    let word = match &v.kind {
        Some(Kind::StringValue(s)) => Some(s.as_str()),
        _ => None,
    };
    match rule {
        Rule::Whole(lo, hi) => number.is_some_and(|x| whole_in(x, lo, hi)),
        Rule::Number(lo, hi) => number.is_some_and(|x| in_range(x, lo, hi)),
        Rule::Schedule(lo, hi) => schedule_ok(v, lo, hi),
        Rule::OptNumber(lo, hi) => is_null(v) || number.is_some_and(|x| in_range(x, lo, hi)),
        Rule::OptSchedule(lo, hi) => is_null(v) || schedule_ok(v, lo, hi),
        Rule::Flag => matches!(v.kind, Some(Kind::BoolValue(_))),
        Rule::OneOf(words) => word.is_some_and(|w| words.contains(&w)),
        Rule::Widths => match &v.kind {
            Some(Kind::ListValue(l)) => {
                (1..=16).contains(&l.values.len())
                    && l.values
                        .iter()
                        .all(|w| number_of(w).is_some_and(|x| whole_in(x, 1.0, 4096.0)))
            }
            _ => false,
        },
        Rule::EntCoef => {
            let fine = |x: f64| x > 0.0 && x <= 1e3;
            match word {
                Some("auto") => true,
                Some(w) => w
                    .strip_prefix("auto_")
                    .and_then(|x| x.parse::<f64>().ok())
                    .is_some_and(fine),
                None => number.is_some_and(fine),
            }
        }
        Rule::TargetEntropy => word == Some("auto") || number.is_some_and(|x| x.abs() <= 1e3),
        Rule::WholeOrAll(lo, hi) => number.is_some_and(|x| x == -1.0 || whole_in(x, lo, hi)),
    }
}

/// A value `rule` allows, from the cheap part of its range.
fn allowed_value(rule: Rule, (lo, hi): (f64, f64)) -> BoxedStrategy<Value> {
    let within = move || {
        prop_oneof![
            Just(lo),
            Just(hi),
            (0.0..=1.0f64).prop_map(move |t| lo + t * (hi - lo))
        ]
    };
    match rule {
        // The far end of a range past 2^53, where whole numbers are still exact doubles.
        Rule::Whole(_, top) if top > 1e17 => prop_oneof![
            8 => within().prop_map(|x| num(x.round())),
            1 => select(vec![EXACT_INTEGERS, 1e17]).prop_map(num),
        ]
        .boxed(),
        Rule::Whole(..) => within().prop_map(|x| num(x.round())).boxed(),
        Rule::Number(..) => within().prop_map(num).boxed(),
        Rule::Schedule(..) => (within(), any::<bool>())
            .prop_map(|(x, lin)| {
                if lin {
                    text(&format!("lin_{x}"))
                } else {
                    num(x)
                }
            })
            .boxed(),
        Rule::OptNumber(..) => prop_oneof![Just(null()), within().prop_map(num)].boxed(),
        Rule::OptSchedule(..) => prop_oneof![
            Just(null()),
            within().prop_map(num),
            within().prop_map(|x| text(&format!("lin_{x}")))
        ]
        .boxed(),
        Rule::Flag => any::<bool>().prop_map(boolean).boxed(),
        Rule::OneOf(words) => select(words.to_vec()).prop_map(text).boxed(),
        Rule::Widths => vec(1u32..=32, 1..=3)
            .prop_map(|ws| list(ws.into_iter().map(|w| num(w.into())).collect()))
            .boxed(),
        Rule::EntCoef => prop_oneof![
            Just(text("auto")),
            (1e-3..=1e3f64).prop_map(|x| text(&format!("auto_{x}"))),
            (1e-3..=1e3f64).prop_map(num),
        ]
        .boxed(),
        Rule::TargetEntropy => {
            prop_oneof![Just(text("auto")), (-1e3..=1e3f64).prop_map(num)].boxed()
        }
        Rule::WholeOrAll(..) => {
            prop_oneof![Just(num(-1.0)), within().prop_map(|x| num(x.round()))].boxed()
        }
    }
}

/// A value near or past the edge of what `rule` allows, or of the wrong kind.
fn edge_value(rule: Rule) -> BoxedStrategy<Value> {
    let (lo, hi) = match rule {
        Rule::Whole(lo, hi)
        | Rule::WholeOrAll(lo, hi)
        | Rule::Number(lo, hi)
        | Rule::Schedule(lo, hi)
        | Rule::OptNumber(lo, hi)
        | Rule::OptSchedule(lo, hi) => (lo, hi),
        Rule::EntCoef => (0.0, 1e3),
        Rule::TargetEntropy => (-1e3, 1e3),
        Rule::Widths => (1.0, 4096.0),
        Rule::Flag | Rule::OneOf(_) => (0.0, 1.0),
    };
    let step = (hi - lo).abs().max(1.0) * 1e-3;
    let mut numbers = vec![
        lo - 1.0,
        lo - step,
        hi + 1.0,
        hi + step,
        lo + 0.5,
        -lo,
        hi * 2.0,
    ];
    if hi > 1e17 {
        // Inside a range that reaches past 2^53: whole numbers a double holds exactly.
        numbers.extend([EXACT_INTEGERS, 1e17, 2f64.powi(63)]);
    }
    prop_oneof![
        2 => select(numbers).prop_map(num),
        1 => select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300]).prop_map(num),
        1 => any_text().prop_map(|s| text(&s)),
        1 => Just(text(&format!("lin_{}", hi * 2.0))),
        1 => any::<bool>().prop_map(boolean),
        1 => Just(null()),
        1 => Just(list(Vec::new())),
        1 => vec(select(vec![0.0, 64.0, 4097.0, 2.5, -1.0]), 1..20)
            .prop_map(|xs| list(xs.into_iter().map(num).collect())),
        1 => (1usize..=5).prop_map(|d| nest(num(64.0), d)),
        1 => Just(object(BTreeMap::from([("x".to_owned(), num(1.0))]))),
    ]
    .boxed()
}

// ---------------------------------------------------------------------------------------------
// Generators of requests.

/// Label keys and values shared by StartJob and ListJobs, so filters match some jobs.
const LABEL_KEYS: [&str; 5] = ["team", "fuzz", "k0", "k1", "k.2-x_y"];
const LABEL_VALUES: [&str; 4] = ["rl", "a", "b", ""];

fn valid_labels() -> BoxedStrategy<BTreeMap<String, String>> {
    let key = prop_oneof![
        3 => select(LABEL_KEYS.to_vec()).prop_map(String::from),
        1 => "[a-z0-9_.-]{1,63}",
    ];
    // Values are counted in characters: multi-byte ones near the 200 limit find a byte count.
    let value = prop_oneof![
        3 => select(LABEL_VALUES.to_vec()).prop_map(String::from),
        1 => ".{0,40}",
        1 => long_text(101, 200),
    ];
    prop_oneof![
        8 => btree_map(key.clone(), value.clone(), 0..4),
        1 => btree_map("[a-z0-9]{1,10}", value, 64..=64),
    ]
    .boxed()
}

fn case_variant(name: &str) -> BoxedStrategy<String> {
    let name = name.to_owned();
    vec(any::<bool>(), name.len())
        .prop_map(move |upper| {
            name.chars()
                .zip(upper)
                .map(|(c, u)| if u { c.to_ascii_uppercase() } else { c })
                .collect()
        })
        .boxed()
}

/// Base hyperparameters that keep a job small and quick.
fn small_hyperparams(algo: &str) -> BoxedStrategy<BTreeMap<String, Value>> {
    let widths = vec(select(vec![4.0, 8.0, 16.0, 32.0]), 1..=2)
        .prop_map(|ws| list(ws.into_iter().map(num).collect()));
    if algo == "ppo" {
        (widths, 4u32..=128, 1u32..=4, 2u32..=64, 1u32..=3)
            .prop_map(|(net, n_steps, n_envs, batch, epochs)| {
                BTreeMap::from([
                    ("net_arch".to_owned(), net),
                    ("n_steps".to_owned(), num(n_steps.into())),
                    ("n_envs".to_owned(), num(n_envs.into())),
                    ("batch_size".to_owned(), num(batch.into())),
                    ("n_epochs".to_owned(), num(epochs.into())),
                ])
            })
            .boxed()
    } else if algo == "a2c" {
        (widths, 1u32..=32, 1u32..=4)
            .prop_map(|(net, n_steps, n_envs)| {
                BTreeMap::from([
                    ("net_arch".to_owned(), net),
                    ("n_steps".to_owned(), num(n_steps.into())),
                    ("n_envs".to_owned(), num(n_envs.into())),
                ])
            })
            .boxed()
    } else if algo == "reinforce" {
        (widths, 1u32..=2)
            .prop_map(|(net, n_envs)| {
                BTreeMap::from([
                    ("net_arch".to_owned(), net),
                    ("n_envs".to_owned(), num(n_envs.into())),
                ])
            })
            .boxed()
    } else {
        (widths, 4u32..=64, 64u32..=4000, 0u32..=300)
            .prop_map(|(net, batch, buffer, starts)| {
                BTreeMap::from([
                    ("net_arch".to_owned(), net),
                    ("batch_size".to_owned(), num(batch.into())),
                    ("buffer_size".to_owned(), num(buffer.into())),
                    ("learning_starts".to_owned(), num(starts.into())),
                ])
            })
            .boxed()
    }
}

/// A few more hyperparameters of `algo` with allowed values, from the cheap parts of their
/// ranges.
fn extra_hyperparams(cat: &Catalog, algo: &str) -> BoxedStrategy<BTreeMap<String, Value>> {
    let ruled: Vec<(String, Rule, (f64, f64))> = cat
        .algo(algo)
        .map(|a| {
            a.defaults
                .keys()
                .filter(|n| n.as_str() != "net_arch")
                .filter_map(|n| rule(algo, n).map(|(r, cheap)| (n.clone(), r, cheap)))
                .collect()
        })
        .unwrap_or_default();
    if ruled.is_empty() {
        return Just(BTreeMap::new()).boxed();
    }
    vec(
        select(ruled).prop_flat_map(|(name, r, cheap)| {
            allowed_value(r, cheap).prop_map(move |v| (name.clone(), v))
        }),
        0..3,
    )
    .prop_map(|pairs| pairs.into_iter().collect())
    .boxed()
}

fn param_value(p: &pb::Parameter, valid: bool) -> BoxedStrategy<Value> {
    use pb::parameter::Kind as K;
    match (&p.kind, valid) {
        (Some(K::Float(f)), true) => {
            let (lo, hi) = (f.min, f.max);
            prop_oneof![
                Just(lo),
                Just(hi),
                Just(f.default),
                (0.0..=1.0f64).prop_map(move |t| lo + t * (hi - lo))
            ]
            .prop_map(num)
            .boxed()
        }
        (Some(K::Int(i)), true) => {
            // Long episodes are allowed but slow to record; most jobs keep short ones.
            let hi = i.max.min(i.min + 500);
            prop_oneof![Just(i.min), Just(i.default), i.min..=hi, Just(i.max)]
                .prop_map(|x| num(x as f64))
                .boxed()
        }
        (Some(K::Bool(_)), true) => any::<bool>().prop_map(boolean).boxed(),
        (Some(K::Choice(c)), true) => select(c.options.clone()).prop_map(|s| text(&s)).boxed(),
        (Some(K::Float(f)), false) => edge_value(Rule::Number(f.min, f.max)).boxed(),
        (Some(K::Int(i)), false) => edge_value(Rule::Whole(i.min as f64, i.max as f64)),
        (Some(K::Bool(_)), false) => edge_value(Rule::Flag),
        (Some(K::Choice(c)), false) => {
            let first = c.options.first().cloned().unwrap_or_default();
            prop_oneof![
                Just(text(&first.to_uppercase())),
                Just(text(&format!("{first} "))),
                edge_value(Rule::Flag),
            ]
            .boxed()
        }
        (None, _) => any_value(),
    }
}

fn env_params(env: &EnvInfo, valid: bool) -> BoxedStrategy<BTreeMap<String, Value>> {
    if env.params.is_empty() {
        return Just(BTreeMap::new()).boxed();
    }
    vec(
        select(env.params.clone())
            .prop_flat_map(move |p| param_value(&p, valid).prop_map(move |v| (p.name.clone(), v))),
        0..3,
    )
    .prop_map(|pairs| pairs.into_iter().collect())
    .boxed()
}

/// Mostly Pendulum, the cheapest environment; the others now and then.
/// An environment for a spec of `algo`: mostly one it runs on (Pendulum-v1 for the box
/// algorithms, a discrete environment for the others), else any (refused on `spec.algo` when
/// the kinds differ).
fn env_choice(cat: &Catalog, algo: &str) -> BoxedStrategy<EnvInfo> {
    let runs_box = cat
        .algo(algo)
        .is_none_or(|a| a.action_spaces.iter().any(|k| k == "box"));
    let favoured: Vec<EnvInfo> = cat
        .envs
        .iter()
        .filter(|e| {
            if runs_box {
                e.id == "Pendulum-v1"
            } else {
                e.discrete.is_some()
            }
        })
        .cloned()
        .collect();
    let all = cat.envs.clone();
    if favoured.is_empty() {
        return select(all).boxed();
    }
    prop_oneof![3 => select(favoured), 1 => select(all)].boxed()
}

fn request_id() -> BoxedStrategy<String> {
    prop_oneof![
        12 => Just(String::new()),
        // A few keys per worker, so some are used again, with the same spec or another.
        3 => (0u8..4).prop_map(|k| format!("fuzz-key-{k}")),
        2 => "[!-~]{1,120}",
        1 => prop_oneof![
            Just("has space".to_owned()),
            Just("x".repeat(129)),
            Just("cl\u{e9}".to_owned()),
            Just("tab\t".to_owned()),
            Just("\u{7f}".to_owned()),
        ],
    ]
    .boxed()
}

/// A spec's generated scalars: seed, total_steps, stop_score, eval_every_steps, eval_episodes
/// and checkpoint_every_steps.
type Scalars = (u64, u64, Option<f64>, u64, u32, u64);
/// A spec's early stopping and retention: patience, min_delta, patience_warmup_evals and
/// keep_checkpoints.
type Stopping = (u32, f64, u32, u32);

/// Early stopping and retention a valid spec may ask for: patience (with its options) only
/// where the spec evaluates, which `assemble_valid` sees to.
fn valid_stopping() -> BoxedStrategy<Stopping> {
    (
        prop_oneof![3 => Just(0u32), 1 => 1u32..=5],
        prop_oneof![2 => Just(0.0), 1 => 0.0..50.0f64, 1 => Just(1e9)],
        prop_oneof![3 => Just(0u32), 1 => 1u32..=3],
        prop_oneof![3 => Just(0u32), 1 => 1u32..=4, 1 => Just(1000u32)],
    )
        .boxed()
}

/// A JobSpec from generated parts.
fn assemble(
    name: String,
    labels: impl IntoIterator<Item = (String, String)>,
    env_id: String,
    env_params: impl IntoIterator<Item = (String, Value)>,
    algo: String,
    hyperparams: impl IntoIterator<Item = (String, Value)>,
    (scalars, stopping): (Scalars, Stopping),
) -> pb::JobSpec {
    let (seed, total_steps, stop_score, eval_every_steps, eval_episodes, checkpoint_every_steps) =
        scalars;
    let (patience, min_delta, patience_warmup_evals, keep_checkpoints) = stopping;
    pb::JobSpec {
        name,
        labels: labels.into_iter().collect(),
        env_id,
        env_params: env_params.into_iter().collect(),
        algo,
        hyperparams: hyperparams.into_iter().collect(),
        seed,
        total_steps,
        stop_score,
        eval_every_steps,
        eval_episodes,
        checkpoint_every_steps,
        patience,
        min_delta,
        patience_warmup_evals,
        keep_checkpoints,
        init_from: None,
    }
}

/// A job the server must accept: a small configuration with optional extras, all allowed.
fn valid_spec(cat: &Catalog) -> BoxedStrategy<pb::JobSpec> {
    let algos: Vec<String> = cat.algos.iter().map(|a| a.name.clone()).collect();
    let (cat, envs) = (cat.clone(), cat.clone());
    select(algos)
        .prop_flat_map(move |algo| (env_choice(&envs, &algo), Just(algo)))
        .prop_flat_map(move |(env, algo)| {
            let head = (
                prop_oneof![3 => Just(String::new()), 1 => ".{0,200}", 1 => long_text(190, 200)],
                valid_labels(),
                case_variant(&algo),
                small_hyperparams(&algo),
                extra_hyperparams(&cat, &algo),
                env_params(&env, true),
            );
            let tail = (
                any::<u64>(),
                prop_oneof![6 => 1u64..=3000, 1 => Just(1u64), 1 => Just(10_000_000_000u64)],
                prop_oneof![
                    4 => Just(None),
                    1 => (-2000.0..0.0f64).prop_map(Some),
                    1 => select(vec![-1e300, 1e300, 0.0]).prop_map(Some),
                ],
                prop_oneof![4 => Just(0u64), 1 => 1u64..=3000],
                prop_oneof![4 => Just(0u32), 2 => 1u32..=10, 1 => Just(1000u32)],
                prop_oneof![4 => Just(0u64), 1 => 1u64..=5000, 1 => Just(1u64)],
            );
            (Just(env.id.clone()), head, tail, valid_stopping()).prop_map(
                |(env_id, head, tail, stopping)| {
                    let (name, labels, algo, mut hyperparams, extra, env_params) = head;
                    hyperparams.extend(extra);
                    // Patience counts evaluations; its options mean nothing without it.
                    let evaluates = tail.3 > 0;
                    let (patience, min_delta, warmup, keep) = stopping;
                    let stopping = if evaluates && patience > 0 {
                        (patience, min_delta, warmup, keep)
                    } else {
                        (0, 0.0, 0, keep)
                    };
                    assemble(
                        name,
                        labels,
                        env_id,
                        env_params,
                        algo,
                        hyperparams,
                        (tail, stopping),
                    )
                },
            )
        })
        .boxed()
}

/// One change that breaks a valid spec (or, now and then, one the docs allow after all).
#[derive(Clone, Debug)]
enum Mutation {
    Name(String),
    LabelKey(String),
    LabelValue(String),
    ManyLabels(usize),
    EnvId(String),
    Algo(String),
    TotalSteps(u64),
    StopScore(f64),
    EvalEpisodes(u32),
    EvalEvery(u64),
    CheckpointEvery(u64),
    /// Patience without an evaluation cadence.
    PatienceAlone(u32),
    /// A min_delta below 0 or not finite (with patience and evaluations), or any above 0
    /// without patience.
    MinDelta(f64, bool),
    /// A warm-up without patience.
    WarmupAlone(u32),
    KeepCheckpoints(u32),
    /// A hyperparameter of the spec's algorithm, with a value at or past its edges, or any.
    KnownHyper(String, Value),
    /// Any name with any value.
    Hyper(String, Value),
    /// A parameter of the spec's environment, with a value at or past its edges, or any.
    KnownParam(String, Value),
    Param(String, Value),
    NoSpec,
    NetArch(Value),
    Big(String, Value),
}

fn mutation(cat: &Catalog, spec: &pb::JobSpec) -> BoxedStrategy<Mutation> {
    let algo = spec.algo.to_ascii_lowercase();
    let own_hypers: Vec<(String, Option<Rule>)> = cat
        .algo(&algo)
        .map(|a| {
            a.defaults
                .keys()
                .map(|n| (n.clone(), rule(&algo, n).map(|(r, _)| r)))
                .collect()
        })
        .unwrap_or_default();
    let own_params: Vec<pb::Parameter> = cat
        .env(&spec.env_id)
        .map(|e| e.params.clone())
        .unwrap_or_default();
    let known_hyper = select(own_hypers).prop_flat_map(|(name, r)| {
        let edge = r.map_or_else(any_value, edge_value);
        (Just(name), prop_oneof![1 => edge, 1 => any_value()])
            .prop_map(|(n, v)| Mutation::KnownHyper(n, v))
    });
    let known_param = select(own_params).prop_flat_map(|p| {
        (
            Just(p.name.clone()),
            prop_oneof![1 => param_value(&p, false), 1 => any_value()],
        )
            .prop_map(|(n, v)| Mutation::KnownParam(n, v))
    });
    let hyper_names = cat.all_hyperparams();
    let param_names = cat.all_env_params();
    let typo = |names: Vec<String>| {
        (select(names), 0u8..4).prop_map(|(n, how)| match how {
            0 => format!("{n}s"),
            1 => n.to_uppercase(),
            2 => format!(" {n}"),
            _ => n.replace('_', "-"),
        })
    };
    let fake_name = prop_oneof![
        2 => typo(hyper_names.clone()),
        1 => select(hyper_names),
        1 => select(param_names.clone()),
        1 => any_text(),
        1 => Just(String::new()),
    ];
    let fake_param = prop_oneof![
        2 => typo(param_names.clone()),
        1 => select(param_names),
        1 => any_text(),
    ];
    let env_ids: Vec<String> = cat.envs.iter().map(|e| e.id.clone()).collect();
    let algo_names: Vec<String> = cat.algos.iter().map(|a| a.name.clone()).collect();
    let first = prop_oneof![
        1 => prop_oneof![long_text(201, 400), ".{201,260}"].prop_map(Mutation::Name),
        1 => prop_oneof![
            Just(String::new()),
            Just("Team".to_owned()),
            Just("a b".to_owned()),
            Just("k\u{e9}".to_owned()),
            Just("x".repeat(64)),
            any_text(),
        ]
        .prop_map(Mutation::LabelKey),
        1 => long_text(201, 300).prop_map(Mutation::LabelValue),
        1 => (65usize..=70).prop_map(Mutation::ManyLabels),
        2 => prop_oneof![
            Just(String::new()),
            Just("Pendulum-v2".to_owned()),
            Just(" Pendulum-v1".to_owned()),
            (select(env_ids.clone())).prop_map(|id| id.to_lowercase()),
            any_text(),
        ]
        .prop_map(Mutation::EnvId),
        2 => prop_oneof![
            Just(String::new()),
            Just("sac2".to_owned()),
            Just("s a c".to_owned()),
            Just("\u{17f}ac".to_owned()),
            select(algo_names).prop_map(|a| format!("{a} ")),
            any_text(),
        ]
        .prop_map(Mutation::Algo),
        1 => select(vec![0, 10_000_000_001, u64::MAX]).prop_map(Mutation::TotalSteps),
        1 => select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY]).prop_map(Mutation::StopScore),
        1 => prop_oneof![Just(1001u32), Just(u32::MAX), 1001u32..=u32::MAX]
            .prop_map(Mutation::EvalEpisodes),
    ];
    let second = prop_oneof![
        1 => prop_oneof![Just(10_000_000_001u64), Just(u64::MAX)].prop_map(Mutation::EvalEvery),
        1 => prop_oneof![Just(10_000_000_001u64), Just(u64::MAX)]
            .prop_map(Mutation::CheckpointEvery),
        1 => prop_oneof![
            (1u32..=10).prop_map(Mutation::PatienceAlone),
            (
                prop_oneof![
                    Just(-1.0),
                    Just(-1e-300),
                    Just(f64::NAN),
                    Just(f64::INFINITY),
                    Just(f64::NEG_INFINITY),
                ],
                Just(true)
            )
                .prop_map(|(d, with)| Mutation::MinDelta(d, with)),
            (1e-9..1e9f64, Just(false)).prop_map(|(d, with)| Mutation::MinDelta(d, with)),
            (1u32..=u32::MAX).prop_map(Mutation::WarmupAlone),
            prop_oneof![Just(1001u32), 1001u32..=u32::MAX].prop_map(Mutation::KeepCheckpoints),
        ],
        5 => known_hyper,
        2 => (fake_name, any_value()).prop_map(|(n, v)| Mutation::Hyper(n, v)),
        2 => known_param,
        1 => (fake_param, any_value()).prop_map(|(n, v)| Mutation::Param(n, v)),
        1 => Just(Mutation::NoSpec),
        2 => prop_oneof![
            (17usize..=20).prop_map(|n| list(vec![num(4.0); n])),
            Just(list(vec![num(4097.0)])),
            Just(list(vec![num(0.0)])),
            Just(list(vec![])),
            Just(list(vec![num(64.5)])),
            Just(list(vec![nest(num(64.0), 1)])),
            Just(list(vec![num(4096.0); 16])),
        ]
        .prop_map(Mutation::NetArch),
        1 => prop_oneof![
            Just(("net_arch".to_owned(), list(vec![num(4096.0); 3]))),
            Just(("net_arch".to_owned(), list(vec![num(2048.0); 2]))),
            Just(("buffer_size".to_owned(), num(1e8))),
            Just(("buffer_size".to_owned(), num(3e7))),
            Just(("batch_size".to_owned(), num(65_536.0))),
            Just(("n_envs".to_owned(), num(1024.0))),
        ]
        .prop_map(|(n, v)| Mutation::Big(n, v)),
    ];
    prop_oneof![1 => first, 1 => second].boxed()
}

fn apply(mut spec: pb::JobSpec, m: Mutation) -> Option<pb::JobSpec> {
    match m {
        Mutation::Name(n) => spec.name = n,
        Mutation::LabelKey(k) => {
            spec.labels.insert(k, "v".into());
        }
        Mutation::LabelValue(v) => {
            spec.labels.insert("team".into(), v);
        }
        Mutation::ManyLabels(n) => {
            spec.labels = (0..n).map(|i| (format!("l{i}"), "v".to_owned())).collect();
        }
        Mutation::EnvId(id) => spec.env_id = id,
        Mutation::Algo(a) => spec.algo = a,
        Mutation::TotalSteps(n) => spec.total_steps = n,
        Mutation::StopScore(s) => spec.stop_score = Some(s),
        Mutation::EvalEpisodes(n) => spec.eval_episodes = n,
        Mutation::EvalEvery(n) => spec.eval_every_steps = n,
        Mutation::CheckpointEvery(n) => spec.checkpoint_every_steps = n,
        Mutation::PatienceAlone(n) => {
            spec.patience = n;
            spec.eval_every_steps = 0;
        }
        Mutation::MinDelta(d, with_patience) => {
            spec.min_delta = d;
            if with_patience {
                spec.patience = spec.patience.max(1);
                spec.eval_every_steps = spec.eval_every_steps.max(500);
            } else {
                (spec.patience, spec.patience_warmup_evals) = (0, 0);
            }
        }
        Mutation::WarmupAlone(n) => {
            spec.patience_warmup_evals = n;
            (spec.patience, spec.min_delta) = (0, 0.0);
        }
        Mutation::KeepCheckpoints(n) => spec.keep_checkpoints = n,
        Mutation::KnownHyper(n, v) | Mutation::Hyper(n, v) => {
            spec.hyperparams.insert(n, v);
        }
        Mutation::KnownParam(n, v) => {
            spec.env_params.insert(n, v);
        }
        Mutation::Param(n, v) => {
            spec.env_params.insert(n, v);
        }
        Mutation::NoSpec => return None,
        Mutation::NetArch(v) => {
            spec.hyperparams.insert("net_arch".into(), v);
        }
        Mutation::Big(n, v) => {
            spec.hyperparams.insert(n, v);
        }
    }
    Some(spec)
}

/// A spec put together from any parts: real and fake names, any values, any numbers.
fn chaos_spec(cat: &Catalog) -> BoxedStrategy<pb::JobSpec> {
    let env_ids: Vec<String> = cat.envs.iter().map(|e| e.id.clone()).collect();
    let algo_names: Vec<String> = cat.algos.iter().map(|a| a.name.clone()).collect();
    let hyper_names = cat.all_hyperparams();
    let param_names = cat.all_env_params();
    let env_id = prop_oneof![4 => select(env_ids), 1 => any_text()];
    let algo = prop_oneof![
        4 => select(algo_names).prop_flat_map(|a| case_variant(&a)),
        1 => any_text(),
    ];
    let hyper_name = prop_oneof![4 => select(hyper_names), 1 => any_text()];
    let param_name = prop_oneof![4 => select(param_names), 1 => any_text()];
    let u64s = || {
        prop_oneof![
            3 => 0u64..=5000,
            1 => select(vec![0, 1, 10_000_000_000, 10_000_000_001, u64::MAX]),
            1 => any::<u64>(),
        ]
    };
    let head = (
        prop_oneof![3 => ".{0,30}", 1 => any_text()],
        prop_oneof![
            3 => btree_map("[a-z]{1,4}", ".{0,8}", 0..3),
            1 => btree_map(any_text(), any_text(), 0..3),
        ],
        env_id,
        btree_map(param_name, any_value(), 0..3),
        algo,
        btree_map(hyper_name, any_value(), 0..5),
    );
    let tail = (
        any::<u64>(),
        u64s(),
        prop::option::of(any_number()),
        u64s(),
        prop_oneof![3 => 0u32..=10, 1 => any::<u32>()],
        u64s(),
    );
    let stopping = (
        prop_oneof![2 => Just(0u32), 1 => 0u32..=10, 1 => any::<u32>()],
        prop_oneof![2 => Just(0.0), 1 => any_number()],
        prop_oneof![2 => Just(0u32), 1 => any::<u32>()],
        prop_oneof![2 => Just(0u32), 1 => 0u32..=1001, 1 => any::<u32>()],
    );
    (head, tail, stopping)
        .prop_map(|(head, tail, stopping)| {
            let (name, labels, env_id, env_params, algo, hyperparams) = head;
            assemble(
                name,
                labels,
                env_id,
                env_params,
                algo,
                hyperparams,
                (tail, stopping),
            )
        })
        .boxed()
}

fn start_call(spec: BoxedStrategy<Option<pb::JobSpec>>) -> BoxedStrategy<Call> {
    let init_from = prop_oneof![5 => Just(None), 1 => init_from().prop_map(Some)];
    (spec, init_from, request_id(), plan())
        .prop_map(|(mut spec, init_from, request_id, plan)| {
            if let Some(spec) = &mut spec {
                spec.init_from = init_from;
            }
            Call::Start {
                request: Box::new(pb::StartJobRequest { spec, request_id }),
                plan,
            }
        })
        .boxed()
}

/// An `init_from` naming any job id and any checkpoint selector, in range or not, with a
/// step where it belongs or not: the jobs it names are the fuzzer's own, so some start from
/// a real checkpoint (an accepted one must then run, and end, like any job).
fn init_from() -> BoxedStrategy<pb::InitFrom> {
    (
        job_id(),
        prop_oneof![8 => 0i32..=3, 1 => select(vec![-1, 4, i32::MAX])],
        prop_oneof![3 => Just(0u64), 1 => select(vec![500, 1000, 2000]), 1 => any::<u64>()],
        any::<bool>(),
    )
        .prop_map(|(job_id, checkpoint, step, replay_buffer)| pb::InitFrom {
            job_id,
            checkpoint,
            step,
            replay_buffer,
        })
        .boxed()
}

/// A job's owner plan: stopped after 0 to 10 requests; one job in three paused before, at
/// once or later, and two of those resumed before the stop.
fn plan() -> BoxedStrategy<Plan> {
    (0u8..=10)
        .prop_flat_map(|stop_after| {
            let pause = prop_oneof![2 => Just(None), 1 => (0..=stop_after).prop_map(Some)];
            (Just(stop_after), pause)
        })
        .prop_flat_map(|(stop_after, pause_after)| {
            let resume = match pause_after {
                None => Just(None).boxed(),
                Some(p) => {
                    prop_oneof![1 => Just(None), 2 => (p..=stop_after).prop_map(Some)].boxed()
                }
            };
            let update = prop_oneof![1 => Just(None), 1 => (0..=stop_after).prop_map(Some)];
            (resume, update).prop_map(move |(resume_after, update_after)| Plan {
                pause_after,
                resume_after,
                stop_after,
                update_after,
            })
        })
        .boxed()
}

/// Job ids: existing ones (ids are 1, 2, 3, ... in submission order), unknown ones, the
/// canonical form's edges and near misses, and garbage.
fn job_id() -> BoxedStrategy<String> {
    let near = (1u64..=60, 0u8..12).prop_map(|(n, how)| match how {
        0 => format!("job-0{n}"),
        1 => format!("job-+{n}"),
        2 => format!("JOB-{n}"),
        3 => format!("job-{n} "),
        4 => format!(" job-{n}"),
        5 => format!("job-{n}\n"),
        6 => format!("job_{n}"),
        7 => format!("job-{n}.0"),
        8 => format!("job--{n}"),
        9 => format!("job-{n}x"),
        10 => format!("job-\u{663}{n}"),
        _ => format!("job-{n}\u{0}"),
    });
    prop_oneof![
        8 => (1u64..=60).prop_map(|n| format!("job-{n}")),
        3 => (1u64..=5000).prop_map(|n| format!("job-{n}")),
        1 => select(vec![
            "job-0",
            "job-",
            "job",
            "",
            "job-18446744073709551615",
            "job-18446744073709551616",
            "job-99999999999999999999999",
        ])
        .prop_map(String::from),
        4 => near,
        2 => any_text(),
    ]
    .boxed()
}

fn policy_choice() -> BoxedStrategy<i32> {
    prop_oneof![
        8 => 0i32..=2,
        1 => select(vec![3, -1, i32::MAX, i32::MIN]),
    ]
    .boxed()
}

fn observation() -> BoxedStrategy<Vec<f32>> {
    let value = prop_oneof![
        12 => -5.0f32..5.0,
        1 => select(vec![
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            -f32::MAX,
            1e30,
            1e-40,
            -0.0,
        ]),
    ];
    let len = prop_oneof![
        6 => select(vec![3usize, 4, 8, 16]),
        3 => 0usize..20,
        1 => 1000usize..5000,
    ];
    len.prop_flat_map(move |n| vec(value.clone(), n)).boxed()
}

fn typed_call(cat: &Catalog) -> BoxedStrategy<Call> {
    let cat_m = cat.clone();
    let valid = valid_spec(cat).prop_map(Some).boxed();
    let mutated = valid_spec(cat)
        .prop_flat_map(move |spec| (mutation(&cat_m, &spec), Just(spec)))
        .prop_map(|(m, spec)| apply(spec, m))
        .boxed();
    let chaos = chaos_spec(cat).prop_map(Some).boxed();
    let get = job_id().prop_map(|job_id| Call::Get(pb::GetJobRequest { job_id }));
    let control = |c: Control| job_id().prop_map(move |id| c.call(id));
    let state = prop_oneof![
        8 => 0i32..=LAST_STATE,
        1 => select(vec![LAST_STATE + 1, -1, i32::MAX]),
    ];
    let token = prop_oneof![
        6 => Just(String::new()),
        3 => (1u64..=5000).prop_map(|n| n.to_string()),
        2 => select(vec!["0", "-1", "+5", "007", "18446744073709551616", "x", " 5", "5 "])
            .prop_map(String::from),
        1 => any_text(),
    ];
    let filter = prop_oneof![
        3 => Just(BTreeMap::new()),
        2 => btree_map(
            select(LABEL_KEYS.to_vec()).prop_map(String::from),
            select(LABEL_VALUES.to_vec()).prop_map(String::from),
            1..3,
        ),
        1 => btree_map(any_text(), any_text(), 1..3),
    ];
    let page = prop_oneof![4 => Just(0u32), 4 => 1u32..=20, 1 => Just(1000u32), 1 => select(vec![1001, u32::MAX])];
    let list = (state, filter, page, token).prop_map(|(state, labels, page_size, page_token)| {
        Call::List(pb::ListJobsRequest {
            state,
            labels: labels.into_iter().collect(),
            page_size,
            page_token,
        })
    });
    let update = (
        job_id(),
        (
            proptest::option::of(prop_oneof![
                8 => 1u64..=100_000,
                1 => select(vec![0, 10_000_000_000, 10_000_000_001, u64::MAX]),
            ]),
            proptest::option::of(prop_oneof![
                8 => -2000.0f64..0.0,
                1 => select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY]),
            ]),
            prop_oneof![10 => Just(false), 1 => Just(true)],
            proptest::option::of(prop_oneof![
                8 => 0u64..=5000,
                1 => select(vec![10_000_000_001, u64::MAX]),
            ]),
            proptest::option::of(prop_oneof![8 => 0u32..=10, 1 => 1001u32..=u32::MAX]),
        ),
        prop_oneof![
            3 => Just(BTreeMap::new()),
            2 => btree_map(update_name(), update_value(), 1..3),
        ],
    )
        .prop_map(
            |(job_id, (total_steps, stop_score, clear, every, episodes), hyper)| {
                Call::Update(pb::UpdateJobRequest {
                    job_id,
                    total_steps,
                    stop_score,
                    clear_stop_score: clear,
                    eval_every_steps: every,
                    eval_episodes: episodes,
                    hyperparams: hyper.into_iter().collect(),
                })
            },
        );
    let positions = || prop_oneof![4 => Just(0u64), 2 => 1u64..=20, 1 => Just(u64::MAX)];
    let stream = (job_id(), positions(), positions()).prop_map(|(job_id, from, after)| {
        Call::Stream(pb::StreamMetricsRequest {
            job_id,
            from_episode: from,
            after_sequence: after,
        })
    });
    let act = (
        job_id(),
        observation(),
        policy_choice(),
        any::<bool>(),
        any::<u64>(),
    )
        .prop_map(|(job_id, observation, policy, stochastic, seed)| {
            Call::Act(pb::ActRequest {
                job_id,
                observation,
                policy,
                stochastic,
                seed,
            })
        });
    let format = || prop_oneof![8 => 0i32..=2, 1 => select(vec![-1, 3, i32::MAX])];
    let export = (job_id(), policy_choice(), format()).prop_map(|(job_id, policy, format)| {
        Call::Export(pb::ExportPolicyRequest {
            job_id,
            policy,
            format,
        })
    });
    let checkpoints =
        job_id().prop_map(|job_id| Call::Checkpoints(pb::ListCheckpointsRequest { job_id }));
    let render = (
        job_id(),
        policy_choice(),
        any::<bool>(),
        any::<u64>(),
        format(),
        render_size(),
    )
        .prop_map(
            |(job_id, policy, random_policy, seed, format, (max_steps, width))| {
                Call::Render(pb::RenderEpisodeRequest {
                    job_id,
                    policy,
                    random_policy,
                    seed,
                    format,
                    max_steps,
                    width,
                })
            },
        );
    let listing = prop_oneof![
        Just(Call::ListEnvironments),
        Just(Call::ListAlgorithms),
        prop_oneof![
            Just(String::new()),
            Just("dojo.v1.DojoService".to_owned()),
            any_text(),
        ]
        .prop_map(Call::Health),
    ];
    prop_oneof![
        10 => start_call(valid),
        6 => start_call(mutated),
        5 => start_call(chaos),
        8 => get,
        6 => list,
        5 => control(Control::Stop),
        4 => control(Control::Pause),
        4 => control(Control::Resume),
        5 => update,
        5 => stream,
        10 => act,
        4 => export,
        4 => render,
        4 => checkpoints,
        3 => listing,
    ]
    .boxed()
}

/// RenderEpisode's `max_steps` and `width`: mostly a few steps at a small width, so that an
/// accepted render (whose GIF costs about 8 ns a pixel) stays cheap; now and then a whole
/// episode (0: the time limit), the 10,000-step cap and past it, or a width at or past the
/// edges (widths only matter with a GIF; any other nonzero one is refused).
fn render_size() -> BoxedStrategy<(u32, u32)> {
    let small_width = prop_oneof![3 => Just(0u32), 4 => 16u32..=64];
    let edge_width = select(vec![1u32, 15, 16, 17, 799, 800, 801, u32::MAX]);
    prop_oneof![
        12 => (1u32..=20, small_width),
        2 => (prop_oneof![Just(0u32), 21u32..=300], 16u32..=40),
        1 => (select(vec![10_000u32, 10_001, 100_000, u32::MAX]), 16u32..=24),
        2 => (0u32..=10, edge_width),
        // The default size of a whole episode: up to 400x400 pixels for 201 images.
        1 => prop_oneof![30 => Just((1u32, 0u32)), 1 => Just((0u32, 0u32))],
    ]
    .boxed()
}

/// Hyperparameter names of UpdateJobs: changeable ones of some algorithm, fixed ones, any.
fn update_name() -> BoxedStrategy<String> {
    prop_oneof![
        6 => select(vec![
            "learning_rate", "tau", "noise_std", "ent_coef", "target_entropy", "clip_range",
            "target_kl", "n_epochs", "vf_coef", "max_grad_norm",
        ])
        .prop_map(String::from),
        2 => select(vec!["net_arch", "gamma", "batch_size", "buffer_size", "n_steps"])
            .prop_map(String::from),
        1 => any_text(),
    ]
    .boxed()
}

/// Values of UpdateJob hyperparameters: plausible ones, words, and anything.
fn update_value() -> BoxedStrategy<Value> {
    prop_oneof![
        4 => select(vec![1e-4, 3e-4, 0.01, 0.1, 0.5, 1.0, 2.0, 0.0, -1.0, 5.0, 1e9]).prop_map(num),
        2 => select(vec!["lin_1e-4", "lin_0.1", "auto", "auto_0.5", "fast"]).prop_map(text),
        1 => Just(null()),
        1 => any_value(),
    ]
    .boxed()
}

/// What UpdateJob can change for `algo` (docs/API.md, UpdateJob).
fn changeable(algo: &str) -> &'static [&'static str] {
    match algo {
        "ddpg" | "td3" => &["learning_rate", "tau", "noise_std"],
        "sac" => &["learning_rate", "tau", "ent_coef", "target_entropy"],
        "dqn" => &[
            "learning_rate",
            "exploration_fraction",
            "exploration_final_eps",
            "target_update_interval",
        ],
        "ppo" => &[
            "learning_rate",
            "clip_range",
            "ent_coef",
            "target_kl",
            "n_epochs",
        ],
        "a2c" | "reinforce" => &["learning_rate", "ent_coef", "vf_coef", "max_grad_norm"],
        _ => &[],
    }
}

/// Encodings the wire format gets wrong, each a complete body.
fn wire_errors() -> BoxedStrategy<Vec<u8>> {
    select(vec![
        // Field 1 as a varint where a string or message belongs.
        vec![0x08, 0x01],
        // A length running past the end.
        vec![0x0a, 0x05, b'j'],
        vec![0x0a, 0xff, 0xff, 0xff, 0xff, 0x0f],
        // A string that is not UTF-8.
        vec![0x0a, 0x01, 0xff],
        // A group start without its end, an end without a start, wire types 6 and 7.
        vec![0x0b],
        vec![0x0c],
        vec![0x0e, 0x00],
        vec![0x0f, 0x00],
        // Field number 0.
        vec![0x00, 0x01],
        // A varint of eleven bytes.
        vec![
            0x08, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01,
        ],
        // An unknown field (skipped: this one decodes).
        vec![0xf8, 0xff, 0xff, 0xff, 0x0f, 0x01],
        // A packed float field whose length is not a multiple of 4.
        vec![0x12, 0x03, 0x00, 0x00, 0x00],
        // StartJobRequest.spec holding JobSpec.env_id as a varint.
        vec![0x0a, 0x02, 0x18, 0x01],
        // A map entry (JobSpec.hyperparams) cut inside its key.
        vec![0x0a, 0x04, 0x32, 0x02, 0x0a, 0x05],
    ])
    .boxed()
}

fn raw_call(typed: BoxedStrategy<Call>) -> BoxedStrategy<Call> {
    let rpc = || select(Rpc::ALL.to_vec());
    let raw = |rpc: Rpc, body: Vec<u8>| Call::Raw { rpc, body };
    prop_oneof![
        3 => (rpc(), vec(any::<u8>(), 0..48)).prop_map(move |(r, b)| raw(r, b)),
        1 => (rpc(), vec(any::<u8>(), 48..2048)).prop_map(move |(r, b)| raw(r, b)),
        // A valid encoding cut short, sent to its own RPC or another.
        3 => (typed.clone(), any::<Index>(), prop::option::of(rpc())).prop_map(
            move |(call, cut, other)| {
                let body = call.body();
                let n = cut.index(body.len() + 1);
                raw(other.unwrap_or(call.rpc()), body[..n].to_vec())
            }
        ),
        // One byte's low three bits (a tag's wire type, where the byte is a tag) changed.
        2 => (typed, any::<Index>(), 0u8..8).prop_map(move |(call, at, wire)| {
            let mut body = call.body();
            if !body.is_empty() {
                let i = at.index(body.len());
                body[i] = (body[i] & !7) | wire;
            }
            raw(call.rpc(), body)
        }),
        2 => (rpc(), wire_errors()).prop_map(move |(r, b)| raw(r, b)),
        // Past tonic's default limit of 4 MiB per message.
        1 => prop_oneof![30 => Just(false), 1 => Just(true)].prop_map(|big| {
            if big {
                Call::Oversized { rpc: Rpc::Act, bytes: MAX_REQUEST_BYTES + 64 }
            } else {
                Call::Raw { rpc: Rpc::ListAlgorithms, body: vec![0x08, 0x96, 0x01] }
            }
        }),
    ]
    .boxed()
}

fn any_call(cat: &Catalog) -> BoxedStrategy<Case> {
    let typed = typed_call(cat);
    // Nested long values can add up to megabytes; past 1 MiB a body mostly measures the
    // upload, so only the one meant to be oversized is.
    prop_oneof![4 => typed.clone(), 1 => raw_call(typed)]
        .prop_filter("a body under 1 MiB", |call| {
            matches!(call, Call::Oversized { .. }) || call.body().len() < 1 << 20
        })
        .prop_map(Case)
        .boxed()
}

// ---------------------------------------------------------------------------------------------
// The model: what the documented rules allow as the reply to a request.

/// The replies a request may get.
#[derive(Debug, Default, Clone)]
struct Allowed {
    ok: bool,
    /// INVALID_ARGUMENT is allowed when this is not empty; its message must start with one of
    /// these field paths (followed by ':', '[' or '.').
    invalid: Vec<String>,
    not_found: bool,
    precondition: bool,
    exhausted: bool,
    already_exists: bool,
}

impl Allowed {
    fn invalid(&mut self, path: impl Into<String>) {
        self.invalid.push(path.into());
    }

    fn admits(&self, status: &tonic::Status) -> bool {
        match status.code() {
            Code::InvalidArgument => self
                .invalid
                .iter()
                .any(|p| names_field(status.message(), p)),
            Code::NotFound => self.not_found,
            Code::FailedPrecondition => self.precondition,
            Code::ResourceExhausted => self.exhausted,
            Code::AlreadyExists => self.already_exists,
            _ => false,
        }
    }
}

/// Whether `message` starts with field path `path`.
fn names_field(message: &str, path: &str) -> bool {
    message
        .strip_prefix(path)
        .is_some_and(|rest| rest.starts_with([':', '[', '.']))
}

/// A value as a message quotes it: at most 200 characters, then "...".
fn quote(s: &str) -> String {
    match s.char_indices().nth(QUOTE_LIMIT) {
        None => s.to_owned(),
        Some((end, _)) => format!("{}...", &s[..end]),
    }
}

/// What the model knows of a job id.
enum IdForm {
    /// Not the canonical `job-<n>` form.
    Malformed,
    /// The canonical form of a number past u64.
    Overflow,
    Canonical(u64),
}

fn id_form(id: &str) -> IdForm {
    match id.strip_prefix("job-") {
        Some(n)
            if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) && !n.starts_with('0') =>
        {
            n.parse().map_or(IdForm::Overflow, IdForm::Canonical)
        }
        _ => IdForm::Malformed,
    }
}

/// Whether a job exists: `lo` is the largest id known to exist when the request was sent,
/// `hi` the largest that can have existed when it was answered.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Exists {
    Yes,
    No,
    Maybe,
}

fn exists(n: u64, lo: u64, hi: u64) -> Exists {
    if n <= lo {
        Exists::Yes
    } else if n > hi {
        Exists::No
    } else {
        Exists::Maybe
    }
}

/// The spec facts the model derives for StartJob.
#[derive(Debug, Default)]
struct StartFacts {
    /// Field paths that are wrong for certain.
    wrong: Vec<String>,
    /// Field paths the model cannot judge (allowed in a message, but not required).
    unsure: Vec<String>,
    /// Hyperparameter and parameter keys that are unknown names (for a known algo / env).
    unknown_names: Vec<String>,
    /// Whether the server may refuse it for memory or compute.
    maybe_big: bool,
    /// Whether it names a source job by a well-formed `init_from`, so the source decides:
    /// there may be no such job (NOT_FOUND), no such checkpoint (FAILED_PRECONDITION), or a
    /// spec that cannot start from it (INVALID_ARGUMENT on `spec.init_from` or
    /// `spec.total_steps`).
    inherits: bool,
}

/// Whether `v` (or anything inside it) is a number that is not finite.
fn has_non_finite(v: &Value) -> bool {
    match &v.kind {
        Some(Kind::NumberValue(x)) => !x.is_finite(),
        Some(Kind::ListValue(l)) => l.values.iter().any(has_non_finite),
        Some(Kind::StructValue(s)) => s.fields.values().any(has_non_finite),
        _ => false,
    }
}

fn param_allows(p: &pb::Parameter, v: &Value) -> bool {
    use pb::parameter::Kind as K;
    match (&p.kind, &v.kind) {
        (Some(K::Float(f)), Some(Kind::NumberValue(x))) => in_range(*x, f.min, f.max),
        (Some(K::Int(i)), Some(Kind::NumberValue(x))) => {
            x.fract() == 0.0 && in_range(*x, i.min as f64, i.max as f64)
        }
        (Some(K::Bool(_)), Some(Kind::BoolValue(_))) => true,
        (Some(K::Choice(c)), Some(Kind::StringValue(s))) => c.options.contains(s),
        _ => false,
    }
}

/// A number hyperparameter as the run will use it: the spec's, else the preset's, else the
/// default.
fn effective<'a>(
    algo: &'a AlgoInfo,
    env: &str,
    given: &'a BTreeMap<String, Value>,
    name: &str,
) -> Option<&'a Value> {
    given
        .get(name)
        .or_else(|| algo.presets.get(env).and_then(|p| p.get(name)))
        .or_else(|| algo.defaults.get(name))
}

fn effective_number(
    algo: &AlgoInfo,
    env: &str,
    given: &BTreeMap<String, Value>,
    name: &str,
) -> f64 {
    effective(algo, env, given, name)
        .and_then(number_of)
        .unwrap_or(1.0)
}

/// A rough estimate of a job's bytes and FLOPs per gradient step, to tell small jobs apart;
/// `episode_steps` is the environment's time limit (REINFORCE holds whole episodes).
fn cost(
    algo: &AlgoInfo,
    env: &EnvInfo,
    given: &BTreeMap<String, Value>,
    episode_steps: f64,
) -> (f64, f64) {
    let n = |name: &str| effective_number(algo, &env.id, given, name);
    let widths: Vec<f64> = match effective(algo, &env.id, given, "net_arch").map(|v| &v.kind) {
        Some(Some(Kind::ListValue(l))) => l.values.iter().filter_map(number_of).collect(),
        _ => vec![256.0, 256.0],
    };
    let (obs, act) = (env.obs as f64, env.act as f64);
    let layers = |input: f64, output: f64| {
        let mut sizes = vec![input];
        sizes.extend(&widths);
        sizes.push(output);
        sizes.windows(2).map(|w| (w[0] + 1.0) * w[1]).sum::<f64>()
    };
    let activations: f64 = widths.iter().sum::<f64>() + obs + act;
    if algo.name == "a2c" || algo.name == "reinforce" {
        // A policy over the discrete actions (or a box's) and a value network; one gradient
        // step per rollout (A2C's n_steps per copy and worker, REINFORCE's whole episodes).
        let logits = env.discrete.map_or(act, f64::from);
        let params = layers(obs, logits) + layers(obs, 1.0);
        let rows = if algo.name == "a2c" {
            n("n_steps") * n("n_envs") * n("workers")
        } else {
            episode_steps * n("n_envs")
        };
        let bytes = rows * (obs + act + 8.0 + 2.0 * activations) * 4.0 + params * 4.0 * 8.0;
        (bytes, rows * params * 6.0)
    } else if algo.name == "ppo" {
        let params = layers(obs, act) + layers(obs, 1.0);
        let batch = n("batch_size");
        let rollout = n("n_steps") * n("n_envs") * (obs + act + 8.0) * 4.0;
        let bytes = rollout + params * 4.0 * 8.0 + batch * activations * 4.0 * 8.0;
        (bytes, batch * params * 6.0)
    } else {
        let critics = if algo.name == "td3" {
            n("n_critics")
        } else {
            2.0
        };
        let params = layers(obs, 2.0 * act) * 2.0 + layers(obs + act, 1.0) * critics * 3.0;
        let batch = n("batch_size");
        let goal = if env.goal { 3.0 } else { 1.0 };
        let buffer = n("buffer_size") * (2.0 * obs + act + 4.0) * 4.0 * goal;
        let bytes = buffer + params * 4.0 * 8.0 + batch * activations * 4.0 * 4.0 * critics;
        (bytes, batch * params * 6.0 * 2.0)
    }
}

impl Catalog {
    /// What the documented rules say of a StartJob spec and request_id.
    fn start_facts(&self, req: &pb::StartJobRequest) -> StartFacts {
        let mut f = StartFacts::default();
        let id = &req.request_id;
        let key_ok = id.len() <= 128 && id.bytes().all(|b| b.is_ascii_graphic());
        if !id.is_empty() && !key_ok {
            f.wrong.push("request_id".into());
        }
        let Some(spec) = &req.spec else {
            f.wrong.push("spec".into());
            return f;
        };
        if spec.name.chars().count() > 200 {
            f.wrong.push("spec.name".into());
        }
        if spec.labels.len() > 64 {
            f.wrong.push("spec.labels".into());
        }
        for (k, v) in &spec.labels {
            let key_ok = (1..=63).contains(&k.len())
                && k.bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b"_.-".contains(&b));
            if !key_ok || v.chars().count() > 200 {
                f.wrong.push("spec.labels".into());
            }
        }
        let env = self.env(&spec.env_id);
        if env.is_none() {
            f.wrong.push("spec.env_id".into());
        }
        let algo = self.algo(&spec.algo.to_ascii_lowercase());
        if algo.is_none() {
            f.wrong.push("spec.algo".into());
        }
        if !(1..=10_000_000_000).contains(&spec.total_steps) {
            f.wrong.push("spec.total_steps".into());
        }
        if spec.stop_score.is_some_and(|s| !s.is_finite()) {
            f.wrong.push("spec.stop_score".into());
        }
        if spec.eval_episodes > 1000 {
            f.wrong.push("spec.eval_episodes".into());
        }
        if spec.eval_every_steps > 10_000_000_000 {
            f.wrong.push("spec.eval_every_steps".into());
        }
        if spec.checkpoint_every_steps > 10_000_000_000 {
            f.wrong.push("spec.checkpoint_every_steps".into());
        }
        // Early stopping counts evaluations; min_delta is a number >= 0; min_delta and the
        // warm-up only with patience; at most 1000 checkpoints kept.
        if spec.patience > 0 && spec.eval_every_steps == 0 {
            f.wrong.push("spec.patience".into());
        }
        let delta_ok = spec.min_delta.is_finite() && spec.min_delta >= 0.0;
        if !delta_ok || (spec.patience == 0 && spec.min_delta > 0.0) {
            f.wrong.push("spec.min_delta".into());
        }
        if spec.patience == 0 && spec.patience_warmup_evals > 0 {
            f.wrong.push("spec.patience_warmup_evals".into());
        }
        if spec.keep_checkpoints > 1000 {
            f.wrong.push("spec.keep_checkpoints".into());
        }
        // init_from: a canonical id, a selector in range, a step only with STEP (docs/API.md,
        // "Starting from another job's checkpoint"); the rest depends on the source.
        if let Some(i) = &spec.init_from {
            let mut well_formed = true;
            if canonical(&i.job_id).is_none() {
                f.wrong.push("spec.init_from.job_id".into());
                well_formed = false;
            }
            if !(0..=3).contains(&i.checkpoint) {
                f.wrong.push("spec.init_from.checkpoint".into());
                well_formed = false;
            } else if i.step != 0 && i.checkpoint != pb::CheckpointSelector::Step as i32 {
                f.wrong.push("spec.init_from.step".into());
                well_formed = false;
            }
            if well_formed {
                f.inherits = true;
                f.unsure
                    .extend(["spec.init_from".to_owned(), "spec.total_steps".to_owned()]);
            }
        }
        for (k, v) in &spec.env_params {
            let path = format!("spec.env_params.{}", quote(k));
            let representable =
                matches!(
                    &v.kind,
                    Some(Kind::NumberValue(x)) if x.is_finite()
                ) || matches!(v.kind, Some(Kind::BoolValue(_) | Kind::StringValue(_)));
            match env {
                Some(env) => match env.params.iter().find(|p| &p.name == k) {
                    None => {
                        f.unknown_names.push(path.clone());
                        f.wrong.push(path);
                    }
                    Some(p) if !param_allows(p, v) => f.wrong.push(path),
                    Some(_) => {}
                },
                None if !representable => f.wrong.push(path),
                None => f.unsure.push(path),
            }
        }
        for (k, v) in &spec.hyperparams {
            let path = format!("spec.hyperparams.{}", quote(k));
            match algo {
                Some(a) if !a.defaults.contains_key(k) => {
                    f.unknown_names.push(path.clone());
                    f.wrong.push(path);
                }
                _ if has_non_finite(v) => f.wrong.push(path),
                Some(a) => match rule(&a.name, k) {
                    Some((r, _)) if !rule_allows(r, v) => f.wrong.push(path),
                    Some(_) => {}
                    None => f.unsure.push(path),
                },
                None => f.unsure.push(path),
            }
        }
        if let (Some(a), Some(env)) = (algo, env) {
            let given: BTreeMap<String, Value> = spec
                .hyperparams
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            // Rules over several of PPO's and A2C's fields; reported on the field when the
            // spec sets it, else on the hyperparameters as a whole (a preset value made
            // invalid).
            if a.name == "ppo" || a.name == "a2c" {
                let n = |name: &str| effective_number(a, &env.id, &given, name);
                let path = |name: &str| {
                    if given.contains_key(name) {
                        format!("spec.hyperparams.{name}")
                    } else {
                        "spec.hyperparams".to_owned()
                    }
                };
                let rollout = n("n_steps") * n("n_envs");
                if rollout > 1e7 {
                    f.wrong.push(path("n_steps"));
                }
                let normalize = !matches!(
                    effective(a, &env.id, &given, "normalize_advantage").map(|v| &v.kind),
                    Some(Some(Kind::BoolValue(false)))
                );
                // PPO needs two rows in a minibatch to normalise; A2C's one batch is the
                // rollout.
                if a.name == "ppo" && normalize && (n("batch_size") < 2.0 || rollout < 2.0) {
                    f.wrong.push(path("batch_size"));
                }
                if a.name == "a2c" && normalize && rollout < 2.0 {
                    f.wrong.push(path("normalize_advantage"));
                }
            }
            // An algorithm runs on the kinds of action space ListAlgorithms names; another is
            // refused on spec.algo ("cannot run on").
            let params: BTreeMap<String, Value> = spec
                .env_params
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            if let Some(discrete) = env.discrete_with(&params) {
                let kind = if discrete { "discrete" } else { "box" };
                if !a.action_spaces.iter().any(|k| k == kind) {
                    f.wrong.push("spec.algo".into());
                }
            }
            let episode_steps = params
                .get("max_episode_steps")
                .and_then(number_of)
                .or_else(|| {
                    env.params.iter().find_map(|p| match &p.kind {
                        Some(pb::parameter::Kind::Int(i)) if p.name == "max_episode_steps" => {
                            Some(i.default as f64)
                        }
                        _ => None,
                    })
                })
                .unwrap_or(1000.0);
            let (bytes, flops) = cost(a, env, &given, episode_steps);
            f.maybe_big = bytes > SMALL_BYTES || flops > SMALL_FLOPS || !f.unsure.is_empty();
        }
        f
    }
}

/// A spec as the server stores it, for comparing StartJob's reply and request_id reuse: the
/// algorithm lowercase, a missing Value as null.
fn normalized(spec: &pb::JobSpec) -> pb::JobSpec {
    fn norm(v: &Value) -> Value {
        match &v.kind {
            None | Some(Kind::NullValue(_)) => null(),
            Some(Kind::ListValue(l)) => list(l.values.iter().map(norm).collect()),
            Some(Kind::StructValue(s)) => {
                object(s.fields.iter().map(|(k, v)| (k.clone(), norm(v))).collect())
            }
            Some(Kind::NumberValue(x)) if *x == 0.0 => num(0.0),
            _ => v.clone(),
        }
    }
    let mut s = spec.clone();
    s.algo = s.algo.to_ascii_lowercase();
    if let Some(i) = &mut s.init_from
        && i.checkpoint == pb::CheckpointSelector::Unspecified as i32
    {
        // Stored as what it means: the latest.
        i.checkpoint = pb::CheckpointSelector::Latest as i32;
    }
    s.hyperparams = s
        .hyperparams
        .iter()
        .map(|(k, v)| (k.clone(), norm(v)))
        .collect();
    s.env_params = s
        .env_params
        .iter()
        .map(|(k, v)| (k.clone(), norm(v)))
        .collect();
    s
}

fn is_ended(state: i32) -> bool {
    [
        pb::JobState::Succeeded as i32,
        pb::JobState::Stopped as i32,
        pb::JobState::Failed as i32,
    ]
    .contains(&state)
}

// ---------------------------------------------------------------------------------------------
// Sending.

/// How a stream that was answered ended.
#[derive(Debug)]
enum StreamEnd {
    /// The server ended it.
    Ended,
    /// The test stopped reading.
    Dropped,
    /// It ended with an error after its start.
    Failed(tonic::Status),
}

/// A reply's body: one message, or a stream's messages.
#[derive(Debug)]
enum Got {
    Unary(Vec<u8>),
    Stream(Vec<Vec<u8>>, StreamEnd),
}

struct Outcome {
    result: Result<Got, tonic::Status>,
    /// Time to the reply (for a stream: to its first response or error).
    latency: Duration,
}

async fn send(grpc: &Grpc<Channel>, rpc: Rpc, body: Vec<u8>, stream_read: Duration) -> Outcome {
    let mut grpc = grpc.clone();
    let path = PathAndQuery::from_static(rpc.path());
    let t0 = Instant::now();
    if let Err(e) = grpc.ready().await {
        return Outcome {
            result: Err(tonic::Status::unavailable(format!("client not ready: {e}"))),
            latency: t0.elapsed(),
        };
    }
    let timed_out = || tonic::Status::deadline_exceeded("no reply within the test's timeout");
    if rpc != Rpc::StreamMetrics {
        let reply = tokio::time::timeout(
            CALL_TIMEOUT,
            grpc.unary(tonic::Request::new(body), path, RawCodec),
        )
        .await;
        let latency = t0.elapsed();
        let result = match reply {
            Err(_) => Err(timed_out()),
            Ok(r) => r.map(|r| Got::Unary(r.into_inner())),
        };
        return Outcome { result, latency };
    }
    let reply = tokio::time::timeout(
        CALL_TIMEOUT,
        grpc.server_streaming(tonic::Request::new(body), path, RawCodec),
    )
    .await;
    let latency = t0.elapsed();
    let mut stream = match reply {
        Err(_) => {
            return Outcome {
                result: Err(timed_out()),
                latency,
            };
        }
        Ok(Err(status)) => {
            return Outcome {
                result: Err(status),
                latency,
            };
        }
        Ok(Ok(response)) => response.into_inner(),
    };
    let deadline = tokio::time::Instant::now() + stream_read;
    let mut events = Vec::new();
    let end = loop {
        if events.len() >= MAX_STREAM_EVENTS {
            break StreamEnd::Dropped;
        }
        match tokio::time::timeout_at(deadline, stream.message()).await {
            Err(_) => break StreamEnd::Dropped,
            Ok(Ok(Some(m))) => events.push(m),
            Ok(Ok(None)) => break StreamEnd::Ended,
            Ok(Err(status)) => break StreamEnd::Failed(status),
        }
    };
    // A stream error at the very start is the call's answer, as tonic may deliver it either
    // way.
    let result = match end {
        StreamEnd::Failed(status) if events.is_empty() => Err(status),
        end => Ok(Got::Stream(events, end)),
    };
    Outcome { result, latency }
}

// ---------------------------------------------------------------------------------------------
// The shared state of a run.

/// What the test knows of one job.
#[derive(Clone, Debug)]
struct JobInfo {
    env: Option<String>,
    /// The stop bound that applies.
    stop_bound: Duration,
    /// Seen ended (its stream must end on its own, StopJob is FAILED_PRECONDITION).
    ended: bool,
    /// Seen serving a policy (Act and ExportPolicy must then work).
    has_policy: bool,
    /// Seen PAUSED by a pause that gave up its learner's build: it may have no policy.
    paused_unbuilt: bool,
    /// The worker that started it makes these state changes of it at these case numbers.
    owner: usize,
    due: BTreeMap<Control, u64>,
    /// Its owner updates it at this case number.
    update_due: Option<u64>,
    /// Its owner paused it; it stays so while no other state change is asked of it.
    paused: Option<Paused>,
    /// The request that created it, for failure messages.
    request: String,
    /// Its spec as stored, for a fork of it.
    spec: Option<pb::JobSpec>,
    /// Its environment's picture and time limit, for the size of a GIF of an episode.
    view: Option<EnvView>,
}

/// What a GIF of a job's episode depends on: the environment's view (the height follows
/// from the width by its aspect) and its time limit (steps of a `max_steps` 0 episode).
#[derive(Clone, Copy, Debug)]
struct EnvView {
    /// Width over height of the view rectangle.
    aspect: f64,
    /// Steps at most of one episode (u32::MAX without a limit).
    limit: u32,
}

/// The view of the environment `spec` trains in, from a copy of it built here.
fn env_view(spec: &pb::JobSpec) -> Option<EnvView> {
    use dojo_envs::ParamValue;
    let mut params = dojo_envs::Params::new();
    for (k, v) in &spec.env_params {
        let value = match &v.kind {
            Some(Kind::NumberValue(x)) => ParamValue::Number(*x),
            Some(Kind::BoolValue(b)) => ParamValue::Bool(*b),
            Some(Kind::StringValue(s)) => ParamValue::Text(s.clone()),
            _ => return None,
        };
        params.insert(k.clone(), value);
    }
    let mut env = dojo_envs::make(&spec.env_id, &params).ok()?;
    env.reset(Some(0), &dojo_envs::ResetOptions::default())
        .ok()?;
    Some(EnvView {
        aspect: f64::from(env.frame().view.aspect()),
        limit: env.spec().max_episode_steps.unwrap_or(u32::MAX),
    })
}

/// What a GIF request of `view`'s environment at `width` (0: the default) for `max_steps`
/// (0: the time limit) gets: (always refused naming `width`, may be refused naming it). The
/// height, the width over the view's aspect, must be within the sides too; both readings are
/// allowed at a rounding edge. A GIF of more pixels than the limit is refused, and whether it
/// is depends on when the episode ends, so only its largest size is judged.
fn gif_size(view: EnvView, width: u32, max_steps: u32) -> (bool, bool) {
    let (lo, hi) = GIF_SIDES;
    let w = f64::from(if width == 0 { GIF_DEFAULT_WIDTH } else { width });
    let h = w / view.aspect;
    let heights = [(h * (1.0 - 1e-5)).round(), (h * (1.0 + 1e-5)).round()];
    let outside = |h: f64| !(f64::from(lo)..=f64::from(hi)).contains(&h);
    if heights.iter().all(|&h| outside(h)) {
        return (true, true);
    }
    let steps = match max_steps {
        0 => MAX_RENDER_STEPS,
        m => m,
    }
    .min(view.limit);
    let most = w * heights[1] * (f64::from(steps) + 1.0);
    (
        false,
        heights.iter().any(|&h| outside(h)) || most > MAX_GIF_PIXELS,
    )
}

/// A job as its owner's PauseJob left it.
#[derive(Clone, Debug)]
struct Paused {
    steps: u64,
    checkpoint_step: u64,
    /// State changes asked of the job up to and including that pause (`Ctx::changes`).
    changes: u64,
}

/// A state change sent to a job, to tell on its answer whether it was alone.
struct Ticket {
    n: u64,
    /// State changes of the job sent before this one.
    sent: u64,
    /// All of them were answered when this one was sent.
    quiet: bool,
}

#[derive(Default)]
struct Stats {
    /// Replies by RPC and status code (OK included).
    codes: BTreeMap<(Rpc, String), u64>,
    /// Longest non-OK and OK reply per RPC.
    slowest_reject: BTreeMap<Rpc, Duration>,
    slowest_ok: BTreeMap<Rpc, Duration>,
    /// Generated cases (shrinking included), and requests made besides them.
    cases: u64,
    extra: u64,
    accepted: u64,
    /// StopJob replies that ended a job which was RUNNING when asked, and the longest one.
    stops_of_running: u64,
    slowest_stop: Duration,
    /// The owners' pauses: PAUSED at a checkpoint (after running), PAUSED before running,
    /// ended first; the longest; owners' checks that a paused job held still; resumes of a
    /// job PAUSED when asked; stops of a job PAUSED when asked.
    pauses_at_checkpoint: u64,
    pauses_before_run: u64,
    pauses_of_ended: u64,
    slowest_pause: Duration,
    slowest_pause_job: String,
    pauses_held: u64,
    resumes_of_paused: u64,
    stops_of_paused: u64,
    /// ExportPolicy replies past 4 MiB (wide actors; see docs/API.md).
    oversized_exports: u64,
    /// RenderEpisode replies past 4 MiB (long episodes' frames; see docs/API.md).
    oversized_renders: u64,
    /// OK RenderEpisodes: with frames, with a GIF, played by a random policy.
    renders_frames: u64,
    renders_gif: u64,
    renders_random: u64,
    /// The job whose owner stop took longest.
    slowest_stop_job: String,
    raw_decoding: u64,
    raw_malformed: u64,
    stream_events: u64,
    /// Checkpoints listed by OK ListCheckpoints replies.
    checkpoints_listed: u64,
    /// Accepted jobs that start from another job's checkpoint (`init_from`).
    accepted_from_checkpoint: u64,
    /// The owners' UpdateJobs: taken (and shown in `resolved_hyperparams`), refused as the
    /// job had ended or was being stopped or paused.
    updates_taken: u64,
    updates_refused: u64,
}

struct Ctx {
    cat: Catalog,
    grpc: [Grpc<Channel>; 2],
    created_max: AtomicU64,
    starts_in_flight: AtomicU64,
    /// RenderEpisodes sent and not yet answered.
    renders_in_flight: AtomicU64,
    jobs: Mutex<BTreeMap<u64, JobInfo>>,
    /// State changes (pause, resume, stop) asked of each job by id: sent, answered.
    changes: Mutex<HashMap<u64, (u64, u64)>>,
    /// request_id -> (the spec it created a job with, normalized; the job id).
    keys: Mutex<HashMap<String, (pb::JobSpec, String)>>,
    stats: Mutex<Stats>,
    /// Failures outside a case (owner stops, the end of the run).
    failures: Mutex<Vec<String>>,
    abort: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn code_name(result: &Result<Got, tonic::Status>) -> String {
    match result {
        Ok(_) => "OK".to_owned(),
        Err(s) => format!("{:?}", s.code()),
    }
}

/// The strings of a request longer than a message may quote.
fn long_strings(call: &Call) -> Vec<String> {
    fn of_value(v: &Value, out: &mut Vec<String>) {
        match &v.kind {
            Some(Kind::StringValue(s)) => out.push(s.clone()),
            Some(Kind::ListValue(l)) => l.values.iter().for_each(|v| of_value(v, out)),
            Some(Kind::StructValue(s)) => s.fields.iter().for_each(|(k, v)| {
                out.push(k.clone());
                of_value(v, out);
            }),
            _ => {}
        }
    }
    let mut out = Vec::new();
    match call {
        Call::Start { request, .. } => {
            out.push(request.request_id.clone());
            if let Some(s) = &request.spec {
                out.extend([s.name.clone(), s.env_id.clone(), s.algo.clone()]);
                out.extend(s.init_from.iter().map(|i| i.job_id.clone()));
                s.labels
                    .iter()
                    .for_each(|(k, v)| out.extend([k.clone(), v.clone()]));
                for (k, v) in s.env_params.iter().chain(&s.hyperparams) {
                    out.push(k.clone());
                    of_value(v, &mut out);
                }
            }
        }
        Call::Get(r) => out.push(r.job_id.clone()),
        Call::Stop(r) => out.push(r.job_id.clone()),
        Call::Pause(r) => out.push(r.job_id.clone()),
        Call::Resume(r) => out.push(r.job_id.clone()),
        Call::Update(r) => {
            out.push(r.job_id.clone());
            for (k, v) in &r.hyperparams {
                out.push(k.clone());
                of_value(v, &mut out);
            }
        }
        Call::Checkpoints(r) => out.push(r.job_id.clone()),
        Call::Stream(r) => out.push(r.job_id.clone()),
        Call::Act(r) => out.push(r.job_id.clone()),
        Call::Export(r) => out.push(r.job_id.clone()),
        Call::Render(r) => out.push(r.job_id.clone()),
        Call::List(r) => {
            out.push(r.page_token.clone());
            r.labels
                .iter()
                .for_each(|(k, v)| out.extend([k.clone(), v.clone()]));
        }
        Call::Health(s) => out.push(s.clone()),
        _ => {}
    }
    out.retain(|s| s.chars().count() > QUOTE_LIMIT);
    out
}

fn fail(message: String) -> TestCaseError {
    TestCaseError::fail(message)
}

impl Ctx {
    /// A StartJob's request_id made private to worker `w`, so that the model knows every
    /// earlier use of it (workers run concurrently; one worker is sequential).
    fn localize(&self, w: usize, call: &Call) -> Call {
        let mut call = call.clone();
        if let Call::Start { request, .. } = &mut call {
            let id = &request.request_id;
            if !id.is_empty() && id.len() <= 120 && id.bytes().all(|b| b.is_ascii_graphic()) {
                request.request_id = format!("w{w}.{id}");
            }
        }
        call
    }

    fn record(&self, rpc: Rpc, outcome: &Outcome, case: bool) {
        let mut s = lock(&self.stats);
        *s.codes
            .entry((rpc, code_name(&outcome.result)))
            .or_default() += 1;
        let slowest = if outcome.result.is_ok() {
            &mut s.slowest_ok
        } else {
            &mut s.slowest_reject
        };
        let d = slowest.entry(rpc).or_default();
        *d = (*d).max(outcome.latency);
        if case {
            s.cases += 1;
        } else {
            s.extra += 1;
        }
    }

    fn job(&self, n: u64) -> Option<JobInfo> {
        lock(&self.jobs).get(&n).cloned()
    }

    fn mark(&self, n: u64, f: impl FnOnce(&mut JobInfo)) {
        if let Some(j) = lock(&self.jobs).get_mut(&n) {
            f(j);
        }
    }

    /// What a reply shows of a job: whether it ended, whether a pause gave up its build.
    fn note(&self, job: &pb::Job) {
        let Ok(Some(n)) = parse_public(&job.job_id) else {
            return;
        };
        if is_ended(job.state) {
            self.mark(n, |j| j.ended = true);
        }
        if job.state == pb::JobState::Paused as i32 && job.reason.contains("being built") {
            self.mark(n, |j| j.paused_unbuilt = true);
        }
    }

    /// Counts a state change of job `n` as sent.
    fn change_sent(&self, n: u64) -> Ticket {
        let mut changes = lock(&self.changes);
        let (sent, answered) = changes.entry(n).or_default();
        let ticket = Ticket {
            n,
            sent: *sent,
            quiet: sent == answered,
        };
        *sent += 1;
        ticket
    }

    /// Counts a state change as answered: whether it was alone, no other state change of the
    /// job under way at any time while it was (one could have undone its effect).
    fn change_answered(&self, ticket: &Ticket) -> bool {
        let mut changes = lock(&self.changes);
        let (sent, answered) = changes.entry(ticket.n).or_default();
        *answered += 1;
        ticket.quiet && *sent == ticket.sent + 1
    }

    /// Whether the owner's pause of job `info` still holds: no state change sent since.
    fn still_paused<'a>(&self, n: u64, info: &'a JobInfo) -> Option<&'a Paused> {
        let sent = lock(&self.changes).get(&n).map_or(0, |c| c.0);
        info.paused.as_ref().filter(|p| p.changes == sent)
    }

    /// Remembers an accepted job (before `created_max` counts it, so every id up to
    /// `created_max` is known here).
    fn register(
        &self,
        w: usize,
        case_no: u64,
        call: &Call,
        job: &pb::Job,
        facts: Option<&StartFacts>,
    ) {
        let Ok(Some(n)) = parse_public(&job.job_id) else {
            return;
        };
        let plan = match call {
            Call::Start { plan, .. } => *plan,
            _ => Plan::default(),
        };
        let due = Control::ALL
            .into_iter()
            .filter_map(|c| Some((c, case_no + u64::from(plan.after(c)?))))
            .collect();
        let info = JobInfo {
            env: job.spec.as_ref().map(|s| s.env_id.clone()),
            stop_bound: stop_bound(job.memory_bytes, facts),
            ended: is_ended(job.state),
            has_policy: false,
            paused_unbuilt: false,
            owner: w,
            due,
            update_due: plan.update_after.map(|u| case_no + u64::from(u)),
            paused: None,
            request: cut(&format!("{call:?}"), 3000),
            spec: job.spec.clone(),
            view: job.spec.as_ref().and_then(env_view),
        };
        lock(&self.jobs).entry(n).or_insert(info);
        self.created_max.fetch_max(n, Ordering::SeqCst);
    }

    fn failure(&self, message: String) {
        let mut f = lock(&self.failures);
        if f.len() < 50 {
            f.push(message);
        }
    }

    /// Sends one generated request and checks its reply.
    async fn exec(&self, w: usize, case_no: u64, case: &Call) -> Result<(), TestCaseError> {
        let call = self.localize(w, case);
        let rpc = call.rpc();
        let body = call.body();
        // The request the server sees: what the body decodes to (the same prost types, so it
        // decodes here exactly when it decodes there; a typed request nested past prost's
        // recursion limit does not).
        let view = match &call {
            Call::Oversized { rpc, .. } => decode(*rpc, &[]),
            _ => decode(rpc, &body),
        };
        if matches!(call, Call::Raw { .. }) {
            let mut s = lock(&self.stats);
            if view.is_ok() {
                s.raw_decoding += 1;
            } else {
                s.raw_malformed += 1;
            }
        }
        let target = view.as_ref().ok().and_then(target_id);
        let before = target.and_then(|n| self.job(n));
        let change = view.as_ref().ok().and_then(Call::control);
        let ticket = change.and(target).map(|n| self.change_sent(n));
        let is_start = rpc == Rpc::StartJob;
        if is_start {
            self.starts_in_flight.fetch_add(1, Ordering::SeqCst);
        }
        let lo = self.created_max.load(Ordering::SeqCst);
        let stream_read = if before.as_ref().is_some_and(|j| j.ended) {
            ENDED_STREAM_END
        } else {
            LIVE_STREAM_READ
        };
        let body_len = body.len();
        // A render's slot is freed before its reply reaches the client, so renders in flight
        // here, at the send or at the reply, are at least those the server holds.
        let is_render = rpc == Rpc::RenderEpisode;
        let renders_sent = if is_render {
            self.renders_in_flight.fetch_add(1, Ordering::SeqCst) + 1
        } else {
            0
        };
        let outcome = send(&self.grpc[w % 2], rpc, body, stream_read).await;
        let renders = if is_render {
            renders_sent.max(self.renders_in_flight.fetch_sub(1, Ordering::SeqCst))
        } else {
            0
        };
        let alone = ticket.as_ref().is_some_and(|t| self.change_answered(t));
        let facts = match &view {
            Ok(Call::Start { request, .. }) => Some(self.cat.start_facts(request)),
            _ => None,
        };
        if is_start {
            if let Ok(Got::Unary(bytes)) = &outcome.result
                && let Ok(job) = pb::Job::decode(bytes.as_slice())
            {
                self.register(w, case_no, &call, &job, facts.as_ref());
            }
            self.starts_in_flight.fetch_sub(1, Ordering::SeqCst);
        }
        let hi =
            self.created_max.load(Ordering::SeqCst) + self.starts_in_flight.load(Ordering::SeqCst);
        self.record(rpc, &outcome, true);
        let show = || cut(&format!("{call:?}"), 4000);
        let context = |what: String| {
            fail(format!(
                "{what}\nrequest ({rpc:?}, {} ms): {}",
                outcome.latency.as_millis(),
                show()
            ))
        };

        // What the model allows.
        let allowed = match &view {
            Err(_) => {
                let mut a = Allowed::default();
                a.invalid(format!(
                    "the request body is not a valid {}",
                    rpc.request_type()
                ));
                // The health service decodes with tonic-prost's codec: the message is
                // tonic-prost's, the code the API's (the server rewrites its INTERNAL).
                if rpc == Rpc::Health {
                    a.invalid("failed to decode Protobuf message");
                }
                a
            }
            Ok(view) => {
                let mut a = self.allowed(body_len, view, facts.as_ref(), before.as_ref(), lo, hi);
                // Past the server's renders at once, any render may be refused for it.
                a.exhausted |= renders > MAX_RENDERS;
                a
            }
        };

        // Properties of every reply.
        if let Err(status) = &outcome.result {
            let code = status.code();
            let forbidden = match code {
                Code::Internal | Code::Unknown | Code::Unimplemented | Code::Unavailable => true,
                // The test's own timeout: the server did not answer.
                Code::DeadlineExceeded => true,
                _ => false,
            };
            if forbidden {
                return Err(context(format!("forbidden status {status:?}")));
            }
            // A body past the message limit is 4 MiB the client sends before the answer can
            // arrive: moving it is the client's time, not the server's, and on a loaded host
            // it took up to 100 ms on its own (seen once in CI).
            let bound = match &call {
                Call::Oversized { .. } => REJECT_BOUND + OVERSIZED_TRANSFER,
                _ => REJECT_BOUND,
            };
            if outcome.latency > bound {
                return Err(context(format!(
                    "a rejection took {} ms (bound {} ms): {status:?}",
                    outcome.latency.as_millis(),
                    bound.as_millis()
                )));
            }
            check_message(status, &call).map_err(context)?;
        }
        match &outcome.result {
            Err(status) if !allowed.admits(status) => {
                return Err(context(format!(
                    "{status:?} is not among the allowed replies {allowed:?}"
                )));
            }
            Ok(_) if !allowed.ok => {
                return Err(context(format!(
                    "OK is not allowed; the model expects {allowed:?}"
                )));
            }
            _ => {}
        }
        if let Err(status) = &outcome.result {
            if let Some((control, _)) = change
                && status.code() == Code::FailedPrecondition
                && !control
                    .refusals()
                    .iter()
                    .any(|r| status.message().contains(r))
            {
                return Err(context(format!(
                    "{rpc:?} refused a job for a reason other than {:?}: {status:?}",
                    control.refusals()
                )));
            }
            if let Some(f) = &facts {
                // An unknown name is reported as unknown, whatever its value.
                for path in &f.unknown_names {
                    if names_field(status.message(), path) && !status.message().contains("has no") {
                        return Err(context(format!(
                            "an unknown name is reported for its value: {status:?}"
                        )));
                    }
                }
            }
            return Ok(());
        }
        let Ok(got) = &outcome.result else {
            return Ok(());
        };
        let Ok(view) = &view else {
            return Ok(());
        };
        self.check_ok(view, got, before.as_ref(), outcome.latency, alone)
            .map_err(context)
    }

    /// The replies the model allows for a request that decodes to `view`.
    fn allowed(
        &self,
        body_len: usize,
        view: &Call,
        facts: Option<&StartFacts>,
        before: Option<&JobInfo>,
        lo: u64,
        hi: u64,
    ) -> Allowed {
        if body_len > MAX_REQUEST_BYTES {
            return Allowed {
                exhausted: true,
                ..Allowed::default()
            };
        }
        let mut a = Allowed::default();
        // The id rules shared by the RPCs that address a job; whether it may exist.
        let id_rules = |a: &mut Allowed, id: &str| -> Exists {
            match id_form(id) {
                IdForm::Malformed => {
                    a.invalid("job_id");
                    Exists::No
                }
                IdForm::Overflow => {
                    a.invalid("job_id");
                    a.not_found = true;
                    Exists::No
                }
                IdForm::Canonical(n) => {
                    let e = exists(n, lo, hi);
                    a.not_found = e != Exists::Yes;
                    a.ok = e != Exists::No;
                    e
                }
            }
        };
        let policy_rules = |a: &mut Allowed, policy: i32| {
            if !(0..=2).contains(&policy) {
                a.invalid("policy");
                a.ok = false;
            }
        };
        match view {
            Call::Start { request, .. } => {
                let f = facts.expect("facts of a StartJob");
                for p in f.wrong.iter().chain(&f.unsure) {
                    a.invalid(p.clone());
                }
                a.not_found = f.inherits;
                a.precondition = f.inherits;
                if f.wrong.is_empty() {
                    a.ok = true;
                    a.exhausted = f.maybe_big;
                    let key = &request.request_id;
                    if !key.is_empty() {
                        let keys = lock(&self.keys);
                        if let (Some((spec, _)), Some(mine)) = (keys.get(key), &request.spec)
                            && normalized(mine) != *spec
                        {
                            a.ok = false;
                            a.already_exists = true;
                        }
                    }
                }
            }
            Call::Get(r) => {
                id_rules(&mut a, &r.job_id);
            }
            Call::Stop(_) | Call::Pause(_) | Call::Resume(_) => {
                let (_, id) = view.control().expect("a state change");
                if id_rules(&mut a, id) != Exists::No {
                    a.precondition = true;
                }
            }
            Call::Update(r) => {
                let e = id_rules(&mut a, &r.job_id);
                // Fields wrong whatever the job; a hyperparameter may be wrong for its algo.
                let wrong = [
                    (
                        r.stop_score.is_some() && r.clear_stop_score,
                        "clear_stop_score",
                    ),
                    (
                        r.total_steps
                            .is_some_and(|n| !(1..=10_000_000_000).contains(&n)),
                        "total_steps",
                    ),
                    (r.stop_score.is_some_and(|x| !x.is_finite()), "stop_score"),
                    (r.eval_episodes.is_some_and(|n| n > 1000), "eval_episodes"),
                    (
                        r.eval_every_steps.is_some_and(|n| n > 10_000_000_000),
                        "eval_every_steps",
                    ),
                ];
                for (_, path) in wrong.iter().filter(|(w, _)| *w) {
                    a.invalid(*path);
                    a.ok = false;
                }
                for k in r.hyperparams.keys() {
                    a.invalid(format!("hyperparams.{}", quote(k)));
                }
                if !r.hyperparams.is_empty() {
                    a.invalid("hyperparams");
                }
                if e != Exists::No {
                    // Ended, being stopped, still pausing, or ending.
                    a.precondition = true;
                }
            }
            Call::Stream(r) => {
                id_rules(&mut a, &r.job_id);
            }
            Call::Checkpoints(r) => {
                id_rules(&mut a, &r.job_id);
            }
            Call::Act(r) => {
                let e = id_rules(&mut a, &r.job_id);
                policy_rules(&mut a, r.policy);
                if e != Exists::No {
                    let has_policy = before.is_some_and(|j| j.has_policy);
                    a.precondition = !has_policy;
                    let env = before
                        .and_then(|j| j.env.as_deref())
                        .and_then(|id| self.cat.env(id));
                    let obs_ok = |env: &EnvInfo| {
                        r.observation.len() == env.obs
                            && r.observation.iter().all(|x| x.is_finite())
                    };
                    match env {
                        Some(env) if !obs_ok(env) => {
                            a.invalid("observation");
                            a.ok = false;
                        }
                        Some(_) => {}
                        None => a.invalid("observation"),
                    }
                }
            }
            Call::Export(r) => {
                let e = id_rules(&mut a, &r.job_id);
                policy_rules(&mut a, r.policy);
                if !(0..=2).contains(&r.format) {
                    a.invalid("format");
                    a.ok = false;
                }
                if e != Exists::No {
                    a.precondition = !before.is_some_and(|j| j.has_policy);
                }
            }
            Call::Render(r) => {
                let e = id_rules(&mut a, &r.job_id);
                if r.random_policy {
                    // The policy is "ignored with random_policy": refusing one out of range
                    // is a reading of that too.
                    if !(0..=2).contains(&r.policy) {
                        a.invalid("policy");
                    }
                } else {
                    policy_rules(&mut a, r.policy);
                }
                let (lo, hi) = GIF_SIDES;
                let gif = r.format == pb::RenderFormat::Gif as i32;
                let mut wrong = Vec::new();
                if !(0..=2).contains(&r.format) {
                    wrong.push("format");
                } else if r.width != 0 && (!gif || !(lo..=hi).contains(&r.width)) {
                    // A width is for GIFs only, and then 16 to 800.
                    wrong.push("width");
                }
                if r.max_steps > MAX_RENDER_STEPS {
                    wrong.push("max_steps");
                }
                for path in &wrong {
                    a.invalid(*path);
                    a.ok = false;
                }
                if gif && wrong.is_empty() && e != Exists::No {
                    // The code names `width` for a GIF past its pixels; the docs name "the
                    // field", which may be `max_steps` too.
                    match before.and_then(|j| j.view) {
                        Some(view) => {
                            let (always, maybe) = gif_size(view, r.width, r.max_steps);
                            if maybe {
                                a.invalid("width");
                                a.invalid("max_steps");
                            }
                            if always {
                                a.ok = false;
                            }
                        }
                        None => {
                            a.invalid("width");
                            a.invalid("max_steps");
                        }
                    }
                }
            }
            Call::List(r) => {
                a.ok = true;
                if !(0..=LAST_STATE).contains(&r.state) {
                    a.invalid("state");
                    a.ok = false;
                }
                if r.page_size > 1000 {
                    a.invalid("page_size");
                    a.ok = false;
                }
                let t = &r.page_token;
                let canonical = !t.is_empty()
                    && t.bytes().all(|b| b.is_ascii_digit())
                    && !t.starts_with('0')
                    && t.parse::<u64>().is_ok();
                let numeral = t.strip_prefix('+').unwrap_or(t);
                let garbage = !numeral.is_empty() && !numeral.bytes().all(|b| b.is_ascii_digit());
                if !t.is_empty() && !canonical {
                    // The docs name only tokens the server gave; a numeral it did not give
                    // may be taken or refused, anything else is refused.
                    a.invalid("page_token");
                    if garbage || t == "+" {
                        a.ok = false;
                    }
                }
            }
            Call::ListEnvironments | Call::ListAlgorithms => a.ok = true,
            Call::Health(service) => {
                a.ok = service.is_empty() || service == "dojo.v1.DojoService";
                a.not_found = !a.ok;
            }
            Call::Raw { .. } | Call::Oversized { .. } => unreachable!("decoded before"),
        }
        a
    }

    /// Checks an OK reply of a request that decodes to `view`, and updates what is known.
    fn check_ok(
        &self,
        view: &Call,
        got: &Got,
        before: Option<&JobInfo>,
        latency: Duration,
        alone: bool,
    ) -> Result<(), String> {
        if let Got::Unary(bytes) = got
            && bytes.len() > MAX_REQUEST_BYTES
        {
            // ExportPolicy of an accepted job with wide layers (16.9 MB for an actor of
            // [2048, 2048]) is past the 4 MiB that gRPC clients accept by default; docs/API.md
            // says to raise the client's limit for such policies. Every other reply fits.
            // So are the frames of a long episode of a detailed picture (docs/API.md).
            if matches!(view, Call::Export(_)) {
                lock(&self.stats).oversized_exports += 1;
            } else if matches!(view, Call::Render(_)) {
                lock(&self.stats).oversized_renders += 1;
            } else {
                return Err(format!(
                    "a reply of {} bytes, past the 4 MiB gRPC clients accept by default",
                    bytes.len()
                ));
            }
        }
        let unary = |got: &Got| match got {
            Got::Unary(b) => Ok(b.clone()),
            Got::Stream(..) => Err("a stream reply to a unary RPC".to_owned()),
        };
        let job_of = |got: &Got| -> Result<pb::Job, String> {
            pb::Job::decode(unary(got)?.as_slice())
                .map_err(|e| format!("reply does not decode: {e}"))
        };
        match view {
            Call::Start { request, .. } => {
                let job = job_of(got)?;
                let spec = request.spec.as_ref().ok_or("no spec, yet accepted")?;
                let key = &request.request_id;
                let mut keys = lock(&self.keys);
                // A retry returns the job as it is now, which an UpdateJob may have changed.
                let retry = !key.is_empty() && keys.contains_key(key);
                if let Some((_, id)) = keys.get(key).filter(|_| !key.is_empty()) {
                    if &job.job_id != id {
                        return Err(format!(
                            "request_id {key:?} created {id}, but a retry returned {}",
                            job.job_id
                        ));
                    }
                } else {
                    parse_public(&job.job_id)?.ok_or("an empty job id")?;
                    if !key.is_empty() {
                        keys.insert(key.clone(), (normalized(spec), job.job_id.clone()));
                    }
                }
                drop(keys);
                lock(&self.stats).accepted += 1;
                let stored = job.spec.as_ref().ok_or("the job has no spec")?;
                if stored.init_from.is_some() {
                    lock(&self.stats).accepted_from_checkpoint += 1;
                }
                if !retry && normalized(stored) != normalized(spec) {
                    return Err(format!(
                        "the job's spec is not the one submitted: {}",
                        cut(&format!("{stored:?}"), 3000)
                    ));
                }
                if stored.algo != stored.algo.to_ascii_lowercase() {
                    return Err(format!("algo {:?} is not stored lowercase", stored.algo));
                }
                let resolved = job
                    .resolved_hyperparams
                    .as_ref()
                    .ok_or("no resolved_hyperparams")?;
                for k in spec.hyperparams.keys() {
                    if !resolved.fields.contains_key(k) {
                        return Err(format!("resolved_hyperparams lacks {k:?}"));
                    }
                }
                if job.memory_bytes == 0 {
                    return Err("memory_bytes is 0".into());
                }
                check_failed(&job)?;
            }
            Call::Get(r) => {
                let job = job_of(got)?;
                if job.job_id != r.job_id || job.spec.is_none() {
                    return Err(format!("asked for {:?}, got {:?}", r.job_id, job.job_id));
                }
                check_failed(&job)?;
                self.note(&job);
            }
            Call::Update(r) => {
                let job = job_of(got)?;
                if job.job_id != r.job_id {
                    return Err(format!("updated {:?}, got {:?}", r.job_id, job.job_id));
                }
                let spec = job.spec.as_ref().ok_or("the job has no spec")?;
                let can = changeable(&spec.algo);
                if let Some(k) = r.hyperparams.keys().find(|k| !can.contains(&k.as_str())) {
                    return Err(format!(
                        "UpdateJob accepted {:?} for {}, which cannot change it",
                        quote(k),
                        spec.algo
                    ));
                }
                check_failed(&job)?;
                self.note(&job);
            }
            Call::Stop(_) | Call::Pause(_) | Call::Resume(_) => {
                let (control, id) = view.control().expect("a state change");
                let job = job_of(got)?;
                check_change(control, &job, id, latency, before, alone)?;
                self.note(&job);
            }
            Call::List(r) => {
                let page = pb::ListJobsResponse::decode(unary(got)?.as_slice())
                    .map_err(|e| format!("reply does not decode: {e}"))?;
                check_page(r, &page)?;
            }
            Call::Stream(r) => {
                let Got::Stream(events, end) = got else {
                    return Err("a unary reply to StreamMetrics".into());
                };
                lock(&self.stats).stream_events += events.len() as u64;
                check_stream(r, events, end, before.is_some_and(|j| j.ended))?;
            }
            Call::Act(r) => {
                let reply = pb::ActResponse::decode(unary(got)?.as_slice())
                    .map_err(|e| format!("reply does not decode: {e}"))?;
                let env = before
                    .and_then(|j| j.env.as_deref())
                    .and_then(|id| self.cat.env(id));
                if let Some(env) = env
                    && reply.action.len() != env.act
                {
                    return Err(format!(
                        "{} action values; the action space has {}",
                        reply.action.len(),
                        env.act
                    ));
                }
                if reply.action.iter().any(|x| !x.is_finite()) {
                    return Err(format!("a non-finite action {:?}", reply.action));
                }
                // A discrete action comes with its index, which is the one value sent; an
                // environment without a `continuous` flag has the kind ListEnvironments says.
                if let Some(k) = reply.index
                    && reply.action != [k as f32]
                {
                    return Err(format!("index {k} with action {:?}", reply.action));
                }
                if let Some(env) = env
                    && !env.params.iter().any(|p| p.name == "continuous")
                    && env.discrete.is_some() != reply.index.is_some()
                {
                    return Err(format!(
                        "index {:?} from a policy of {}, whose actions are {}",
                        reply.index,
                        env.id,
                        if env.discrete.is_some() {
                            "discrete"
                        } else {
                            "a box"
                        }
                    ));
                }
                if let IdForm::Canonical(n) = id_form(&r.job_id) {
                    self.mark(n, |j| j.has_policy = true);
                }
            }
            Call::Export(r) => {
                let reply = pb::ExportPolicyResponse::decode(unary(got)?.as_slice())
                    .map_err(|e| format!("reply does not decode: {e}"))?;
                let description: serde_json::Value = serde_json::from_str(&reply.description_json)
                    .map_err(|e| format!("description_json is not JSON: {e}"))?;
                // ONNX (format 2) replaces the safetensors with a model.
                let onnx = r.format == pb::ExportFormat::Onnx as i32;
                let (wanted, other) = if onnx {
                    (&reply.onnx, &reply.safetensors)
                } else {
                    (&reply.safetensors, &reply.onnx)
                };
                if wanted.len() < 8 || !other.is_empty() || description.get("layers").is_none() {
                    return Err(format!(
                        "an empty or mixed export (format {}): {}",
                        r.format,
                        cut(&reply.description_json, 500)
                    ));
                }
                if let IdForm::Canonical(n) = id_form(&r.job_id) {
                    self.mark(n, |j| j.has_policy = true);
                }
            }
            Call::Render(r) => {
                let reply = pb::RenderEpisodeResponse::decode(unary(got)?.as_slice())
                    .map_err(|e| format!("reply does not decode: {e}"))?;
                let env = before
                    .and_then(|j| j.env.as_deref())
                    .and_then(|id| self.cat.env(id));
                check_render(r, &reply, env, before.and_then(|j| j.view))?;
                if !r.random_policy && before.is_some_and(|j| j.has_policy) && reply.random_policy {
                    return Err("a random policy acted for a job that serves one".into());
                }
                let mut s = lock(&self.stats);
                if reply.gif.is_empty() {
                    s.renders_frames += 1;
                } else {
                    s.renders_gif += 1;
                }
                s.renders_random += u64::from(reply.random_policy);
            }
            Call::Checkpoints(_) => {
                let reply = pb::ListCheckpointsResponse::decode(unary(got)?.as_slice())
                    .map_err(|e| format!("reply does not decode: {e}"))?;
                check_checkpoints(&reply)?;
                lock(&self.stats).checkpoints_listed += reply.checkpoints.len() as u64;
            }
            Call::ListEnvironments | Call::ListAlgorithms => {
                let first = if matches!(view, Call::ListEnvironments) {
                    &self.cat.envs_reply
                } else {
                    &self.cat.algos_reply
                };
                if unary(got)? != *first {
                    return Err("the listing changed since the first call".into());
                }
            }
            Call::Health(_) => {
                let reply = HealthCheckResponse::decode(unary(got)?.as_slice())
                    .map_err(|e| format!("reply does not decode: {e}"))?;
                if reply.status != health_check_response::ServingStatus::Serving as i32 {
                    return Err(format!("not serving: {reply:?}"));
                }
            }
            Call::Raw { .. } | Call::Oversized { .. } => unreachable!("decoded before"),
        }
        Ok(())
    }

    /// A state change of a job this test started, made by its owner, with the property of
    /// its reply checked as for any such request; then what the owner knows besides: a job it
    /// paused holds still until its resume and is resumed or stopped from PAUSED, and a job
    /// stopped after it ran keeps serving its policy.
    async fn owner_change(&self, w: usize, n: u64, control: Control) {
        let Some(info) = self.job(n) else { return };
        self.mark(n, |j| {
            j.due.remove(&control);
        });
        let job_id = format!("job-{n}");
        if control == Control::Resume
            && let Some(p) = self.still_paused(n, &info)
        {
            self.check_held(w, n, p, &info).await;
        }
        let rpc = control.call(job_id.clone());
        let ticket = self.change_sent(n);
        let paused = info.paused.as_ref().filter(|p| p.changes == ticket.sent);
        let outcome = send(&self.grpc[w % 2], rpc.rpc(), rpc.body(), LIVE_STREAM_READ).await;
        let alone = self.change_answered(&ticket);
        self.record(rpc.rpc(), &outcome, false);
        self.mark(n, |j| j.paused = None);
        let context = |what: String| {
            format!(
                "{control:?} of {job_id} by its owner ({} ms): {what}\nit was started by: {}",
                outcome.latency.as_millis(),
                info.request
            )
        };
        // Known PAUSED when asked: a resume takes it, a stop ends it at once.
        let from_paused = paused.is_some() && alone;
        let job = match &outcome.result {
            Ok(Got::Unary(bytes)) => match pb::Job::decode(bytes.as_slice()) {
                Ok(job) => job,
                Err(e) => return self.failure(context(format!("reply does not decode: {e}"))),
            },
            Err(status)
                if status.code() == Code::FailedPrecondition
                    && status.message().contains("already ended")
                    && outcome.latency <= REJECT_BOUND
                    && !from_paused =>
            {
                self.mark(n, |j| j.ended = true);
                if control == Control::Pause {
                    lock(&self.stats).pauses_of_ended += 1;
                }
                return;
            }
            other => {
                let what = match other {
                    Ok(_) => "a stream reply".to_owned(),
                    Err(s) => format!("{s:?}"),
                };
                return self.failure(context(what));
            }
        };
        if let Err(e) = check_change(control, &job, &job_id, outcome.latency, Some(&info), alone) {
            return self.failure(context(e));
        }
        self.note(&job);
        let state = pb::JobState::try_from(job.state).unwrap_or_default();
        match control {
            Control::Pause => {
                let mut s = lock(&self.stats);
                if is_ended(job.state) {
                    s.pauses_of_ended += 1;
                } else if job.reason == "paused by request before it ran" {
                    s.pauses_before_run += 1;
                } else if job.reason.starts_with("paused by request at step") {
                    s.pauses_at_checkpoint += 1;
                }
                if outcome.latency > s.slowest_pause {
                    s.slowest_pause = outcome.latency;
                    s.slowest_pause_job = format!("{job_id}: {:?}", job.reason);
                }
                drop(s);
                if state == pb::JobState::Paused && alone {
                    let p = Paused {
                        steps: job.steps_done,
                        checkpoint_step: job.checkpoint_step,
                        changes: ticket.sent + 1,
                    };
                    self.mark(n, |j| j.paused = Some(p));
                }
            }
            Control::Resume => {
                if from_paused {
                    let queued = state == pb::JobState::Pending
                        && job.reason == "resumed by request; waiting for a slot";
                    if !queued && state != pb::JobState::Running && !is_ended(job.state) {
                        return self.failure(context(format!(
                            "resumed from PAUSED, it is {state:?} ({:?})",
                            job.reason
                        )));
                    }
                    lock(&self.stats).resumes_of_paused += 1;
                }
            }
            Control::Stop => {
                if from_paused {
                    if job.reason != "stopped by request while paused" {
                        return self.failure(context(format!(
                            "stopped while PAUSED, its reason is {:?}",
                            job.reason
                        )));
                    }
                    lock(&self.stats).stops_of_paused += 1;
                }
                {
                    let mut s = lock(&self.stats);
                    if outcome.latency > s.slowest_stop {
                        s.slowest_stop = outcome.latency;
                        s.slowest_stop_job = format!("{job_id}: {}", cut(&info.request, 2000));
                    }
                    if job.started_at.is_some() && !info.ended && paused.is_none() {
                        s.stops_of_running += 1;
                    }
                }
                if state == pb::JobState::Stopped && job.started_at.is_some() {
                    // Stopped before its learner existed, it never had a policy; stopped while
                    // paused or pausing, it has none if the pause gave up the build.
                    let unbuilt = self.job(n).is_some_and(|j| j.paused_unbuilt);
                    let maybe_unbuilt = job.reason.contains("while its learner was being built")
                        || job.reason.contains("while it was pausing")
                        || ((job.reason.contains("while paused")
                            || job.reason.contains("while waiting to resume"))
                            && unbuilt);
                    let built = !maybe_unbuilt;
                    self.act_after_stop(w, n, &info, built, &job.reason).await;
                }
            }
        }
    }

    /// Before resuming a job it paused, the owner looks that it held still: PAUSED, at the
    /// step and checkpoint it paused at (unless another state change came meanwhile).
    async fn check_held(&self, w: usize, n: u64, paused: &Paused, info: &JobInfo) {
        let request = pb::GetJobRequest {
            job_id: format!("job-{n}"),
        };
        let outcome = send(
            &self.grpc[w % 2],
            Rpc::GetJob,
            request.encode_to_vec(),
            LIVE_STREAM_READ,
        )
        .await;
        self.record(Rpc::GetJob, &outcome, false);
        let job = match &outcome.result {
            Ok(Got::Unary(b)) => pb::Job::decode(b.as_slice()).ok(),
            _ => None,
        };
        let Some(info_now) = self.job(n) else { return };
        if self.still_paused(n, &info_now).is_none() {
            return;
        }
        let held = job.as_ref().is_some_and(|j| {
            j.state == pb::JobState::Paused as i32
                && j.steps_done == paused.steps
                && j.checkpoint_step == paused.checkpoint_step
        });
        if held {
            lock(&self.stats).pauses_held += 1;
        } else {
            self.failure(format!(
                "job-{n}, paused by its owner at step {} (checkpoint {}), did not hold still: \
                 {}\nit was started by: {}",
                paused.steps,
                paused.checkpoint_step,
                match &job {
                    Some(j) => format!(
                        "state {}, steps {}, checkpoint {}, {:?}",
                        j.state, j.steps_done, j.checkpoint_step, j.reason
                    ),
                    None => format!("{:?}", outcome.result.as_ref().map(|_| "undecodable")),
                },
                info.request
            ));
        }
    }

    async fn act_after_stop(&self, w: usize, n: u64, info: &JobInfo, built: bool, reason: &str) {
        let Some(env) = info.env.as_deref().and_then(|id| self.cat.env(id)) else {
            return;
        };
        let request = pb::ActRequest {
            job_id: format!("job-{n}"),
            observation: vec![0.0; env.obs],
            ..Default::default()
        };
        let outcome = send(
            &self.grpc[w % 2],
            Rpc::Act,
            request.encode_to_vec(),
            LIVE_STREAM_READ,
        )
        .await;
        self.record(Rpc::Act, &outcome, false);
        let action = match &outcome.result {
            Ok(Got::Unary(b)) => pb::ActResponse::decode(b.as_slice()).ok(),
            _ => None,
        };
        match action {
            Some(a) if a.action.len() == env.act && a.action.iter().all(|x| x.is_finite()) => {
                self.mark(n, |j| j.has_policy = true);
            }
            None if !built
                && matches!(&outcome.result, Err(s) if s.code() == Code::FailedPrecondition
                    && s.message().contains("has no policy")) => {}
            _ => self.failure(format!(
                "Act on job-{n} after it was stopped ({reason:?}): {:?}\nit was started by: {}",
                outcome.result.as_ref().map(|_| "a malformed action"),
                info.request
            )),
        }
    }

    /// Makes worker `w`'s state changes of its jobs due at its case `case_no` (all of them at
    /// `None`): by job, and for each pause, resume, stop.
    async fn owner_due(&self, w: usize, case_no: Option<u64>) {
        let due: Vec<(u64, Control)> = lock(&self.jobs)
            .iter()
            .filter(|(_, j)| j.owner == w)
            .flat_map(|(&n, j)| {
                j.due
                    .iter()
                    .filter(|&(_, &at)| case_no.is_none_or(|c| at <= c))
                    .map(move |(&control, _)| (n, control))
            })
            .collect();
        for (n, control) in due {
            self.owner_change(w, n, control).await;
        }
        let updates: Vec<u64> = lock(&self.jobs)
            .iter_mut()
            .filter(|(_, j)| j.owner == w)
            .filter_map(|(&n, j)| {
                let at = j.update_due?;
                case_no.is_none_or(|c| at <= c).then(|| {
                    j.update_due = None;
                    n
                })
            })
            .collect();
        for n in updates {
            self.owner_update(w, n).await;
            if let Some(case_no) = case_no {
                self.owner_fork(w, n, case_no).await;
            }
        }
    }

    /// A StartJob of the job's own spec from its latest checkpoint (with its replay buffer for
    /// even ids), judged by the model as any StartJob: taken (and then stopped by this owner
    /// like its other jobs), or refused because the job has no checkpoint yet or (PPO) no
    /// buffer. The budget is the largest allowed, beyond any checkpoint's step.
    async fn owner_fork(&self, w: usize, n: u64, case_no: u64) {
        let Some(mut spec) = self.job(n).and_then(|j| j.spec) else {
            return;
        };
        spec.total_steps = 10_000_000_000;
        spec.init_from = Some(pb::InitFrom {
            job_id: format!("job-{n}"),
            replay_buffer: n.is_multiple_of(2),
            ..Default::default()
        });
        let fork = Call::Start {
            request: Box::new(pb::StartJobRequest {
                spec: Some(spec),
                request_id: String::new(),
            }),
            plan: Plan {
                stop_after: 1,
                ..Plan::default()
            },
        };
        lock(&self.stats).extra += 1;
        if let Err(e) = self.exec(w, case_no, &fork).await {
            self.failure(format!("a fork by the owner of job-{n}: {e}"));
        }
    }

    /// An UpdateJob of `learning_rate` (changeable for every algorithm, and 1e-4 is in range
    /// for each) by the job's owner: taken, and then in `resolved_hyperparams`, or refused
    /// FAILED_PRECONDITION because the job has ended or a stop or pause of it is under way.
    async fn owner_update(&self, w: usize, n: u64) {
        let Some(info) = self.job(n) else { return };
        let job_id = format!("job-{n}");
        let request = pb::UpdateJobRequest {
            job_id: job_id.clone(),
            hyperparams: [("learning_rate".to_owned(), num(1e-4))].into(),
            ..Default::default()
        };
        let outcome = send(
            &self.grpc[w % 2],
            Rpc::UpdateJob,
            request.encode_to_vec(),
            LIVE_STREAM_READ,
        )
        .await;
        self.record(Rpc::UpdateJob, &outcome, false);
        let context = |what: String| {
            format!(
                "UpdateJob of {job_id} by its owner ({} ms): {what}\nit was started by: {}",
                outcome.latency.as_millis(),
                info.request
            )
        };
        match &outcome.result {
            Ok(Got::Unary(bytes)) => {
                let job = match pb::Job::decode(bytes.as_slice()) {
                    Ok(job) => job,
                    Err(e) => return self.failure(context(format!("reply does not decode: {e}"))),
                };
                let resolved = job
                    .resolved_hyperparams
                    .as_ref()
                    .and_then(|r| r.fields.get("learning_rate"));
                if resolved != Some(&num(1e-4)) {
                    return self.failure(context(format!(
                        "taken, but resolved_hyperparams has learning_rate {resolved:?}"
                    )));
                }
                self.note(&job);
                lock(&self.stats).updates_taken += 1;
            }
            Err(status)
                if status.code() == Code::FailedPrecondition
                    && ["already ended", "being stopped", "still pausing", "ending"]
                        .iter()
                        .any(|w| status.message().contains(w)) =>
            {
                lock(&self.stats).updates_refused += 1;
            }
            other => {
                let what = match other {
                    Ok(_) => "a stream reply".to_owned(),
                    Err(s) => format!("{s:?}"),
                };
                self.failure(context(what));
            }
        }
    }
}

/// The job a request addresses, when its id is canonical.
fn target_id(call: &Call) -> Option<u64> {
    if let Some((_, id)) = call.control() {
        return canonical(id);
    }
    let id = match call {
        Call::Get(r) => &r.job_id,
        Call::Update(r) => &r.job_id,
        Call::Stream(r) => &r.job_id,
        Call::Act(r) => &r.job_id,
        Call::Export(r) => &r.job_id,
        Call::Render(r) => &r.job_id,
        Call::Checkpoints(r) => &r.job_id,
        _ => return None,
    };
    canonical(id)
}

fn canonical(id: &str) -> Option<u64> {
    match id_form(id) {
        IdForm::Canonical(n) => Some(n),
        _ => None,
    }
}

/// A job id the server gave: `job-<n>` in canonical form.
fn parse_public(id: &str) -> Result<Option<u64>, String> {
    if id.is_empty() {
        return Ok(None);
    }
    match id_form(id) {
        IdForm::Canonical(n) => Ok(Some(n)),
        _ => Err(format!(
            "the server gave a job id not in canonical form: {id:?}"
        )),
    }
}

/// A status message within its bounds: at most 2048 bytes, and no value quoted past 200
/// characters.
fn check_message(status: &tonic::Status, call: &Call) -> Result<(), String> {
    let message = status.message();
    if message.len() > MAX_MESSAGE_BYTES {
        return Err(format!(
            "a message of {} bytes: {}",
            message.len(),
            cut(message, 400)
        ));
    }
    for s in long_strings(call) {
        let head: String = s.chars().take(QUOTE_LIMIT + 1).collect();
        if message.contains(&head) {
            return Err(format!(
                "the message quotes more than {QUOTE_LIMIT} characters of a value: {}",
                cut(message, 600)
            ));
        }
    }
    if status.code() == Code::InvalidArgument && message.is_empty() {
        return Err("an INVALID_ARGUMENT without a message".into());
    }
    Ok(())
}

/// How long StopJob may take for a job the server estimates at `memory_bytes`: the 1 s
/// grace with a small unit and checkpoint, writing a checkpoint of about that size at
/// `CHECKPOINT_RATE`, and for a job that is not small one gradient step of up to 64 GFLOP
/// on a shared core.
fn stop_bound(memory_bytes: u64, facts: Option<&StartFacts>) -> Duration {
    let mut bound = STOP_BOUND + Duration::from_secs_f64(memory_bytes as f64 / CHECKPOINT_RATE);
    if facts.is_none_or(|f| f.maybe_big) {
        bound += BIG_STEP;
    }
    bound
}

/// An OK RenderEpisode reply well formed for its request `r`: as many frames (or a GIF's
/// images) as states, rewards and actions as steps, the return their sum, the steps within
/// `max_steps`, the 10,000 cap and the time limit, the episode ended one way or the other, a
/// random policy at training step 0, of the job's environment (`env`, `view`, when known).
fn check_render(
    r: &pb::RenderEpisodeRequest,
    reply: &pb::RenderEpisodeResponse,
    env: Option<&EnvInfo>,
    view: Option<EnvView>,
) -> Result<(), String> {
    let steps = reply.steps as usize;
    let shape = format!(
        "{} steps, {} frames, {} GIF bytes, {} rewards, {} actions of {}",
        reply.steps,
        reply.frames.len(),
        reply.gif.len(),
        reply.rewards.len(),
        reply.actions.len(),
        reply.action_dim
    );
    if r.format == pb::RenderFormat::Gif as i32 {
        if !reply.frames.is_empty() || !reply.gif.starts_with(b"GIF89a") {
            return Err(format!(
                "a GIF render without a GIF, or with frames: {shape}"
            ));
        }
    } else if reply.frames.len() != steps + 1 || !reply.gif.is_empty() {
        return Err(format!(
            "frames are not steps + 1, or come with a GIF: {shape}"
        ));
    }
    if reply.rewards.len() != steps || reply.actions.len() != steps * reply.action_dim as usize {
        return Err(format!(
            "rewards or actions do not match the steps: {shape}"
        ));
    }
    let most = match r.max_steps {
        0 => MAX_RENDER_STEPS,
        m => m,
    }
    .min(view.map_or(u32::MAX, |v| v.limit));
    if reply.steps > most {
        return Err(format!(
            "{} steps, more than {most} (max_steps {})",
            reply.steps, r.max_steps
        ));
    }
    if !reply.terminated && !reply.truncated {
        return Err(format!(
            "an episode neither terminated nor truncated: {shape}"
        ));
    }
    let sum: f64 = reply.rewards.iter().sum();
    let scale: f64 = reply.rewards.iter().map(|x| x.abs()).sum::<f64>().max(1.0);
    if !sum.is_finite() || (reply.episode_return - sum).abs() > 1e-9 * scale {
        return Err(format!(
            "episode_return {} is not the sum of the rewards, {sum}",
            reply.episode_return
        ));
    }
    if reply.actions.iter().any(|x| !x.is_finite()) {
        return Err("a non-finite action".into());
    }
    if r.random_policy && !reply.random_policy {
        return Err("a random policy was asked for, and another acted".into());
    }
    if reply.random_policy && reply.policy_step != 0 {
        return Err(format!(
            "a random policy at training step {}",
            reply.policy_step
        ));
    }
    if let Some(env) = env
        && (reply.env_id != env.id || reply.action_dim as usize != env.act)
    {
        return Err(format!(
            "the episode of {} with actions of {}; the job's environment is {} with {}",
            reply.env_id, reply.action_dim, env.id, env.act
        ));
    }
    Ok(())
}

/// On a healthy disk a job fails only by diverging: a job the server accepted that fails on
/// anything else (its own checkpoint, a panic) is a defect.
fn check_failed(job: &pb::Job) -> Result<(), String> {
    check_failed_reason(&job.job_id, job.state, &job.reason)
}

fn check_failed_reason(job_id: &str, state: i32, reason: &str) -> Result<(), String> {
    if state != pb::JobState::Failed as i32 || reason.starts_with("training diverged") {
        return Ok(());
    }
    Err(format!(
        "{job_id} FAILED for a reason other than divergence: {reason:?}"
    ))
}

/// The reply of a state change: the job asked for, within the bound, in a state the change
/// leaves it in. A stop ends the job; a pause leaves it PAUSED or ended, and a resume not
/// PAUSED, unless another state change of the job, under way meanwhile (not `alone`), undid
/// the effect before the reply.
fn check_change(
    control: Control,
    job: &pb::Job,
    asked: &str,
    latency: Duration,
    info: Option<&JobInfo>,
    alone: bool,
) -> Result<(), String> {
    let bound = control.bound(info);
    if job.job_id != asked {
        return Err(format!(
            "asked to {control:?} {asked:?}, got {:?}",
            job.job_id
        ));
    }
    if latency > bound {
        return Err(format!(
            "{control:?} took {} ms, past its bound of {} ms (state {}, reason {:?})",
            latency.as_millis(),
            bound.as_millis(),
            job.state,
            job.reason
        ));
    }
    check_failed(job)?;
    let paused = job.state == pb::JobState::Paused as i32;
    let fits = match control {
        Control::Stop => is_ended(job.state),
        Control::Pause => is_ended(job.state) || paused || !alone,
        Control::Resume => !paused || !alone,
    };
    if !fits {
        return Err(format!(
            "{control:?} returned the job in state {} ({:?}) after {} ms",
            job.state,
            job.reason,
            latency.as_millis()
        ));
    }
    if paused {
        check_paused(job)?;
    }
    Ok(())
}

/// A PAUSED job: not ended, paused by request, and if at a checkpoint, at its own step.
fn check_paused(job: &pb::Job) -> Result<(), String> {
    if job.ended_at.is_some() || !job.reason.starts_with("paused by request") {
        return Err(format!(
            "{} is PAUSED with reason {:?}, ended_at {:?}",
            job.job_id, job.reason, job.ended_at
        ));
    }
    if let Some(at) = job.reason.strip_prefix("paused by request at step ")
        && (at != job.checkpoint_step.to_string() || job.steps_done != job.checkpoint_step)
    {
        return Err(format!(
            "{} is {:?} with steps_done {} and checkpoint_step {}",
            job.job_id, job.reason, job.steps_done, job.checkpoint_step
        ));
    }
    Ok(())
}

/// A ListCheckpoints reply: ascending steps, the last one (only) latest, at most one best,
/// every file with a size and a time, evaluation means finite.
fn check_checkpoints(reply: &pb::ListCheckpointsResponse) -> Result<(), String> {
    let kept = &reply.checkpoints;
    let wrong = |what: &str| Err(format!("{what}: {kept:?}"));
    if kept
        .windows(2)
        .any(|w| w[0].total_steps >= w[1].total_steps)
    {
        return wrong("steps not ascending");
    }
    let latest: Vec<usize> = (0..kept.len()).filter(|&i| kept[i].latest).collect();
    if !kept.is_empty() && latest != [kept.len() - 1] {
        return wrong("not exactly the last one latest");
    }
    if kept.iter().filter(|c| c.best).count() > 1 {
        return wrong("two best");
    }
    if kept.iter().any(|c| c.bytes == 0 || c.time.is_none()) {
        return wrong("a checkpoint without size or time");
    }
    if kept
        .iter()
        .any(|c| c.eval_mean_return.is_some_and(|m| !m.is_finite()))
    {
        return wrong("a non-finite evaluation mean");
    }
    Ok(())
}

/// A ListJobs page: newest first, within the page size and the token, matching the filters.
fn check_page(r: &pb::ListJobsRequest, page: &pb::ListJobsResponse) -> Result<(), String> {
    let size = if r.page_size == 0 {
        50
    } else {
        r.page_size as usize
    };
    if page.jobs.len() > size {
        return Err(format!("{} jobs on a page of {size}", page.jobs.len()));
    }
    let before = r.page_token.parse::<u64>().unwrap_or(0);
    let mut last = u64::MAX;
    for job in &page.jobs {
        let n = parse_public(&job.job_id)?.ok_or("a job without an id")?;
        if n >= last || (before > 0 && n >= before) {
            return Err(format!(
                "job ids out of order or past the token {before}: {n} after {last}"
            ));
        }
        last = n;
        check_failed(job)?;
        if r.state != 0 && job.state != r.state {
            return Err(format!(
                "{} is in state {}, not {}",
                job.job_id, job.state, r.state
            ));
        }
        let labels = &job.spec.as_ref().ok_or("a job without a spec")?.labels;
        for (k, v) in &r.labels {
            if labels.get(k) != Some(v) {
                return Err(format!("{} lacks label {k:?}={v:?}", job.job_id));
            }
        }
    }
    let token = &page.next_page_token;
    if !token.is_empty() && (page.jobs.len() != size || *token != last.to_string()) {
        return Err(format!(
            "next_page_token {token:?} after {} jobs ending at {last}",
            page.jobs.len()
        ));
    }
    Ok(())
}

/// A stream's events: each decodes, sequence numbers rise by one after `after_sequence`; a
/// stream of an ended job ends on its own, and a whole one ends with its final state change.
fn check_stream(
    r: &pb::StreamMetricsRequest,
    events: &[Vec<u8>],
    end: &StreamEnd,
    ended_before: bool,
) -> Result<(), String> {
    if let StreamEnd::Failed(status) = end {
        return Err(format!(
            "the stream failed after {} events: {status:?}",
            events.len()
        ));
    }
    let mut last: Option<u64> = None;
    let mut final_state = None;
    for bytes in events {
        let e = pb::MetricEvent::decode(bytes.as_slice())
            .map_err(|e| format!("an event does not decode: {e}"))?;
        if e.sequence <= r.after_sequence && r.after_sequence > 0 {
            return Err(format!(
                "sequence {} at or before after_sequence {}",
                e.sequence, r.after_sequence
            ));
        }
        if let Some(l) = last
            && e.sequence != l + 1
        {
            return Err(format!("sequence {} after {l}", e.sequence));
        }
        last = Some(e.sequence);
        final_state = match e.event {
            Some(pb::metric_event::Event::StateChange(s)) => {
                check_failed_reason(&r.job_id, s.state, &s.reason)?;
                Some(s.state)
            }
            _ => None,
        };
    }
    let whole = r.from_episode <= 1 && r.after_sequence == 0;
    if whole && !events.is_empty() {
        let first = pb::MetricEvent::decode(events[0].as_slice()).map_err(|e| e.to_string())?;
        if first.sequence != 1 {
            return Err(format!(
                "a whole history starts at sequence {}",
                first.sequence
            ));
        }
    }
    if ended_before {
        if !matches!(end, StreamEnd::Ended) && events.len() < MAX_STREAM_EVENTS {
            return Err(format!(
                "the stream of an ended job did not end within {} s ({} events)",
                ENDED_STREAM_END.as_secs(),
                events.len()
            ));
        }
        if whole && matches!(end, StreamEnd::Ended) && !final_state.is_some_and(is_ended) {
            return Err("the whole history of an ended job does not end with its end".into());
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The run.

fn seed() -> u64 {
    std::env::var("DOJO_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(DEFAULT_SEED)
}

/// The 32 bytes of worker `w`'s ChaCha seed, from the run's seed (splitmix64).
fn worker_seed(seed: u64, w: usize) -> [u8; 32] {
    let mut x = seed ^ (w as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    let mut out = [0u8; 32];
    for chunk in out.chunks_mut(8) {
        x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        chunk.copy_from_slice(&(z ^ (z >> 31)).to_le_bytes());
    }
    out
}

async fn catalog(grpc: &Grpc<Channel>) -> Catalog {
    let unary = |rpc| async move {
        match send(grpc, rpc, Vec::new(), LIVE_STREAM_READ).await.result {
            Ok(Got::Unary(bytes)) => bytes,
            other => panic!("{rpc:?}: {:?}", other.map(|_| ())),
        }
    };
    let envs_reply = unary(Rpc::ListEnvironments).await;
    let algos_reply = unary(Rpc::ListAlgorithms).await;
    let envs = pb::ListEnvironmentsResponse::decode(envs_reply.as_slice())
        .expect("ListEnvironments")
        .environments
        .into_iter()
        .map(|e| EnvInfo {
            obs: e.observation_space.as_ref().map_or(0, |s| s.low.len()),
            act: e.action_space.as_ref().map_or(0, |s| s.low.len()),
            discrete: e.action_space.as_ref().and_then(|s| s.n),
            goal: e.goal_conditioned,
            params: e.parameters,
            id: e.id,
        })
        .collect();
    let algos = pb::ListAlgorithmsResponse::decode(algos_reply.as_slice())
        .expect("ListAlgorithms")
        .algorithms
        .into_iter()
        // Only the algorithms this model knows the rules of (a new one fails the count
        // below until it is modelled).
        .filter(|a| MODELLED_ALGOS.contains(&a.name.as_str()))
        .map(|a| AlgoInfo {
            name: a.name,
            action_spaces: a.action_spaces,
            defaults: a
                .defaults
                .map(|s| s.fields.into_iter().collect())
                .unwrap_or_default(),
            presets: a
                .presets
                .into_iter()
                .map(|p| {
                    let fields = p.hyperparams.map(|s| s.fields.into_iter().collect());
                    (p.env_id, fields.unwrap_or_default())
                })
                .collect(),
        })
        .collect();
    Catalog {
        envs,
        algos,
        envs_reply,
        algos_reply,
    }
}

/// Runs `cases` generated cases on worker `w`; the error is proptest's report.
fn worker(
    ctx: &Ctx,
    handle: &tokio::runtime::Handle,
    w: usize,
    cases: u32,
    seed: u64,
) -> Result<(), String> {
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 200,
        max_shrink_time: 60_000,
        rng_algorithm: RngAlgorithm::ChaCha,
        ..Config::default()
    };
    let rng = TestRng::from_seed(RngAlgorithm::ChaCha, &worker_seed(seed, w));
    let mut runner = TestRunner::new_with_rng(config, rng);
    let strategy = any_call(&ctx.cat);
    let counter = AtomicU64::new(0);
    // Once a case of this worker failed, its cases are proptest shrinking it: they run even
    // when another worker has asked everyone to stop.
    let shrinking = AtomicBool::new(false);
    let result = runner.run(&strategy, |Case(call)| {
        if ctx.abort.load(Ordering::Relaxed) && !shrinking.load(Ordering::Relaxed) {
            return Ok(());
        }
        let n = counter.fetch_add(1, Ordering::Relaxed);
        let checked = handle.block_on(ctx.exec(w, n, &call));
        if checked.is_err() {
            shrinking.store(true, Ordering::Relaxed);
            ctx.abort.store(true, Ordering::Relaxed);
        }
        handle.block_on(ctx.owner_due(w, Some(n)));
        checked
    });
    handle.block_on(ctx.owner_due(w, None));
    result.map_err(|e| {
        ctx.abort.store(true, Ordering::Relaxed);
        format!("worker {w} (DOJO_FUZZ_SEED={seed}): {e}")
    })
}

fn fuzz(requests: u32) {
    let seed = seed();
    let t0 = Instant::now();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Server::start(dir.path(), &SERVER_ARGS);
    let handle = runtime.handle().clone();
    let connect = || {
        handle.block_on(async {
            let channel = Channel::from_shared(server.url.clone())
                .expect("url")
                .connect()
                .await
                .expect("connect");
            // Past the 4 MiB default, so an oversized reply is seen and reported whole.
            Grpc::new(channel).max_decoding_message_size(64 << 20)
        })
    };
    let grpc = [connect(), connect()];
    let cat = handle.block_on(catalog(&grpc[0]));
    assert!(
        cat.env("Pendulum-v1").is_some() && cat.algos.len() == MODELLED_ALGOS.len(),
        "{cat:?}"
    );
    // A hyperparameter without a rule would leave the model unable to judge its values, and
    // the suite quietly weaker: a new one needs its documented range in `rule`.
    for a in &cat.algos {
        for name in a.defaults.keys() {
            assert!(
                rule(&a.name, name).is_some(),
                "{}: hyperparameter {name} has no rule in tests/api_fuzz.rs",
                a.name
            );
        }
    }
    let ctx = Ctx {
        cat,
        grpc,
        created_max: AtomicU64::new(0),
        starts_in_flight: AtomicU64::new(0),
        renders_in_flight: AtomicU64::new(0),
        jobs: Mutex::new(BTreeMap::new()),
        changes: Mutex::new(HashMap::new()),
        keys: Mutex::new(HashMap::new()),
        stats: Mutex::new(Stats::default()),
        failures: Mutex::new(Vec::new()),
        abort: AtomicBool::new(false),
    };
    let per_worker = requests.div_ceil(WORKERS as u32);
    let results: Vec<Result<(), String>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..WORKERS)
            .map(|w| {
                let (ctx, handle) = (&ctx, &handle);
                scope.spawn(move || worker(ctx, handle, w, per_worker, seed))
            })
            .collect();
        workers
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err("a worker panicked".into())))
            .collect()
    });
    let fuzzed = t0.elapsed();
    let errors: Vec<String> = results.into_iter().filter_map(Result::err).collect();
    if errors.is_empty() {
        handle.block_on(finish(&ctx, &server));
    }
    let report = report(&ctx, seed, requests, fuzzed, t0.elapsed());
    println!("{report}");
    let mut failures = errors;
    failures.extend(lock(&ctx.failures).iter().cloned());
    assert!(
        failures.is_empty(),
        "{} failure(s) (seed {seed}):\n\n{}",
        failures.len(),
        failures.join("\n\n")
    );
    let s = lock(&ctx.stats);
    assert!(
        s.cases >= u64::from(requests),
        "{} generated requests, fewer than {requests}",
        s.cases
    );
    // The run must have exercised what it claims to check.
    let seen = |code: &str| s.codes.keys().any(|(_, c)| c == code);
    for code in [
        "OK",
        "InvalidArgument",
        "NotFound",
        "FailedPrecondition",
        "ResourceExhausted",
        "AlreadyExists",
    ] {
        assert!(seen(code), "no {code} reply in the run");
    }
    assert!(
        s.accepted >= u64::from(requests / 50),
        "only {} jobs accepted",
        s.accepted
    );
    assert!(
        s.stops_of_running >= u64::from(requests / 500),
        "only {} stops of running jobs",
        s.stops_of_running
    );
    for (what, n, least) in [
        (
            "pauses of running jobs",
            s.pauses_at_checkpoint,
            requests / 1000,
        ),
        ("pauses before running", s.pauses_before_run, requests / 200),
        (
            "checks that a paused job held still",
            s.pauses_held,
            requests / 200,
        ),
        ("resumes from PAUSED", s.resumes_of_paused, requests / 200),
        ("stops from PAUSED", s.stops_of_paused, requests / 500),
        (
            "checkpoints listed by ListCheckpoints",
            s.checkpoints_listed,
            requests / 500,
        ),
        ("renders with frames", s.renders_frames, requests / 1000),
        ("renders with a GIF", s.renders_gif, requests / 1000),
    ] {
        assert!(n >= u64::from(least), "only {n} {what}");
    }
    drop(s);
    drop(server);
}

/// After the workers: every job ended, nothing left PENDING or RUNNING, the server alive.
async fn finish(ctx: &Ctx, server: &Server) {
    for w in 0..WORKERS {
        ctx.owner_due(w, None).await;
    }
    // Every job the workers started has been stopped and answered ended: one look.
    let mut left = Vec::new();
    for state in [
        pb::JobState::Pending,
        pb::JobState::Running,
        pb::JobState::Paused,
    ] {
        let request = pb::ListJobsRequest {
            state: state as i32,
            page_size: 1000,
            ..Default::default()
        };
        let outcome = send(
            &ctx.grpc[0],
            Rpc::ListJobs,
            request.encode_to_vec(),
            LIVE_STREAM_READ,
        )
        .await;
        ctx.record(Rpc::ListJobs, &outcome, false);
        match outcome.result {
            Ok(Got::Unary(bytes)) => {
                let page = pb::ListJobsResponse::decode(bytes.as_slice()).expect("ListJobs");
                left.extend(page.jobs.into_iter().map(|j| (state, j.job_id)));
            }
            other => {
                ctx.failure(format!("ListJobs at the end: {:?}", other.map(|_| ())));
                return;
            }
        }
    }
    if !left.is_empty() {
        ctx.failure(format!(
            "jobs left PENDING, RUNNING or PAUSED at the end: {left:?}"
        ));
    }
    let health = send(
        &ctx.grpc[1],
        Rpc::Health,
        HealthCheckRequest::default().encode_to_vec(),
        LIVE_STREAM_READ,
    )
    .await;
    ctx.record(Rpc::Health, &health, false);
    if health.result.is_err() {
        ctx.failure(format!(
            "health at the end: {:?}",
            health.result.map(|_| ())
        ));
    }
    let last = ctx.created_max.load(Ordering::SeqCst).max(1);
    let get = pb::GetJobRequest {
        job_id: format!("job-{last}"),
    };
    let got = send(
        &ctx.grpc[1],
        Rpc::GetJob,
        get.encode_to_vec(),
        LIVE_STREAM_READ,
    )
    .await;
    ctx.record(Rpc::GetJob, &got, false);
    let answered = match &got.result {
        Ok(_) => true,
        Err(s) => s.code() == Code::NotFound && ctx.created_max.load(Ordering::SeqCst) == 0,
    };
    if !answered {
        ctx.failure(format!("GetJob at the end: {:?}", got.result.map(|_| ())));
    }
    let alive = std::process::Command::new("kill")
        .args(["-0", &server.child.id().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    if !alive {
        ctx.failure("the server process is gone".into());
    }
}

fn report(ctx: &Ctx, seed: u64, requests: u32, fuzzed: Duration, total: Duration) -> String {
    use std::fmt::Write;
    let s = lock(&ctx.stats);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "api_fuzz: seed {seed} (DOJO_FUZZ_SEED), {requests} requests asked, {} generated \
         (shrinking included) + {} made by the test (owner pauses, resumes and stops, Act after stop, final \
         checks); {} workers; fuzzing {:.1} s, total {:.1} s",
        s.cases,
        s.extra,
        WORKERS,
        fuzzed.as_secs_f64(),
        total.as_secs_f64()
    );
    let _ = writeln!(
        out,
        "jobs accepted {} (highest id {}), stops of started jobs {}; raw bodies decoding {} / \
         malformed {}; stream events read {}; ExportPolicy replies past 4 MiB {}; checkpoints \
         listed {}; started from a checkpoint {}; owner updates taken {}, refused {}",
        s.accepted,
        ctx.created_max.load(Ordering::SeqCst),
        s.stops_of_running,
        s.raw_decoding,
        s.raw_malformed,
        s.stream_events,
        s.oversized_exports,
        s.checkpoints_listed,
        s.accepted_from_checkpoint,
        s.updates_taken,
        s.updates_refused
    );
    let _ = writeln!(
        out,
        "owner pauses: PAUSED at a checkpoint {}, before running {}, ended first {}; held \
         still until resumed {}; resumes from PAUSED {}; stops from PAUSED {}; slowest owner \
         pause {} ms, of {}",
        s.pauses_at_checkpoint,
        s.pauses_before_run,
        s.pauses_of_ended,
        s.pauses_held,
        s.resumes_of_paused,
        s.stops_of_paused,
        s.slowest_pause.as_millis(),
        s.slowest_pause_job
    );
    let _ = writeln!(
        out,
        "slowest owner stop {} ms, of {}",
        s.slowest_stop.as_millis(),
        s.slowest_stop_job
    );
    let _ = writeln!(
        out,
        "renders answered OK: frames {}, GIF {}, by a random policy {}; replies past 4 MiB {}",
        s.renders_frames, s.renders_gif, s.renders_random, s.oversized_renders
    );
    let codes: BTreeSet<&String> = s.codes.keys().map(|(_, c)| c).collect();
    let _ = write!(out, "{:<17}", "rpc");
    for c in &codes {
        let _ = write!(out, "{:>19}", c);
    }
    let _ = writeln!(out, "{:>8}{:>12}{:>12}", "total", "max rej ms", "max ok ms");
    let mut by_code: BTreeMap<&String, u64> = BTreeMap::new();
    for rpc in Rpc::ALL {
        let _ = write!(out, "{:<17}", format!("{rpc:?}"));
        let mut total = 0;
        for c in &codes {
            let n = s.codes.get(&(rpc, (*c).clone())).copied().unwrap_or(0);
            total += n;
            *by_code.entry(c).or_default() += n;
            let _ = write!(out, "{n:>19}");
        }
        let ms = |m: &BTreeMap<Rpc, Duration>| m.get(&rpc).map_or(0, |d| d.as_millis());
        let _ = writeln!(
            out,
            "{total:>8}{:>12}{:>12}",
            ms(&s.slowest_reject),
            ms(&s.slowest_ok)
        );
    }
    let _ = write!(out, "{:<17}", "all");
    for c in &codes {
        let _ = write!(out, "{:>19}", by_code[c]);
    }
    let _ = writeln!(out, "{:>8}", by_code.values().sum::<u64>());
    out
}

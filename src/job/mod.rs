//! Jobs: specs and validation, the scheduler, one runner thread per running job, the live
//! metrics hub and the store. Nothing here knows about gRPC; [`crate::server`] converts.
//!
//! Data flow of one episode: the runner thread gets it from the learner, writes it to SQLite
//! with the next sequence number of the job (committed), and only then broadcasts it on the
//! job's hub. A stream reads the store first and the hub after, skipping sequence numbers it
//! has sent and going back to the store whenever the hub skips ahead (a lagging receiver), so
//! a reader never sees a metric that could be lost and never slows the runner.

mod early_stop;
mod error;
mod event;
mod handle;
pub mod policy_file;
mod render;
mod retention;
mod runner;
mod spec;
pub mod store;
mod stream;

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};
use std::thread::JoinHandle;
use std::time::Duration;

use rand::SeedableRng;
use tokio::sync::watch;

use crate::algo::{self, noise::LearnRng};

pub use early_stop::{EarlyStop, EarlyStopState, ScoredStep};
pub use error::JobError;
pub use event::update_summary;
pub use event::{Event, EventKind, JobState, now_ms};
use handle::{JobHandle, StopRequest, lock};
pub use policy_file::Snapshot;
pub use render::{Actor, Episode, MAX_RENDER_STEPS, MAX_RENDERS, RenderSlot};
pub use retention::{CheckpointChoice, CheckpointInfo, Retention};
pub use runner::{due, eval_seed};
pub use spec::{
    DEFAULT_CHECKPOINT_EVERY, DEFAULT_EVAL_EPISODES, InitFrom, JobChanges, JobRecord, JobSpec,
    MAX_KEEP_CHECKPOINTS, MAX_TOTAL_STEPS, Updated, Validated, apply_changes, check_names,
    parse_id, public_id, validate,
};
pub use store::Store;
pub use stream::EventStream;

/// Jobs that may wait PENDING at once.
pub const MAX_PENDING: usize = 10_000;

/// How long a unit (or evaluation) in progress may run on after a stop request before it is
/// abandoned. Units of ordinary configurations end well within it, so their stop checkpoints
/// exactly where the unit ended.
pub const STOP_GRACE: Duration = Duration::from_secs(1);

/// Server-wide limits.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Jobs running at once.
    pub max_jobs: usize,
    /// Bytes the replay buffers of running jobs may take together.
    pub memory_bytes: u64,
}

/// Which of a job's policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    /// The latest.
    Current,
    /// The best so far.
    Best,
}

struct Sched {
    queue: VecDeque<u64>,
    running: HashMap<u64, (Option<JoinHandle<()>>, u64)>,
    shutting_down: bool,
    /// The store took no writes when the server started (a full disk): nothing is started
    /// until it does, so resumed jobs are not failed for want of space.
    held: bool,
}

pub(crate) struct Shared {
    store: Store,
    limits: Limits,
    /// Every job by id; ordered, so ListJobs walks from the newest without sorting.
    jobs: RwLock<BTreeMap<u64, Arc<JobHandle>>>,
    sched: Mutex<Sched>,
    /// Held from a job's id assignment to its place in the queue, so the queue is in id
    /// order; maps each client `request_id` to the job it created.
    submissions: Mutex<HashMap<String, u64>>,
    shutdown: watch::Sender<bool>,
    /// RenderEpisode calls in progress, at most [`render::MAX_RENDERS`].
    renders: render::RenderSlots,
}

/// The job service: submit, query, stop, watch and query policies of jobs.
#[derive(Clone)]
pub struct Manager {
    shared: Arc<Shared>,
}

/// What Act answers: the action and the policy it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    /// The action in the environment's units (a discrete space's: one value, the index).
    pub values: Vec<f32>,
    /// A discrete action space's action index.
    pub index: Option<u32>,
    /// Training step of the policy that answered.
    pub policy_step: u64,
}

impl Manager {
    /// Opens the store in `data_dir` and resumes its jobs: RUNNING ones from their last
    /// checkpoint first, then PENDING ones, in submission order.
    pub fn open(data_dir: &Path, limits: Limits) -> Result<Manager, JobError> {
        let store = Store::open(data_dir)?;
        let loaded = store.load_jobs()?;
        let mut jobs = BTreeMap::new();
        let mut submissions = HashMap::new();
        let (mut resume, mut pending) = (Vec::new(), Vec::new());
        for (record, last_seq) in loaded {
            match record.state {
                JobState::Running => resume.push(record.id),
                JobState::Pending => pending.push(record.id),
                _ => {}
            }
            if let Some(key) = &record.request_id {
                submissions.insert(key.clone(), record.id);
            }
            jobs.insert(record.id, Arc::new(JobHandle::new(record, last_seq)));
        }
        let writable = store.check_writable();
        let shared = Arc::new(Shared {
            store,
            limits: Limits {
                max_jobs: limits.max_jobs.max(1),
                memory_bytes: limits.memory_bytes,
            },
            jobs: RwLock::new(jobs),
            sched: Mutex::new(Sched {
                queue: resume.iter().chain(&pending).copied().collect(),
                running: HashMap::new(),
                shutting_down: false,
                held: writable.is_err(),
            }),
            submissions: Mutex::new(submissions),
            shutdown: watch::channel(false).0,
            renders: render::RenderSlots::new(render::MAX_RENDERS),
        });
        let manager = Manager { shared };
        match writable {
            Ok(()) => manager.shared.start_resumed(&resume),
            Err(e) => {
                eprintln!(
                    "dojo: the data directory {} takes no writes ({e}); serving reads only, and \
                     starting jobs once it takes writes again",
                    manager.shared.store.dir().display()
                );
                let shared = manager.shared.clone();
                std::thread::Builder::new()
                    .name("dojo-store-wait".into())
                    .spawn(move || shared.wait_writable(&resume))
                    .map_err(|e| JobError::Internal(format!("cannot start a thread: {e}")))?;
            }
        }
        Ok(manager)
    }

    /// The data directory's store.
    pub fn store(&self) -> &Store {
        &self.shared.store
    }

    /// Validates and submits a job; it runs at once if a slot and memory are free. A
    /// `request_id` already used returns the job it created (the same spec) instead of a
    /// second one, so a client can retry a submission whose answer it did not get.
    pub fn submit(&self, spec: JobSpec, request_id: Option<String>) -> Result<JobRecord, JobError> {
        if let Some(key) = &request_id {
            spec::check_request_id(key)?;
        }
        let valid = validate(&spec)?;
        let init = match &valid.spec.init_from {
            Some(from) => Some(self.init_checkpoint(from, &valid)?),
            None => None,
        };
        let limit = self.shared.limits.memory_bytes;
        if valid.memory_bytes > limit {
            return Err(JobError::ResourceExhausted(format!(
                "the job would take about {} MB (replay buffer, networks, optimiser state); the \
                 server's memory limit is {} MB (lower spec.hyperparams.buffer_size, net_arch or \
                 batch_size, or start the server with a larger --memory-limit-mb)",
                valid.memory_bytes.div_ceil(1 << 20),
                limit >> 20
            )));
        }
        let mut submissions = lock(&self.shared.submissions);
        if let Some(key) = &request_id
            && let Some(&id) = submissions.get(key)
        {
            let existing = self.shared.job(id)?.record();
            if *existing.submitted() != valid.spec {
                return Err(JobError::AlreadyExists(format!(
                    "request_id {:?} already created {} with a different spec",
                    dojo_envs::shorten(key),
                    public_id(id)
                )));
            }
            return Ok(existing);
        }
        if lock(&self.shared.sched).queue.len() >= MAX_PENDING {
            return Err(JobError::ResourceExhausted(format!(
                "{MAX_PENDING} jobs are already waiting; stop some or wait"
            )));
        }
        let mut record = JobRecord {
            id: 0,
            spec: valid.spec,
            state: JobState::Pending,
            reason: "queued".into(),
            config: valid.config,
            memory_bytes: valid.memory_bytes,
            created_ms: now_ms(),
            started_ms: None,
            ended_ms: None,
            steps_done: 0,
            episodes_done: 0,
            mean_100: None,
            best_return: None,
            last_eval: None,
            checkpoint_step: 0,
            best_score: None,
            request_id: request_id.clone(),
            pending_changes: Vec::new(),
            submitted_spec: None,
            early_stop: EarlyStopState::default(),
            init_from_step: init.as_ref().map_or(0, |c| c.found.step),
        };
        let submitted = Event {
            seq: 1,
            time_ms: record.created_ms,
            kind: EventKind::State {
                state: JobState::Pending,
                reason: "submitted".into(),
            },
        };
        // The job and its first event in one transaction: a job is in the store with its
        // history, or not at all.
        let id = self.shared.store.insert_job(&mut record, &submitted)?;
        if let Some(init) = &init
            && let Err(e) = self
                .shared
                .store
                .keep_init_checkpoint(id, &init.found.path, &init.file)
        {
            // The runner falls back to the source's file, which is there unless the source's
            // retention removes it before this job starts.
            eprintln!(
                "dojo: {} could not keep its starting checkpoint ({e}); it will read {}",
                public_id(id),
                init.found.path.display()
            );
        }
        let job = Arc::new(JobHandle::new(record, submitted.seq));
        {
            // Known and queued at once: a StopJob never sees the job between the two.
            let mut sched = lock(&self.shared.sched);
            self.shared
                .jobs
                .write()
                .unwrap_or_else(|p| p.into_inner())
                .insert(id, job.clone());
            sched.queue.push_back(id);
        }
        if let Some(key) = request_id {
            submissions.insert(key, id);
        }
        drop(submissions);
        self.shared.schedule();
        Ok(job.record())
    }

    /// The checkpoint a job of `valid` starts from (its spec's `init_from`), checked against
    /// the source job: NOT_FOUND without the job, FAILED_PRECONDITION when it does not keep
    /// that checkpoint, INVALID_ARGUMENT when the spec cannot start from it or its budget
    /// does not go past it. Blocking: see [`Manager::checkpoints`].
    fn init_checkpoint(
        &self,
        from: &InitFrom,
        valid: &Validated,
    ) -> Result<StartingPoint, JobError> {
        let source = self.shared.job(from.job)?.record();
        let source_spec = validate(&source.spec)?.learner;
        algo::check_init_from(
            &source_spec,
            &source.config,
            &valid.learner,
            &valid.config,
            from.replay_buffer,
        )
        .map_err(|e| {
            JobError::invalid("spec.init_from", format!("{}: {e}", public_id(from.job)))
        })?;
        let (found, file) = self.open_checkpoint(from.job, from.checkpoint)?;
        if valid.spec.total_steps <= found.step {
            return Err(JobError::invalid(
                "spec.total_steps",
                format!(
                    "{} must exceed the step of the checkpoint it starts from ({} of {}): a job \
                     started from a checkpoint counts its steps from the source's start",
                    valid.spec.total_steps,
                    found.step,
                    public_id(from.job)
                ),
            ));
        }
        Ok(StartingPoint { found, file })
    }

    /// [`Manager::find_checkpoint`], opened. The source job's retention may remove a
    /// checkpoint between the listing and the opening; the choice is then made again from what
    /// it keeps, a few times before giving up.
    fn open_checkpoint(
        &self,
        id: u64,
        choice: CheckpointChoice,
    ) -> Result<(CheckpointInfo, std::fs::File), JobError> {
        const RETRIES: usize = 2;
        let mut retries = 0;
        loop {
            let found = self.find_checkpoint(id, choice)?;
            match std::fs::File::open(&found.path) {
                Ok(file) => return Ok((found, file)),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound && retries < RETRIES => {
                    retries += 1;
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    return Err(JobError::FailedPrecondition(format!(
                        "{}'s retention removes its checkpoints as fast as they are found; ask \
                         again",
                        public_id(id)
                    )));
                }
                Err(e) => return Err(JobError::io(&found.path, e)),
            }
        }
    }

    /// A job's record.
    pub fn get(&self, id: u64) -> Result<JobRecord, JobError> {
        Ok(self.shared.job(id)?.record())
    }

    /// Jobs newest first with an id below `before` (0: no bound), filtered by `state` and
    /// `labels`; at most `limit`, and whether more follow.
    pub fn list(
        &self,
        state: Option<JobState>,
        labels: &BTreeMap<String, String>,
        before: u64,
        limit: usize,
    ) -> (Vec<JobRecord>, bool) {
        let jobs = self.shared.jobs.read().unwrap_or_else(|p| p.into_inner());
        let below = if before == 0 { u64::MAX } else { before };
        // Records are copied only for the page: matching looks at each one in place.
        let mut matching = jobs
            .range(..below)
            .rev()
            .map(|(_, job)| job)
            .filter(|job| job.matches(state, labels));
        let out: Vec<JobRecord> = matching.by_ref().take(limit).map(|j| j.record()).collect();
        let more = matching.next().is_some();
        (out, more)
    }

    /// Asks a job to stop. A PENDING job is STOPPED at once; a RUNNING one stops after its
    /// current learner unit and a checkpoint, or, if the unit outlasts [`STOP_GRACE`], at the
    /// next interruption point within it ([`Manager::wait_ended`] waits for that). Blocking:
    /// it writes to the store.
    pub fn stop(&self, id: u64) -> Result<JobRecord, JobError> {
        const STOPPABLE: &str = "only PENDING, RUNNING and PAUSED jobs can be stopped";
        let job = self.shared.job(id)?;
        refuse_ended(&job.record(), STOPPABLE)?;
        let mut sched = lock(&self.shared.sched);
        let record = job.record();
        refuse_ended(&record, STOPPABLE)?;
        let waiting = sched.queue.iter().position(|&q| q == id);
        // A PAUSED job is stopped at once, also while its runner, done training, still frees
        // the slot (`finished` then has nothing left to do).
        if waiting.is_some() || record.state == JobState::Paused {
            if let Some(pos) = waiting {
                sched.queue.remove(pos);
            }
            // Recorded under the scheduler's lock, so a ResumeJob cannot queue it meanwhile.
            // A queued job that ran before was resumed and waits for a slot again.
            let reason = if record.state == JobState::Paused {
                "stopped by request while paused"
            } else if record.started_ms.is_some() {
                "stopped by request while waiting to resume"
            } else {
                "stopped by request before it ran"
            }
            .to_owned();
            job.change_state(&self.shared.store, JobState::Stopped, reason)?;
            drop(sched);
            return Ok(job.record());
        }
        if sched.running.contains_key(&id) {
            job.request_stop(StopRequest::User, STOP_GRACE);
            return Ok(job.record());
        }
        Err(JobError::FailedPrecondition(format!(
            "{} is {} but not scheduled (the server is shutting down)",
            public_id(id),
            record.state
        )))
    }

    /// Waits until job `id` has ended (in memory: a job whose end the store cannot record
    /// counts), or `timeout`; then its record.
    pub async fn wait_ended(&self, id: u64, timeout: Duration) -> Result<JobRecord, JobError> {
        let job = self.shared.job(id)?;
        let mut phase = job.phase();
        // Timing out is not an error: the stop goes on, and the caller reports the job as is.
        let _ = tokio::time::timeout(timeout, phase.wait_for(|p| p.state.is_terminal())).await;
        Ok(job.record())
    }

    /// Asks a job to pause. A PENDING job in the queue is PAUSED at once; a RUNNING one, or a
    /// PENDING one its runner has taken from the queue (it restores its checkpoint before it
    /// is RUNNING), checkpoints after its current unit (or, past [`STOP_GRACE`], keeps the
    /// checkpoint it has) and frees its slot ([`Manager::wait_settled`] waits for that). A
    /// PAUSED job is returned as it is. Blocking: it writes to the store.
    pub fn pause(&self, id: u64) -> Result<JobRecord, JobError> {
        const PAUSABLE: &str = "only PENDING and RUNNING jobs can be paused";
        let job = self.shared.job(id)?;
        refuse_ended(&job.record(), PAUSABLE)?;
        let mut sched = lock(&self.shared.sched);
        let record = job.record();
        refuse_ended(&record, PAUSABLE)?;
        if record.state == JobState::Paused {
            return Ok(record);
        }
        if let Some(pos) = sched.queue.iter().position(|&q| q == id) {
            sched.queue.remove(pos);
            let reason = if record.started_ms.is_some() {
                "paused by request while waiting to resume"
            } else {
                "paused by request before it ran"
            }
            .to_owned();
            job.change_state(&self.shared.store, JobState::Paused, reason)?;
            drop(sched);
            return Ok(job.record());
        }
        if sched.running.contains_key(&id) {
            job.request_stop(StopRequest::Pause, STOP_GRACE);
            return Ok(job.record());
        }
        Err(JobError::FailedPrecondition(format!(
            "{} is {} but not scheduled (the server is shutting down)",
            public_id(id),
            record.state
        )))
    }

    /// Queues a PAUSED job again; its runner restores the checkpoint it paused at. A PENDING
    /// or RUNNING job is returned as it is, unless a pause of it is still under way. Blocking:
    /// it writes to the store.
    pub fn resume(&self, id: u64) -> Result<JobRecord, JobError> {
        const RESUMABLE: &str = "only PAUSED jobs can be resumed";
        let job = self.shared.job(id)?;
        refuse_ended(&job.record(), RESUMABLE)?;
        let mut sched = lock(&self.shared.sched);
        let record = job.record();
        refuse_ended(&record, RESUMABLE)?;
        match record.state {
            // A StopJob reached it while it was checkpointing for the pause; `finished` ends it.
            JobState::Paused if job.stop_request() == StopRequest::User => {
                return Err(JobError::FailedPrecondition(format!(
                    "{} is still pausing and a StopJob of it is under way; it ends STOPPED",
                    public_id(id)
                )));
            }
            JobState::Paused => {}
            JobState::Pending | JobState::Running if job.stop_request() == StopRequest::Pause => {
                return Err(JobError::FailedPrecondition(format!(
                    "{} is still pausing (checkpointing its unit in progress); resume it once \
                     it is PAUSED",
                    public_id(id)
                )));
            }
            JobState::Pending | JobState::Running => return Ok(record),
            JobState::Succeeded | JobState::Failed | JobState::Stopped => {
                unreachable!("refused above as ended")
            }
        }
        if sched.shutting_down {
            return Err(JobError::FailedPrecondition(format!(
                "{} stays PAUSED: the server is shutting down",
                public_id(id)
            )));
        }
        if sched.queue.len() >= MAX_PENDING {
            return Err(JobError::ResourceExhausted(format!(
                "{MAX_PENDING} jobs are already waiting; stop some or wait"
            )));
        }
        let reason = "resumed by request; waiting for a slot".to_owned();
        job.change_state(&self.shared.store, JobState::Pending, reason)?;
        // The pause's runner may not have freed its slot yet; `schedule` starts the job only
        // once it has.
        job.clear_stop();
        sched.queue.push_back(id);
        drop(sched);
        self.shared.schedule();
        Ok(job.record())
    }

    /// Changes a PENDING, RUNNING or PAUSED job's budget, stop score, evaluation cadence or
    /// changeable hyperparameters ([`apply_changes`] checks them). The new spec and
    /// `resolved_hyperparams` are stored before this returns. A job with a runner puts them in
    /// force at its next unit and records the update event there, at the step it takes effect
    /// (the record keeps them as `pending_changes` until then, so a restart applies them too);
    /// a PAUSED job, or a PENDING one in the queue, records it at once at the step it will
    /// continue from (its checkpoint's; 0 before it ran), and its next runner takes the values
    /// from the spec. A change to what is already set records nothing. Blocking: it writes to
    /// the store.
    pub fn update(&self, id: u64, changes: &JobChanges) -> Result<JobRecord, JobError> {
        const UPDATABLE: &str = "only PENDING, RUNNING and PAUSED jobs can be updated";
        let job = self.shared.job(id)?;
        refuse_ended(&job.record(), UPDATABLE)?;
        let sched = lock(&self.shared.sched);
        // Taken before the record is read: the runner reads and clears pending changes under it.
        let turn = lock(&job.turn);
        let record = job.record();
        let refuse = |why: String| Err(JobError::FailedPrecondition(why));
        refuse_ended(&record, UPDATABLE)?;
        let has_runner = sched.running.contains_key(&id) && record.state != JobState::Paused;
        match job.stop_request() {
            StopRequest::User => {
                return refuse(format!("{} is being stopped", public_id(id)));
            }
            StopRequest::Pause if has_runner => {
                return refuse(format!(
                    "{} is still pausing (checkpointing its unit in progress); update it once \
                     it is PAUSED",
                    public_id(id)
                ));
            }
            StopRequest::Shutdown => {
                return refuse(format!(
                    "{} cannot change now: the server is shutting down",
                    public_id(id)
                ));
            }
            StopRequest::Pause | StopRequest::None => {}
        }
        if has_runner && turn.ending {
            return refuse(format!(
                "{} is ending (its runner has decided its end at step {}); its settings can no \
                 longer change",
                public_id(id),
                record.steps_done
            ));
        }
        let updated = apply_changes(&record.spec, changes)?;
        if updated.changes.is_empty() {
            return Ok(record);
        }
        let pending = spec::merge_changes(&record.pending_changes, updated.changes);
        let Updated { spec, config, .. } = updated;
        let submitted = Some(record.submitted().clone());
        let store = &self.shared.store;
        if has_runner {
            job.amend(store, |r| {
                r.spec = spec;
                r.config = config;
                r.pending_changes = pending;
                r.submitted_spec = submitted;
            })?;
        } else if !pending.is_empty() {
            let kind = EventKind::Update {
                total_steps: record.checkpoint_step,
                changes: pending,
            };
            job.emit(store, kind, |r| {
                r.spec = spec;
                r.config = config;
                r.pending_changes.clear();
                r.submitted_spec = submitted;
            })?;
        } else {
            // Changed back to the values in force before a change not yet recorded.
            job.amend(store, |r| {
                r.spec = spec;
                r.config = config;
                r.pending_changes.clear();
                r.submitted_spec = submitted;
            })?;
        }
        drop(turn);
        drop(sched);
        Ok(job.record())
    }

    /// Waits until job `id` is PAUSED or has ended, or `timeout`; then its record.
    pub async fn wait_settled(&self, id: u64, timeout: Duration) -> Result<JobRecord, JobError> {
        let job = self.shared.job(id)?;
        let mut phase = job.phase();
        // Timing out is not an error: the pause goes on, and the caller reports the job as is.
        let settled = |p: &handle::Phase| p.state.is_terminal() || p.state == JobState::Paused;
        let _ = tokio::time::timeout(timeout, phase.wait_for(settled)).await;
        Ok(job.record())
    }

    /// The job's current or best policy (best falls back to current), loading it from the
    /// data directory when this server process has not trained it. Blocking: it may read a
    /// file.
    pub fn policy(&self, id: u64, which: Which) -> Result<Arc<Snapshot>, JobError> {
        let job = self.shared.job(id)?;
        for w in [which, Which::Current] {
            if let Some(s) = job.policy(w) {
                return Ok(s);
            }
            let path = policy_path(&self.shared.store, id, w);
            if let Some(s) = policy_file::load(&path)? {
                let s = Arc::new(s);
                job.set_policy(w, s.clone());
                return Ok(s);
            }
        }
        Err(JobError::FailedPrecondition(format!(
            "{} has no policy (it is {}): a job has one once its learner is built, soon after it \
             starts running",
            public_id(id),
            job.record().state
        )))
    }

    /// Job `id`'s kept checkpoints, oldest first, with the evaluation recorded at each one's
    /// step. Blocking: it reads the job's directory and its evaluations.
    pub fn checkpoints(&self, id: u64) -> Result<Vec<CheckpointInfo>, JobError> {
        let job = self.shared.job(id)?;
        let store = &self.shared.store;
        let files = store.checkpoints(id, job.record().checkpoint_step)?;
        if files.is_empty() {
            return Ok(Vec::new());
        }
        Ok(retention::describe(&files, &store.evaluations(id)?))
    }

    /// The kept checkpoint of job `id` that `choice` picks (with its file, for a job started
    /// from it); FAILED_PRECONDITION naming the kept steps when there is none. Blocking: see
    /// [`Manager::checkpoints`].
    pub fn find_checkpoint(
        &self,
        id: u64,
        choice: CheckpointChoice,
    ) -> Result<CheckpointInfo, JobError> {
        let kept = self.checkpoints(id)?;
        if let Some(found) = retention::choose(&kept, choice) {
            return Ok(found.clone());
        }
        let what = match choice {
            CheckpointChoice::Latest => "checkpoint".to_owned(),
            CheckpointChoice::Best => "checkpoint of its best evaluation".to_owned(),
            CheckpointChoice::Step(s) => format!("checkpoint at step {s}"),
        };
        let steps: Vec<String> = kept.iter().map(|c| c.step.to_string()).collect();
        let kept = if steps.is_empty() {
            "none".to_owned()
        } else {
            format!("those of steps {}", steps.join(", "))
        };
        Err(JobError::FailedPrecondition(format!(
            "{} has no {what}; it keeps {kept}",
            public_id(id)
        )))
    }

    /// Applies a policy to one observation. Blocking: see [`Manager::policy`].
    pub fn act(
        &self,
        id: u64,
        which: Which,
        observation: &[f32],
        stochastic: bool,
        seed: u64,
    ) -> Result<Action, JobError> {
        let snapshot = self.policy(id, which)?;
        let mut rng = LearnRng::seed_from_u64(seed);
        let values = snapshot
            .policy
            .act(observation, !stochastic, &mut rng)
            .map_err(|e| JobError::invalid("observation", e.to_string()))?;
        let index = match snapshot.policy.action_space {
            dojo_envs::ActionSpace::Discrete(_) => values.first().map(|&k| k as u32),
            dojo_envs::ActionSpace::Box(_) => None,
        };
        Ok(Action {
            values,
            index,
            policy_step: snapshot.step,
        })
    }

    /// Follows a job's events from `from_episode` (after sequence `after_seq`) through its
    /// history and on live; the stream ends with the job or at shutdown.
    pub fn follow(
        &self,
        id: u64,
        from_episode: u64,
        after_seq: u64,
    ) -> Result<EventStream, JobError> {
        let job = self.shared.job(id)?;
        Ok(stream::follow(
            self.shared.clone(),
            job,
            from_episode,
            after_seq,
        ))
    }

    /// Stops scheduling, ends every stream, and has each running job checkpoint and exit
    /// (they stay RUNNING in the store and resume at the next start). Blocks until done.
    pub fn shutdown(&self) {
        self.begin_shutdown();
        let handles: Vec<JoinHandle<()>> = {
            let mut sched = lock(&self.shared.sched);
            sched
                .running
                .values_mut()
                .filter_map(|(h, _)| h.take())
                .collect()
        };
        for h in handles {
            let _ = h.join();
        }
    }

    /// The non-blocking half of [`Manager::shutdown`]: flags everything to stop.
    pub fn begin_shutdown(&self) {
        let mut sched = lock(&self.shared.sched);
        sched.shutting_down = true;
        let jobs = self.shared.jobs.read().unwrap_or_else(|p| p.into_inner());
        for id in sched.running.keys() {
            if let Some(job) = jobs.get(id) {
                job.request_stop(StopRequest::Shutdown, STOP_GRACE);
            }
        }
        drop(sched);
        let _ = self.shared.shutdown.send(true);
    }
}

/// FAILED_PRECONDITION for a job that has ended, saying what it was and what `allowed` takes.
/// An ended job never changes state again, so this holds without the scheduler's lock: a
/// refusal checked first waits for no other job's store write.
fn refuse_ended(record: &JobRecord, allowed: &str) -> Result<(), JobError> {
    if !record.state.is_terminal() {
        return Ok(());
    }
    Err(JobError::FailedPrecondition(format!(
        "{} already ended {} ({}); {allowed}",
        public_id(record.id),
        record.state,
        record.reason
    )))
}

/// The checkpoint a submitted job starts from, held open from the moment StartJob found it:
/// the source's retention may remove its name before the new job keeps it, not its contents.
struct StartingPoint {
    found: CheckpointInfo,
    file: std::fs::File,
}

/// Where a job's served policy lives.
fn policy_path(store: &Store, id: u64, which: Which) -> PathBuf {
    store.job_dir(id).join(match which {
        Which::Current => "current.policy",
        Which::Best => "best.policy",
    })
}

impl Shared {
    fn job(&self, id: u64) -> Result<Arc<JobHandle>, JobError> {
        self.jobs
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .get(&id)
            .cloned()
            .ok_or_else(|| JobError::NotFound(public_id(id)))
    }

    /// Whether the server is shutting down.
    fn shutting_down(&self) -> bool {
        *self.shutdown.borrow()
    }

    /// Starts what the queue allows after a restart; interrupted jobs that did not get a slot
    /// again wait visibly.
    fn start_resumed(self: &Arc<Self>, resume: &[u64]) {
        self.schedule();
        for &id in resume {
            let Ok(job) = self.job(id) else { continue };
            if !lock(&self.sched).queue.contains(&id) {
                continue;
            }
            let reason = "waiting to resume after a server restart".to_owned();
            let recorded = job.change_state(&self.store, JobState::Pending, reason);
            // Only a label: the job waits in the queue whether or not it is recorded.
            if let Err(e) = recorded {
                eprintln!("dojo: {}: cannot record that it waits: {e}", public_id(id));
            }
        }
    }

    /// Probes the store until it takes writes (or the server shuts down), then starts jobs.
    fn wait_writable(self: &Arc<Self>, resume: &[u64]) {
        while !self.shutting_down() {
            std::thread::sleep(Duration::from_secs(1));
            if self.store.check_writable().is_ok() {
                eprintln!("dojo: the data directory takes writes again; starting jobs");
                lock(&self.sched).held = false;
                self.start_resumed(resume);
                return;
            }
        }
    }

    /// Starts queued jobs, in order, while slots and memory allow.
    fn schedule(self: &Arc<Self>) {
        let mut sched = lock(&self.sched);
        while !sched.shutting_down && !sched.held && sched.running.len() < self.limits.max_jobs {
            let Some(&id) = sched.queue.front() else {
                break;
            };
            let Ok(job) = self.job(id) else {
                sched.queue.pop_front();
                continue;
            };
            // Resumed while its pause's runner was still finishing: `finished` schedules again.
            if sched.running.contains_key(&id) {
                break;
            }
            let bytes = job.record().memory_bytes;
            let used: u64 = sched.running.values().map(|(_, b)| b).sum();
            if !sched.running.is_empty() && used + bytes > self.limits.memory_bytes {
                break;
            }
            sched.queue.pop_front();
            let shared = self.clone();
            let spawned = std::thread::Builder::new()
                .name(public_id(id))
                .spawn(move || runner::run(shared, job));
            match spawned {
                Ok(handle) => {
                    sched.running.insert(id, (Some(handle), bytes));
                }
                Err(e) => {
                    eprintln!("dojo: cannot start a thread for {}: {e}", public_id(id));
                    sched.queue.push_front(id);
                    break;
                }
            }
        }
    }

    /// Called by a runner thread once its job no longer trains, to free its slot. A StopJob
    /// that arrived while the runner was already recording a pause is carried out here.
    fn finished(self: &Arc<Self>, id: u64) {
        let mut sched = lock(&self.sched);
        sched.running.remove(&id);
        if let Ok(job) = self.job(id)
            && job.stop_request() == StopRequest::User
            && job.record().state == JobState::Paused
            && !sched.queue.contains(&id)
        {
            let reason = "stopped by request while it was pausing".to_owned();
            let stopped = job.change_state(&self.store, JobState::Stopped, reason);
            // The job stays PAUSED, which a second StopJob ends.
            if let Err(e) = stopped {
                eprintln!("dojo: {}: cannot record its stop: {e}", public_id(id));
            }
        }
        drop(sched);
        self.schedule();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::EpisodeMetrics;

    /// A manager on `dir` with one slot.
    fn one_slot_manager(dir: &std::path::Path) -> Manager {
        let limits = Limits {
            max_jobs: 1,
            memory_bytes: 1 << 30,
        };
        Manager::open(dir, limits).expect("open")
    }

    /// A stored job in `state` for `reason` that has run for nothing yet; tests set the rest.
    fn stored(state: JobState, reason: &str) -> JobRecord {
        JobRecord {
            id: 0,
            spec: JobSpec::default(),
            state,
            reason: reason.into(),
            config: serde_json::Value::Null,
            memory_bytes: 0,
            created_ms: 0,
            started_ms: None,
            ended_ms: None,
            steps_done: 0,
            episodes_done: 0,
            mean_100: None,
            best_return: None,
            last_eval: None,
            checkpoint_step: 0,
            best_score: None,
            request_id: None,
            pending_changes: Vec::new(),
            submitted_spec: None,
            early_stop: EarlyStopState::default(),
            init_from_step: 0,
        }
    }

    fn episode(n: u64) -> EventKind {
        EventKind::Episode(EpisodeMetrics {
            episode: n,
            total_steps: 200 * n,
            episode_return: -(n as f64),
            length: 200,
            mean_100: -1.0,
            best_return: -1.0,
            success: None,
            steps_per_sec: 1.0,
            losses: Default::default(),
        })
    }

    /// A PAUSED job whose runner has not yet freed its slot is stopped at once, "while
    /// paused", as any PAUSED job. (Found by api_fuzz: a StopJob right after a PauseJob's
    /// PAUSED reply was left to the runner and ended the job "while it was pausing".)
    #[test]
    fn a_paused_job_still_holding_its_slot_is_stopped_at_once() {
        let dir = tempfile::tempdir().expect("tempdir");
        let manager = one_slot_manager(dir.path());
        let mut record = JobRecord {
            started_ms: Some(0),
            steps_done: 200,
            episodes_done: 1,
            checkpoint_step: 200,
            ..stored(JobState::Paused, "paused by request at step 200")
        };
        let paused = Event {
            seq: 1,
            time_ms: 0,
            kind: EventKind::State {
                state: JobState::Paused,
                reason: record.reason.clone(),
            },
        };
        let id = manager
            .store()
            .insert_job(&mut record, &paused)
            .expect("insert");
        let job = Arc::new(JobHandle::new(record, 1));
        job.request_stop(StopRequest::Pause, STOP_GRACE);
        manager.shared.jobs.write().expect("lock").insert(id, job);
        // Its runner recorded the pause and is about to call `finished`.
        lock(&manager.shared.sched).running.insert(id, (None, 0));
        let stopped = manager.stop(id).expect("stop");
        assert_eq!(stopped.state, JobState::Stopped);
        assert_eq!(stopped.reason, "stopped by request while paused");
        manager.shared.finished(id);
        assert_eq!(manager.get(id).expect("get").state, JobState::Stopped);
    }

    /// ListCheckpoints' view and `find_checkpoint` over files on disk and recorded
    /// evaluations: the latest, the best (the first of the highest evaluation mean), a step,
    /// and FAILED_PRECONDITION naming what is kept.
    #[test]
    fn find_checkpoint_picks_the_latest_the_best_or_a_step() {
        let dir = tempfile::tempdir().expect("tempdir");
        let manager = one_slot_manager(dir.path());
        let mut record = JobRecord {
            started_ms: Some(0),
            ended_ms: Some(0),
            steps_done: 3000,
            episodes_done: 15,
            checkpoint_step: 3000,
            ..stored(JobState::Stopped, "stopped by request")
        };
        let first = Event {
            seq: 1,
            time_ms: 0,
            kind: EventKind::State {
                state: JobState::Stopped,
                reason: record.reason.clone(),
            },
        };
        let store = manager.store();
        let id = store.insert_job(&mut record, &first).expect("insert");
        let job = Arc::new(JobHandle::new(record, 1));
        manager
            .shared
            .jobs
            .write()
            .expect("lock")
            .insert(id, job.clone());
        let none = manager.find_checkpoint(id, CheckpointChoice::Latest);
        assert!(
            matches!(&none, Err(JobError::FailedPrecondition(m)) if m.ends_with("it keeps none")),
            "{none:?}"
        );
        for (step, mean) in [(1000, -300.0), (2000, -150.0), (3000, -150.0)] {
            let eval = crate::algo::EvalMetrics {
                total_steps: step,
                episodes: 1,
                mean_return: mean,
                std_return: 0.0,
                mean_length: 200.0,
                success_rate: None,
            };
            job.emit(store, EventKind::Evaluation(eval), |_| {})
                .expect("emit");
        }
        for step in [2000, 3000] {
            store::write_atomic(&store.checkpoint_path(id, step), b"state").expect("write");
        }
        let pick = |choice| {
            manager
                .find_checkpoint(id, choice)
                .map(|c| (c.step, c.path))
        };
        let at = |step| store.checkpoint_path(id, step);
        assert_eq!(
            pick(CheckpointChoice::Latest).expect("latest"),
            (3000, at(3000))
        );
        assert_eq!(
            pick(CheckpointChoice::Best).expect("best"),
            (2000, at(2000))
        );
        assert_eq!(
            pick(CheckpointChoice::Step(2000)).expect("step"),
            (2000, at(2000))
        );
        let missing = pick(CheckpointChoice::Step(1000));
        assert!(
            matches!(&missing, Err(JobError::FailedPrecondition(m))
                if m == "job-1 has no checkpoint at step 1000; it keeps those of steps 2000, 3000"),
            "{missing:?}"
        );
        let kept = manager.checkpoints(id).expect("list");
        let means: Vec<_> = kept.iter().map(|c| (c.step, c.eval_mean, c.best)).collect();
        assert_eq!(
            means,
            [(2000, Some(-150.0), true), (3000, Some(-150.0), false)]
        );
    }

    async fn drain(stream: &mut EventStream, slow: bool) -> Vec<u64> {
        let mut seqs = Vec::new();
        while let Some(event) = stream.next().await {
            seqs.push(event.expect("event").seq);
            if slow {
                tokio::time::sleep(std::time::Duration::from_micros(200)).await;
            }
        }
        seqs
    }

    /// A reader far behind a 4-deep hub, and one that reads nothing until the end, both get
    /// every event once, in order, and the writer finishes without waiting for either.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn lagging_and_idle_readers_catch_up_from_the_store_without_blocking_the_writer() {
        let dir = tempfile::tempdir().expect("tempdir");
        let manager = one_slot_manager(dir.path());
        let mut record = stored(JobState::Running, "");
        let started = Event {
            seq: 1,
            time_ms: 0,
            kind: EventKind::State {
                state: JobState::Running,
                reason: "started".into(),
            },
        };
        let id = manager
            .store()
            .insert_job(&mut record, &started)
            .expect("insert");
        let job = Arc::new(JobHandle::with_hub(record, 1, 4));
        manager
            .shared
            .jobs
            .write()
            .expect("lock")
            .insert(id, job.clone());
        let mut slow = manager.follow(id, 0, 0).expect("follow");
        let mut idle = manager.follow(id, 0, 0).expect("follow");
        let writer_manager = manager.clone();
        let writer = std::thread::spawn(move || {
            let store = writer_manager.store();
            for n in 1..=300 {
                job.emit(store, episode(n), |_| {}).expect("emit");
            }
            let done = EventKind::State {
                state: JobState::Succeeded,
                reason: "done".into(),
            };
            job.emit(store, done, |r| r.state = JobState::Succeeded)
                .expect("emit");
        });
        let first = slow.next().await.expect("an event").expect("ok").seq;
        // The writer ends while one reader is at its first event and the other never read.
        tokio::task::spawn_blocking(move || writer.join().expect("writer"))
            .await
            .expect("join");
        let mut seqs = vec![first];
        seqs.extend(drain(&mut slow, true).await);
        let all: Vec<u64> = (1..=302).collect();
        assert_eq!(seqs, all);
        assert_eq!(drain(&mut idle, false).await, all);
        // From episode 250 (sequence 251): episodes 250..=300 and the end.
        let mut late = manager.follow(id, 250, 0).expect("follow");
        let late = drain(&mut late, false).await;
        assert_eq!(late, (251..=302).collect::<Vec<u64>>());
        // Resuming after a sequence number.
        let mut resumed = manager.follow(id, 0, 290).expect("follow");
        assert_eq!(
            drain(&mut resumed, false).await,
            (291..=302).collect::<Vec<u64>>()
        );
        // At or past the last sequence of an ended job: nothing to send, and the stream ends.
        for after in [302, 303, u64::MAX] {
            let mut past = manager.follow(id, 0, after).expect("follow");
            let ended =
                tokio::time::timeout(std::time::Duration::from_secs(5), drain(&mut past, false))
                    .await;
            assert_eq!(ended.expect("the stream ends at once"), Vec::<u64>::new());
        }
    }
}

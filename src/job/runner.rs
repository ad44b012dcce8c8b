//! The runner: one OS thread per running job. It builds or restores the learner, steps it
//! one unit at a time, records every event (store, then hub), evaluates and checkpoints when
//! a unit crosses their cadence, and checks its stop flag between units. A stop that a unit
//! outlasts by [`super::STOP_GRACE`] interrupts the unit; the interrupted learner is dropped
//! unsaved, so every checkpoint holds a learner between two units.

use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::algo::{self, EpisodeMetrics, LearnError, Learner};

use super::{
    EventKind, InitFrom, JobError, JobHandle, JobRecord, JobSpec, JobState, Retention, STOP_GRACE,
    ScoredStep, Shared, Snapshot, StopRequest, Store, Which, handle::lock, now_ms, policy_file,
    policy_path, public_id, retention, validate,
};

/// How a run ended, short of an error.
enum End {
    /// Budget spent or stop score reached, with the reason.
    Succeeded(String),
    /// Stopped by request, with the reason.
    Stopped(String),
    /// Paused by request, with the reason: checkpointed, out of its slot, not ended.
    Paused(String),
    /// The server is shutting down: the job stays RUNNING and resumes at the next start.
    Shutdown,
}

/// What a panic says, for a job's reason.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".to_owned())
}

/// The thread body.
pub(super) fn run(shared: Arc<Shared>, job: Arc<JobHandle>) {
    // A build a stop gave up waiting for; the slot is freed once it has finished.
    let mut builder = None;
    // A panic in a learner must not leave its job RUNNING forever or leak its slot.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_job(&shared, &job, &mut builder)
    }))
    .unwrap_or_else(|panic| {
        let what = panic_message(&*panic);
        Err(JobError::Internal(format!("the learner panicked: {what}")))
    });
    let release = {
        let (shared, id) = (shared.clone(), job.id);
        move || {
            if let Some(build) = builder {
                let _ = build.join();
            }
            shared.finished(id);
        }
    };
    let (state, reason) = match outcome {
        Ok(End::Succeeded(reason)) => (JobState::Succeeded, reason),
        Ok(End::Stopped(reason)) => (JobState::Stopped, reason),
        Ok(End::Paused(reason)) => (JobState::Paused, reason),
        Ok(End::Shutdown) => return release(),
        Err(e) => (JobState::Failed, e.to_string()),
    };
    record_end(&shared, &job, state, reason, release);
}

/// Records the job's end (or its pause). When the store refuses (a full disk), the job ends
/// FAILED in memory at once, for GetJob and every stream, its slot is freed, and this thread
/// keeps trying to record the end until the store takes it or the server shuts down (the job
/// then stays RUNNING in the store and resumes from its checkpoint at the next start).
fn record_end(
    shared: &Shared,
    job: &JobHandle,
    state: JobState,
    reason: String,
    release: impl FnOnce(),
) {
    // The steps of the units since the last episode, so the stored record shows what GetJob
    // showed before the end (and a restart does not seem to lose steps).
    let live = job.live_steps.load(Ordering::Relaxed);
    let end = |state: JobState, reason: String| {
        job.emit(
            &shared.store,
            EventKind::State {
                state,
                reason: reason.clone(),
            },
            |r| {
                r.state = state;
                r.reason = reason;
                r.steps_done = r.steps_done.max(live);
                if state.is_terminal() {
                    r.ended_ms = Some(now_ms());
                }
            },
        )
    };
    // Held through the end, so no UpdateJob is accepted after it (see `handle::Turn`).
    let mut turn = lock(&job.turn);
    if state.is_terminal() {
        turn.ending = true;
        // Changes accepted while the job's last unit ran were never in force; they are still
        // part of its history, at the step where it ended.
        let pending = job.pending_changes();
        if !pending.is_empty() {
            let kind = EventKind::Update {
                total_steps: live,
                changes: pending,
            };
            if let Err(e) = job.emit(&shared.store, kind, |r| r.pending_changes.clear()) {
                eprintln!(
                    "dojo: {}: cannot record its last update: {e}",
                    public_id(job.id)
                );
            }
        }
    }
    let ended = end(state, reason.clone());
    drop(turn);
    let Err(error) = ended else {
        return release();
    };
    eprintln!(
        "dojo: {}: cannot record its end: {error}",
        public_id(job.id)
    );
    let intended = match state {
        JobState::Failed => reason,
        _ => format!("it was to end {state} ({reason})"),
    };
    job.end_unrecorded(&intended, &error);
    let reason = format!("{intended}; the store could not record this at first ({error})");
    release();
    let mut wait = Duration::from_millis(100);
    while !shared.shutting_down() {
        std::thread::sleep(wait);
        match end(JobState::Failed, reason.clone()) {
            Ok(()) => {
                eprintln!("dojo: {}: its end is recorded", public_id(job.id));
                return;
            }
            Err(_) => wait = (wait * 2).min(Duration::from_secs(5)),
        }
    }
}

/// What the runner has already recorded, to skip events a resumed learner produces again.
struct Recorded {
    episodes: u64,
    eval_step: u64,
    checkpoint_step: u64,
    /// The best evaluation recorded, whose checkpoint retention keeps (known only when it
    /// does).
    best_eval: Option<ScoredStep>,
}

/// Whether something done every `every` steps, last done at step `last`, is due at step `t`:
/// a unit ending at `t` crossed one of its multiples since. Units of many steps (PPO's) rarely
/// land on a multiple, so landing is not the test; and a restart or an interrupted evaluation
/// leaves one due at the step it resumes at.
pub fn due(every: u64, last: u64, t: u64) -> bool {
    every > 0 && t / every > last / every
}

/// The seed of the periodic evaluation at step `t` of a job seeded `seed`: a function of the
/// step, so an evaluation redone after a restart repeats the one it replaces, and public so
/// that a run outside the server (`dojo bench zoo`) evaluates on the same episodes.
pub fn eval_seed(seed: u64, t: u64) -> u64 {
    seed ^ t.rotate_left(32)
}

/// The checkpoint job `record` starts from (its spec's `init_from`) and its bytes: the copy
/// kept at submission, else the source's own file, which is there unless its retention
/// removed it before this job started.
fn init_checkpoint(store: &Store, record: &JobRecord) -> Result<(InitFrom, Vec<u8>), JobError> {
    let Some(from) = record.spec.init_from else {
        return Err(JobError::Internal("init_checkpoint of a fresh job".into()));
    };
    let kept = store.init_path(record.id);
    let source = store.checkpoint_path(from.job, record.init_from_step);
    for path in [&kept, &source] {
        match std::fs::read(path) {
            Ok(bytes) => return Ok((from, bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(JobError::io(path, e)),
        }
    }
    Err(JobError::FailedPrecondition(format!(
        "the checkpoint of {} at step {} that it starts from is gone: neither {} nor {} exists",
        public_id(from.job),
        record.init_from_step,
        kept.display(),
        source.display()
    )))
}

/// The learner, made on a thread of its own.
type Made = Result<Box<dyn Learner>, JobError>;

/// Builds or restores the learner on a thread of its own and waits for it while no stop is
/// due. Building can take seconds where no interruption point reaches (the orthogonal
/// initialisation of a 2048-wide layer, reading a checkpoint of gigabytes). `None` when a
/// stop outlasted the grace: the thread is left in `builder` to finish, and the job's slot,
/// with the memory the build takes, is freed only once it has.
fn prepare(
    job: &JobHandle,
    builder: &mut Option<JoinHandle<()>>,
    make: impl FnOnce() -> Made + Send + 'static,
) -> Result<Option<Box<dyn Learner>>, JobError> {
    let (tx, rx) = mpsc::channel();
    let build = std::thread::Builder::new()
        .name(format!("{}-build", public_id(job.id)))
        .spawn(move || {
            let _ = tx.send(make());
        })
        .map_err(|e| JobError::Internal(format!("cannot start a thread: {e}")))?;
    loop {
        match rx.recv_timeout(Duration::from_millis(10)) {
            Ok(made) => {
                let _ = build.join();
                return made.map(Some);
            }
            Err(mpsc::RecvTimeoutError::Timeout) if job.interrupt.is_due() => {
                *builder = Some(build);
                return Ok(None);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let what = match build.join() {
                    Err(panic) => panic_message(&*panic),
                    Ok(()) => "it ended without a learner".to_owned(),
                };
                return Err(JobError::Internal(format!(
                    "building the learner failed: {what}"
                )));
            }
        }
    }
}

fn run_job(
    shared: &Shared,
    job: &JobHandle,
    builder: &mut Option<JoinHandle<()>>,
) -> Result<End, JobError> {
    let store = &shared.store;
    let record = job.record();
    let mut spec = record.spec.clone();
    super::store::remove_leftovers(&store.job_dir(job.id));
    super::store::remove_leftovers(&store.checkpoint_dir(job.id));
    // RUNNING is recorded as soon as the job has its thread (before a fresh learner is built),
    // so a job is PENDING only while it waits for a slot.
    let running = |how: String| {
        let reason = how.clone();
        job.emit(
            store,
            EventKind::State {
                state: JobState::Running,
                reason: how,
            },
            |r| {
                r.state = JobState::Running;
                r.reason = reason;
                r.started_ms.get_or_insert(now_ms());
            },
        )
    };
    // Checked again, also before a restore: a job accepted by an older dojo with a spec the
    // current limits refuse (a network no stop could interrupt) ends FAILED with the reason
    // instead of taking its slot at every start.
    let valid = validate(&spec)?;
    // The latest checkpoint: the highest step on disk (complete, as each is written
    // atomically), whether or not its event was recorded before a crash.
    let latest = store.checkpoints(job.id, record.checkpoint_step)?.pop();
    let legacy = latest
        .as_ref()
        .is_some_and(|f| f.path == store.legacy_checkpoint_path(job.id));
    let (made, restored) = match latest {
        Some(file) => {
            let bytes = std::fs::read(&file.path).map_err(|e| JobError::io(&file.path, e))?;
            let path = file.path.display().to_string();
            let restore = move || -> Made {
                algo::restore(&bytes).map_err(|source| JobError::Restore { path, source })
            };
            (prepare(job, builder, restore)?, true)
        }
        None if spec.init_from.is_some() => {
            let (from, bytes) = init_checkpoint(store, &record)?;
            let spec = valid.learner;
            let build = move || -> Made {
                algo::init_from(spec, &bytes, from.replay_buffer).map_err(|e| match e {
                    LearnError::CannotInherit { .. } => e.into(),
                    source => JobError::Restore {
                        path: format!(
                            "the checkpoint of {} at step {} it starts from",
                            public_id(from.job),
                            record.init_from_step
                        ),
                        source,
                    },
                })
            };
            (prepare(job, builder, build)?, false)
        }
        None => {
            running(if record.started_ms.is_some() {
                "restarted from the beginning (no checkpoint was written)".to_owned()
            } else {
                "started".to_owned()
            })?;
            let spec = valid.learner;
            let build = move || -> Made { Ok(algo::build(spec)?) };
            (prepare(job, builder, build)?, false)
        }
    };
    // A job started from another's checkpoint first evaluates (when it has evaluations) and
    // checkpoints the state it takes over, unless a run before a restart already did: its
    // history starts with where it starts from, and it no longer needs the source's file.
    let inherited = !restored && spec.init_from.is_some();
    let Some(mut learner) = made else {
        let while_building = (" while its learner was being built", "the build");
        return Ok(cut_short(job, while_building, record.checkpoint_step));
    };
    if legacy {
        store.adopt_legacy_checkpoint(job.id, learner.total_steps())?;
    }
    if restored {
        running(format!(
            "resumed from checkpoint at step {}",
            learner.total_steps()
        ))?;
    } else if let Some(from) = &spec.init_from {
        let taken = if from.replay_buffer {
            "networks, optimiser state and replay buffer"
        } else {
            "networks and optimiser state"
        };
        let how = format!(
            "{} from the checkpoint of {} at step {} ({taken})",
            if record.started_ms.is_some() {
                "restarted"
            } else {
                "started"
            },
            public_id(from.job),
            record.init_from_step
        );
        let (steps, episodes) = (learner.total_steps(), learner.episodes());
        let reason = how.clone();
        let kind = EventKind::State {
            state: JobState::Running,
            reason: how,
        };
        // The counts it takes over are its progress from the first moment on.
        job.emit(store, kind, |r| {
            r.state = JobState::Running;
            r.reason = reason;
            r.started_ms.get_or_insert(now_ms());
            r.steps_done = steps;
            r.episodes_done = episodes;
        })?;
    }
    let keep = spec.retention();
    let mut seen = Recorded {
        episodes: record.episodes_done,
        eval_step: record.last_eval.as_ref().map_or(0, |e| e.total_steps),
        checkpoint_step: record.checkpoint_step,
        best_eval: if keep.keeps_best() {
            retention::best(&store.evaluations(job.id)?)
        } else {
            None
        },
    };
    let early_stop = spec.early_stop();
    let mut patience = record.early_stop.clone();
    let mut best_score = record.best_score;
    job.live_steps.store(
        learner.total_steps().max(record.steps_done),
        Ordering::Relaxed,
    );
    job.set_policy(
        Which::Current,
        Arc::new(Snapshot {
            policy: learner.policy(),
            step: learner.total_steps(),
        }),
    );
    let ckpt_every = spec.checkpoint_every();
    let mut best_dirty = false;
    let mut episodes: Vec<EpisodeMetrics> = Vec::new();
    // A restored learner carries the settings of its checkpoint; the record's are the ones in
    // force (an UpdateJob of the paused job, or one a crash kept from being checkpointed).
    let mut synced = false;
    let (mut evaluate_start, mut checkpoint_start) = (
        inherited && spec.eval_every_steps > 0 && seen.eval_step < learner.total_steps(),
        inherited && seen.checkpoint_step < learner.total_steps(),
    );
    loop {
        let t = learner.total_steps();
        // What the last unit made due. An evaluation an interrupt or a restart left undone
        // runs here, at the step it was due at, so the history matches an uninterrupted run.
        let mut evaluation = None;
        if std::mem::take(&mut evaluate_start) || due(spec.eval_every_steps, seen.eval_step, t) {
            let seed = eval_seed(spec.seed, t);
            match learner.evaluate_interruptible(spec.eval_episodes(), seed, &job.interrupt) {
                Ok(eval) => evaluation = Some(eval),
                // The learner is untouched; the stop below checkpoints it.
                Err(LearnError::Interrupted) => {}
                Err(e) => return Err(e.into()),
            }
        }
        if let Some(eval) = &evaluation
            && best_score.is_none_or(|b| eval.mean_return > b)
        {
            best_score = Some(eval.mean_return);
            let best = Snapshot {
                policy: learner.policy(),
                step: t,
            };
            job.set_policy(Which::Best, Arc::new(best));
            best_dirty = true;
        }
        // With retention, a new best evaluation is checkpointed, and before the evaluation is
        // recorded: a crash between the two leaves the evaluation unrecorded, so the resumed
        // run redoes it (the same one, from this checkpoint) and records it; never a best
        // without its checkpoint.
        let new_best = evaluation
            .as_ref()
            .is_some_and(|e| seen.best_eval.is_none_or(|b| e.mean_return > b.mean));
        let written = if std::mem::take(&mut checkpoint_start)
            || due(ckpt_every, seen.checkpoint_step, t)
            || (new_best && keep.keeps_best())
        {
            write_checkpoint(shared, job, &*learner, &seen, &mut best_dirty, false)?
        } else {
            None
        };
        if let Some(eval) = evaluation {
            seen.eval_step = t;
            if new_best && keep.keeps_best() {
                seen.best_eval = Some(ScoredStep {
                    step: t,
                    mean: eval.mean_return,
                });
            }
            if let Some(rule) = &early_stop {
                patience.observe(rule, t, eval.mean_return);
            }
            let score = best_score;
            let rec = eval.clone();
            let counted = patience.clone();
            job.emit(store, EventKind::Evaluation(eval), move |r| {
                r.last_eval = Some(rec);
                r.best_score = score;
                r.early_stop = counted;
            })?;
        }
        if let Some(written) = written {
            record_checkpoint(shared, job, written, &mut seen, keep)?;
            if inherited {
                // The job now restarts from checkpoints of its own: the one it started from
                // only takes space (all of it once the source's retention drops its link).
                let init = store.init_path(job.id);
                if let Err(e) = std::fs::remove_file(&init)
                    && e.kind() != std::io::ErrorKind::NotFound
                {
                    eprintln!(
                        "dojo: {}: cannot remove {}: {e}",
                        public_id(job.id),
                        init.display()
                    );
                }
            }
        }
        // Changes and the decision to go on under one lock: a change UpdateJob accepted
        // before is in force for the budget check, and none is accepted after an end.
        let mut turn = lock(&job.turn);
        let pending = job.pending_changes();
        if !synced || !pending.is_empty() {
            spec = job.spec();
            sync(&mut *learner, &spec)?;
            synced = true;
        }
        if !pending.is_empty() {
            // Checkpointed with the change before it is recorded: a restart from here
            // continues with it, as the history says.
            let forced = write_checkpoint(shared, job, &*learner, &seen, &mut best_dirty, true)?;
            if let Some(written) = forced {
                record_checkpoint(shared, job, written, &mut seen, keep)?;
            }
            let kind = EventKind::Update {
                total_steps: t,
                changes: pending,
            };
            job.emit(store, kind, |r| r.pending_changes.clear())?;
        }
        match job.stop_request() {
            StopRequest::None => {}
            StopRequest::User => {
                turn.ending = true;
                drop(turn);
                checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty, keep)?;
                return Ok(End::Stopped("stopped by request".to_owned()));
            }
            StopRequest::Shutdown => {
                drop(turn);
                checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty, keep)?;
                return Ok(End::Shutdown);
            }
            StopRequest::Pause => {
                drop(turn);
                checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty, keep)?;
                return Ok(End::Paused(format!("paused by request at step {t}")));
            }
        }
        // Also when the evaluation that used up the patience was recorded before a restart
        // and the learner resumed from an older checkpoint: it ends at that evaluation's step.
        if let Some(reason) = early_stop
            .as_ref()
            .and_then(|rule| patience.exhausted(rule, t))
        {
            turn.ending = true;
            drop(turn);
            checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty, keep)?;
            return Ok(End::Succeeded(reason));
        }
        if t >= spec.total_steps {
            turn.ending = true;
            drop(turn);
            checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty, keep)?;
            return Ok(End::Succeeded(format!(
                "budget of {} steps spent",
                spec.total_steps
            )));
        }
        drop(turn);
        episodes.clear();
        let sink = &mut |m: &EpisodeMetrics| episodes.push(m.clone());
        match learner.step_interruptible(sink, &job.interrupt) {
            Ok(()) => {}
            Err(LearnError::Interrupted) => return abandon(shared, job, &seen, &mut best_dirty),
            Err(e) => return Err(e.into()),
        }
        let t = learner.total_steps();
        job.live_steps.store(t, Ordering::Relaxed);
        for m in episodes.drain(..) {
            let solved = spec.stop_score.is_some_and(|s| m.mean_100 >= s);
            if m.episode > seen.episodes {
                seen.episodes = m.episode;
                let snapshot = Arc::new(Snapshot {
                    policy: learner.policy(),
                    step: t,
                });
                job.set_policy(Which::Current, snapshot.clone());
                if spec.eval_every_steps == 0 && best_score.is_none_or(|b| m.mean_100 > b) {
                    best_score = Some(m.mean_100);
                    job.set_policy(Which::Best, snapshot);
                    best_dirty = true;
                }
                let score = best_score;
                let rec = m.clone();
                job.emit(store, EventKind::Episode(m.clone()), move |r| {
                    r.steps_done = rec.total_steps;
                    r.episodes_done = rec.episode;
                    r.mean_100 = Some(rec.mean_100);
                    r.best_return = Some(rec.best_return);
                    r.best_score = score;
                })?;
            }
            // Also for an episode recorded before a restart: it may have been the solving
            // one, with the server killed before the job's end was recorded.
            if solved {
                lock(&job.turn).ending = true;
                checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty, keep)?;
                let plural = if m.episode == 1 { "" } else { "s" };
                return Ok(End::Succeeded(format!(
                    "solved in {} episode{plural}",
                    m.episode
                )));
            }
        }
    }
}

/// Ends a run whose unit was interrupted. The learner is partway through the unit, so it is
/// not saved: the job keeps the checkpoint it has, and the served policies are the ones
/// published at the last episode end.
fn abandon(
    shared: &Shared,
    job: &JobHandle,
    seen: &Recorded,
    best_dirty: &mut bool,
) -> Result<End, JobError> {
    save_policies(shared, job, best_dirty)?;
    let in_a_unit = ("", "the unit in progress");
    Ok(cut_short(job, in_a_unit, seen.checkpoint_step))
}

/// How a run ends when a stop outlasted the grace and the work in progress was given up:
/// `(when, what)` say where the stop fell and what was abandoned. A shutdown leaves the job
/// RUNNING; a user stop ends it STOPPED and a pause makes it PAUSED, with the checkpoint it
/// has, at `checkpoint_step` (a resumed job continues from there).
fn cut_short(job: &JobHandle, (when, what): (&str, &str), checkpoint_step: u64) -> End {
    let abandoned = |how: &str| {
        format!(
            "{how} by request{when}; {what} outlasted the {} s grace and was abandoned, so \
             the training state is the checkpoint at step {checkpoint_step}",
            STOP_GRACE.as_secs_f64()
        )
    };
    match job.stop_request() {
        StopRequest::Shutdown => End::Shutdown,
        StopRequest::Pause => End::Paused(abandoned("paused")),
        StopRequest::User | StopRequest::None => End::Stopped(abandoned("stopped")),
    }
}

/// Writes the served policies published so far (the best one only when it changed).
fn save_policies(shared: &Shared, job: &JobHandle, best_dirty: &mut bool) -> Result<(), JobError> {
    let store = &shared.store;
    if let Some(current) = job.policy(Which::Current) {
        policy_file::save(&policy_path(store, job.id, Which::Current), &current)?;
    }
    if *best_dirty && let Some(best) = job.policy(Which::Best) {
        policy_file::save(&policy_path(store, job.id, Which::Best), &best)?;
        *best_dirty = false;
    }
    Ok(())
}

/// Puts the settings of `spec` that can change mid-run in force in `learner`: the budget and
/// the algorithm's changeable hyperparameters the spec sets (a no-op where they already are).
fn sync(learner: &mut dyn Learner, spec: &JobSpec) -> Result<(), JobError> {
    let changeable = algo::changeable_hyperparameters(learner.spec().algo);
    let values: algo::HyperParams = spec
        .hyperparams
        .iter()
        .filter(|(name, _)| changeable.contains(&name.as_str()))
        .map(|(name, value)| (name.clone(), value.clone()))
        .collect();
    learner.set_total_steps(spec.total_steps);
    learner.update_hyperparams(&values)?;
    Ok(())
}

/// A checkpoint on disk whose event is not recorded yet.
struct Written {
    step: u64,
    episodes: u64,
    bytes: u64,
}

/// Writes the served policies and the learner's checkpoint at its step, atomically; `None`
/// when that checkpoint is already written and recorded (a stop right after a restore),
/// unless `force`: after an update, whose settings the checkpoint at that step does not hold.
fn write_checkpoint(
    shared: &Shared,
    job: &JobHandle,
    learner: &dyn Learner,
    seen: &Recorded,
    best_dirty: &mut bool,
    force: bool,
) -> Result<Option<Written>, JobError> {
    let store = &shared.store;
    let t = learner.total_steps();
    job.set_policy(
        Which::Current,
        Arc::new(Snapshot {
            policy: learner.policy(),
            step: t,
        }),
    );
    save_policies(shared, job, best_dirty)?;
    let path = store.checkpoint_path(job.id, t);
    if !force && t <= seen.checkpoint_step && path.exists() {
        return Ok(None);
    }
    let bytes = learner.save()?;
    super::store::write_atomic(&path, &bytes)?;
    Ok(Some(Written {
        step: t,
        episodes: learner.episodes(),
        bytes: bytes.len() as u64,
    }))
}

/// Records a written checkpoint's event, then deletes the checkpoints retention no longer
/// keeps: only now, with the new one durable and recorded. A deletion that fails is reported
/// and left to the next checkpoint's pruning; it costs space, not training.
fn record_checkpoint(
    shared: &Shared,
    job: &JobHandle,
    written: Written,
    seen: &mut Recorded,
    keep: Retention,
) -> Result<(), JobError> {
    let store = &shared.store;
    let Written {
        step,
        episodes,
        bytes,
    } = written;
    seen.checkpoint_step = step;
    job.emit(
        store,
        EventKind::Checkpoint {
            total_steps: step,
            episodes,
            bytes,
        },
        |r| r.checkpoint_step = step,
    )?;
    let best = seen.best_eval.map(|b| b.step);
    if let Err(e) = retention::prune(store, job.id, keep, best) {
        eprintln!(
            "dojo: {}: cannot delete a checkpoint retention no longer keeps: {e}",
            public_id(job.id)
        );
    }
    Ok(())
}

/// Writes the checkpoint and the served policies atomically, then records the event; a
/// learner at the step of the last checkpoint is not written again.
fn checkpoint(
    shared: &Shared,
    job: &JobHandle,
    learner: &dyn Learner,
    seen: &mut Recorded,
    best_dirty: &mut bool,
    keep: Retention,
) -> Result<(), JobError> {
    match write_checkpoint(shared, job, learner, seen, best_dirty, false)? {
        Some(written) => record_checkpoint(shared, job, written, seen, keep),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::due;

    #[test]
    fn a_cadence_is_due_when_a_unit_crosses_one_of_its_multiples() {
        // PPO units of 4096 steps against a cadence of 10000: due after the units ending at
        // 12288, 20480, 32768 and 40960, where landing on a multiple would never fire.
        let mut last = 0;
        let mut fired = Vec::new();
        for t in (1..=10).map(|k| 4096 * k) {
            if due(10_000, last, t) {
                fired.push(t);
                last = t;
            }
        }
        assert_eq!(fired, [12_288, 20_480, 32_768, 40_960]);
        assert!(due(100, 0, 100) && !due(100, 100, 150) && due(100, 150, 200));
        assert!(!due(0, 0, 1_000), "0 means never");
        assert!(!due(100, 0, 0), "nothing is due before the first step");
    }
}

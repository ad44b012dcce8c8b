//! The runner: one OS thread per running job. It builds or restores the learner, steps it
//! one unit at a time, records every event (store, then hub), evaluates and checkpoints on
//! cadence, and checks its stop flag between units.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use crate::algo::{self, EpisodeMetrics, Learner};

use super::{
    EventKind, JobError, JobHandle, JobState, STOP_NONE, STOP_SHUTDOWN, STOP_USER, Shared,
    Snapshot, Which, checkpoint_path, now_ms, policy_file, policy_path, public_id, validate,
};

/// How a run ended, short of an error.
enum End {
    /// Budget spent or stop score reached, with the reason.
    Succeeded(String),
    /// Stopped by request.
    Stopped,
    /// The server is shutting down: the job stays RUNNING and resumes at the next start.
    Shutdown,
}

/// The thread body.
pub(super) fn run(shared: Arc<Shared>, job: Arc<JobHandle>) {
    // A panic in a learner must not leave its job RUNNING forever or leak its slot.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_job(&shared, &job)))
        .unwrap_or_else(|panic| {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_owned());
            Err(JobError::Internal(format!("the learner panicked: {what}")))
        });
    let (state, reason) = match outcome {
        Ok(End::Succeeded(reason)) => (JobState::Succeeded, reason),
        Ok(End::Stopped) => (JobState::Stopped, "stopped by request".to_owned()),
        Ok(End::Shutdown) => {
            shared.finished(job.id);
            return;
        }
        Err(e) => (JobState::Failed, e.to_string()),
    };
    let recorded = job.emit(
        &shared.store,
        EventKind::State {
            state,
            reason: reason.clone(),
        },
        |r| {
            r.state = state;
            r.reason = reason;
            r.ended_ms = Some(now_ms());
        },
    );
    if let Err(e) = recorded {
        eprintln!("dojo: {}: cannot record its end: {e}", public_id(job.id));
    }
    shared.finished(job.id);
}

/// What the runner has already recorded, to skip events a resumed learner produces again.
struct Recorded {
    episodes: u64,
    eval_step: u64,
    checkpoint_step: u64,
}

fn run_job(shared: &Shared, job: &JobHandle) -> Result<End, JobError> {
    let store = &shared.store;
    let record = job.record();
    let spec = record.spec.clone();
    let ckpt = checkpoint_path(store, job.id);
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
    let mut learner: Box<dyn Learner> = match std::fs::read(&ckpt) {
        Ok(bytes) => {
            let learner = algo::restore(&bytes).map_err(|source| JobError::Restore {
                path: ckpt.display().to_string(),
                source,
            })?;
            running(format!(
                "resumed from checkpoint at step {}",
                learner.total_steps()
            ))?;
            learner
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            running(if record.started_ms.is_some() {
                "restarted from the beginning (no checkpoint was written)".to_owned()
            } else {
                "started".to_owned()
            })?;
            algo::build(validate(&spec)?.learner)?
        }
        Err(e) => return Err(JobError::io(&ckpt, e)),
    };
    let mut seen = Recorded {
        episodes: record.episodes_done,
        eval_step: record.last_eval.as_ref().map_or(0, |e| e.total_steps),
        checkpoint_step: record.checkpoint_step,
    };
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
    loop {
        match job.stop.load(Ordering::SeqCst) {
            STOP_NONE => {}
            STOP_USER => {
                checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty)?;
                return Ok(End::Stopped);
            }
            STOP_SHUTDOWN => {
                checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty)?;
                return Ok(End::Shutdown);
            }
            _ => return Ok(End::Shutdown),
        }
        if learner.total_steps() >= spec.total_steps {
            checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty)?;
            return Ok(End::Succeeded(format!(
                "budget of {} steps spent",
                spec.total_steps
            )));
        }
        episodes.clear();
        learner.step(&mut |m: &EpisodeMetrics| episodes.push(m.clone()))?;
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
                checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty)?;
                let plural = if m.episode == 1 { "" } else { "s" };
                return Ok(End::Succeeded(format!(
                    "solved in {} episode{plural}",
                    m.episode
                )));
            }
        }
        if spec.eval_every_steps > 0
            && t.is_multiple_of(spec.eval_every_steps)
            && t > seen.eval_step
        {
            let eval = learner.evaluate(spec.eval_episodes(), spec.seed ^ t.rotate_left(32))?;
            seen.eval_step = t;
            if best_score.is_none_or(|b| eval.mean_return > b) {
                best_score = Some(eval.mean_return);
                job.set_policy(
                    Which::Best,
                    Arc::new(Snapshot {
                        policy: learner.policy(),
                        step: t,
                    }),
                );
                best_dirty = true;
            }
            let score = best_score;
            let rec = eval.clone();
            job.emit(store, EventKind::Evaluation(eval), move |r| {
                r.last_eval = Some(rec);
                r.best_score = score;
            })?;
        }
        if t.is_multiple_of(ckpt_every) && t > seen.checkpoint_step {
            checkpoint(shared, job, &*learner, &mut seen, &mut best_dirty)?;
        }
    }
}

/// Writes the checkpoint and the served policies atomically, then records the event.
fn checkpoint(
    shared: &Shared,
    job: &JobHandle,
    learner: &dyn Learner,
    seen: &mut Recorded,
    best_dirty: &mut bool,
) -> Result<(), JobError> {
    let store = &shared.store;
    let t = learner.total_steps();
    let current = Snapshot {
        policy: learner.policy(),
        step: t,
    };
    policy_file::save(&policy_path(store, job.id, Which::Current), &current)?;
    job.set_policy(Which::Current, Arc::new(current));
    if *best_dirty && let Some(best) = job.policy(Which::Best) {
        policy_file::save(&policy_path(store, job.id, Which::Best), &best)?;
        *best_dirty = false;
    }
    if t <= seen.checkpoint_step && checkpoint_path(store, job.id).exists() {
        return Ok(());
    }
    let bytes = learner.save()?;
    super::store::write_atomic(&checkpoint_path(store, job.id), &bytes)?;
    seen.checkpoint_step = t;
    let episodes = learner.episodes();
    job.emit(
        store,
        EventKind::Checkpoint {
            total_steps: t,
            episodes,
            bytes: bytes.len() as u64,
        },
        |r| r.checkpoint_step = t,
    )
}

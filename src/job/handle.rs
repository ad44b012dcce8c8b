//! A job's shared runtime state: its record, its sequence of events, the live hub, the stop
//! request, the state readers wait on, and the policies it serves.

use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, RwLock};

use tokio::sync::{broadcast, watch};

use crate::algo::{Change, Interrupt};

use super::{
    Event, EventKind, JobError, JobRecord, JobSpec, JobState, Snapshot, Store, Which, now_ms,
};

/// Events a live receiver may fall behind by before it reads from the store instead.
const HUB_CAPACITY: usize = 1024;

/// What a job's stop flag asks of its runner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub(crate) enum StopRequest {
    /// Keep training.
    None = 0,
    /// StopJob: checkpoint and end STOPPED.
    User = 1,
    /// Server shutdown: checkpoint and exit, staying RUNNING to resume at the next start.
    Shutdown = 2,
    /// PauseJob: checkpoint and become PAUSED, freeing the slot.
    Pause = 3,
}

impl StopRequest {
    /// Whether `self` may replace `current`: any request replaces none, and a user stop also
    /// replaces a pause (a stop is final, a pause is not). A shutdown leaves a pause or stop
    /// under way alone: both already checkpoint and free the slot, and both outlast it.
    fn overrides(self, current: StopRequest) -> bool {
        current == StopRequest::None || (self == StopRequest::User && current == StopRequest::Pause)
    }

    fn from_u8(v: u8) -> StopRequest {
        match v {
            0 => StopRequest::None,
            1 => StopRequest::User,
            2 => StopRequest::Shutdown,
            _ => StopRequest::Pause,
        }
    }
}

/// Where a job is, as readers waiting on it see it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Phase {
    /// The state in memory (ahead of the store only when the store cannot record the end).
    pub state: JobState,
    /// Why the store could not record the job's end, while it cannot.
    pub unrecorded: Option<Arc<str>>,
}

/// What UpdateJob and the job's runner agree on between units. Held by the runner while it
/// puts pending changes in force and decides whether the job goes on, and by UpdateJob while
/// it records a change, so no change is accepted after the runner has decided to end the job
/// and none is dropped while being put in force.
#[derive(Debug, Default)]
pub(crate) struct Turn {
    /// The runner has decided to end the job (budget spent, solved, stopped, failed): a
    /// change would never take effect.
    pub ending: bool,
}

/// A job's shared runtime state.
pub(crate) struct JobHandle {
    pub id: u64,
    record: Mutex<JobRecord>,
    /// Last sequence number written; held while writing so the hub sees events in order.
    seq: Mutex<u64>,
    pub hub: broadcast::Sender<Arc<Event>>,
    stop: AtomicU8,
    /// Reaches into a learner unit or evaluation that outlasts the stop's grace.
    pub interrupt: Interrupt,
    pub live_steps: AtomicU64,
    /// See [`Turn`].
    pub turn: Mutex<Turn>,
    phase: watch::Sender<Phase>,
    current: RwLock<Option<Arc<Snapshot>>>,
    best: RwLock<Option<Arc<Snapshot>>>,
}

/// Locks `m`, going on after a panic elsewhere: every guarded value stays consistent between
/// statements.
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl JobHandle {
    /// A handle for a job whose history ends at `last_seq`.
    pub fn new(record: JobRecord, last_seq: u64) -> Self {
        Self::with_hub(record, last_seq, HUB_CAPACITY)
    }

    /// [`JobHandle::new`] with a hub of `hub_capacity` events (small in tests, to force lag).
    pub fn with_hub(record: JobRecord, last_seq: u64, hub_capacity: usize) -> Self {
        let phase = Phase {
            state: record.state,
            unrecorded: None,
        };
        Self {
            id: record.id,
            live_steps: AtomicU64::new(record.steps_done),
            record: Mutex::new(record),
            seq: Mutex::new(last_seq),
            hub: broadcast::channel(hub_capacity).0,
            stop: AtomicU8::new(StopRequest::None as u8),
            interrupt: Interrupt::new(),
            turn: Mutex::new(Turn::default()),
            phase: watch::channel(phase).0,
            current: RwLock::new(None),
            best: RwLock::new(None),
        }
    }

    /// The record, with the steps of the unit in progress.
    pub fn record(&self) -> JobRecord {
        let mut r = lock(&self.record).clone();
        r.steps_done = r.steps_done.max(self.live_steps.load(Ordering::Relaxed));
        r
    }

    /// Changes an UpdateJob made that are not yet in force (no allocation when there are none,
    /// which is what the runner finds between almost all of its units).
    pub fn pending_changes(&self) -> Vec<Change> {
        lock(&self.record).pending_changes.clone()
    }

    /// The job's spec as it stands, with every UpdateJob applied.
    pub fn spec(&self) -> JobSpec {
        lock(&self.record).spec.clone()
    }

    /// Whether the job is in `state` (any when `None`) and carries every one of `labels`.
    pub fn matches(
        &self,
        state: Option<JobState>,
        labels: &std::collections::BTreeMap<String, String>,
    ) -> bool {
        let r = lock(&self.record);
        state.is_none_or(|s| s == r.state)
            && labels.iter().all(|(k, v)| r.spec.labels.get(k) == Some(v))
    }

    /// Follows the job's state (for StopJob's wait and for streams).
    pub fn phase(&self) -> watch::Receiver<Phase> {
        self.phase.subscribe()
    }

    /// Writes an event (store first, then hub) and applies `update` to the record with it.
    pub fn emit(
        &self,
        store: &Store,
        kind: EventKind,
        update: impl FnOnce(&mut JobRecord),
    ) -> Result<(), JobError> {
        let mut seq = lock(&self.seq);
        let mut record = lock(&self.record).clone();
        update(&mut record);
        let event = Event {
            seq: *seq + 1,
            time_ms: now_ms(),
            kind,
        };
        store.append(&record, &event)?;
        *seq += 1;
        let state = record.state;
        *lock(&self.record) = record;
        // No receivers is not an error: nobody is watching.
        let _ = self.hub.send(Arc::new(event));
        self.phase.send_if_modified(|p| {
            let changed = p.state != state || p.unrecorded.is_some();
            *p = Phase {
                state,
                unrecorded: None,
            };
            changed
        });
        Ok(())
    }

    /// Saves `update` of the record with no event (a change its runner has yet to put in
    /// force). Under the sequence lock, as [`JobHandle::emit`], so neither loses the other's.
    pub fn amend(
        &self,
        store: &Store,
        update: impl FnOnce(&mut JobRecord),
    ) -> Result<(), JobError> {
        let _seq = lock(&self.seq);
        let mut record = lock(&self.record).clone();
        update(&mut record);
        store.save_record(&record)?;
        *lock(&self.record) = record;
        Ok(())
    }

    /// Records a change to `state` for `reason` (an end also stamps `ended_ms`).
    pub fn change_state(
        &self,
        store: &Store,
        state: JobState,
        reason: String,
    ) -> Result<(), JobError> {
        let kind = EventKind::State {
            state,
            reason: reason.clone(),
        };
        self.emit(store, kind, |r| {
            r.state = state;
            r.reason = reason;
            if state.is_terminal() {
                r.ended_ms = Some(now_ms());
            }
        })
    }

    /// Ends the job FAILED in memory only, because the store refused to record its end with
    /// `error`: readers see it at once, and the runner records it once the store takes writes.
    pub fn end_unrecorded(&self, reason: &str, error: &JobError) {
        let why: Arc<str> = Arc::from(format!(
            "the store cannot record this job's events ({error}); it is recorded FAILED once \
             the store accepts writes again"
        ));
        {
            let mut r = lock(&self.record);
            r.state = JobState::Failed;
            r.reason = format!("{reason}; {why}");
            r.ended_ms = Some(now_ms());
        }
        self.phase.send_replace(Phase {
            state: JobState::Failed,
            unrecorded: Some(why),
        });
    }

    /// What the runner is asked to do.
    pub fn stop_request(&self) -> StopRequest {
        StopRequest::from_u8(self.stop.load(Ordering::SeqCst))
    }

    /// Asks the runner to stop or pause (see [`StopRequest`] for which request wins) and arms
    /// the interrupt for a unit that outlasts `grace`.
    pub fn request_stop(&self, request: StopRequest, grace: std::time::Duration) {
        let replaced = self
            .stop
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |current| {
                request
                    .overrides(StopRequest::from_u8(current))
                    .then_some(request as u8)
            });
        if replaced.is_ok() {
            self.interrupt.request(grace);
        }
    }

    /// Clears a finished pause before the job is queued again, so its next runner trains.
    pub fn clear_stop(&self) {
        self.stop.store(StopRequest::None as u8, Ordering::SeqCst);
        self.interrupt.reset();
    }

    /// Publishes a policy for Act and ExportPolicy.
    pub fn set_policy(&self, which: Which, snapshot: Arc<Snapshot>) {
        *self.slot(which).write().unwrap_or_else(|p| p.into_inner()) = Some(snapshot);
    }

    /// The published policy, if any.
    pub fn policy(&self, which: Which) -> Option<Arc<Snapshot>> {
        self.slot(which)
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn slot(&self, which: Which) -> &RwLock<Option<Arc<Snapshot>>> {
        match which {
            Which::Current => &self.current,
            Which::Best => &self.best,
        }
    }
}

//! Following a job: history from the store, then live events from the hub, by sequence
//! number, so nothing is sent twice or skipped. A reader that falls behind the hub (or reads
//! nothing at all) only fills its own bounded channel; the runner never waits for it.
//!
//! A stream ends after the job's final state change; and, once the job has ended, as soon as
//! it has sent what the store holds after its cursor, even when that is nothing (a client
//! resuming from the last sequence it saw). A job whose end the store could not record (a
//! full disk) ends its streams with the store's error.

use std::sync::Arc;

use tokio::sync::{broadcast, mpsc, watch};

use super::handle::Phase;
use super::{Event, EventKind, JobError, JobHandle, Shared};

/// Events read from the store per query.
const PAGE: usize = 512;
/// Events buffered per stream between this task and the client.
const CHANNEL: usize = 64;

/// A job's events, in sequence order; ends after the job's final state change.
pub struct EventStream {
    rx: mpsc::Receiver<Result<Arc<Event>, JobError>>,
}

impl EventStream {
    /// The next event; `None` at the end.
    pub async fn next(&mut self) -> Option<Result<Arc<Event>, JobError>> {
        self.rx.recv().await
    }

    /// The underlying channel, for adapters.
    pub fn into_inner(self) -> mpsc::Receiver<Result<Arc<Event>, JobError>> {
        self.rx
    }
}

/// Which events a stream from `from_episode` sends: episodes from that one on, and other
/// events once the episode before it has passed. Final state changes always pass.
struct Filter {
    from: u64,
    open: bool,
}

impl Filter {
    fn pass(&mut self, event: &Event) -> bool {
        match &event.kind {
            EventKind::Episode(m) => {
                if m.episode + 1 >= self.from {
                    self.open = true;
                }
                m.episode >= self.from
            }
            _ => self.open || event.is_terminal(),
        }
    }
}

struct Follower {
    shared: Arc<Shared>,
    id: u64,
    cursor: u64,
    filter: Filter,
    tx: mpsc::Sender<Result<Arc<Event>, JobError>>,
}

/// Why a follower stopped sending.
enum Done {
    /// The job ended, the reader went away, or the server is shutting down.
    End,
}

impl Follower {
    /// Sends one event if it is the next; `Ok(true)` when the job ended with it.
    async fn offer(&mut self, event: Arc<Event>) -> Result<bool, Done> {
        if event.seq <= self.cursor {
            return Ok(false);
        }
        self.cursor = event.seq;
        let terminal = event.is_terminal();
        if self.filter.pass(&event) && self.tx.send(Ok(event)).await.is_err() {
            return Err(Done::End);
        }
        Ok(terminal)
    }

    /// Sends everything the store has after the cursor; `Ok(true)` when the job ended.
    async fn catch_up(&mut self) -> Result<bool, Done> {
        loop {
            let (shared, id, after) = (self.shared.clone(), self.id, self.cursor);
            let page =
                tokio::task::spawn_blocking(move || shared.store.events_after(id, after, PAGE))
                    .await
                    .map_err(|_| Done::End)?;
            let page = match page {
                Ok(p) => p,
                Err(e) => {
                    let _ = self.tx.send(Err(e)).await;
                    return Err(Done::End);
                }
            };
            let full = page.len() == PAGE;
            for event in page {
                if self.offer(Arc::new(event)).await? {
                    return Ok(true);
                }
            }
            if !full {
                return Ok(false);
            }
        }
    }

    /// Catches up from the store; `Ok(true)` when the stream is over: the job's final event
    /// was sent, or the job had ended when the catch-up began (everything recorded is sent).
    async fn catch_up_or_end(&mut self, phase: &mut watch::Receiver<Phase>) -> Result<bool, Done> {
        // Read before the store: an end seen here is in the store (or never will be) by now.
        let ended = phase.borrow_and_update().clone();
        if self.catch_up().await? {
            return Ok(true);
        }
        if !ended.state.is_terminal() {
            return Ok(false);
        }
        if let Some(why) = ended.unrecorded {
            let _ = self
                .tx
                .send(Err(JobError::Unrecorded(why.to_string())))
                .await;
        }
        Ok(true)
    }

    async fn run(
        mut self,
        mut live: broadcast::Receiver<Arc<Event>>,
        mut phase: watch::Receiver<Phase>,
    ) -> Result<(), Done> {
        let mut shutdown = self.shared.shutdown.subscribe();
        if self.catch_up_or_end(&mut phase).await? {
            return Ok(());
        }
        loop {
            let ended = tokio::select! {
                received = live.recv() => match received {
                    Ok(event) if event.seq <= self.cursor + 1 => self.offer(event).await?,
                    // Ahead of the cursor (events went by before this receiver saw them) or
                    // lagged: the store has everything up to the newest event.
                    Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => self.catch_up().await?,
                    Err(broadcast::error::RecvError::Closed) => {
                        self.catch_up().await?;
                        return Ok(());
                    }
                },
                changed = phase.changed() => match changed {
                    Ok(()) => self.catch_up_or_end(&mut phase).await?,
                    Err(_) => return Ok(()),
                },
                () = async {
                    // The guard it returns must not live on in the select's output.
                    let _ = shutdown.wait_for(|&down| down).await;
                } => false,
            };
            if ended {
                return Ok(());
            }
            if *shutdown.borrow() {
                let last_sequence = self.cursor;
                let _ = self
                    .tx
                    .send(Err(JobError::ShuttingDown { last_sequence }))
                    .await;
                return Ok(());
            }
        }
    }
}

/// Starts a follower task on the current Tokio runtime.
pub(super) fn follow(
    shared: Arc<Shared>,
    job: Arc<JobHandle>,
    from_episode: u64,
    after_seq: u64,
) -> EventStream {
    let (tx, rx) = mpsc::channel(CHANNEL);
    // Subscribe before reading the store, so no event falls between history and live.
    let live = job.hub.subscribe();
    let phase = job.phase();
    let follower = Follower {
        shared,
        id: job.id,
        cursor: after_seq,
        filter: Filter {
            from: from_episode,
            open: from_episode <= 1,
        },
        tx,
    };
    tokio::spawn(async move {
        let _ = follower.run(live, phase).await;
    });
    EventStream { rx }
}

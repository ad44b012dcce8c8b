//! Asking a learner to abandon the unit it is in.
//!
//! A job stops between learner units, which for ordinary configurations take milliseconds.
//! Some units are long (a PPO rollout with its epochs on a large network, an evaluation of
//! many long episodes), so a stop must also reach inside one. The job layer requests an
//! interrupt with a grace period; the learner checks [`Interrupt::check`] between its
//! indivisible pieces of work (a vectorised environment step, a minibatch or gradient step, an
//! evaluation step) and gives up with [`LearnError::Interrupted`] once the grace has passed.
//! A unit that ends within the grace is never cut, so its checkpoint stays exact.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use super::LearnError;

/// No deadline set.
const NEVER: u64 = u64::MAX;

/// Nanoseconds on a process-wide monotonic clock.
fn now_ns() -> u64 {
    static ORIGIN: OnceLock<Instant> = OnceLock::new();
    let nanos = ORIGIN.get_or_init(Instant::now).elapsed().as_nanos();
    u64::try_from(nanos).unwrap_or(NEVER - 1)
}

/// A deadline after which a learner abandons its current unit; shared between the thread that
/// trains and the ones that ask it to stop.
#[derive(Debug)]
pub struct Interrupt {
    deadline_ns: AtomicU64,
}

impl Default for Interrupt {
    fn default() -> Self {
        Self::new()
    }
}

impl Interrupt {
    /// An interrupt that has not been requested.
    pub const fn new() -> Self {
        Self {
            deadline_ns: AtomicU64::new(NEVER),
        }
    }

    /// Asks for the unit in progress to be abandoned once `grace` has passed. A second request
    /// can only bring the deadline closer.
    pub fn request(&self, grace: Duration) {
        let grace = u64::try_from(grace.as_nanos()).unwrap_or(NEVER - 1);
        let deadline = now_ns().saturating_add(grace).min(NEVER - 1);
        self.deadline_ns.fetch_min(deadline, Ordering::Relaxed);
    }

    /// Withdraws any request, for a learner that runs again (a paused job resumed). Only
    /// meaningful while no learner checks it.
    pub fn reset(&self) {
        self.deadline_ns.store(NEVER, Ordering::Relaxed);
    }

    /// Whether a request was made (whether or not its grace has passed).
    pub fn is_requested(&self) -> bool {
        self.deadline_ns.load(Ordering::Relaxed) != NEVER
    }

    /// Whether the unit in progress should be abandoned now.
    pub fn is_due(&self) -> bool {
        let deadline = self.deadline_ns.load(Ordering::Relaxed);
        // The clock is read only once a request was made, so an unrequested check costs one
        // atomic load.
        deadline != NEVER && now_ns() >= deadline
    }

    /// `Err(LearnError::Interrupted)` when the unit in progress should be abandoned.
    pub fn check(&self) -> Result<(), LearnError> {
        if self.is_due() {
            Err(LearnError::Interrupted)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interrupt_fires_only_after_its_grace_and_a_later_request_cannot_delay_it() {
        let interrupt = Interrupt::new();
        assert!(!interrupt.is_requested());
        assert!(interrupt.check().is_ok());
        interrupt.request(Duration::from_millis(50));
        assert!(interrupt.is_requested());
        assert!(interrupt.check().is_ok(), "within its grace");
        interrupt.request(Duration::from_secs(3600));
        std::thread::sleep(Duration::from_millis(60));
        assert!(matches!(interrupt.check(), Err(LearnError::Interrupted)));
        let now = Interrupt::new();
        now.request(Duration::ZERO);
        assert!(now.is_due());
    }
}

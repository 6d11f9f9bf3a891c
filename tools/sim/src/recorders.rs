//! The recorders a lockstep robot waits for.
//!
//! In lockstep the simulator and the controller run a 40 s run in under a second, and a
//! recorder holds [`RECORD_BUFFER`] unread states: one the kernel leaves unscheduled for a
//! fifth of a second would lose states. Each recorder says on `recorder/progress` how far it has
//! written ([`RecordProgress`]); before it publishes a state, the lockstep robot waits until
//! every recorder it has heard within [`RECORD_SILENCE`] is fewer than [`RECORD_LEAD`] states
//! behind. A recorder silent longer (stopped, killed) is waited for no more, with a warning,
//! until it is heard again; one that finished says so and is forgotten. A real-time robot keeps
//! its own clock and never waits.
//!
//! [`RECORD_BUFFER`]: ipc_types::service::RECORD_BUFFER

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use ipc_types::ports::{Node, Subscriber};
use ipc_types::service::{RECORD_LEAD, RECORD_SILENCE};
use ipc_types::{RecordProgress, VERSION};
use tracing::warn;

/// How long a wait sleeps between looks at the recorders' progress.
const POLL: Duration = Duration::from_micros(100);

/// One recorder, as last heard.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Heard {
    pid: u32,
    next_state_seq: u64,
    at: Instant,
    /// Warned about and no longer waited for, until heard again.
    given_up: bool,
}

/// The recorders of this namespace, by what each last said.
#[derive(Debug, Default)]
pub struct Progress {
    heard: Vec<Heard>,
}

impl Progress {
    /// Takes in one message, received at `at`.
    pub fn hear(&mut self, p: &RecordProgress, at: Instant) {
        if p.version != VERSION {
            return;
        }
        self.heard.retain(|h| h.pid != p.pid);
        if p.finished == 0 {
            self.heard.push(Heard { pid: p.pid, next_state_seq: p.next_state_seq, at, given_up: false });
        }
    }

    /// Whether the state `seq` must wait: some recorder heard within [`RECORD_SILENCE`] of
    /// `now` has not yet written `seq - RECORD_LEAD`. A recorder found silent is given up on
    /// here, with a warning.
    pub fn must_wait(&mut self, seq: u64, now: Instant) -> bool {
        let mut wait = false;
        for h in self.heard.iter_mut().filter(|h| !h.given_up && h.next_state_seq + RECORD_LEAD <= seq) {
            if now.saturating_duration_since(h.at) < RECORD_SILENCE {
                wait = true;
            } else {
                h.given_up = true;
                warn!(
                    "recorder (pid {}) silent for {:.0} s while {} states behind: going on without it; its recording \
                     will miss states",
                    h.pid,
                    RECORD_SILENCE.as_secs_f64(),
                    seq - h.next_state_seq
                );
            }
        }
        wait
    }
}

/// [`Progress`] fed from `recorder/progress`.
pub struct Recorders {
    sub: Subscriber<RecordProgress>,
    progress: Progress,
}

impl Recorders {
    pub fn open(node: &Node) -> Result<Self> {
        Ok(Self { sub: node.record_progress()?.subscriber()?, progress: Progress::default() })
    }

    fn drain(&mut self) -> Result<()> {
        while let Some(p) = self.sub.receive()? {
            self.progress.hear(&p, Instant::now());
        }
        Ok(())
    }

    /// Waits until the state `seq` may be published (or `stop` is set); how long it waited,
    /// None when it did not.
    pub fn wait_for(&mut self, seq: u64, stop: &AtomicBool) -> Result<Option<Duration>> {
        let start = Instant::now();
        let mut waited = false;
        loop {
            self.drain()?;
            if stop.load(Ordering::Relaxed) || !self.progress.must_wait(seq, Instant::now()) {
                return Ok(waited.then(|| start.elapsed()));
            }
            waited = true;
            std::thread::sleep(POLL);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn progress(pid: u32, next: u64, finished: bool) -> RecordProgress {
        RecordProgress { pid, finished: finished.into(), ..RecordProgress::now(next, false) }
    }

    #[test]
    fn a_state_waits_for_the_recorder_furthest_behind_until_it_is_silent_or_finished() {
        let t0 = Instant::now();
        let mut p = Progress::default();
        assert!(!p.must_wait(10_000, t0), "no recorder, no wait");
        p.hear(&progress(1, 100, false), t0);
        p.hear(&progress(2, 600, false), t0);
        assert!(!p.must_wait(100 + RECORD_LEAD - 1, t0), "within the lead of both");
        assert!(p.must_wait(100 + RECORD_LEAD, t0), "recorder 1 is a lead behind");
        p.hear(&progress(1, 700, false), t0);
        assert!(!p.must_wait(600 + RECORD_LEAD - 1, t0));
        assert!(p.must_wait(600 + RECORD_LEAD, t0), "now recorder 2 is the slowest");
        // Silent for RECORD_SILENCE: given up on, until heard again.
        let late = t0 + RECORD_SILENCE;
        assert!(!p.must_wait(600 + RECORD_LEAD, late));
        assert!(!p.must_wait(600 + RECORD_LEAD, late), "and not warned about twice");
        p.hear(&progress(2, 650, false), late);
        assert!(p.must_wait(650 + RECORD_LEAD, late), "heard again, waited for again");
        p.hear(&progress(2, 650, true), late);
        p.hear(&progress(1, 700, true), late);
        assert!(!p.must_wait(10_000, late), "finished recorders are forgotten");
        p.hear(&RecordProgress { version: VERSION + 1, ..progress(3, 0, false) }, late);
        assert!(!p.must_wait(10_000, late), "another version's message is not understood");
    }
}

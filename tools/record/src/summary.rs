//! What a recording holds, per service, and what was lost: the recorder's account, kept in the
//! file's metadata (`isochron.recording`) and read back with it.

use std::collections::BTreeMap;

use serde::Serialize;

/// What arrived on one sequenced service, and what did not.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct SeqStats {
    /// Messages written.
    pub received: u64,
    /// Sequence numbers skipped between the first and the last (lost messages).
    pub lost: u64,
    /// Messages that repeated the last sequence number (a lockstep simulator re-sends its state
    /// when nobody answered); not written again.
    pub repeats: u64,
    /// First and last sequence number seen.
    pub first: Option<u64>,
    /// Last sequence number seen.
    pub last: Option<u64>,
}

impl SeqStats {
    /// Accounts for `seq`; false when it repeats the last one (skip it).
    pub fn see(&mut self, seq: u64) -> bool {
        match self.last {
            Some(l) if seq == l => {
                self.repeats += 1;
                return false;
            }
            Some(l) if seq > l + 1 => self.lost += seq - l - 1,
            _ => {}
        }
        self.first.get_or_insert(seq);
        self.last = Some(seq);
        self.received += 1;
        true
    }
}

/// What a recording holds, per service, and how much was lost.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct RecordingSummary {
    /// Each recorded service (its topic) with what arrived; the services that number their
    /// messages ([`Message::seq`]) count losses and repeats too.
    pub topics: BTreeMap<String, SeqStats>,
    /// Wall-clock seconds recorded.
    pub seconds: f64,
}

impl RecordingSummary {
    /// Messages written of the service `topic`.
    pub fn received(&self, topic: &str) -> u64 {
        self.topics.get(topic).map_or(0, |s| s.received)
    }

    /// Messages lost over every sequenced service.
    pub fn lost(&self) -> u64 {
        self.topics.values().map(|s| s.lost).sum()
    }

    /// One line per service, for the terminal.
    pub fn table(&self) -> String {
        let lines: Vec<String> = self
            .topics
            .iter()
            .map(|(name, s)| match (s.first, s.last) {
                (Some(first), Some(last)) => format!(
                    "  {name:<20} {:>8} written, {:>4} lost, {:>4} repeats (seq {first}–{last})",
                    s.received, s.lost, s.repeats
                ),
                _ => format!("  {name:<20} {:>8} written", s.received),
            })
            .collect();
        lines.join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_losses_and_repeats_are_not() {
        let mut s = SeqStats::default();
        let kept: Vec<bool> = [0, 1, 1, 2, 5, 6].iter().map(|&q| s.see(q)).collect();
        assert_eq!(kept, [true, true, false, true, true, true]);
        assert_eq!((s.received, s.lost, s.repeats, s.first, s.last), (5, 2, 1, Some(0), Some(6)));
    }
}

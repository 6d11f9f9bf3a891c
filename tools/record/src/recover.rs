//! `isochronctl recover`: rewrites a recording that did not end cleanly (a recorder killed, a
//! power cut, a full disk) as a finished one, with its summary and indexes, keeping every
//! whole record: the schemas, channels, messages and metadata, in the order written, up to
//! the file's end or to the first record that is torn.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use anyhow::{Context, Result, bail};
use mcap::read::{ChunkFlattener, Options};
use mcap::records::{MessageHeader, Metadata, Record};
use serde::Serialize;

/// What [`recover`] kept.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Recovered {
    /// Messages kept.
    pub messages: u64,
    /// Channels kept.
    pub channels: usize,
    /// Log times of the first and the last message kept, Unix ns (0 without messages).
    pub first_log_time: u64,
    /// See `first_log_time`.
    pub last_log_time: u64,
    /// The file had its summary already (it was finished; the rewrite changes nothing of it).
    pub was_finished: bool,
    /// Why the reading stopped before the file's end: the torn record (None: it read to the end).
    pub torn: Option<String>,
}

impl Recovered {
    /// One line for the terminal.
    pub fn text(&self, from: &Path, to: &Path) -> String {
        let span = self.last_log_time.saturating_sub(self.first_log_time) as f64 * 1e-9;
        let end = match (&self.torn, self.was_finished) {
            (Some(why), _) => format!("it ends torn ({why}); everything before that is kept"),
            (None, true) => "it was finished already".to_string(),
            (None, false) => "it had no summary (not finished)".to_string(),
        };
        format!(
            "{}: {} messages on {} channels over {span:.1} s written to {}; {end}",
            from.display(),
            self.messages,
            self.channels,
            to.display()
        )
    }
}

/// Reads `damaged` from its start and writes every whole record to `out`, finished.
pub fn recover(damaged: &Path, out: &Path) -> Result<Recovered> {
    let same = |a: &Path, b: &Path| a.canonicalize().ok().zip(b.canonicalize().ok()).is_some_and(|(a, b)| a == b);
    if same(damaged, out) {
        bail!("recover writes a new file: give --out another path than {}", damaged.display());
    }
    let bytes = std::fs::read(damaged).with_context(|| format!("cannot read {}", damaged.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        bail!("{} is not an MCAP file (it does not begin with the MCAP magic)", damaged.display());
    }
    let mut report =
        Recovered { was_finished: matches!(mcap::Summary::read(&bytes), Ok(Some(_))), ..Default::default() };
    let mut records = ChunkFlattener::new_with_options(&bytes, Options::IgnoreEndMagic.into())?;
    let profile = match records.next() {
        Some(Ok(Record::Header(h))) => h.profile,
        _ => bail!("{} has no MCAP header record after its magic", damaged.display()),
    };
    let mut w = crate::create_mcap(out, &profile)?;
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, u16> = HashMap::new();
    let written = |e: mcap::McapError| anyhow::Error::new(e).context(format!("cannot write {}", out.display()));
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                report.torn = Some(e.to_string());
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                let id = w.add_schema(&header.name, &header.encoding, &data).map_err(written)?;
                schemas.insert(header.id, id);
            }
            Record::Channel(c) => {
                // Schema 0 is "no schema"; a schema the file never defined is one too.
                let schema = schemas.get(&c.schema_id).copied().unwrap_or(0);
                let id = w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata).map_err(written)?;
                channels.insert(c.id, id);
            }
            Record::Message { header, data } => {
                // A message on a channel the file never defined cannot be read: not kept.
                let Some(&channel_id) = channels.get(&header.channel_id) else { continue };
                w.write_to_known_channel(&MessageHeader { channel_id, ..header }, &data).map_err(written)?;
                if report.messages == 0 {
                    report.first_log_time = header.log_time;
                }
                report.messages += 1;
                report.last_log_time = report.last_log_time.max(header.log_time);
            }
            Record::Metadata(m) => w.write_metadata(&m).map_err(written)?,
            // The data section ends here; the summary after it repeats what was read.
            Record::DataEnd(_) | Record::Footer(_) => break,
            // Indexes and statistics: the writer makes its own.
            _ => {}
        }
    }
    report.channels = channels.len();
    let metadata = BTreeMap::from([
        ("from".to_string(), damaged.display().to_string()),
        ("messages".to_string(), report.messages.to_string()),
        ("torn".to_string(), report.torn.clone().unwrap_or_default()),
    ]);
    w.write_metadata(&Metadata { name: RECOVERED.into(), metadata }).map_err(written)?;
    crate::finish_mcap(w, out)?;
    Ok(report)
}

/// Name of the metadata record that a recovered file gains (where it came from, what it kept).
pub const RECOVERED: &str = "isochron.recovered";

#[cfg(test)]
mod tests {
    use super::*;

    fn file_with(n: u64, commit_every: u64, finish: bool, path: &Path) -> Vec<u8> {
        let mut w = crate::create_mcap(path, "").unwrap();
        let schema = w.add_schema("k", "jsonschema", b"{}").unwrap();
        let channel = w.add_channel(schema, "/k", "json", &BTreeMap::new()).unwrap();
        for k in 0..n {
            let header = MessageHeader { channel_id: channel, sequence: k as u32, log_time: k, publish_time: k };
            w.write_to_known_channel(&header, b"{}").unwrap();
            if (k + 1) % commit_every == 0 {
                w.flush().unwrap();
            }
        }
        if finish {
            crate::finish_mcap(w, path).unwrap();
        } else {
            // A kill: whatever the file holds now, nothing more.
            std::mem::forget(w);
        }
        std::fs::read(path).unwrap()
    }

    /// Each top-level record's opcode and offset (opcode, u64 length, body).
    fn records(bytes: &[u8]) -> Vec<(u8, usize)> {
        let mut at = mcap::MAGIC.len();
        let mut out = Vec::new();
        while at + 9 <= bytes.len() {
            out.push((bytes[at], at));
            at += 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        }
        out
    }

    fn sequences(path: &Path) -> Vec<u32> {
        let bytes = std::fs::read(path).unwrap();
        mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap().sequence).collect()
    }

    #[test]
    fn a_killed_recording_gets_its_summary_and_a_torn_one_keeps_what_is_whole() {
        let dir = tempfile::tempdir().unwrap();
        let (killed, out) = (dir.path().join("killed.mcap"), dir.path().join("out.mcap"));
        let bytes = file_with(250, 100, false, &killed);
        let r = recover(&killed, &out).unwrap();
        assert_eq!((r.messages, r.channels, r.was_finished, r.torn.as_deref()), (200, 1, false, None), "{r:?}");
        assert_eq!(sequences(&out), (0..200).collect::<Vec<u32>>());
        let summary = mcap::Summary::read(&std::fs::read(&out).unwrap()).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 200);
        // Torn mid-write: the file cut inside its second chunk.
        let torn = dir.path().join("torn.mcap");
        let second_chunk =
            records(&bytes).into_iter().filter(|(op, _)| *op == mcap::records::op::CHUNK).nth(1).unwrap();
        std::fs::write(&torn, &bytes[..second_chunk.1 + 40]).unwrap();
        let r = recover(&torn, &dir.path().join("torn-out.mcap")).unwrap();
        assert!(r.torn.is_some() && r.messages == 100, "{r:?}");
        assert_eq!(sequences(&dir.path().join("torn-out.mcap")), (0..100).collect::<Vec<u32>>());
        // A finished file comes out with the same messages; the same path is refused.
        let done = dir.path().join("done.mcap");
        file_with(30, 7, true, &done);
        let r = recover(&done, &dir.path().join("done-out.mcap")).unwrap();
        assert_eq!((r.messages, r.was_finished), (30, true));
        let err = recover(&done, &done).unwrap_err().to_string();
        assert!(err.contains("another path"), "{err}");
    }
}

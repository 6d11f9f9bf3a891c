//! An MCAP file that the standard readers open at every moment of its writing, so that a
//! recorder killed (SIGKILL, an OOM kill, a power cut) leaves a recording, not a damaged file.
//!
//! The MCAP writer buffers each chunk whole (`disable_seeking`), and [`DurableFile`] keeps what
//! it is given in memory until a commit (the writer's `flush`, which the recorder calls every
//! [`crate::recorder::COMMIT_EVERY`]). A commit writes the new records and, after them, a
//! provisional end of file (DataEnd, a Footer with no summary, the magic) in one positioned
//! write, then syncs the data to the disk. The next commit writes over that provisional end.
//! Between commits the file on disk is a complete MCAP without a summary, which readers read
//! from start to end (PyPI `mcap` falls back to its linear reader, `mcap::MessageStream` reads
//! it as it is); [`crate::recover`] rewrites one with its summary. The writer's own end (its
//! DataEnd, summary and footer) replaces the provisional one when the recording is finished
//! ([`DurableFile::close`]).
//!
//! A kill loses what came after the last commit. Only a kill or a power cut during the one
//! write of a commit (a fraction of a millisecond a second) leaves a torn end; `recover` keeps
//! everything before it. A write that fails (a full disk) cuts the file back to the last commit
//! with its provisional end, and every later write fails: the recording so far stays readable.

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::os::unix::fs::FileExt;

use mcap::records::op;

/// Where a [`DurableFile`] keeps its bytes: positioned writes, a length, a sync. A file on
/// disk; in the tests, one that runs out of space.
pub trait Storage {
    /// Writes all of `data` at byte `offset`.
    fn write_all_at(&mut self, data: &[u8], offset: u64) -> io::Result<()>;
    /// Cuts (or extends) the storage to `len` bytes.
    fn set_len(&mut self, len: u64) -> io::Result<()>;
    /// Puts what was written on the disk (a power cut then loses nothing before it).
    fn sync(&mut self) -> io::Result<()>;
}

impl Storage for File {
    fn write_all_at(&mut self, data: &[u8], offset: u64) -> io::Result<()> {
        FileExt::write_all_at(self, data, offset)
    }

    fn set_len(&mut self, len: u64) -> io::Result<()> {
        File::set_len(self, len)
    }

    fn sync(&mut self) -> io::Result<()> {
        self.sync_data()
    }
}

/// The provisional end of file after each commit: DataEnd (no CRC), a Footer without a summary
/// (summary start 0), the magic.
fn provisional_end() -> Vec<u8> {
    let mut end = Vec::with_capacity(PROVISIONAL_END_LEN);
    end.push(op::DATA_END);
    end.extend_from_slice(&4u64.to_le_bytes());
    end.extend_from_slice(&0u32.to_le_bytes());
    end.push(op::FOOTER);
    end.extend_from_slice(&20u64.to_le_bytes());
    end.extend_from_slice(&[0; 20]);
    end.extend_from_slice(mcap::MAGIC);
    end
}

/// DataEnd (1 + 8 + 4) + Footer (1 + 8 + 20) + magic (8), bytes.
const PROVISIONAL_END_LEN: usize = 50;

/// The byte sink of an MCAP writer that commits whole records with a provisional end of file
/// (see the module's doc). Only appends: the writer must be made with `disable_seeking(true)`.
pub struct DurableFile<S: Storage = File> {
    store: S,
    /// Bytes of the recording on the storage, the provisional end not counted.
    committed: u64,
    /// Written since the last commit.
    pending: Vec<u8>,
    /// Why a commit failed: nothing more is written, the storage holds the last commit.
    failed: Option<io::ErrorKind>,
}

impl<S: Storage> DurableFile<S> {
    /// An empty recording on `store`.
    pub fn new(store: S) -> Self {
        Self { store, committed: 0, pending: Vec::with_capacity(1 << 20), failed: None }
    }

    /// Bytes committed so far (readable after a kill).
    pub fn committed(&self) -> u64 {
        self.committed
    }

    /// Writes what is pending and the provisional end after it, then syncs.
    fn commit(&mut self) -> io::Result<()> {
        if let Some(kind) = self.failed {
            return Err(io::Error::new(kind, "an earlier write failed; the recording ends at its last commit"));
        }
        if self.pending.is_empty() {
            return Ok(());
        }
        let len = self.pending.len();
        self.pending.extend_from_slice(&provisional_end());
        let written = self.store.write_all_at(&self.pending, self.committed).and_then(|()| self.store.sync());
        self.pending.truncate(len);
        match written {
            Ok(()) => {
                self.committed += len as u64;
                self.pending.clear();
                Ok(())
            }
            Err(e) => {
                self.failed = Some(e.kind());
                // Back to the last commit: the space its provisional end took is still there.
                // If even that fails the file ends torn, and `recover` keeps what is whole.
                let _restored = self
                    .store
                    .set_len(self.committed)
                    .and_then(|()| self.store.write_all_at(&provisional_end(), self.committed))
                    .and_then(|()| self.store.sync());
                Err(e)
            }
        }
    }

    /// Writes what is pending, the writer's own end among it, and cuts the provisional end
    /// that followed the last commit. Call after `mcap::Writer::finish` and `into_inner`.
    pub fn close(mut self) -> io::Result<S> {
        if let Some(kind) = self.failed {
            return Err(io::Error::new(kind, "an earlier write failed; the recording ends at its last commit"));
        }
        let len = self.pending.len() as u64;
        self.store.write_all_at(&self.pending, self.committed)?;
        self.store.set_len(self.committed + len)?;
        self.store.sync()?;
        Ok(self.store)
    }
}

impl<S: Storage> Write for DurableFile<S> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if let Some(kind) = self.failed {
            return Err(io::Error::new(kind, "an earlier write failed; the recording ends at its last commit"));
        }
        self.pending.extend_from_slice(buf);
        Ok(buf.len())
    }

    /// A commit.
    fn flush(&mut self) -> io::Result<()> {
        self.commit()
    }
}

impl<S: Storage> Seek for DurableFile<S> {
    /// Only where the stream is: the writer, told not to seek, asks no more.
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        let at = self.committed + self.pending.len() as u64;
        match pos {
            SeekFrom::Current(0) | SeekFrom::End(0) => Ok(at),
            SeekFrom::Start(n) if n == at => Ok(at),
            _ => Err(io::Error::new(io::ErrorKind::Unsupported, "a DurableFile only appends")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// Storage in memory with room for `room` bytes, shared with the test that reads it.
    #[derive(Clone)]
    struct Quota {
        bytes: std::rc::Rc<std::cell::RefCell<Vec<u8>>>,
        room: usize,
    }

    impl Quota {
        fn bytes(&self) -> Vec<u8> {
            self.bytes.borrow().clone()
        }
    }

    impl Storage for Quota {
        fn write_all_at(&mut self, data: &[u8], offset: u64) -> io::Result<()> {
            let (at, end) = (offset as usize, offset as usize + data.len());
            let fits = end.min(self.room);
            let mut bytes = self.bytes.borrow_mut();
            if bytes.len() < fits {
                bytes.resize(fits, 0);
            }
            if fits > at {
                bytes[at..fits].copy_from_slice(&data[..fits - at]);
            }
            if end > self.room {
                return Err(io::Error::new(io::ErrorKind::StorageFull, "no space left on device"));
            }
            Ok(())
        }
        fn set_len(&mut self, len: u64) -> io::Result<()> {
            self.bytes.borrow_mut().resize(len as usize, 0);
            Ok(())
        }
        fn sync(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    fn writer(room: usize) -> (mcap::Writer<DurableFile<Quota>>, Quota) {
        let store = Quota { bytes: Default::default(), room };
        (mcap::WriteOptions::new().disable_seeking(true).create(DurableFile::new(store.clone())).unwrap(), store)
    }

    fn write_messages(
        w: &mut mcap::Writer<DurableFile<Quota>>,
        channel: u16,
        from: u64,
        n: u64,
    ) -> mcap::McapResult<()> {
        for k in from..from + n {
            let header =
                mcap::records::MessageHeader { channel_id: channel, sequence: k as u32, log_time: k, publish_time: k };
            w.write_to_known_channel(&header, format!("{{\"k\":{k}}}").as_bytes())?;
        }
        Ok(())
    }

    fn sequences(bytes: &[u8]) -> Vec<u32> {
        mcap::MessageStream::new(bytes).unwrap().map(|m| m.unwrap().sequence).collect()
    }

    #[test]
    fn every_commit_leaves_a_complete_file_and_the_end_replaces_the_provisional_one() {
        let (mut w, store) = writer(usize::MAX);
        let schema = w.add_schema("k", "jsonschema", b"{}").unwrap();
        let channel = w.add_channel(schema, "/k", "json", &BTreeMap::new()).unwrap();
        write_messages(&mut w, channel, 0, 100).unwrap();
        w.flush().unwrap();
        // What a kill now leaves: the messages committed, and nothing written since.
        write_messages(&mut w, channel, 100, 50).unwrap();
        let killed = store.bytes();
        assert!(killed.ends_with(mcap::MAGIC), "a provisional end");
        assert_eq!(sequences(&killed), (0..100).collect::<Vec<u32>>());
        assert_eq!(mcap::read::footer(&killed).unwrap().summary_start, 0, "no summary yet");
        w.finish().unwrap();
        let bytes = w.into_inner().close().unwrap().bytes();
        assert_eq!(sequences(&bytes), (0..150).collect::<Vec<u32>>());
        let summary = mcap::Summary::read(&bytes).unwrap().expect("the writer's summary");
        assert_eq!(summary.stats.unwrap().message_count, 150);
    }

    #[test]
    fn a_full_disk_is_an_error_and_keeps_the_recording_up_to_the_last_commit() {
        let (mut w, store) = writer(6000);
        let schema = w.add_schema("k", "jsonschema", b"{}").unwrap();
        let channel = w.add_channel(schema, "/k", "json", &BTreeMap::new()).unwrap();
        write_messages(&mut w, channel, 0, 20).unwrap();
        w.flush().unwrap();
        write_messages(&mut w, channel, 20, 500).unwrap();
        let err = format!("{:#}", anyhow::Error::from(w.flush().unwrap_err()));
        assert!(err.contains("no space left"), "{err}");
        assert!(write_messages(&mut w, channel, 520, 1).is_err() || w.flush().is_err(), "nothing more is written");
        let bytes = store.bytes();
        assert_eq!(sequences(&bytes), (0..20).collect::<Vec<u32>>());
    }
}

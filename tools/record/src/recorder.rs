//! The recorder: subscribes to every isochron service of a namespace and writes what arrives to
//! MCAP, one channel per service, JSON messages with a JSON Schema each; beside them the
//! tool's frame on `/tf` at 50 Hz in Foxglove's well-known schema ([`crate::frames`]).
//!
//! The log time of a message is when the recorder received it; its publish time is the stamp
//! the sender put in it (states, targets, ticks, commands), both on the Unix clock (the
//! senders' CLOCK_MONOTONIC stamps are shifted by the offset measured at start). Services with
//! sequence numbers are checked for gaps: the losses go into the file's metadata
//! (`isochron.recording`) and the [`RecordingSummary`].
//!
//! The file is complete MCAP after every commit, once every [`COMMIT_EVERY`] ([`crate::durable`]):
//! a recorder killed loses at most that much, and the standard readers open what it leaves.
//!
//! A lockstep robot runs far faster than real time, and a recorder that the kernel leaves
//! unscheduled for a fraction of a second would fall more than its buffer behind. So the
//! recorder publishes how far it has written on `recorder/progress` ([`RecordProgress`]), and
//! a lockstep robot keeps within [`ipc_types::service::RECORD_LEAD`] states of it.

use std::any::Any;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ipc_types::ports::{Node, Publisher, Subscriber};
use ipc_types::service::{Spec, TopicVisitor};
use ipc_types::{Message, RecordProgress, RobotState, TickRecord, clock};
use mcap::records::{MessageHeader, Metadata};

pub use crate::summary::{RecordingSummary, SeqStats};

/// The recorder's side of one service: its subscription, its MCAP channel and its counts.
trait Tap {
    /// Writes everything waiting; returns how many messages it wrote.
    fn drain(&mut self, out: &mut Output) -> Result<usize>;
    /// The service's topic.
    fn name(&self) -> &'static str;
    /// What arrived on it so far.
    fn stats(&self) -> &SeqStats;
}

/// A [`Tap`] for one service of the registry, carrying `M`.
struct TopicTap<M: Message> {
    name: &'static str,
    subscriber: Subscriber<M>,
    channel: u16,
    stats: SeqStats,
}

impl<M: Message> Tap for TopicTap<M> {
    fn drain(&mut self, out: &mut Output) -> Result<usize> {
        let mut n = 0;
        while let Some(msg) = self.subscriber.receive()? {
            match msg.seq() {
                Some(seq) if !self.stats.see(seq) => continue,
                Some(_) => {}
                None => self.stats.received += 1,
            }
            out.buf = msg.to_json_vec();
            let stamp = msg.stamp_ns();
            out.write_buf(self.channel, stamp)?;
            out.derived(&msg as &dyn Any, stamp)?;
            n += 1;
        }
        Ok(n)
    }

    fn name(&self) -> &'static str {
        self.name
    }

    fn stats(&self) -> &SeqStats {
        &self.stats
    }
}

/// Opens a [`TopicTap`] and its MCAP channel for every recorded service of the registry.
struct OpenTaps<'a> {
    node: &'a Node,
    out: &'a mut crate::McapWriter,
    taps: Vec<Box<dyn Tap>>,
    failed: Option<anyhow::Error>,
}

impl TopicVisitor for OpenTaps<'_> {
    fn visit<M: Message>(&mut self, spec: &'static Spec) {
        if self.failed.is_some() || crate::topic::NOT_RECORDED.contains(&spec.name) {
            return;
        }
        match self.open::<M>(spec) {
            Ok(tap) => self.taps.push(tap),
            Err(e) => self.failed = Some(e),
        }
    }
}

impl OpenTaps<'_> {
    /// The tap of `spec`. Each schema is named after the registry's message type
    /// ("isochron::RobotState" → "isochron.RobotState").
    fn open<M: Message>(&mut self, spec: &'static Spec) -> Result<Box<dyn Tap>> {
        let schema = crate::json_schema::<M>();
        let id = self.out.add_schema(&spec.type_name.replace("::", "."), "jsonschema", &schema)?;
        let channel = self.out.add_channel(id, spec.name, "json", &BTreeMap::new())?;
        let subscriber = self.node.topic::<M>(spec.name)?.subscriber()?;
        Ok(Box::new(TopicTap { name: spec.name, subscriber, channel, stats: SeqStats::default() }))
    }
}

/// The MCAP file being written, and what the recorder derives from the messages: the tool's
/// frame and the paths for Foxglove's 3D panel.
struct Output {
    out: crate::McapWriter,
    path: PathBuf,
    /// Turns the senders' stamps into Unix time.
    unix: clock::UnixOffset,
    buf: Vec<u8>,
    /// `/tf`: the tool's frame, `foxglove.FrameTransforms` ([`crate::frames`]).
    tf: u16,
    /// `/isochron/paths`: the tool's and the desired path, `foxglove.SceneUpdate`.
    paths: u16,
    /// Which states' tool frames go on `/tf`.
    tf_every: crate::frames::Every50Hz,
    /// The paths on `/isochron/paths`.
    paths_drawn: crate::frames::Paths,
}

impl Output {
    /// A sender's CLOCK_MONOTONIC stamp on the Unix clock (`log_time` for none).
    fn publish_time(&self, stamp_ns: Option<u64>, log_time: u64) -> u64 {
        match stamp_ns {
            Some(s) if s > 0 => self.unix.unix_ns(s),
            _ => log_time,
        }
    }

    /// Writes `self.buf` as one message.
    fn write_buf(&mut self, channel: u16, stamp_ns: Option<u64>) -> Result<()> {
        let log_time = clock::unix_now_ns();
        let publish_time = self.publish_time(stamp_ns, log_time);
        self.out
            .write_to_known_channel(
                &MessageHeader { channel_id: channel, sequence: 0, log_time, publish_time },
                &self.buf,
            )
            .with_context(|| format!("cannot write to {}", self.path.display()))?;
        Ok(())
    }

    /// The tool's frame and the paths, from the states and ticks written.
    fn derived(&mut self, msg: &dyn Any, stamp_ns: Option<u64>) -> Result<()> {
        let t = self.publish_time(stamp_ns, clock::unix_now_ns());
        if let Some(s) = msg.downcast_ref::<RobotState>() {
            if self.tf_every.due(t) {
                crate::frames::encode(&crate::frames::tool_transform(s, t), &mut self.buf);
                self.write_buf(self.tf, stamp_ns)?;
            }
            self.paths_drawn.state(s, t);
            if let Some(scene) = self.paths_drawn.due(t) {
                crate::frames::encode(&scene, &mut self.buf);
                self.write_buf(self.paths, stamp_ns)?;
            }
        } else if let Some(r) = msg.downcast_ref::<TickRecord>() {
            self.paths_drawn.tick(r, t);
        }
        Ok(())
    }
}

/// Records every service of one namespace into one MCAP file.
///
/// Its shared-memory ports belong to the thread that opened it: create, poll and finish it on
/// one thread ([`record`] does all three).
pub struct Recorder {
    _node: Node,
    taps: Vec<Box<dyn Tap>>,
    /// How far this recorder has written, for a lockstep robot to wait on.
    progress: Publisher<RecordProgress>,
    out: Output,
    started: Instant,
    /// When `recorder/progress` was last sent.
    progress_sent: Instant,
    /// When the file was last committed.
    committed: Instant,
}

/// How often the recorder commits the file (whole chunks and a provisional end, synced to the
/// disk): what a kill or a power cut may lose.
pub const COMMIT_EVERY: Duration = Duration::from_secs(1);

impl Recorder {
    /// Subscribes to every recorded service of `namespace` (creating those not yet open) and
    /// starts `path`.
    pub fn create(path: &Path, namespace: &str) -> Result<Self> {
        let node = Node::in_namespace(namespace, &format!("isochron-record-{}", std::process::id()))?;
        let mut out = crate::create_mcap(path, "")?;
        let mut open = OpenTaps { node: &node, out: &mut out, taps: Vec::new(), failed: None };
        ipc_types::service::for_each_topic(&mut open);
        let OpenTaps { taps, failed, .. } = open;
        if let Some(e) = failed {
            return Err(e);
        }
        let mut protobuf = |topic: &str, schema: foxglove::Schema| -> Result<u16> {
            let id = out.add_schema(&schema.name, &schema.encoding, &schema.data)?;
            Ok(out.add_channel(id, topic, "protobuf", &BTreeMap::new())?)
        };
        let tf = protobuf(crate::frames::TF_TOPIC, crate::frames::tf_schema())?;
        let paths = protobuf(crate::frames::PATHS_TOPIC, crate::frames::paths_schema())?;
        // A complete (empty) recording from the start: a kill before the first message leaves
        // a file that opens.
        out.flush().with_context(|| format!("cannot write {}", path.display()))?;
        Ok(Self {
            progress: node.record_progress()?.publisher()?,
            _node: node,
            taps,
            out: Output {
                out,
                path: path.to_path_buf(),
                unix: clock::UnixOffset::now(),
                buf: Vec::with_capacity(4096),
                tf,
                paths,
                tf_every: Default::default(),
                paths_drawn: Default::default(),
            },
            started: Instant::now(),
            progress_sent: Instant::now(),
            committed: Instant::now(),
        })
    }

    /// The first state seq not yet written.
    fn next_state_seq(&self) -> u64 {
        let states = self.taps.iter().find(|t| t.name() == crate::topic::STATE);
        states.and_then(|t| t.stats().last).map_or(0, |l| l + 1)
    }

    /// Says how far this recorder has written: after a batch of states, and at least every
    /// tenth of [`ipc_types::service::RECORD_SILENCE`], so that a lockstep robot knows it is
    /// there before it falls behind.
    fn send_progress(&mut self, wrote_states: bool, finished: bool) -> Result<()> {
        if wrote_states || finished || self.progress_sent.elapsed() >= ipc_types::service::RECORD_SILENCE / 10 {
            self.progress.send(RecordProgress::now(self.next_state_seq(), finished))?;
            self.progress_sent = Instant::now();
        }
        Ok(())
    }

    /// Writes everything waiting on every service; returns how many messages it wrote.
    pub fn poll(&mut self) -> Result<usize> {
        let next_before = self.next_state_seq();
        let mut n = 0;
        // In the registry's order: the states first, then the targets and ticks that answer
        // them, each service in its own order.
        for tap in &mut self.taps {
            n += tap.drain(&mut self.out)?;
        }
        self.send_progress(self.next_state_seq() != next_before, false)?;
        if self.committed.elapsed() >= COMMIT_EVERY {
            self.commit()?;
        }
        Ok(n)
    }

    /// Puts everything written so far on the disk as a complete file.
    fn commit(&mut self) -> Result<()> {
        self.committed = Instant::now();
        let seconds = self.started.elapsed().as_secs_f64();
        self.out.out.flush().with_context(|| {
            format!(
                "cannot write {} (the recording stops here; the file holds what was written until the last \
                 commit, at most {} s before {seconds:.1} s)",
                self.out.path.display(),
                COMMIT_EVERY.as_secs_f64()
            )
        })
    }

    /// Writes what is still waiting, the losses as metadata, and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary> {
        self.poll()?;
        self.send_progress(false, true)?;
        let summary = RecordingSummary {
            topics: self.taps.iter().map(|t| (t.name().to_string(), t.stats().clone())).collect(),
            seconds: self.started.elapsed().as_secs_f64(),
        };
        let json = serde_json::to_string(&summary)?;
        let metadata = BTreeMap::from([
            ("summary".to_string(), json),
            ("lost".to_string(), summary.lost().to_string()),
            ("clock".to_string(), "log and publish times: Unix ns (publish: the sender's CLOCK_MONOTONIC stamp shifted by the offset at start)".to_string()),
        ]);
        self.out.out.write_metadata(&Metadata { name: crate::METADATA.into(), metadata })?;
        crate::finish_mcap(self.out.out, &self.out.path)?;
        Ok(summary)
    }
}

/// How long [`record`] sleeps when nothing is waiting: far below what the smallest buffer
/// (64 commands) or [`ipc_types::ports::RECORD_BUFFER`] samples at 1 kHz needs.
const IDLE_SLEEP: Duration = Duration::from_micros(500);

/// Records `namespace` into `path` until `stop` is set or `duration` has passed; `ready` is
/// called once every service is subscribed (start the peers after it, to record their first
/// messages).
pub fn record(
    path: &Path,
    namespace: &str,
    duration: Option<Duration>,
    stop: &AtomicBool,
    ready: impl FnOnce(),
) -> Result<RecordingSummary> {
    let mut rec = Recorder::create(path, namespace)?;
    ready();
    let start = Instant::now();
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| start.elapsed() < d) {
        if rec.poll()? == 0 {
            std::thread::sleep(IDLE_SLEEP);
        }
    }
    rec.finish()
}

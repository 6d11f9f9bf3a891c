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
//! A lockstep robot runs far faster than real time, and a recorder that the kernel leaves
//! unscheduled for a fraction of a second would fall more than its buffer behind. So the
//! recorder publishes how far it has written on `recorder/progress` ([`RecordProgress`]), and
//! a lockstep robot keeps within [`ipc_types::service::RECORD_LEAD`] states of it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ipc_types::ports::{Node, Publisher, Receiver, Subscriber};
use ipc_types::{
    CommandRecord, PdTarget, RecordProgress, RobotState, RunManifest, SimCommand, Telemetry, TickRecord, clock,
};
use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;

use crate::schema::{CommandMsg, ManifestMsg, SimCommandMsg, StateMsg, TargetMsg, TelemetryMsg, TickMsg, schema_of};
use crate::topic;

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
    fn see(&mut self, seq: u64) -> bool {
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
    /// `robot/state`.
    pub states: SeqStats,
    /// `robot/target`.
    pub targets: SeqStats,
    /// `controller/ticks`.
    pub ticks: SeqStats,
    /// `control/log`.
    pub commands: SeqStats,
    /// `telemetry` messages written.
    pub telemetry: u64,
    /// `sim/command` messages written.
    pub sim_commands: u64,
    /// `controller/manifest` messages written.
    pub manifests: u64,
    /// Wall-clock seconds recorded.
    pub seconds: f64,
}

impl RecordingSummary {
    /// Messages lost over every sequenced service.
    pub fn lost(&self) -> u64 {
        self.states.lost + self.targets.lost + self.ticks.lost + self.commands.lost
    }

    /// One line per service, for the terminal.
    pub fn table(&self) -> String {
        let row = |name: &str, s: &SeqStats| {
            format!(
                "  {name:<20} {:>8} written, {:>4} lost, {:>4} repeats (seq {}–{})\n",
                s.received,
                s.lost,
                s.repeats,
                s.first.map(|v| v.to_string()).unwrap_or_else(|| "-".into()),
                s.last.map(|v| v.to_string()).unwrap_or_else(|| "-".into())
            )
        };
        row(topic::STATE, &self.states)
            + &row(topic::TARGET, &self.targets)
            + &row(topic::TICKS, &self.ticks)
            + &row(topic::CONTROL_LOG, &self.commands)
            + &format!(
                "  {:<20} {:>8} written\n  {:<20} {:>8} written\n  {:<20} {:>8} written",
                topic::TELEMETRY,
                self.telemetry,
                topic::SIM_COMMAND,
                self.sim_commands,
                topic::MANIFEST,
                self.manifests
            )
    }
}

/// The MCAP channel ids of the services.
struct Channels {
    state: u16,
    target: u16,
    ticks: u16,
    telemetry: u16,
    sim_command: u16,
    control_log: u16,
    manifest: u16,
    /// The tool's frame, `foxglove.FrameTransforms` ([`crate::frames`]).
    tf: u16,
    /// The tool's and the desired path, `foxglove.SceneUpdate`.
    paths: u16,
}

/// The subscriptions, one per service.
struct Subscriptions {
    _node: Node,
    states: Receiver<RobotState>,
    targets: Receiver<PdTarget>,
    ticks: Subscriber<TickRecord>,
    telemetry: Subscriber<Telemetry>,
    sim_commands: Subscriber<SimCommand>,
    control_log: Subscriber<CommandRecord>,
    manifest: Subscriber<RunManifest>,
    /// How far this recorder has written, for a lockstep robot to wait on.
    progress: Publisher<RecordProgress>,
}

/// Records every service of one namespace into one MCAP file.
///
/// Its shared-memory ports belong to the thread that opened it: create, poll and finish it on
/// one thread ([`record`] does all three).
pub struct Recorder {
    subs: Subscriptions,
    out: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: Channels,
    summary: RecordingSummary,
    /// Turns the senders' stamps into Unix time.
    unix: clock::UnixOffset,
    started: Instant,
    buf: Vec<u8>,
    /// Which states' tool frames go on `/tf`.
    tf_every: crate::frames::Every50Hz,
    /// The paths on `/isochron/paths`.
    paths: crate::frames::Paths,
    /// When `recorder/progress` was last sent.
    progress_sent: Instant,
}

impl Recorder {
    /// Subscribes to every service of `namespace` (creating those not yet open) and starts
    /// `path`.
    pub fn create(path: &Path, namespace: &str) -> Result<Self> {
        let node = Node::in_namespace(namespace, &format!("isochron-record-{}", std::process::id()))?;
        let subs = Subscriptions {
            states: node.robot_state()?.recording_receiver()?,
            targets: node.pd_target()?.recording_receiver()?,
            ticks: node.ticks()?.subscriber()?,
            telemetry: node.telemetry()?.subscriber()?,
            sim_commands: node.sim_commands()?.subscriber()?,
            control_log: node.control_log()?.subscriber()?,
            manifest: node.manifest()?.subscriber()?,
            progress: node.record_progress()?.publisher()?,
            _node: node,
        };
        let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut out = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("isochron-record ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .with_context(|| format!("cannot start the MCAP file {}", path.display()))?;
        // Each schema is named after the registry's message type ("isochron::RobotState" →
        // "isochron.RobotState").
        let mut channel = |topic: &str, schema: Vec<u8>| -> Result<u16> {
            let schema_name = ipc_types::service::spec(topic).type_name.replace("::", ".");
            let id = out.add_schema(&schema_name, "jsonschema", &schema)?;
            Ok(out.add_channel(id, topic, "json", &BTreeMap::new())?)
        };
        let channels = Channels {
            state: channel(topic::STATE, schema_of::<StateMsg>())?,
            target: channel(topic::TARGET, schema_of::<TargetMsg>())?,
            ticks: channel(topic::TICKS, schema_of::<TickMsg>())?,
            telemetry: channel(topic::TELEMETRY, schema_of::<TelemetryMsg>())?,
            sim_command: channel(topic::SIM_COMMAND, schema_of::<SimCommandMsg>())?,
            control_log: channel(topic::CONTROL_LOG, schema_of::<CommandMsg>())?,
            manifest: channel(topic::MANIFEST, schema_of::<ManifestMsg>())?,
            tf: {
                let schema = crate::frames::tf_schema();
                let id = out.add_schema(&schema.name, &schema.encoding, &schema.data)?;
                out.add_channel(id, crate::frames::TF_TOPIC, "protobuf", &BTreeMap::new())?
            },
            paths: {
                let schema = crate::frames::paths_schema();
                let id = out.add_schema(&schema.name, &schema.encoding, &schema.data)?;
                out.add_channel(id, crate::frames::PATHS_TOPIC, "protobuf", &BTreeMap::new())?
            },
        };
        Ok(Self {
            subs,
            out,
            path: path.to_path_buf(),
            channels,
            summary: RecordingSummary::default(),
            unix: clock::UnixOffset::now(),
            started: Instant::now(),
            buf: Vec::with_capacity(4096),
            tf_every: Default::default(),
            paths: Default::default(),
            progress_sent: Instant::now(),
        })
    }

    /// A sender's CLOCK_MONOTONIC stamp on the Unix clock (`log_time` for none).
    fn publish_time(&self, stamp_ns: Option<u64>, log_time: u64) -> u64 {
        match stamp_ns {
            Some(s) if s > 0 => self.unix.unix_ns(s),
            _ => log_time,
        }
    }

    fn write<T: Serialize>(&mut self, channel: u16, stamp_ns: Option<u64>, msg: &T) -> Result<()> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
        self.write_buf(channel, stamp_ns)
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

    /// The first state seq not yet written.
    fn next_state_seq(&self) -> u64 {
        self.summary.states.last.map_or(0, |l| l + 1)
    }

    /// Says how far this recorder has written: after a batch of states, and at least every
    /// tenth of [`ipc_types::service::RECORD_SILENCE`], so that a lockstep robot knows it is
    /// there before it falls behind.
    fn send_progress(&mut self, wrote_states: bool, finished: bool) -> Result<()> {
        if wrote_states || finished || self.progress_sent.elapsed() >= ipc_types::service::RECORD_SILENCE / 10 {
            self.subs.progress.send(RecordProgress::now(self.next_state_seq(), finished))?;
            self.progress_sent = Instant::now();
        }
        Ok(())
    }

    /// Writes everything waiting on every service; returns how many messages it wrote.
    pub fn poll(&mut self) -> Result<usize> {
        let mut n = 0;
        let states_before = self.summary.states.received;
        while let Some(s) = self.subs.states.receive()? {
            if self.summary.states.see(s.seq) {
                self.write(self.channels.state, Some(s.stamp_ns), &StateMsg::from(&s))?;
                n += 1;
                let t = self.publish_time(Some(s.stamp_ns), clock::unix_now_ns());
                if self.tf_every.due(t) {
                    crate::frames::encode(&crate::frames::tool_transform(&s, t), &mut self.buf);
                    self.write_buf(self.channels.tf, Some(s.stamp_ns))?;
                }
                self.paths.state(&s, t);
                if let Some(scene) = self.paths.due(t) {
                    crate::frames::encode(&scene, &mut self.buf);
                    self.write_buf(self.channels.paths, Some(s.stamp_ns))?;
                }
            }
        }
        while let Some(t) = self.subs.targets.receive()? {
            if self.summary.targets.see(t.seq) {
                self.write(self.channels.target, Some(t.stamp_ns), &TargetMsg::from(&t))?;
                n += 1;
            }
        }
        while let Some(r) = self.subs.ticks.receive()? {
            if self.summary.ticks.see(r.seq) {
                self.write(self.channels.ticks, Some(r.stamp_ns), &TickMsg::from(&r))?;
                self.paths.tick(&r, self.publish_time(Some(r.stamp_ns), clock::unix_now_ns()));
                n += 1;
            }
        }
        while let Some(c) = self.subs.control_log.receive()? {
            if self.summary.commands.see(c.seq) {
                self.write(self.channels.control_log, Some(c.stamp_ns), &CommandMsg::from(&c))?;
                n += 1;
            }
        }
        while let Some(t) = self.subs.telemetry.receive()? {
            self.summary.telemetry += 1;
            self.write(self.channels.telemetry, None, &TelemetryMsg::from(&t))?;
            n += 1;
        }
        while let Some(c) = self.subs.sim_commands.receive()? {
            self.summary.sim_commands += 1;
            self.write(self.channels.sim_command, None, &SimCommandMsg::from(&c))?;
            n += 1;
        }
        while let Some(m) = self.subs.manifest.receive()? {
            self.summary.manifests += 1;
            self.write(self.channels.manifest, Some(m.started_ns), &ManifestMsg::from(&m))?;
            n += 1;
        }
        // The targets and ticks of those states are written too (drained above, each in order).
        self.send_progress(self.summary.states.received > states_before, false)?;
        Ok(n)
    }

    /// Writes what is still waiting, the losses as metadata, and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary> {
        self.poll()?;
        self.send_progress(false, true)?;
        self.summary.seconds = self.started.elapsed().as_secs_f64();
        let json = serde_json::to_string(&self.summary)?;
        let metadata = BTreeMap::from([
            ("summary".to_string(), json),
            ("lost".to_string(), self.summary.lost().to_string()),
            ("clock".to_string(), "log and publish times: Unix ns (publish: the sender's CLOCK_MONOTONIC stamp shifted by the offset at start)".to_string()),
        ]);
        self.out.write_metadata(&Metadata { name: crate::METADATA.into(), metadata })?;
        self.out.finish().with_context(|| format!("cannot finish {}", self.path.display()))?;
        Ok(self.summary)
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

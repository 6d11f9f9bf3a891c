//! `isochronctl view`: the live run in Foxglove, served over the Foxglove WebSocket protocol with
//! the official SDK.
//!
//! The recorder's channels, with the same topics, JSON and JSON Schemas as `isochronctl record`
//! writes (so one Foxglove layout opens both a live run and a recording): `robot/state`,
//! `controller/ticks`, `telemetry`, and `/tf` ([`isochron_record::frames`]: `world` → `tool` at 50 Hz). For the 3D
//! panel, also `/isochron/paths`
//! (`foxglove.SceneUpdate`, 5 Hz: the tool's path and the desired one over the last
//! [`PATH_SECONDS`], the desired one from the ticks' first three observables, the tool's or the
//! rod head's position).

use std::collections::VecDeque;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context as _, Result};
use clap::Args;
use foxglove::messages::{Color, FrameTransforms, LinePrimitive, Point3, SceneEntity, SceneUpdate};
use foxglove::{Channel, ChannelBuilder, PartialMetadata, RawChannel, Schema};
use ipc_types::ports::{Node, Receiver, Subscriber};
use ipc_types::{RobotState, Telemetry, TickRecord, clock};
use isochron_record::frames::{Every50Hz, TF_TOPIC, WORLD_FRAME, timestamp, tool_transform};
use isochron_record::schema::{StateMsg, TelemetryMsg, TickMsg, schema_of};
use isochron_record::topic;

/// How much of the tool's and the desired path `/isochron/paths` draws: one period of the
/// shipped figure-eight.
pub const PATH_SECONDS: f64 = 5.0;

#[derive(Args)]
pub struct ViewArgs {
    /// Address to serve on (Foxglove's default connection is ws://localhost:8765).
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Port (0: any free port, printed at start).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// Stop after this many seconds (default: until SIGINT or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
}

fn unix_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// A JSON channel as the recorder writes it: its topic, the registry's type name, the schema.
fn json_channel(ctx: &Arc<foxglove::Context>, topic: &str, schema: Vec<u8>) -> Result<Arc<RawChannel>> {
    let name = ipc_types::service::spec(topic).type_name.replace("::", ".");
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(name, "jsonschema", schema))
        .build_raw()
        .with_context(|| format!("cannot open the Foxglove channel {topic}"))
}

/// The iceoryx2 subscriptions, the Foxglove channels, and the paths drawn.
struct Live {
    _node: Node,
    states: Receiver<RobotState>,
    ticks: Subscriber<TickRecord>,
    telemetry: Subscriber<Telemetry>,
    state_ch: Arc<RawChannel>,
    tick_ch: Arc<RawChannel>,
    telemetry_ch: Arc<RawChannel>,
    tf: Channel<FrameTransforms>,
    paths: Channel<SceneUpdate>,
    /// Unix time minus CLOCK_MONOTONIC, ns.
    offset_ns: i128,
    tool_path: VecDeque<(u64, [f64; 3])>,
    desired_path: VecDeque<(u64, [f64; 3])>,
    tf_every: Every50Hz,
    last_paths: Instant,
    sent: [u64; 5],
    buf: Vec<u8>,
}

impl Live {
    fn open(ctx: &Arc<foxglove::Context>) -> Result<Self> {
        let node = Node::new(&format!("isochronctl-view-{}", std::process::id()))?;
        Ok(Self {
            states: node.robot_state()?.recording_receiver()?,
            ticks: node.ticks()?.subscriber()?,
            telemetry: node.telemetry()?.subscriber()?,
            _node: node,
            state_ch: json_channel(ctx, topic::STATE, schema_of::<StateMsg>())?,
            tick_ch: json_channel(ctx, topic::TICKS, schema_of::<TickMsg>())?,
            telemetry_ch: json_channel(ctx, topic::TELEMETRY, schema_of::<TelemetryMsg>())?,
            tf: ChannelBuilder::new(TF_TOPIC).context(ctx).build(),
            paths: ChannelBuilder::new("/isochron/paths").context(ctx).build(),
            offset_ns: unix_ns() as i128 - clock::now_ns() as i128,
            tool_path: VecDeque::new(),
            desired_path: VecDeque::new(),
            tf_every: Every50Hz::default(),
            last_paths: Instant::now(),
            sent: [0; 5],
            buf: Vec::with_capacity(4096),
        })
    }

    /// A sender's CLOCK_MONOTONIC stamp on the Unix clock (now for none).
    fn unix(&self, stamp_ns: u64) -> u64 {
        if stamp_ns == 0 { unix_ns() } else { (stamp_ns as i128 + self.offset_ns).max(0) as u64 }
    }

    fn json(buf: &mut Vec<u8>, ch: &RawChannel, msg: &impl serde::Serialize, log_time: u64) -> Result<()> {
        buf.clear();
        serde_json::to_writer(&mut *buf, msg)?;
        ch.log_with_meta(buf, PartialMetadata::with_log_time(log_time));
        Ok(())
    }

    /// Forwards everything waiting; returns how many messages arrived.
    fn poll(&mut self) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.states.receive()? {
            n += 1;
            let t = self.unix(s.stamp_ns);
            Self::json(&mut self.buf, &self.state_ch, &StateMsg::from(&s), t)?;
            self.sent[0] += 1;
            push(&mut self.tool_path, t, s.tool_pos);
            if self.tf_every.due(t) {
                self.tf.log_with_time(&tool_transform(&s, t), t);
                self.sent[3] += 1;
            }
        }
        while let Some(r) = self.ticks.receive()? {
            n += 1;
            let t = self.unix(r.stamp_ns);
            Self::json(&mut self.buf, &self.tick_ch, &TickMsg::from(&r), t)?;
            self.sent[1] += 1;
            let d = &r.desired;
            if r.obs_dim >= 3 && d[..3].iter().all(|v| v.is_finite()) {
                push(&mut self.desired_path, t, [d[0], d[1], d[2]]);
            }
        }
        while let Some(m) = self.telemetry.receive()? {
            n += 1;
            Self::json(&mut self.buf, &self.telemetry_ch, &TelemetryMsg::from(&m), unix_ns())?;
            self.sent[2] += 1;
        }
        if self.last_paths.elapsed() >= Duration::from_millis(200) {
            self.last_paths = Instant::now();
            let now = unix_ns();
            let entities = [("tool", &self.tool_path, orange()), ("desired", &self.desired_path, blue())]
                .into_iter()
                .map(|(id, path, color)| line_entity(id, path, color, now))
                .collect();
            self.paths.log_with_time(&SceneUpdate { deletions: vec![], entities }, now);
            self.sent[4] += 1;
        }
        Ok(n)
    }
}

/// Appends a point and drops those older than [`PATH_SECONDS`].
fn push(path: &mut VecDeque<(u64, [f64; 3])>, t: u64, p: [f64; 3]) {
    path.push_back((t, p));
    let horizon = (PATH_SECONDS * 1e9) as u64;
    while path.front().is_some_and(|(t0, _)| t0 + horizon < t) {
        path.pop_front();
    }
}

fn orange() -> Color {
    Color { r: 1.0, g: 0.55, b: 0.1, a: 1.0 }
}

fn blue() -> Color {
    Color { r: 0.2, g: 0.5, b: 1.0, a: 1.0 }
}

fn line_entity(id: &str, path: &VecDeque<(u64, [f64; 3])>, color: Color, now: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(now)),
        frame_id: WORLD_FRAME.into(),
        id: id.into(),
        lines: vec![LinePrimitive {
            // A line strip, 2 px whatever the zoom.
            r#type: 0,
            thickness: 2.0,
            scale_invariant: true,
            points: path.iter().map(|(_, [x, y, z])| Point3 { x: *x, y: *y, z: *z }).collect(),
            color: Some(color),
            ..Default::default()
        }],
        ..Default::default()
    }
}

pub fn view(a: &ViewArgs) -> Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    let ctx = foxglove::Context::new();
    let server = foxglove::WebSocketServer::new()
        .name("isochron")
        .bind(a.host.clone(), a.port)
        .context(&ctx)
        .start_blocking()
        .with_context(|| format!("cannot serve on {}:{}", a.host, a.port))?;
    let mut live = Live::open(&ctx)?;
    eprintln!(
        "serving namespace '{}' on ws://{}:{} (in Foxglove: Open connection; Ctrl-C stops)",
        ipc_types::service::namespace(),
        a.host,
        server.port()
    );
    let started = Instant::now();
    let limit = a.duration.map(Duration::from_secs_f64);
    while !stop.load(Ordering::Relaxed) && limit.is_none_or(|d| started.elapsed() < d) {
        if live.poll()? == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    server.stop().wait_blocking();
    let [states, ticks, telemetry, tf, paths] = live.sent;
    println!(
        "served {:.1} s: {states} states, {ticks} ticks, {telemetry} telemetry, {tf} transforms, {paths} path updates",
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every message path of the shipped Foxglove layout names a channel the view serves (and a
    /// recording holds) and a field of that channel's schema.
    #[test]
    fn the_shipped_layout_names_served_channels_and_their_fields() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/foxglove/isochron-layout.json");
        let layout: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let schemas = [
            (topic::STATE, schema_of::<StateMsg>()),
            (topic::TICKS, schema_of::<TickMsg>()),
            (topic::TELEMETRY, schema_of::<TelemetryMsg>()),
        ];
        let field_of = |topic: &str, field: &str| {
            let (_, schema) =
                schemas.iter().find(|(t, _)| *t == topic).unwrap_or_else(|| panic!("{topic} is not served"));
            let schema: serde_json::Value = serde_json::from_slice(schema).unwrap();
            assert!(schema["properties"].get(field).is_some(), "{topic} has no field {field}");
        };
        let mut paths = 0;
        for (id, panel) in layout["configById"].as_object().unwrap() {
            for p in panel["paths"].as_array().into_iter().flatten() {
                let value = p["value"].as_str().unwrap();
                let (topic, rest) = value.split_once('.').unwrap_or_else(|| panic!("{id}: {value}"));
                field_of(topic, rest.split(['[', '.']).next().unwrap());
                paths += 1;
            }
            if let Some(topic) = panel["topicPath"].as_str() {
                assert!(schemas.iter().any(|(t, _)| *t == topic), "{id}: {topic} is not served");
            }
            for topic in panel["topics"].as_object().into_iter().flat_map(|t| t.keys()) {
                assert_eq!(topic, "/isochron/paths", "{id}: {topic} is not served");
            }
        }
        assert!(paths >= 5, "the layout plots {paths} paths");
    }
}

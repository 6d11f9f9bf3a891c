//! `isochronctl view`: the live run in Foxglove, served over the Foxglove WebSocket protocol with
//! the official SDK.
//!
//! The recorder's channels, with the same topics, JSON and JSON Schemas as `isochronctl record`
//! writes (so one Foxglove layout opens both a live run and a recording): `robot/state`,
//! `controller/ticks`, `telemetry`, and for the 3D panel `/tf` and `/isochron/paths`
//! ([`isochron_record::frames`]: the tool's frame at 50 Hz, its path and the desired one at 5 Hz).
//!
//! Clients that offer either name of the protocol join ([`subprotocol`]).

pub mod subprotocol;

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use clap::Args;
use foxglove::messages::{FrameTransforms, SceneUpdate};
use foxglove::{Channel, ChannelBuilder, PartialMetadata, RawChannel, Schema};
use ipc_types::ports::{Node, Receiver, Subscriber};
use ipc_types::{Message, RobotState, Telemetry, TickRecord, clock};
use isochron_record::frames::{Every50Hz, PATHS_TOPIC, Paths, TF_TOPIC, tool_transform};
use isochron_record::{json_schema, topic};

#[derive(Args)]
pub struct ViewArgs {
    /// Address to serve on (Foxglove's default connection is ws://localhost:8765).
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Port (0: any free port, printed at start).
    #[arg(long, default_value_t = 8765, allow_negative_numbers = true)]
    pub port: u16,
    /// Stop after this long: a duration (60s, 10min, 1.5), at most 1e6 s; default: until
    /// SIGINT or SIGTERM.
    #[arg(long, value_parser = ipc_types::cli::seconds, allow_negative_numbers = true)]
    pub duration: Option<f64>,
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

/// Messages served, per channel.
#[derive(Debug, Default, Clone, Copy)]
struct Served {
    states: u64,
    ticks: u64,
    telemetry: u64,
    transforms: u64,
    paths: u64,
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
    /// Turns the senders' stamps into Unix time.
    unix: clock::UnixOffset,
    paths_drawn: Paths,
    tf_every: Every50Hz,
    sent: Served,
}

impl Live {
    fn open(ctx: &Arc<foxglove::Context>) -> Result<Self> {
        let node = Node::new(&format!("isochronctl-view-{}", std::process::id()))?;
        Ok(Self {
            states: node.robot_state()?.recording_receiver()?,
            ticks: node.ticks()?.subscriber()?,
            telemetry: node.telemetry()?.subscriber()?,
            _node: node,
            state_ch: json_channel(ctx, topic::STATE, json_schema::<RobotState>())?,
            tick_ch: json_channel(ctx, topic::TICKS, json_schema::<TickRecord>())?,
            telemetry_ch: json_channel(ctx, topic::TELEMETRY, json_schema::<Telemetry>())?,
            tf: ChannelBuilder::new(TF_TOPIC).context(ctx).build(),
            paths: ChannelBuilder::new(PATHS_TOPIC).context(ctx).build(),
            unix: clock::UnixOffset::now(),
            paths_drawn: Paths::default(),
            tf_every: Every50Hz::default(),
            sent: Served::default(),
        })
    }

    /// `msg` in its JSON form (the recording's) on `ch`.
    fn json(ch: &RawChannel, msg: &impl Message, log_time: u64) {
        ch.log_with_meta(&msg.to_json_vec(), PartialMetadata::with_log_time(log_time));
    }

    /// Forwards everything waiting; returns how many messages arrived.
    fn poll(&mut self) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.states.receive()? {
            n += 1;
            let t = self.unix.unix_ns_or_now(s.stamp_ns);
            Self::json(&self.state_ch, &s, t);
            self.sent.states += 1;
            self.paths_drawn.state(&s, t);
            if self.tf_every.due(t) {
                self.tf.log_with_time(&tool_transform(&s, t), t);
                self.sent.transforms += 1;
            }
        }
        while let Some(r) = self.ticks.receive()? {
            n += 1;
            let t = self.unix.unix_ns_or_now(r.stamp_ns);
            Self::json(&self.tick_ch, &r, t);
            self.sent.ticks += 1;
            self.paths_drawn.tick(&r, t);
        }
        while let Some(m) = self.telemetry.receive()? {
            n += 1;
            Self::json(&self.telemetry_ch, &m, clock::unix_now_ns());
            self.sent.telemetry += 1;
        }
        let now = clock::unix_now_ns();
        if let Some(scene) = self.paths_drawn.due(now) {
            self.paths.log_with_time(&scene, now);
            self.sent.paths += 1;
        }
        Ok(n)
    }
}

pub fn view(a: &ViewArgs) -> Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    // The clients' port is the front's ([`subprotocol`]); the SDK's server listens on loopback
    // behind it.
    let front = std::net::TcpListener::bind((a.host.as_str(), a.port))
        .with_context(|| format!("cannot serve on {}:{}", a.host, a.port))?;
    let port = front.local_addr().context("the view's address")?.port();
    let ctx = foxglove::Context::new();
    let server = foxglove::WebSocketServer::new()
        .name("isochron")
        .bind("127.0.0.1", 0)
        .context(&ctx)
        .start_blocking()
        .context("cannot start the Foxglove server on loopback")?;
    let upstream = std::net::SocketAddr::from(([127, 0, 0, 1], server.port()));
    let front = subprotocol::serve(front, upstream, stop.clone())?;
    let mut live = Live::open(&ctx)?;
    eprintln!(
        "serving namespace '{}' on ws://{}:{port} (in Foxglove: Open connection; Ctrl-C stops)",
        ipc_types::service::namespace(),
        a.host,
    );
    let started = Instant::now();
    let limit = a.duration.map(Duration::from_secs_f64);
    while !stop.load(Ordering::Relaxed) && limit.is_none_or(|d| started.elapsed() < d) {
        if live.poll()? == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    stop.store(true, Ordering::Relaxed);
    if front.join().is_err() {
        eprintln!("isochronctl view: the listener thread panicked");
    }
    server.stop().wait_blocking();
    let Served { states, ticks, telemetry, transforms: tf, paths } = live.sent;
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
            (topic::STATE, json_schema::<RobotState>()),
            (topic::TICKS, json_schema::<TickRecord>()),
            (topic::TELEMETRY, json_schema::<Telemetry>()),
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
                assert_eq!(topic, PATHS_TOPIC, "{id}: {topic} is not served");
            }
        }
        assert!(paths >= 5, "the layout plots {paths} paths");
    }
}

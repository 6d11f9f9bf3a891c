//! The tool's frame and paths in Foxglove's well-known schemas (protobuf), for Foxglove's 3D
//! panel: the frame (`foxglove.FrameTransforms`) on [`TF_TOPIC`] at 50 Hz and the tool's and the
//! desired path (`foxglove.SceneUpdate`) on [`PATHS_TOPIC`] at 5 Hz, written into every
//! recording and served live by `isochronctl view`, so that one layout
//! (config/foxglove/isochron-layout.json) opens both.

use std::collections::VecDeque;

use foxglove::Encode;
use foxglove::messages::{
    Color, FrameTransform, FrameTransforms, LinePrimitive, Point3, Quaternion, SceneEntity, SceneUpdate, Timestamp,
    Vector3,
};
use ipc_types::{RobotState, TickRecord};

/// The topic of the transforms, as ROS and Foxglove name it.
pub const TF_TOPIC: &str = "/tf";
/// The simulator's world: the robot's base sits at its origin.
pub const WORLD_FRAME: &str = "world";
/// The tool site.
pub const TOOL_FRAME: &str = "tool";
/// At most one transform per this many ns (50 Hz: the states arrive at 500 Hz).
pub const TF_PERIOD_NS: u64 = 20_000_000;

/// Picks one message per [`TF_PERIOD_NS`] from a faster stream, on a fixed grid so that the
/// rate is 50 Hz on average whatever the stream's spacing; after a gap it starts again from
/// the next message.
#[derive(Debug, Default, Clone, Copy)]
pub struct Every50Hz {
    next_ns: u64,
}

impl Every50Hz {
    /// Whether the message at `t_ns` is one to keep.
    pub fn due(&mut self, t_ns: u64) -> bool {
        if t_ns < self.next_ns {
            return false;
        }
        let next = self.next_ns + TF_PERIOD_NS;
        self.next_ns = if next > t_ns { next } else { t_ns + TF_PERIOD_NS };
        true
    }
}

/// A Unix time in ns as Foxglove's timestamp.
pub fn timestamp(unix_ns: u64) -> Timestamp {
    Timestamp::new((unix_ns / 1_000_000_000) as u32, (unix_ns % 1_000_000_000) as u32)
}

/// The tool site in [`WORLD_FRAME`] at `unix_ns`: the state's position and (w, x, y, z)
/// orientation.
pub fn tool_transform(s: &RobotState, unix_ns: u64) -> FrameTransforms {
    let [w, x, y, z] = s.tool_quat;
    let [px, py, pz] = s.tool_pos;
    FrameTransforms {
        transforms: vec![FrameTransform {
            timestamp: Some(timestamp(unix_ns)),
            parent_frame_id: WORLD_FRAME.into(),
            child_frame_id: TOOL_FRAME.into(),
            translation: Some(Vector3 { x: px, y: py, z: pz }),
            rotation: Some(Quaternion { x, y, z, w }),
        }],
    }
}

/// `foxglove.FrameTransforms`' schema: its name, encoding ("protobuf") and descriptor set.
pub fn tf_schema() -> foxglove::Schema {
    FrameTransforms::get_schema().expect("a well-known schema has one")
}

/// `foxglove.SceneUpdate`'s schema.
pub fn paths_schema() -> foxglove::Schema {
    SceneUpdate::get_schema().expect("a well-known schema has one")
}

/// The protobuf bytes of `msg`.
pub fn encode(msg: &impl Encode, buf: &mut Vec<u8>) {
    buf.clear();
    msg.encode(buf).expect("a Vec grows as needed");
}

/// The topic of the paths.
pub const PATHS_TOPIC: &str = "/isochron/paths";
/// How much of the tool's and the desired path is drawn: one period of the shipped
/// figure-eight.
pub const PATH_SECONDS: f64 = 5.0;
/// One scene update per this many ns (5 Hz).
pub const PATHS_PERIOD_NS: u64 = 200_000_000;

/// The tool's path (from the robot states) and the desired one (the ticks' first three
/// observables: the tool's or the rod head's position) over the last [`PATH_SECONDS`], drawn
/// as two line strips in [`WORLD_FRAME`].
#[derive(Debug, Default, Clone)]
pub struct Paths {
    tool: VecDeque<(u64, [f64; 3])>,
    desired: VecDeque<(u64, [f64; 3])>,
    next_ns: u64,
}

impl Paths {
    /// A robot state at `unix_ns`.
    pub fn state(&mut self, s: &RobotState, unix_ns: u64) {
        push(&mut self.tool, unix_ns, s.tool_pos);
    }

    /// A tick at `unix_ns`.
    pub fn tick(&mut self, r: &TickRecord, unix_ns: u64) {
        let d = &r.desired;
        if r.obs_dim >= 3 && d[..3].iter().all(|v| v.is_finite()) {
            push(&mut self.desired, unix_ns, [d[0], d[1], d[2]]);
        }
    }

    /// The scene at `unix_ns` when one is due (one per [`PATHS_PERIOD_NS`], on a fixed grid).
    pub fn due(&mut self, unix_ns: u64) -> Option<SceneUpdate> {
        if unix_ns < self.next_ns {
            return None;
        }
        let next = self.next_ns + PATHS_PERIOD_NS;
        self.next_ns = if next > unix_ns { next } else { unix_ns + PATHS_PERIOD_NS };
        let entities = [("tool", &self.tool, orange()), ("desired", &self.desired, blue())]
            .into_iter()
            .map(|(id, path, color)| line_entity(id, path, color, unix_ns))
            .collect();
        Some(SceneUpdate { deletions: vec![], entities })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paths_keep_the_last_five_seconds_and_come_at_5_hz() {
        let mut paths = Paths::default();
        let s = RobotState { tool_pos: [0.1, 0.2, 0.3], ..RobotState::default() };
        let mut updates = 0;
        for i in 0..6000u64 {
            let t = 1_000_000_000 + i * 2_000_000; // 12 s of states at 500 Hz
            paths.state(&s, t);
            if let Some(u) = paths.due(t) {
                updates += 1;
                let tool = &u.entities[0].lines[0].points;
                assert!(tool.len() <= 2501, "{} points: only the last 5 s", tool.len());
            }
        }
        assert_eq!(updates, 60, "12 s at 5 Hz");
        assert_eq!(paths.tool.len(), 2501);
        assert!(paths.desired.is_empty(), "no ticks: no desired path");
    }

    #[test]
    fn states_every_2_ms_give_a_transform_every_20_ms_and_a_gap_restarts_the_grid() {
        let mut every = Every50Hz::default();
        let kept: Vec<u64> = (0..1000u64).map(|i| 1_000_000_000 + i * 2_100_000).filter(|&t| every.due(t)).collect();
        // 2.1 s of states at 2.1 ms: 105 on the 20 ms grid (the grid, not the spacing, sets it).
        assert_eq!(kept.len(), 105, "{kept:?}");
        assert!(every.due(10_000_000_000), "after a gap");
        assert!(!every.due(10_019_000_000) && every.due(10_020_000_000));
    }
}

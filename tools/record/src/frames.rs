//! The tool's frame in Foxglove's well-known schema (`foxglove.FrameTransforms`, protobuf), for
//! Foxglove's 3D panel: written into every recording on [`TF_TOPIC`] and served live by
//! `isochronctl view`, so that one layout (config/foxglove/isochron-layout.json) opens both.

use foxglove::Encode;
use foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3};
use ipc_types::RobotState;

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

/// The protobuf bytes of `msg`.
pub fn encode(msg: &FrameTransforms, buf: &mut Vec<u8>) {
    buf.clear();
    msg.encode(buf).expect("a Vec grows as needed");
}

#[cfg(test)]
mod tests {
    use super::*;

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

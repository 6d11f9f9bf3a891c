//! From a robot state to the model's observation x, and the slow-motion / reshape transforms
//! between the robot's world and the demonstration's.
//!
//! Observables are named as in the model card. Known names:
//! - `x`, `y`, `z` (tool position, m) and `vx`, `vy`, `vz` (tool linear velocity, m/s);
//! - a rod held by its head at the tool site (the paper's baton): `head_x`, `head_y`,
//!   `head_z` (the same point as the tool's), `tail_x`, `tail_y`, `tail_z`, and their
//!   velocities `vhead_*`, `vtail_*`. The two points fix the tool position and the rod's axis;
//!   the rod's length comes from the model card (`rod_length_m`, measured on the training
//!   data), its direction in the tool frame from the daemon config (`[tool] rod_axis`).
//!
//! An observable `v<name>` is the velocity of the observable `<name>`, which is how speed and
//! scale act consistently on both.

use nalgebra::{UnitQuaternion, Vector3};
use thiserror::Error;

use crate::card::ModelCard;

/// Every observable name the controller can measure, for messages.
pub const KNOWN: &str = "x, y, z, vx, vy, vz (the tool); head_x, head_y, head_z, tail_x, tail_y, tail_z, vhead_x, \
                         vhead_y, vhead_z, vtail_x, vtail_y, vtail_z (a rod held by its head at the tool)";

/// Every observable of a rod held by its head: positions, then velocities.
pub const ROD_OBSERVABLES: [&str; 12] = [
    "head_x", "head_y", "head_z", "tail_x", "tail_y", "tail_z", "vhead_x", "vhead_y", "vhead_z", "vtail_x", "vtail_y",
    "vtail_z",
];

/// The rod's direction from head to tail in the tool-site frame, unless the daemon config
/// says otherwise: along the site's z axis, which points down in the home pose.
pub const DEFAULT_ROD_AXIS: [f64; 3] = [0.0, 0.0, 1.0];

/// How far one sample's head–tail distance may be from the mean for the data to be a rigid
/// rod (relative). The synthetic baton's is within 0.3 % (0.5 mm marker noise, low-passed).
pub const RIGID_TOLERANCE: f64 = 0.02;

/// Where each observable comes from in the robot state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Tool (and rod head) position along world axis 0, 1 or 2.
    ToolPos(usize),
    /// Tool (and rod head) linear velocity along world axis 0, 1 or 2.
    ToolVel(usize),
    /// Rod tail position along world axis 0, 1 or 2.
    TailPos(usize),
    /// Rod tail linear velocity along world axis 0, 1 or 2.
    TailVel(usize),
}

/// Why a model's observables cannot be measured by the controller.
#[derive(Debug, Error, PartialEq)]
pub enum ObserveError {
    /// An observable name the controller does not know.
    #[error("observable '{0}' is not one the controller can measure (known: {KNOWN})")]
    Unknown(String),
    /// Two observables for the same quantity (e.g. `x` and `head_x`).
    #[error("observables '{0}' and '{1}' are the same quantity (the rod's head is the tool site)")]
    Duplicate(String, String),
    /// No position observable: nothing to track.
    #[error(
        "the model has no tool position observables (x, y, z or head_x, head_y, head_z): the controller cannot track it"
    )]
    NoPosition,
    /// Rod observables without all six coordinates of both points.
    #[error("a rod needs all of head_x, head_y, head_z, tail_x, tail_y, tail_z; '{0}' is missing")]
    IncompleteRod(&'static str),
    /// Rod observables, but the card gives no rod length.
    #[error(
        "the model observes a rod's tail but its card has no rod_length_m (retrain with this isochron, which measures it on the data)"
    )]
    NoRodLength,
    /// The rod's length or axis is unusable.
    #[error("the rod is unusable: {0}")]
    BadRod(String),
    /// The head–tail distance varies: not two points of one rigid rod.
    #[error(
        "the head–tail distance of {origin} is not one rod's: mean {mean_m:.4} m, but {worst_m:.4} m at one sample (more than {:.0} % away)",
        RIGID_TOLERANCE * 100.0
    )]
    NotRigid {
        /// Where the data came from.
        origin: String,
        /// Mean head–tail distance, m.
        mean_m: f64,
        /// The sample farthest from it, m.
        worst_m: f64,
    },
}

/// A rod held by its head at the tool site.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rod {
    /// Head to tail, m.
    pub length_m: f64,
    /// Unit direction from head to tail in the tool-site frame.
    pub axis_in_tool: Vector3<f64>,
}

impl Rod {
    /// A rod of `length_m` along `axis_in_tool` (normalised here).
    pub fn new(length_m: f64, axis_in_tool: [f64; 3]) -> Result<Self, ObserveError> {
        if !(length_m.is_finite() && length_m > 0.0 && length_m <= 2.0) {
            return Err(ObserveError::BadRod(format!("length {length_m} m is not within (0, 2] m")));
        }
        let a = Vector3::from(axis_in_tool);
        let n = a.norm();
        if !(n.is_finite() && n > 1e-6) {
            return Err(ObserveError::BadRod(format!("axis {axis_in_tool:?} has no direction")));
        }
        Ok(Self { length_m, axis_in_tool: a / n })
    }
}

/// The orientation of a state's `tool_quat` (w, x, y, z), normalised (NaN for a zero one).
pub fn rotation(tool_quat: &[f64; 4]) -> UnitQuaternion<f64> {
    let [w, i, j, k] = *tool_quat;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, i, j, k))
}

impl Rod {
    /// The rod's direction (world, unit) for a tool in orientation `tool_quat` (w, x, y, z).
    pub fn axis_of(&self, tool_quat: &[f64; 4]) -> [f64; 3] {
        (rotation(tool_quat) * self.axis_in_tool).into()
    }
}

/// The tool as measured: what every observable is computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolState {
    /// Tool site position, m (world).
    pub pos: [f64; 3],
    /// Tool site linear velocity, m/s (world).
    pub vel: [f64; 3],
    /// Tool site orientation.
    pub rot: UnitQuaternion<f64>,
    /// Tool angular velocity, rad/s (world).
    pub omega: [f64; 3],
}

impl ToolState {
    /// A tool at `pos` moving at `vel`, in the identity orientation and not turning (for the
    /// tool-only observables, which read nothing else).
    pub fn at(pos: [f64; 3], vel: [f64; 3]) -> Self {
        Self { pos, vel, rot: UnitQuaternion::identity(), omega: [0.0; 3] }
    }
}

/// The mean head–tail distance of rows of observables `names` (None when they name no rod),
/// refused when one sample is more than [`RIGID_TOLERANCE`] from it. `origin` names the data.
pub fn rod_length(names: &[String], rows: &[f64], origin: &str) -> Result<Option<f64>, ObserveError> {
    let find = |n: &str| names.iter().position(|m| m == n);
    let head: Vec<Option<usize>> = ["head_x", "head_y", "head_z"].iter().map(|n| find(n)).collect();
    let tail: Vec<Option<usize>> = ["tail_x", "tail_y", "tail_z"].iter().map(|n| find(n)).collect();
    if tail.iter().all(Option::is_none) {
        return Ok(None);
    }
    let idx = |v: &[Option<usize>], names: [&'static str; 3]| -> Result<[usize; 3], ObserveError> {
        let mut out = [0; 3];
        for a in 0..3 {
            out[a] = v[a].ok_or(ObserveError::IncompleteRod(names[a]))?;
        }
        Ok(out)
    };
    let (h, t) = (idx(&head, ["head_x", "head_y", "head_z"])?, idx(&tail, ["tail_x", "tail_y", "tail_z"])?);
    let n = names.len();
    let dist: Vec<f64> = rows
        .chunks_exact(n)
        .map(|r| ((r[t[0]] - r[h[0]]).powi(2) + (r[t[1]] - r[h[1]]).powi(2) + (r[t[2]] - r[h[2]]).powi(2)).sqrt())
        .collect();
    if dist.is_empty() {
        return Ok(None);
    }
    let mean = dist.iter().sum::<f64>() / dist.len() as f64;
    let worst = dist.iter().cloned().max_by(|a, b| (a - mean).abs().total_cmp(&(b - mean).abs())).unwrap_or(mean);
    if !mean.is_finite() || (worst - mean).abs() > RIGID_TOLERANCE * mean {
        return Err(ObserveError::NotRigid { origin: origin.to_string(), mean_m: mean, worst_m: worst });
    }
    Ok(Some(mean))
}

/// The observation layout of a model and the transforms of slow motion and reshape.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Where each observable comes from.
    pub sources: Vec<Source>,
    /// For each observable, the index of the observable it is the velocity of.
    pub velocity_of: Vec<Option<usize>>,
    /// Indices of the tool (rod head) x, y, z in the observation, where present.
    pub position_index: [Option<usize>; 3],
    /// Indices of the tool (rod head) velocity in the observation, where present.
    pub velocity_index: [Option<usize>; 3],
    /// Indices of the rod tail's x, y, z (all three, or none).
    pub tail_index: [Option<usize>; 3],
    /// Indices of the rod tail's velocity, where present.
    pub tail_velocity_index: [Option<usize>; 3],
    /// The rod, for models that observe its tail.
    pub rod: Option<Rod>,
    /// The cycle's centre (mean of the demonstration), about which reshape scales.
    pub centre: Vec<f64>,
}

impl Observation {
    /// The layout of observables `names`, reshaped about `centre` (the demonstration's mean);
    /// `rod` is needed where they observe a rod's tail, and ignored where not.
    pub fn new(names: &[String], centre: &[f64], rod: Option<Rod>) -> Result<Self, ObserveError> {
        let mut sources: Vec<Source> = Vec::new();
        let mut position_index = [None; 3];
        let mut velocity_index = [None; 3];
        let mut tail_index = [None; 3];
        let mut tail_velocity_index = [None; 3];
        for (i, n) in names.iter().enumerate() {
            let s = match n.as_str() {
                "x" | "head_x" => Source::ToolPos(0),
                "y" | "head_y" => Source::ToolPos(1),
                "z" | "head_z" => Source::ToolPos(2),
                "vx" | "vhead_x" => Source::ToolVel(0),
                "vy" | "vhead_y" => Source::ToolVel(1),
                "vz" | "vhead_z" => Source::ToolVel(2),
                "tail_x" => Source::TailPos(0),
                "tail_y" => Source::TailPos(1),
                "tail_z" => Source::TailPos(2),
                "vtail_x" => Source::TailVel(0),
                "vtail_y" => Source::TailVel(1),
                "vtail_z" => Source::TailVel(2),
                other => return Err(ObserveError::Unknown(other.to_string())),
            };
            if let Some(j) = sources.iter().position(|&o| o == s) {
                return Err(ObserveError::Duplicate(names[j].clone(), n.clone()));
            }
            let slot = match s {
                Source::ToolPos(a) => &mut position_index[a],
                Source::ToolVel(a) => &mut velocity_index[a],
                Source::TailPos(a) => &mut tail_index[a],
                Source::TailVel(a) => &mut tail_velocity_index[a],
            };
            *slot = Some(i);
            sources.push(s);
        }
        if position_index.iter().all(Option::is_none) {
            return Err(ObserveError::NoPosition);
        }
        let observes_tail = tail_index.iter().chain(&tail_velocity_index).any(Option::is_some);
        let rod = if observes_tail {
            for (a, name) in ["head_x", "head_y", "head_z"].into_iter().enumerate() {
                position_index[a].ok_or(ObserveError::IncompleteRod(name))?;
            }
            for (a, name) in ["tail_x", "tail_y", "tail_z"].into_iter().enumerate() {
                tail_index[a].ok_or(ObserveError::IncompleteRod(name))?;
            }
            Some(rod.ok_or(ObserveError::NoRodLength)?)
        } else {
            None
        };
        let velocity_of =
            names.iter().map(|n| n.strip_prefix('v').and_then(|base| names.iter().position(|m| m == base))).collect();
        Ok(Self {
            sources,
            velocity_of,
            position_index,
            velocity_index,
            tail_index,
            tail_velocity_index,
            rod,
            centre: centre.to_vec(),
        })
    }

    /// The layout of a model card's observables, a rod (where it observes one) of the card's
    /// `rod_length_m` along `rod_axis` in the tool frame.
    pub fn for_card(card: &ModelCard, rod_axis: [f64; 3]) -> Result<Self, ObserveError> {
        let rod = card.rod_length_m.map(|l| Rod::new(l, rod_axis)).transpose()?;
        Self::new(&card.observables, &card.normalisation.mean, rod)
    }

    /// Number of observables.
    pub fn len(&self) -> usize {
        self.sources.len()
    }

    /// True when there are no observables.
    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }

    /// The rod's tail and its velocity for a tool in state `tool` (None without a rod).
    pub fn tail(&self, tool: &ToolState) -> Option<([f64; 3], [f64; 3])> {
        let rod = self.rod?;
        let arm = tool.rot * rod.axis_in_tool * rod.length_m;
        let p = Vector3::from(tool.pos) + arm;
        let v = Vector3::from(tool.vel) + Vector3::from(tool.omega).cross(&arm);
        Some((p.into(), v.into()))
    }

    /// Reads the observation out of the measured tool.
    pub fn measure(&self, tool: &ToolState, out: &mut [f64]) {
        let (tail, tail_vel) = self.tail(tool).unwrap_or(([f64::NAN; 3], [f64::NAN; 3]));
        for (o, s) in out.iter_mut().zip(&self.sources) {
            *o = match *s {
                Source::ToolPos(a) => tool.pos[a],
                Source::ToolVel(a) => tool.vel[a],
                Source::TailPos(a) => tail[a],
                Source::TailVel(a) => tail_vel[a],
            };
        }
    }

    /// The tool position (m) in an observation `x` (0 on axes the model does not observe).
    pub fn positions(&self, x: &[f64]) -> [f64; 3] {
        self.position_index.map(|i| i.map(|i| x[i]).unwrap_or(0.0))
    }

    /// The tool (rod head) speed in an observation `x`, over the velocity axes the model
    /// observes (0 where it observes none).
    pub fn tool_speed(&self, x: &[f64]) -> f64 {
        self.velocity_index.iter().flatten().map(|&i| x[i] * x[i]).sum::<f64>().sqrt()
    }

    /// Observable `i` is the velocity of another (slow motion and reshape scale it).
    pub fn is_velocity(&self, i: usize) -> bool {
        self.velocity_of[i].is_some()
    }

    /// Robot world → demonstration world, for the encoder: positions scaled by 1/scale about
    /// the centre, velocities by 1/(scale·speed).
    pub fn to_model(&self, x: &mut [f64], speed: f64, scale: f64) {
        for i in 0..x.len() {
            if self.is_velocity(i) {
                x[i] /= scale * speed;
            } else {
                x[i] = self.centre[i] + (x[i] - self.centre[i]) / scale;
            }
        }
    }

    /// Demonstration world → robot world, for the decoded motion (the inverse of [`to_model`]).
    ///
    /// [`to_model`]: Self::to_model
    pub fn to_robot(&self, x: &mut [f64], speed: f64, scale: f64) {
        for i in 0..x.len() {
            if self.is_velocity(i) {
                x[i] *= scale * speed;
            } else {
                x[i] = self.centre[i] + (x[i] - self.centre[i]) * scale;
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn names(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn tool_observables_and_transforms_invert() {
        let o = Observation::new(&names(&["x", "y", "z", "vx", "vy", "vz"]), &[0.1, 0.2, 0.3, 0.0, 0.0, 0.0], None)
            .unwrap();
        assert_eq!(o.velocity_of, vec![None, None, None, Some(0), Some(1), Some(2)]);
        let mut x = [0.0; 6];
        o.measure(&ToolState::at([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]), &mut x);
        assert_eq!(x, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let orig = x;
        o.to_model(&mut x, 0.5, 0.5);
        assert!((x[0] - (0.1 + 0.9 / 0.5)).abs() < 1e-12 && (x[3] - 16.0).abs() < 1e-12);
        o.to_robot(&mut x, 0.5, 0.5);
        for (a, b) in x.iter().zip(&orig) {
            assert!((a - b).abs() < 1e-12);
        }
    }

    #[test]
    fn unknown_observables_are_refused() {
        let err = Observation::new(&names(&["x", "joint_7"]), &[0.0, 0.0], None).unwrap_err();
        assert_eq!(err, ObserveError::Unknown("joint_7".into()));
        assert!(err.to_string().contains("head_x") && err.to_string().contains("vtail_z"), "{err}");
        assert_eq!(Observation::new(&names(&["vx"]), &[0.0], None).unwrap_err(), ObserveError::NoPosition);
        let err = Observation::new(&names(&["x", "head_x"]), &[0.0; 2], None).unwrap_err();
        assert_eq!(err, ObserveError::Duplicate("x".into(), "head_x".into()));
    }

    #[test]
    fn a_rod_is_measured_from_the_tool_pose_and_its_turn() {
        let rod = Rod::new(0.35, [0.0, 0.0, 2.0]).unwrap();
        let o = Observation::new(&names(&ROD_OBSERVABLES), &[0.0; 12], Some(rod)).unwrap();
        assert_eq!(o.velocity_of[9], Some(3), "vtail_x is the velocity of tail_x");
        // Tool at (1, 2, 3) turned a quarter about world x: the site's z (the rod) points along
        // −y; turning about x at 2 rad/s moves the tail along −z at 0.7 m/s.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let tool = ToolState { pos: [1.0, 2.0, 3.0], vel: [0.1, 0.0, 0.0], rot, omega: [2.0, 0.0, 0.0] };
        let mut x = [0.0; 12];
        o.measure(&tool, &mut x);
        let want = [1.0, 2.0, 3.0, 1.0, 2.0 - 0.35, 3.0, 0.1, 0.0, 0.0, 0.1, 0.0, -0.7];
        for (a, b) in x.iter().zip(&want) {
            assert!((a - b).abs() < 1e-12, "{x:?}");
        }
    }

    #[test]
    fn rods_need_both_points_a_length_and_rigid_data() {
        let err = Observation::new(&names(&ROD_OBSERVABLES), &[0.0; 12], None).unwrap_err();
        assert_eq!(err, ObserveError::NoRodLength);
        let rod = Rod::new(0.35, DEFAULT_ROD_AXIS).unwrap();
        let err = Observation::new(&names(&["head_x", "head_y", "tail_x", "tail_y", "tail_z"]), &[0.0; 5], Some(rod))
            .unwrap_err();
        assert_eq!(err, ObserveError::IncompleteRod("head_z"));
        assert!(Rod::new(0.0, DEFAULT_ROD_AXIS).is_err() && Rod::new(0.3, [0.0; 3]).is_err());
        // Data: two samples of a 0.35 m rod, then one 5 % longer.
        let six = names(&ROD_OBSERVABLES[..6]);
        let mut rows = vec![0.0, 0.0, 0.0, 0.0, 0.0, -0.35, 1.0, 1.0, 1.0, 1.35, 1.0, 1.0];
        let l = rod_length(&six, &rows, "takes.csv").unwrap().unwrap();
        assert!((l - 0.35).abs() < 1e-12, "{l}");
        assert_eq!(rod_length(&names(&["x", "y"]), &[0.0, 1.0], "xy.csv").unwrap(), None);
        rows.extend([0.0, 0.0, 0.0, 0.0, 0.3675, 0.0]);
        let err = rod_length(&six, &rows, "takes.csv").unwrap_err().to_string();
        assert!(err.contains("takes.csv") && err.contains("0.3675"), "{err}");
    }
}

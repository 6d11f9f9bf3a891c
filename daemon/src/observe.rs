//! From a robot state to the model's observation x, and the slow-motion / reshape transforms
//! between the robot's world and the demonstration's.
//!
//! Observables are named as in the model card. Known names: `x`, `y`, `z` (tool position, m)
//! and `vx`, `vy`, `vz` (tool linear velocity, m/s). An observable `v<name>` is the velocity
//! of the observable `<name>`, which is how speed and scale act consistently on both.

use thiserror::Error;

/// Where each observable comes from in the robot state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Tool position along world axis 0, 1 or 2.
    ToolPos(usize),
    /// Tool linear velocity along world axis 0, 1 or 2.
    ToolVel(usize),
}

/// Why a model's observables cannot be measured by the controller.
#[derive(Debug, Error, PartialEq)]
pub enum ObserveError {
    /// An observable name the controller does not know.
    #[error("observable '{0}' is not one the controller can measure (known: x, y, z, vx, vy, vz)")]
    Unknown(String),
    /// No position observable: nothing to track.
    #[error("the model has no tool position observables (x, y, z): the controller cannot track it")]
    NoPosition,
}

/// The observation layout of a model and the transforms of slow motion and reshape.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Where each observable comes from.
    pub sources: Vec<Source>,
    /// For each observable, the index of the observable it is the velocity of.
    pub velocity_of: Vec<Option<usize>>,
    /// Indices of x, y, z in the observation, where present.
    pub position_index: [Option<usize>; 3],
    /// Indices of vx, vy, vz in the observation, where present.
    pub velocity_index: [Option<usize>; 3],
    /// The cycle's centre (mean of the demonstration), about which reshape scales.
    pub centre: Vec<f64>,
}

impl Observation {
    /// The layout of observables `names`, reshaped about `centre` (the demonstration's mean).
    pub fn new(names: &[String], centre: &[f64]) -> Result<Self, ObserveError> {
        let mut sources = Vec::new();
        let mut position_index = [None; 3];
        let mut velocity_index = [None; 3];
        for (i, n) in names.iter().enumerate() {
            let s = match n.as_str() {
                "x" => Source::ToolPos(0),
                "y" => Source::ToolPos(1),
                "z" => Source::ToolPos(2),
                "vx" => Source::ToolVel(0),
                "vy" => Source::ToolVel(1),
                "vz" => Source::ToolVel(2),
                other => return Err(ObserveError::Unknown(other.to_string())),
            };
            match s {
                Source::ToolPos(a) => position_index[a] = Some(i),
                Source::ToolVel(a) => velocity_index[a] = Some(i),
            }
            sources.push(s);
        }
        if position_index.iter().all(Option::is_none) {
            return Err(ObserveError::NoPosition);
        }
        let velocity_of =
            names.iter().map(|n| n.strip_prefix('v').and_then(|base| names.iter().position(|m| m == base))).collect();
        Ok(Self { sources, velocity_of, position_index, velocity_index, centre: centre.to_vec() })
    }

    /// Number of observables.
    pub fn len(&self) -> usize {
        self.sources.len()
    }

    /// True when there are no observables.
    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }

    /// Reads the observation out of a tool position and velocity.
    pub fn measure(&self, tool_pos: &[f64; 3], tool_vel: &[f64; 3], out: &mut [f64]) {
        for (o, s) in out.iter_mut().zip(&self.sources) {
            *o = match *s {
                Source::ToolPos(a) => tool_pos[a],
                Source::ToolVel(a) => tool_vel[a],
            };
        }
    }

    /// The tool position (m) in an observation `x` (0 on axes the model does not observe).
    pub fn positions(&self, x: &[f64]) -> [f64; 3] {
        self.position_index.map(|i| i.map(|i| x[i]).unwrap_or(0.0))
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
mod tests {
    use super::*;

    fn names(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn tool_observables_and_transforms_invert() {
        let o = Observation::new(&names(&["x", "y", "z", "vx", "vy", "vz"]), &[0.1, 0.2, 0.3, 0.0, 0.0, 0.0]).unwrap();
        assert_eq!(o.velocity_of, vec![None, None, None, Some(0), Some(1), Some(2)]);
        let mut x = [0.0; 6];
        o.measure(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0], &mut x);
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
        let err = Observation::new(&names(&["x", "joint_7"]), &[0.0, 0.0]).unwrap_err();
        assert_eq!(err, ObserveError::Unknown("joint_7".into()));
        assert_eq!(Observation::new(&names(&["vx"]), &[0.0]).unwrap_err(), ObserveError::NoPosition);
    }
}

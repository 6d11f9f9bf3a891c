//! The joint PD servo: MuJoCo's affine position actuator τ = kp (q* − q) − kv q̇, clamped to
//! the actuator's force range, with optional velocity feed-forward, causal interpolation
//! between targets and gravity compensation.

use ur5e::{DOF, JointVec, UR5E};

use crate::config::{Gains, ServoConfig};

#[derive(Debug, Clone)]
pub struct Servo {
    pub cfg: ServoConfig,
    pub kp: JointVec,
    pub kv: JointVec,
    pub limit: JointVec,
    /// Interpolation: from (q, q̇) at the previous target to the latest target.
    from: JointVec,
    to: JointVec,
    to_vel: JointVec,
    /// Time since the latest target, and the span to interpolate over.
    since: f64,
    span: f64,
}

/// The servo's reference at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Reference {
    pub q: JointVec,
    pub qd: JointVec,
}

impl Servo {
    pub fn new(cfg: ServoConfig, q0: JointVec, span: f64) -> Self {
        let kp = JointVec::from_fn(|i, _| UR5E.joints[i].kp);
        let kv = match cfg.gains {
            Gains::Menagerie => JointVec::from_fn(|i, _| UR5E.joints[i].kv),
            Gains::CriticallyDamped => {
                // ζ = 1 for the joint's own inertia at home: kv = 2 √(kp · M_ii).
                let m = ur5e::mass_matrix(&JointVec::from(ur5e::HOME));
                JointVec::from_fn(|i, _| 2.0 * (kp[i] * m[(i, i)]).sqrt())
            }
        };
        let limit = JointVec::from_fn(|i, _| UR5E.joints[i].torque_limit);
        Self { cfg, kp, kv, limit, from: q0, to: q0, to_vel: JointVec::zeros(), since: 0.0, span }
    }

    /// A new target (q*, q̇*) arrives.
    pub fn set_target(&mut self, q: JointVec, qd: JointVec) {
        self.from = self.reference().q;
        self.to = q;
        self.to_vel = qd;
        self.since = 0.0;
    }

    /// Rests at `q`: the reference `q` at once, with no interpolation from an older target (the
    /// end of freedrive, where the arm was moved by hand far from any target).
    pub fn rest_at(&mut self, q: JointVec) {
        (self.from, self.to, self.to_vel, self.since) = (q, q, JointVec::zeros(), self.span);
    }

    pub fn advance(&mut self, dt: f64) {
        self.since += dt;
    }

    /// The reference now: the latest target, or the interpolation towards it.
    pub fn reference(&self) -> Reference {
        let qd = if self.cfg.velocity_feedforward { self.to_vel } else { JointVec::zeros() };
        if self.cfg.interpolate && self.since < self.span {
            let s = self.since / self.span;
            Reference { q: self.from + (self.to - self.from) * s, qd }
        } else {
            Reference { q: self.to, qd }
        }
    }

    /// Torques for state (q, q̇), and for each joint whether the damping term is active
    /// (unsaturated), which the implicit integrator needs.
    pub fn torque(&self, q: &JointVec, qd: &JointVec) -> (JointVec, [bool; DOF]) {
        let r = self.reference();
        let mut tau = JointVec::zeros();
        let mut active = [true; DOF];
        for i in 0..DOF {
            let raw = self.kp[i] * (r.q[i] - q[i]) + self.kv[i] * (r.qd[i] - qd[i]);
            tau[i] = raw.clamp(-self.limit[i], self.limit[i]);
            active[i] = raw.abs() < self.limit[i];
        }
        if self.cfg.gravity_compensation {
            tau += ur5e::dynamics::gravity(q);
        }
        (tau, active)
    }
}

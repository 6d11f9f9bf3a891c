//! The simulated robot: state, one physics step, disturbances.
//!
//! Integration follows MuJoCo's `implicitfast`: the servo's velocity gain enters the mass
//! matrix, (M + Δt·K_v) q̈ = τ − b, then semi-implicit Euler. At 2 ms the wrist damping is at
//! the explicit stability limit (kv·Δt/M_ii ≈ 2); treated implicitly it is unconditionally
//! stable.

use nalgebra::Vector3;
use rand::{SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};
use ur5e::{DOF, JointVec, UR5E};

use crate::config::{Integrator, SimConfig};
use crate::hand::{FREEDRIVE_DAMPING, Hand};
use crate::servo::Servo;

/// Forces at the tool.
#[derive(Debug, Clone, Default)]
pub struct Disturbance {
    /// A constant force (N, world frame) from `constant_from` until `constant_until` (s).
    pub constant: Vector3<f64>,
    pub constant_from: f64,
    pub constant_until: f64,
    /// Gaussian noise σ (N per axis) resampled at `noise_rate_hz`.
    pub noise_sigma: f64,
    pub noise_rate_hz: f64,
    noise: Vector3<f64>,
    next_resample: f64,
    /// Control cut: targets are ignored from `cut_from` until `cut_until` (s).
    pub cut_from: f64,
    pub cut_until: f64,
    /// A protective stop: the arm holds and ignores targets until it is unlocked.
    pub protective_stop: bool,
}

impl Disturbance {
    pub fn force(&self, t: f64) -> Vector3<f64> {
        let c = if t >= self.constant_from && t < self.constant_until { self.constant } else { Vector3::zeros() };
        c + self.noise
    }
    pub fn control_cut(&self, t: f64) -> bool {
        t >= self.cut_from && t < self.cut_until
    }
}

pub struct Sim {
    pub q: JointVec,
    pub qd: JointVec,
    pub tau: JointVec,
    pub t: f64,
    pub dt: f64,
    pub servo: Servo,
    pub disturbance: Disturbance,
    pub gravity: bool,
    pub joint_limits: bool,
    pub integrator: Integrator,
    /// A joint sat at its limit during the last step.
    pub at_limit: bool,
    /// Freedrive: the servo off, gravity compensated, lightly damped ([`crate::hand`]); targets
    /// are ignored.
    pub freedrive: bool,
    /// The simulated hand, which guides the tool during its takes.
    pub hand: Hand,
    rng: StdRng,
}

impl Sim {
    pub fn new(cfg: &SimConfig, seed: u64) -> Self {
        let q = JointVec::from(cfg.initial_q);
        Self {
            q,
            qd: JointVec::zeros(),
            tau: JointVec::zeros(),
            t: 0.0,
            dt: 1.0 / cfg.physics.rate_hz,
            servo: Servo::new(cfg.servo.clone(), q, cfg.ipc.control_period_s),
            disturbance: Disturbance::default(),
            gravity: cfg.physics.gravity,
            joint_limits: cfg.physics.joint_limits,
            integrator: cfg.physics.integrator,
            at_limit: false,
            freedrive: false,
            hand: Hand::new(cfg.hand.clone()),
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// Offers a target to the servo; ignored (false) during a control cut.
    pub fn offer_target(&mut self, q: JointVec, qd: JointVec) -> bool {
        if self.disturbance.control_cut(self.t) || self.disturbance.protective_stop || self.freedrive {
            return false;
        }
        self.servo.set_target(q, qd);
        true
    }

    /// Holds the current position (no target, or a stale controller).
    pub fn hold(&mut self) {
        self.servo.set_target(self.q, JointVec::zeros());
    }

    /// Enters or leaves freedrive. Leaving it, the servo holds where the arm is, at rest.
    pub fn set_freedrive(&mut self, on: bool) {
        if self.freedrive && !on {
            self.servo.rest_at(self.q);
        }
        self.freedrive = on;
    }

    /// The simulated hand grasps the tool where it is and guides it for `duration` s.
    pub fn start_hand_take(&mut self, duration: f64) {
        let pose = ur5e::tool_pose(&self.q);
        let p = pose.translation.vector;
        self.hand.start_take(self.t, duration, [p.x, p.y, p.z], pose.rotation);
    }

    fn resample_noise(&mut self) {
        let d = &mut self.disturbance;
        if d.noise_sigma > 0.0 && self.t >= d.next_resample {
            let n = Normal::new(0.0, d.noise_sigma).expect("finite sigma");
            d.noise = Vector3::new(n.sample(&mut self.rng), n.sample(&mut self.rng), n.sample(&mut self.rng));
            d.next_resample = self.t + 1.0 / d.noise_rate_hz.max(1e-3);
        } else if d.noise_sigma == 0.0 {
            d.noise = Vector3::zeros();
        }
    }

    fn bias(&self, q: &JointVec, qd: &JointVec) -> JointVec {
        let g = if self.gravity { UR5E.gravity } else { Vector3::zeros() };
        ur5e::dynamics::rnea_with(&UR5E, q, qd, &JointVec::zeros(), g)
    }

    /// Joint torques of the tool force `f` (world frame), and of the hand's wrench during a take.
    fn external(&self, q: &JointVec, qd: &JointVec, f: &Vector3<f64>) -> JointVec {
        let holds = self.hand.holds(self.t);
        if f.norm_squared() == 0.0 && !holds {
            return JointVec::zeros();
        }
        let j = ur5e::jacobian(q);
        let mut tau = j.fixed_view::<3, DOF>(0, 0).transpose() * f;
        if holds {
            let pose = ur5e::tool_pose(q);
            let twist = j * qd;
            let (force, torque) = self.hand.wrench(
                self.t,
                &pose.translation.vector,
                &twist.fixed_rows::<3>(0).into(),
                &pose.rotation,
                &twist.fixed_rows::<3>(3).into(),
            );
            tau += j.fixed_view::<3, DOF>(0, 0).transpose() * force + j.fixed_view::<3, DOF>(3, 0).transpose() * torque;
        }
        tau
    }

    /// Freedrive's torques: gravity compensated, every joint lightly damped.
    fn freedrive_torque(&self, q: &JointVec, qd: &JointVec) -> (JointVec, [bool; DOF]) {
        let g = if self.gravity { ur5e::dynamics::gravity(q) } else { JointVec::zeros() };
        (g - qd * FREEDRIVE_DAMPING, [true; DOF])
    }

    /// q̈ = (M + Δt·K̃)⁻¹ (τ − b), with K̃ the velocity gains treated implicitly (none for RK4).
    fn acceleration(&self, q: &JointVec, qd: &JointVec, f: &Vector3<f64>, implicit: bool) -> (JointVec, JointVec) {
        let (tau, active) = if self.freedrive { self.freedrive_torque(q, qd) } else { self.servo.torque(q, qd) };
        let mut m = ur5e::mass_matrix(q);
        if implicit {
            for i in 0..DOF {
                let kv = match (self.freedrive, active[i]) {
                    (true, _) => FREEDRIVE_DAMPING,
                    (false, true) => self.servo.kv[i],
                    (false, false) => 0.0,
                };
                m[(i, i)] += self.dt * (kv + UR5E.joints[i].damping);
            }
        }
        let rhs = tau + self.external(q, qd, f) - self.bias(q, qd);
        (m.cholesky().expect("the mass matrix is positive definite").solve(&rhs), tau)
    }

    /// One physics step of `dt`.
    pub fn step(&mut self) {
        self.resample_noise();
        let f = self.disturbance.force(self.t);
        let dt = self.dt;
        match self.integrator {
            Integrator::Implicit => {
                let (qdd, tau) = self.acceleration(&self.q, &self.qd, &f, true);
                self.qd += qdd * dt;
                self.q += self.qd * dt;
                self.tau = tau;
            }
            Integrator::Rk4 => {
                let (q0, v0) = (self.q, self.qd);
                let (a1, tau) = self.acceleration(&q0, &v0, &f, false);
                let (q2, v2) = (q0 + v0 * (dt / 2.0), v0 + a1 * (dt / 2.0));
                let (a2, _) = self.acceleration(&q2, &v2, &f, false);
                let (q3, v3) = (q0 + v2 * (dt / 2.0), v0 + a2 * (dt / 2.0));
                let (a3, _) = self.acceleration(&q3, &v3, &f, false);
                let (q4, v4) = (q0 + v3 * dt, v0 + a3 * dt);
                let (a4, _) = self.acceleration(&q4, &v4, &f, false);
                self.q = q0 + (v0 + v2 * 2.0 + v3 * 2.0 + v4) * (dt / 6.0);
                self.qd = v0 + (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (dt / 6.0);
                self.tau = tau;
            }
        }
        self.at_limit = false;
        if self.joint_limits {
            for i in 0..DOF {
                let (lo, hi) = UR5E.joints[i].range;
                if self.q[i] < lo || self.q[i] > hi {
                    self.q[i] = self.q[i].clamp(lo, hi);
                    self.qd[i] = 0.0;
                    self.at_limit = true;
                }
            }
        }
        self.hand.advance(self.t, dt);
        self.t += dt;
        self.servo.advance(dt);
    }

    /// Tool position, orientation (w, x, y, z) and linear velocity in the world frame.
    pub fn tool(&self) -> ([f64; 3], [f64; 4], [f64; 3]) {
        ur5e::kinematics::tool_motion(&self.q, &self.qd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Integrator, SimConfig};

    #[test]
    fn holds_home_under_gravity_with_a_small_sag() {
        let mut sim = Sim::new(&SimConfig::default(), 0);
        for _ in 0..1000 {
            sim.step();
        }
        // The servo holds home; gravity makes it sag by τ_g / kp (a few mrad).
        assert!((sim.q - JointVec::from(ur5e::HOME)).norm() < 0.05);
        assert!(sim.qd.norm() < 1e-3);
    }

    #[test]
    fn servo_off_energy_is_conserved() {
        let mut cfg = SimConfig::default();
        cfg.physics.gravity = false;
        cfg.physics.joint_limits = false;
        cfg.physics.integrator = Integrator::Rk4;
        let mut sim = Sim::new(&cfg, 0);
        sim.servo.kp = JointVec::zeros();
        sim.servo.kv = JointVec::zeros();
        sim.qd = JointVec::from([0.5, -0.4, 0.8, 1.0, -0.7, 0.9]);
        let e0 = ur5e::dynamics::energy(&sim.q, &sim.qd).0;
        for _ in 0..5_000 {
            sim.step();
        }
        let e1 = ur5e::dynamics::energy(&sim.q, &sim.qd).0;
        let drift = ((e1 - e0) / e0).abs();
        println!("energy drift over 10 s, RK4 at 500 Hz: {drift:.3e}");
        assert!(drift < 1e-3, "drift {drift}");
    }

    #[test]
    fn control_cut_ignores_targets() {
        let mut sim = Sim::new(&SimConfig::default(), 0);
        sim.disturbance.cut_until = 1.0;
        assert!(!sim.offer_target(JointVec::zeros(), JointVec::zeros()));
        for _ in 0..600 {
            sim.step();
        }
        assert!(sim.offer_target(JointVec::from(ur5e::HOME), JointVec::zeros()));
    }
}

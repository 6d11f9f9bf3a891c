//! Rigid-body dynamics of the UR5e in generalised coordinates:
//! M(q) q̈ + b(q, q̇) = τ, with M including the rotor armature (as MuJoCo's does) and
//! b = C(q, q̇) q̇ + g(q) the bias forces.

use nalgebra::{Matrix6, SMatrix, Vector3};

use crate::JointVec;
use crate::model::{DOF, Robot, UR5E};
use crate::spatial::{Force, Inertia, Motion, Transform};

/// Per-body quantities that depend only on q: the parent→body transform, the joint's motion
/// subspace (its axis, as a spatial motion in body coordinates) and the body inertia.
struct Chain {
    x: [Transform; DOF],
    s: [Motion; DOF],
    inertia: [Inertia; DOF],
}

fn chain(robot: &Robot, q: &JointVec) -> Chain {
    let x = std::array::from_fn(|i| {
        let j = &robot.joints[i];
        // Body orientation in the parent: the fixed placement, then the joint rotation.
        let mut rot = j.quat * nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_unchecked(j.axis), q[i]);
        let mut pos = j.pos;
        if i == 0 {
            // The fixed base body sits at the world origin, turned by base_quat.
            rot = robot.base_quat * rot;
            pos = robot.base_quat * pos;
        }
        Transform { e: rot.to_rotation_matrix().matrix().transpose(), r: pos }
    });
    let s = std::array::from_fn(|i| Motion::new(robot.joints[i].axis, Vector3::zeros()));
    let inertia = std::array::from_fn(|i| {
        let j = &robot.joints[i];
        Inertia { mass: j.mass, com: j.com, i_com: j.inertia }
    });
    Chain { x, s, inertia }
}

/// Recursive Newton–Euler: τ = M(q) q̈ + C(q, q̇) q̇ + g(q) (without armature), with gravity
/// `gravity` in world coordinates.
pub fn rnea_with(robot: &Robot, q: &JointVec, qd: &JointVec, qdd: &JointVec, gravity: Vector3<f64>) -> JointVec {
    let c = chain(robot, q);
    let mut v = [Motion::default(); DOF];
    let mut f = [Force::default(); DOF];
    // A fixed base accelerating upwards at −g is the same as gravity acting on every body.
    let a0 = Motion::new(Vector3::zeros(), -gravity);
    let mut a_prev = a0;
    let mut v_prev = Motion::default();
    for i in 0..DOF {
        let vj = c.s[i].scale(qd[i]);
        v[i] = c.x[i].apply_motion(&v_prev) + vj;
        let a = c.x[i].apply_motion(&a_prev) + c.s[i].scale(qdd[i]) + v[i].cross_motion(&vj);
        f[i] = c.inertia[i].apply(&a) + v[i].cross_force(&c.inertia[i].apply(&v[i]));
        v_prev = v[i];
        a_prev = a;
    }
    let mut tau = JointVec::zeros();
    for i in (0..DOF).rev() {
        tau[i] = c.s[i].dot(&f[i]);
        if i > 0 {
            let fp = c.x[i].apply_force_transpose(&f[i]);
            f[i - 1] = f[i - 1] + fp;
        }
    }
    tau
}

/// Bias forces b(q, q̇) = C(q, q̇) q̇ + g(q).
pub fn bias(q: &JointVec, qd: &JointVec) -> JointVec {
    rnea_with(&UR5E, q, qd, &JointVec::zeros(), UR5E.gravity)
}

/// Gravity torques g(q).
pub fn gravity(q: &JointVec) -> JointVec {
    rnea_with(&UR5E, q, &JointVec::zeros(), &JointVec::zeros(), UR5E.gravity)
}

/// Composite-rigid-body algorithm: the joint-space mass matrix, armature included.
pub fn mass_matrix_of(robot: &Robot, q: &JointVec) -> SMatrix<f64, DOF, DOF> {
    let c = chain(robot, q);
    let mut ic: [Matrix6<f64>; DOF] = std::array::from_fn(|i| c.inertia[i].matrix());
    let xm: [Matrix6<f64>; DOF] = std::array::from_fn(|i| c.x[i].matrix());
    for i in (1..DOF).rev() {
        let child = xm[i].transpose() * ic[i] * xm[i];
        ic[i - 1] += child;
    }
    let mut m = SMatrix::<f64, DOF, DOF>::zeros();
    for i in 0..DOF {
        let mut f = ic[i] * c.s[i].to_vector();
        m[(i, i)] = c.s[i].to_vector().dot(&f) + robot.joints[i].armature;
        let mut j = i;
        while j > 0 {
            f = xm[j].transpose() * f;
            j -= 1;
            let mij = c.s[j].to_vector().dot(&f);
            m[(i, j)] = mij;
            m[(j, i)] = mij;
        }
    }
    m
}

/// The UR5e's mass matrix M(q), armature included.
pub fn mass_matrix(q: &JointVec) -> SMatrix<f64, DOF, DOF> {
    mass_matrix_of(&UR5E, q)
}

/// q̈ = M(q)⁻¹ (τ − b(q, q̇)); gravity on, no contacts or limits.
pub fn forward_dynamics(q: &JointVec, qd: &JointVec, tau: &JointVec) -> JointVec {
    let m = mass_matrix(q);
    let rhs = tau - bias(q, qd);
    m.cholesky().expect("the mass matrix is positive definite").solve(&rhs)
}

/// Kinetic energy ½ q̇ᵀ M q̇ and potential energy of the arm (world z up).
pub fn energy(q: &JointVec, qd: &JointVec) -> (f64, f64) {
    let kinetic = 0.5 * qd.dot(&(mass_matrix(q) * qd));
    let poses = crate::kinematics::body_poses(q);
    let potential = UR5E
        .joints
        .iter()
        .zip(&poses)
        .map(|(j, pose)| -j.mass * UR5E.gravity.dot(&(pose.translation.vector + pose.rotation * j.com)))
        .sum();
    (kinetic, potential)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn random(rng: &mut StdRng, scale: f64) -> JointVec {
        JointVec::from_fn(|_, _| rng.random_range(-scale..scale))
    }

    #[test]
    fn crba_equals_rnea_columns() {
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..20 {
            let q = random(&mut rng, 3.0);
            let m = mass_matrix(&q);
            for j in 0..DOF {
                let mut e = JointVec::zeros();
                e[j] = 1.0;
                let col = rnea_with(&UR5E, &q, &JointVec::zeros(), &e, Vector3::zeros());
                for i in 0..DOF {
                    let arm = if i == j { UR5E.joints[i].armature } else { 0.0 };
                    assert!((m[(i, j)] - col[i] - arm).abs() < 1e-12, "M[{i},{j}]");
                }
            }
            assert!(m.cholesky().is_some());
        }
    }

    #[test]
    fn forward_and_inverse_dynamics_agree() {
        let mut rng = StdRng::seed_from_u64(2);
        for _ in 0..20 {
            let (q, qd, tau) = (random(&mut rng, 3.0), random(&mut rng, 2.0), random(&mut rng, 20.0));
            let qdd = forward_dynamics(&q, &qd, &tau);
            let back = rnea_with(&UR5E, &q, &qd, &qdd, UR5E.gravity)
                + JointVec::from_fn(|i, _| UR5E.joints[i].armature * qdd[i]);
            assert!((back - tau).norm() < 1e-9 * (1.0 + tau.norm()));
        }
    }

    #[test]
    fn coriolis_is_consistent_with_the_mass_matrix_derivative() {
        // Power balance: d/dt(½ q̇ᵀMq̇) = q̇ᵀ(τ − g) for any τ; with τ = 0 and gravity off,
        // q̇ᵀ C q̇ = ½ q̇ᵀ Ṁ q̇.
        let mut rng = StdRng::seed_from_u64(3);
        let q = random(&mut rng, 3.0);
        let qd = random(&mut rng, 1.0);
        let c = rnea_with(&UR5E, &q, &qd, &JointVec::zeros(), Vector3::zeros());
        let h = 1e-6;
        let mdot = (mass_matrix(&(q + qd * h)) - mass_matrix(&(q - qd * h))) / (2.0 * h);
        assert!((qd.dot(&c) - 0.5 * qd.dot(&(mdot * qd))).abs() < 1e-6);
    }

    #[test]
    fn gravity_is_the_gradient_of_potential_energy() {
        let mut rng = StdRng::seed_from_u64(4);
        let q = random(&mut rng, 3.0);
        let g = gravity(&q);
        for i in 0..DOF {
            let mut dq = JointVec::zeros();
            dq[i] = 1e-6;
            let grad = (energy(&(q + dq), &JointVec::zeros()).1 - energy(&(q - dq), &JointVec::zeros()).1) / 2e-6;
            assert!((grad - g[i]).abs() < 1e-6, "joint {i}: {grad} vs {}", g[i]);
        }
    }
}

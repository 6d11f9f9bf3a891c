//! Forward kinematics of the tool site, its geometric Jacobian, and closed-form inverse
//! kinematics (all eight branches) through the standard UR DH parameters, which reproduce
//! this model's tool pose exactly up to two fixed transforms (base and tool).

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Matrix4, SMatrix, Translation3, Unit, UnitQuaternion};

use crate::JointVec;
use crate::model::{DOF, UR5E};

/// A rigid pose in the world frame.
pub type Pose = Isometry3<f64>;

/// World poses of the six moving bodies (each at its joint).
pub fn body_poses(q: &JointVec) -> [Pose; DOF] {
    let r = &*UR5E;
    let mut parent = Pose::from_parts(Translation3::identity(), r.base_quat);
    std::array::from_fn(|i| {
        let j = &r.joints[i];
        let local = Pose::from_parts(
            Translation3::from(j.pos),
            j.quat * UnitQuaternion::from_axis_angle(&Unit::new_unchecked(j.axis), q[i]),
        );
        parent *= local;
        parent
    })
}

/// World pose of the tool site (`attachment_site`).
pub fn tool_pose(q: &JointVec) -> Pose {
    let last = body_poses(q)[DOF - 1];
    last * Pose::from_parts(Translation3::from(UR5E.site_pos), UR5E.site_quat)
}

/// The tool site's position, orientation (w, x, y, z) and linear velocity in the world frame
/// at joints `q` moving at `qd`.
pub fn tool_motion(q: &JointVec, qd: &JointVec) -> ([f64; 3], [f64; 4], [f64; 3]) {
    let pose = tool_pose(q);
    let v = jacobian(q).fixed_view::<3, DOF>(0, 0) * qd;
    let (p, r) = (pose.translation.vector, pose.rotation);
    ([p.x, p.y, p.z], [r.w, r.i, r.j, r.k], [v.x, v.y, v.z])
}

/// Geometric Jacobian of the tool site: rows 0–2 linear velocity, rows 3–5 angular velocity,
/// both in world coordinates.
pub fn jacobian(q: &JointVec) -> SMatrix<f64, 6, DOF> {
    let poses = body_poses(q);
    let p = tool_pose(q).translation.vector;
    let mut jac = SMatrix::<f64, 6, DOF>::zeros();
    for (i, (pose, joint)) in poses.iter().zip(&UR5E.joints).enumerate() {
        let z = pose.rotation * joint.axis;
        let lin = z.cross(&(p - pose.translation.vector));
        jac.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
        jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    jac
}

/// Standard DH parameters of the UR5e as modelled.
const D1: f64 = 0.163;
const A2: f64 = -0.425;
const A3: f64 = -0.392;
const D4: f64 = 0.134;
const D5: f64 = 0.1;
const D6: f64 = 0.1;
const DH: [(f64, f64, f64); DOF] =
    [(D1, 0.0, FRAC_PI_2), (0.0, A2, 0.0), (0.0, A3, 0.0), (D4, 0.0, FRAC_PI_2), (D5, 0.0, -FRAC_PI_2), (D6, 0.0, 0.0)];

fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    Matrix4::new(ct, -st * ca, st * sa, a * ct, st, ct * ca, -ct * sa, a * st, 0.0, sa, ca, d, 0.0, 0.0, 0.0, 1.0)
}

fn dh_chain(q: &JointVec) -> Matrix4<f64> {
    (0..DOF).fold(Matrix4::identity(), |t, i| t * dh(q[i], DH[i].0, DH[i].1, DH[i].2))
}

/// The fixed transforms world ← DH base and DH flange ← tool site.
struct Offsets {
    base: Matrix4<f64>,
    tool: Matrix4<f64>,
}

static OFFSETS: std::sync::LazyLock<Offsets> = std::sync::LazyLock::new(|| {
    // The DH flange frame coincides with the tool site; the DH base differs from the world by
    // the base body's placement. Both are read off q = 0 (a test checks they hold everywhere).
    let q0 = JointVec::zeros();
    let base = tool_pose(&q0).to_homogeneous() * dh_chain(&q0).try_inverse().expect("rigid");
    Offsets { base, tool: Matrix4::identity() }
});

fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// Up to 8 IK solutions, held inline: the controller solves IK every tick and must not allocate.
#[derive(Debug, Clone, Copy)]
pub struct Solutions {
    q: [JointVec; 8],
    len: usize,
}

impl Solutions {
    const NONE: Self = Self { q: [JointVec::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0); 8], len: 0 };

    fn push(&mut self, q: JointVec) {
        self.q[self.len] = q;
        self.len += 1;
    }
}

impl std::ops::Deref for Solutions {
    type Target = [JointVec];
    fn deref(&self) -> &[JointVec] {
        &self.q[..self.len]
    }
}

/// All closed-form solutions (up to 8) with FK(q) = `pose`, each joint in (−π, π]. Branches
/// that do not exist (target out of reach) are left out; at a wrist singularity (θ₅ ≈ 0)
/// θ₆ is set to `q6_hint`.
pub fn ik(pose: &Pose, q6_hint: f64) -> Solutions {
    let off = &*OFFSETS;
    let t = off.base.try_inverse().expect("rigid") * pose.to_homogeneous() * off.tool.try_inverse().expect("rigid");
    let (n, o, a, p) = (
        t.fixed_view::<3, 1>(0, 0).into_owned(),
        t.fixed_view::<3, 1>(0, 1).into_owned(),
        t.fixed_view::<3, 1>(0, 2).into_owned(),
        t.fixed_view::<3, 1>(0, 3).into_owned(),
    );
    let p05 = p - a * D6;
    let reach = (p05.x * p05.x + p05.y * p05.y).sqrt();
    if reach < D4 - 1e-12 {
        return Solutions::NONE;
    }
    let psi = p05.y.atan2(p05.x);
    let phi = (D4 / reach).clamp(-1.0, 1.0).asin();
    let mut out = Solutions::NONE;
    for t1 in [psi + phi, psi + PI - phi] {
        let (s1, c1) = t1.sin_cos();
        // z₁ = (sin θ₁, −cos θ₁, 0): p05·z₁ = d₄ and a·z₁ = cos θ₅.
        let c5 = (a.x * s1 - a.y * c1).clamp(-1.0, 1.0);
        for t5 in [c5.acos(), -c5.acos()] {
            let s5 = t5.sin();
            let t6 = if s5.abs() < 1e-10 {
                q6_hint
            } else {
                (-(o.x * s1 - o.y * c1) / s5).atan2((n.x * s1 - n.y * c1) / s5)
            };
            // The planar 3R chain (joints 2–4) from frame 1 to frame 4.
            let t14 = dh(t1, DH[0].0, DH[0].1, DH[0].2).try_inverse().expect("rigid")
                * t
                * dh(t6, DH[5].0, DH[5].1, DH[5].2).try_inverse().expect("rigid")
                * dh(t5, DH[4].0, DH[4].1, DH[4].2).try_inverse().expect("rigid");
            let (px, py) = (t14[(0, 3)], t14[(1, 3)]);
            let c3 = (px * px + py * py - A2 * A2 - A3 * A3) / (2.0 * A2 * A3);
            if c3.abs() > 1.0 + 1e-9 {
                continue;
            }
            let c3 = c3.clamp(-1.0, 1.0);
            for t3 in [c3.acos(), -c3.acos()] {
                let t2 = py.atan2(px) - (A3 * t3.sin()).atan2(A2 + A3 * t3.cos());
                let t234 = t14[(1, 0)].atan2(t14[(0, 0)]);
                let t4 = t234 - t2 - t3;
                out.push(JointVec::from([t1, t2, t3, t4, t5, t6].map(wrap)));
            }
        }
    }
    out
}

/// The IK solution nearest to `q_ref`, each joint moved by whole turns towards `q_ref` where
/// the joint range allows (the UR5e joints span ±2π). `None` if the pose is unreachable.
pub fn ik_nearest(pose: &Pose, q_ref: &JointVec) -> Option<JointVec> {
    ik(pose, q_ref[5])
        .iter()
        .map(|&q| {
            let mut q = q;
            for i in 0..DOF {
                let (lo, hi) = UR5E.joints[i].range;
                let shifted = q_ref[i] + wrap(q[i] - q_ref[i]);
                if shifted >= lo && shifted <= hi {
                    q[i] = shifted;
                }
            }
            q
        })
        .min_by(|a, b| (a - q_ref).norm_squared().total_cmp(&(b - q_ref).norm_squared()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn random_q(rng: &mut StdRng) -> JointVec {
        JointVec::from_fn(|_, _| rng.random_range(-PI..PI))
    }

    fn pose_error(a: &Pose, b: &Pose) -> f64 {
        (a.translation.vector - b.translation.vector).norm() + a.rotation.angle_to(&b.rotation)
    }

    #[test]
    fn dh_chain_reproduces_the_model() {
        let mut rng = StdRng::seed_from_u64(5);
        for _ in 0..200 {
            let q = random_q(&mut rng);
            let via_dh = OFFSETS.base * dh_chain(&q) * OFFSETS.tool;
            let direct = tool_pose(&q).to_homogeneous();
            assert!((via_dh - direct).norm() < 1e-12, "{q}");
        }
    }

    #[test]
    fn home_tool_position() {
        let p = tool_pose(&JointVec::from(crate::HOME)).translation.vector;
        // Menagerie UR5e home: the tool hangs in front of the base at about 0.49 m height.
        assert!((p.z - 0.4869).abs() < 2e-3 && p.norm() < 0.8, "{p}");
    }

    #[test]
    fn ik_finds_every_branch() {
        let mut rng = StdRng::seed_from_u64(6);
        let mut worst: f64 = 0.0;
        for _ in 0..10_000 {
            let q = random_q(&mut rng);
            let pose = tool_pose(&q);
            let sols = ik(&pose, q[5]);
            assert!(!sols.is_empty() && sols.len() <= 8);
            for s in sols.iter() {
                worst = worst.max(pose_error(&tool_pose(s), &pose));
            }
            let found = sols.iter().any(|s| (0..DOF).all(|i| wrap(s[i] - q[i]).abs() < 1e-6));
            assert!(found, "the generating configuration {q} is one of the branches");
        }
        println!("IK over 10 000 random poses: worst FK(IK) residual {worst:.2e} (m + rad)");
        assert!(worst < 1e-9, "worst residual {worst}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut rng = StdRng::seed_from_u64(7);
        let q = random_q(&mut rng);
        let jac = jacobian(&q);
        for i in 0..DOF {
            let mut dq = JointVec::zeros();
            dq[i] = 1e-7;
            let dp = (tool_pose(&(q + dq)).translation.vector - tool_pose(&(q - dq)).translation.vector) / 2e-7;
            assert!((dp - jac.fixed_view::<3, 1>(0, i)).norm() < 1e-6);
        }
    }

    #[test]
    fn nearest_branch_is_the_nearby_configuration() {
        let q = JointVec::from(crate::HOME);
        let pose = tool_pose(&q);
        let near = ik_nearest(&pose, &(q + JointVec::repeat(0.01))).unwrap();
        assert!((near - q).norm() < 1e-8);
    }
}

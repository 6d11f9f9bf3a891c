//! The Menagerie UR5e's numbers (body placement, joint axes, inertias, actuators).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Degrees of freedom.
pub const DOF: usize = 6;

/// The UR5e's joint speed limit, rad/s: 180 °/s on every joint (UR5e technical specification).
pub const MAX_JOINT_SPEED: f64 = std::f64::consts::PI;

/// The home keyframe.
// The Menagerie file's own literals, not π/2: the model must equal MuJoCo's to the last bit.
#[allow(clippy::approx_constant)]
pub const HOME: [f64; DOF] = [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

/// One moving body and the revolute joint that connects it to its parent.
#[derive(Debug, Clone)]
pub struct Joint {
    pub name: &'static str,
    /// Body origin in the parent frame, and the body's orientation relative to the parent.
    pub pos: Vector3<f64>,
    pub quat: UnitQuaternion<f64>,
    /// Joint axis in the body frame.
    pub axis: Vector3<f64>,
    /// Position limits, rad.
    pub range: (f64, f64),
    pub mass: f64,
    /// Centre of mass in the body frame.
    pub com: Vector3<f64>,
    /// Rotational inertia about the centre of mass, in the body frame.
    pub inertia: Matrix3<f64>,
    /// Rotor inertia added to the mass matrix diagonal.
    pub armature: f64,
    pub damping: f64,
    /// Position servo: τ = kp (q* − q) − kv q̇, clamped to ±torque_limit.
    pub kp: f64,
    pub kv: f64,
    pub torque_limit: f64,
}

/// The whole robot: the fixed base placement and six joints in chain order.
#[derive(Debug, Clone)]
pub struct Robot {
    /// The base body's orientation in the world (turned 180° about z).
    pub base_quat: UnitQuaternion<f64>,
    pub joints: [Joint; DOF],
    /// Tool site (`attachment_site`) in the last body.
    pub site_pos: Vector3<f64>,
    pub site_quat: UnitQuaternion<f64>,
    /// Gravity in the world frame.
    pub gravity: Vector3<f64>,
}

/// A MuJoCo (w, x, y, z) quaternion, normalised.
fn q(w: f64, x: f64, y: f64, z: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
}

fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

/// Principal inertia `d` in a frame rotated by `quat` relative to the body.
fn inertia(d: [f64; 3], quat: UnitQuaternion<f64>) -> Matrix3<f64> {
    let r = quat.to_rotation_matrix();
    r.matrix() * Matrix3::from_diagonal(&Vector3::from(d)) * r.matrix().transpose()
}

#[allow(clippy::too_many_arguments)]
fn joint(
    name: &'static str,
    pos: Vector3<f64>,
    quat: UnitQuaternion<f64>,
    axis: Vector3<f64>,
    limit: f64,
    mass: f64,
    com: Vector3<f64>,
    inertia: Matrix3<f64>,
    big: bool,
) -> Joint {
    let (kp, kv, torque_limit) = if big { (2000.0, 400.0, 150.0) } else { (500.0, 100.0, 28.0) };
    Joint {
        name,
        pos,
        quat,
        axis,
        range: (-limit, limit),
        mass,
        com,
        inertia,
        armature: 0.1,
        damping: 0.0,
        kp,
        kv,
        torque_limit,
    }
}

impl Robot {
    /// The Menagerie UR5e.
    // The joint ranges are the Menagerie file's literals (6.28319, 3.1415), not 2π and π: the
    // model must equal MuJoCo's to the last bit.
    #[allow(clippy::approx_constant)]
    pub fn ur5e() -> Self {
        let id = UnitQuaternion::identity();
        let y90 = q(1.0, 0.0, 1.0, 0.0);
        let two_pi = 6.28319;
        let wrist = [0.0025599, 0.0025599, 0.0021942];
        Self {
            base_quat: q(0.0, 0.0, 0.0, -1.0),
            joints: [
                joint(
                    "shoulder_pan",
                    v(0.0, 0.0, 0.163),
                    id,
                    Vector3::z(),
                    two_pi,
                    3.7,
                    v(0.0, 0.0, 0.0),
                    inertia([0.0102675, 0.0102675, 0.00666], id),
                    true,
                ),
                joint(
                    "shoulder_lift",
                    v(0.0, 0.138, 0.0),
                    y90,
                    Vector3::y(),
                    two_pi,
                    8.393,
                    v(0.0, 0.0, 0.2125),
                    inertia([0.133886, 0.133886, 0.0151074], id),
                    true,
                ),
                joint(
                    "elbow",
                    v(0.0, -0.131, 0.425),
                    id,
                    Vector3::y(),
                    3.1415,
                    2.275,
                    v(0.0, 0.0, 0.196),
                    inertia([0.0311796, 0.0311796, 0.004095], id),
                    true,
                ),
                joint(
                    "wrist_1",
                    v(0.0, 0.0, 0.392),
                    y90,
                    Vector3::y(),
                    two_pi,
                    1.219,
                    v(0.0, 0.127, 0.0),
                    inertia(wrist, id),
                    false,
                ),
                joint(
                    "wrist_2",
                    v(0.0, 0.127, 0.0),
                    id,
                    Vector3::z(),
                    two_pi,
                    1.219,
                    v(0.0, 0.0, 0.1),
                    inertia(wrist, id),
                    false,
                ),
                joint(
                    "wrist_3",
                    v(0.0, 0.0, 0.1),
                    id,
                    Vector3::y(),
                    two_pi,
                    0.1889,
                    v(0.0, 0.0771683, 0.0),
                    inertia([0.000132134, 0.0000990863, 0.0000990863], q(1.0, 0.0, 0.0, 1.0)),
                    false,
                ),
            ],
            site_pos: v(0.0, 0.1, 0.0),
            site_quat: q(-1.0, 1.0, 0.0, 0.0),
            gravity: v(0.0, 0.0, -9.81),
        }
    }
}

/// The robot, built once.
pub static UR5E: std::sync::LazyLock<Robot> = std::sync::LazyLock::new(Robot::ur5e);

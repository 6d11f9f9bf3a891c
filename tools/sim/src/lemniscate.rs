//! The figure-eight that the demonstrations and the simulated hand follow: a lemniscate of
//! Gerono through the home tool position.

use glam::DVec3;
use ur5e::JointVec;

/// x = (W/2)·sin ωt, y = (H/2)·sin 2ωt in a plane through `centre`.
#[derive(Debug, Clone, Copy)]
pub struct Lemniscate {
    pub freq_hz: f64,
    /// Extents (m): width along `u`, height along `v`.
    pub width: f64,
    pub height: f64,
    pub centre: DVec3,
    pub u: DVec3,
    pub v: DVec3,
}

impl Lemniscate {
    /// The paper's figure-eight: 0.2 × 0.1 m at 0.2 Hz, horizontal, through the home tool position.
    pub fn paper() -> Self {
        let p = ur5e::tool_pose(&JointVec::from(ur5e::HOME)).translation.vector;
        Self { freq_hz: 0.2, width: 0.2, height: 0.1, centre: DVec3::new(p.x, p.y, p.z), u: DVec3::X, v: DVec3::Y }
    }

    pub fn position(&self, t: f64) -> DVec3 {
        let w = std::f64::consts::TAU * self.freq_hz;
        self.centre + self.u * (0.5 * self.width * (w * t).sin()) + self.v * (0.5 * self.height * (2.0 * w * t).sin())
    }

    pub fn velocity(&self, t: f64) -> DVec3 {
        let w = std::f64::consts::TAU * self.freq_hz;
        self.u * (0.5 * self.width * w * (w * t).cos()) + self.v * (self.height * w * (2.0 * w * t).cos())
    }
}

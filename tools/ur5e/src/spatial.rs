//! Minimal spatial (6-D) algebra in Featherstone's conventions, angular part first. Motion
//! vectors (ω, v) and force vectors (n, f) are split into two 3-vectors for speed; the 6×6 forms
//! are used only by the composite-rigid-body algorithm.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Motion {
    pub w: Vector3<f64>,
    pub v: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Force {
    pub n: Vector3<f64>,
    pub f: Vector3<f64>,
}

impl Motion {
    pub fn new(w: Vector3<f64>, v: Vector3<f64>) -> Self {
        Self { w, v }
    }
    /// Motion cross product self ×ₘ m.
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion { w: self.w.cross(&m.w), v: self.w.cross(&m.v) + self.v.cross(&m.w) }
    }
    /// Force cross product self ×_f f.
    pub fn cross_force(&self, f: &Force) -> Force {
        Force { n: self.w.cross(&f.n) + self.v.cross(&f.f), f: self.w.cross(&f.f) }
    }
    pub fn scale(&self, s: f64) -> Motion {
        Motion { w: self.w * s, v: self.v * s }
    }
    pub fn dot(&self, f: &Force) -> f64 {
        self.w.dot(&f.n) + self.v.dot(&f.f)
    }
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(self.w.x, self.w.y, self.w.z, self.v.x, self.v.y, self.v.z)
    }
}

impl std::ops::Add for Motion {
    type Output = Motion;
    fn add(self, o: Motion) -> Motion {
        Motion { w: self.w + o.w, v: self.v + o.v }
    }
}

impl std::ops::Add for Force {
    type Output = Force;
    fn add(self, o: Force) -> Force {
        Force { n: self.n + o.n, f: self.f + o.f }
    }
}

/// A change of coordinates from a parent frame to a child frame: `e` rotates parent
/// coordinates into child coordinates, `r` is the child origin in parent coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub e: Matrix3<f64>,
    pub r: Vector3<f64>,
}

impl Transform {
    /// Parent → child for motion vectors.
    pub fn apply_motion(&self, m: &Motion) -> Motion {
        Motion { w: self.e * m.w, v: self.e * (m.v - self.r.cross(&m.w)) }
    }
    /// Child → parent for force vectors (the transpose of the motion transform).
    pub fn apply_force_transpose(&self, f: &Force) -> Force {
        let fp = self.e.transpose() * f.f;
        Force { n: self.e.transpose() * f.n + self.r.cross(&fp), f: fp }
    }
    /// The 6×6 motion transform [[E, 0], [−E[r]ₓ, E]].
    pub fn matrix(&self) -> Matrix6<f64> {
        let mut x = Matrix6::zeros();
        x.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.e);
        x.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.e);
        x.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-self.e * skew(&self.r)));
        x
    }
}

pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// A rigid body's spatial inertia about its frame origin: mass, centre of mass and rotational
/// inertia about the centre of mass, all in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertia {
    pub mass: f64,
    pub com: Vector3<f64>,
    pub i_com: Matrix3<f64>,
}

impl Inertia {
    /// I · (ω, v): momentum h = m (v − c × ω), angular momentum I_c ω + c × h.
    pub fn apply(&self, m: &Motion) -> Force {
        let h = (m.v - self.com.cross(&m.w)) * self.mass;
        Force { n: self.i_com * m.w + self.com.cross(&h), f: h }
    }
    /// [[I_c + m[c][c]ᵀ, m[c]], [m[c]ᵀ, m·1]].
    pub fn matrix(&self) -> Matrix6<f64> {
        let c = skew(&self.com);
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&(self.i_com + c * c.transpose() * self.mass));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(c * self.mass));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(c.transpose() * self.mass));
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&(Matrix3::identity() * self.mass));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_forms_agree_with_the_fast_forms() {
        let t = Transform {
            e: *nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 1.1).matrix(),
            r: Vector3::new(0.1, -0.4, 0.25),
        };
        let m = Motion::new(Vector3::new(0.5, -1.0, 2.0), Vector3::new(-0.3, 0.2, 0.7));
        assert!((t.matrix() * m.to_vector() - t.apply_motion(&m).to_vector()).norm() < 1e-12);
        let inertia = Inertia {
            mass: 2.0,
            com: Vector3::new(0.1, 0.2, -0.3),
            i_com: Matrix3::new(0.3, 0.01, 0.0, 0.01, 0.2, 0.02, 0.0, 0.02, 0.1),
        };
        let f = inertia.apply(&m);
        let fv = Vector6::new(f.n.x, f.n.y, f.n.z, f.f.x, f.f.y, f.f.z);
        assert!((inertia.matrix() * m.to_vector() - fv).norm() < 1e-12);
        let ft = t.apply_force_transpose(&f);
        let ftv = Vector6::new(ft.n.x, ft.n.y, ft.n.z, ft.f.x, ft.f.y, ft.f.z);
        assert!((t.matrix().transpose() * fv - ftv).norm() < 1e-12);
    }
}

//! Small geometric helpers on top of glam: colour type, shading frames, rays.

pub use glam::{Mat3, Mat4, Vec2, Vec3, Vec3A, Vec4};

/// Linear RGB radiance / reflectance. The renderer is RGB throughout (as Mitsuba's `*_rgb` variants).
pub type Rgb = Vec3;

pub const PI: f32 = std::f32::consts::PI;
pub const INV_PI: f32 = 1.0 / PI;
pub const INV_2PI: f32 = 0.5 / PI;
pub const INV_4PI: f32 = 0.25 / PI;

/// Offset used to start secondary rays off a surface, scaled by the hit's magnitude.
pub fn ray_epsilon(p: Vec3) -> f32 {
    1e-4 * (1.0 + p.abs().max_element())
}

/// Mean of the three channels (luminance-free "average" as Mitsuba uses for RR and power).
pub fn avg(c: Rgb) -> f32 {
    (c.x + c.y + c.z) / 3.0
}

/// Rec.709 luminance.
pub fn luminance(c: Rgb) -> f32 {
    0.212671 * c.x + 0.715160 * c.y + 0.072169 * c.z
}

/// An orthonormal basis with `n` as its z axis; BSDFs work in this local frame.
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub s: Vec3,
    pub t: Vec3,
    pub n: Vec3,
}

impl Frame {
    /// Duff et al. 2017 branchless ONB.
    pub fn from_normal(n: Vec3) -> Self {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        let s = Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
        let t = Vec3::new(b, sign + n.y * n.y * a, -n.y);
        Frame { s, t, n }
    }
    #[inline]
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.s), v.dot(self.t), v.dot(self.n))
    }
    #[inline]
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.s * v.x + self.t * v.y + self.n * v.z
    }
}

#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: Vec3,
    pub d: Vec3,
    pub tmax: f32,
}

impl Ray {
    pub fn new(o: Vec3, d: Vec3) -> Self {
        Ray {
            o,
            d,
            tmax: f32::INFINITY,
        }
    }
    /// A ray leaving a surface point, nudged along the geometric normal to the side of `d`.
    pub fn spawn(p: Vec3, ng: Vec3, d: Vec3) -> Self {
        let off = ng * ray_epsilon(p) * if d.dot(ng) >= 0.0 { 1.0 } else { -1.0 };
        Ray {
            o: p + off,
            d,
            tmax: f32::INFINITY,
        }
    }
    /// A shadow ray from a surface point towards `target`, stopping just short of it.
    pub fn spawn_to(p: Vec3, ng: Vec3, target: Vec3) -> Self {
        let d0 = target - p;
        let mut r = Ray::spawn(p, ng, d0);
        let d = target - r.o;
        let len = d.length();
        r.d = d / len;
        r.tmax = len * (1.0 - 1e-4);
        r
    }
    pub fn at(&self, t: f32) -> Vec3 {
        self.o + self.d * t
    }
}

/// Cosine of the local direction's angle to the z axis.
#[inline]
pub fn cos_theta(w: Vec3) -> f32 {
    w.z
}

/// Reflect `w` about the z axis (local frame).
#[inline]
pub fn reflect_local(w: Vec3) -> Vec3 {
    Vec3::new(-w.x, -w.y, w.z)
}

/// Reflect `w` about normal `n`.
#[inline]
pub fn reflect(w: Vec3, n: Vec3) -> Vec3 {
    2.0 * w.dot(n) * n - w
}

/// True when every component is finite.
pub fn finite3(v: Vec3) -> bool {
    v.is_finite()
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn frame_is_orthonormal() {
        for n in [
            Vec3::Z,
            -Vec3::Z,
            Vec3::new(0.3, -0.5, 0.8).normalize(),
            Vec3::X,
        ] {
            let f = Frame::from_normal(n);
            assert!(
                f.s.dot(f.t).abs() < 1e-5 && f.s.dot(f.n).abs() < 1e-5 && f.t.dot(f.n).abs() < 1e-5
            );
            let v = Vec3::new(0.1, 0.7, -0.2);
            assert!((f.to_world(f.to_local(v)) - v).length() < 1e-5);
        }
    }
}

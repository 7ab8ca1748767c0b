//! Keyframe animation as glTF 2.0 defines it: a node's translation, rotation or scale sampled
//! at a time from key times and values, with STEP, LINEAR (quaternions: spherical) or
//! CUBICSPLINE (Hermite, with in- and out-tangents per key) interpolation. Before the first key
//! the first value holds, after the last the last: what glTF viewers show.

use crate::math::Vec3;
use glam::{Quat, Vec4};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    Step,
    Linear,
    CubicSpline,
}

/// One animated property: key times (seconds, increasing) and values, 3 components for a
/// translation or scale (w = 0) and 4 for a rotation quaternion (x, y, z, w). A cubic spline
/// holds three values per key: in-tangent, value, out-tangent.
#[derive(Clone, Debug)]
pub struct Track {
    pub times: Vec<f32>,
    pub values: Vec<Vec4>,
    pub interpolation: Interpolation,
    pub rotation: bool,
}

impl Track {
    /// Why the track cannot be sampled, if it cannot: no keys, times not finite or not
    /// increasing, a value count that does not match the keys, a value that is not finite.
    pub fn problem(&self) -> Option<String> {
        if self.times.is_empty() {
            return Some("no key times".into());
        }
        if let Some(t) = self.times.iter().find(|t| !t.is_finite()) {
            return Some(format!("key time {t} is not finite"));
        }
        if let Some(w) = self.times.windows(2).find(|w| w[1] <= w[0]) {
            return Some(format!("key times must increase ({} then {})", w[0], w[1]));
        }
        let per_key = if self.interpolation == Interpolation::CubicSpline {
            3
        } else {
            1
        };
        if self.values.len() != per_key * self.times.len() {
            return Some(format!(
                "{} key times but {} values ({per_key} per key expected)",
                self.times.len(),
                self.values.len()
            ));
        }
        if self.values.iter().any(|v| !v.is_finite()) {
            return Some("a key value is not finite".into());
        }
        if self.rotation {
            // Cubic-spline tangents need not be unit; the keys' values must be rotations.
            let value_at = |k: usize| self.values[per_key * k + per_key / 2];
            if let Some(k) = (0..self.times.len()).find(|&k| !(value_at(k).length() > 1e-3)) {
                return Some(format!(
                    "rotation key {k} {:?} is (nearly) zero, not a rotation",
                    value_at(k).to_array()
                ));
            }
        }
        None
    }

    /// The value at time `t` (the track must have no [`Track::problem`]). A rotation that
    /// interpolates to zero (a cubic spline between q and −q) comes out NaN: check the result.
    pub fn sample(&self, t: f32) -> Vec4 {
        let cubic = self.interpolation == Interpolation::CubicSpline;
        let value = |k: usize| {
            if cubic {
                self.values[3 * k + 1]
            } else {
                self.values[k]
            }
        };
        let n = self.times.len();
        // Written so that a NaN time takes the first key instead of an index out of range.
        let out = if n == 1 || !(t > self.times[0]) {
            value(0)
        } else if t >= self.times[n - 1] {
            value(n - 1)
        } else {
            // The key at or before t: times[k] ≤ t < times[k + 1].
            let k = self.times.partition_point(|&x| x <= t) - 1;
            let (t0, t1) = (self.times[k], self.times[k + 1]);
            let s = (t - t0) / (t1 - t0);
            match self.interpolation {
                Interpolation::Step => value(k),
                // Equal keys give their value exactly, bit for bit: exporters key constant
                // transforms, and a mesh moved by rounding would change the scene's hash, which
                // the caches check.
                Interpolation::Linear if value(k) == value(k + 1) => value(k),
                Interpolation::Linear if self.rotation => {
                    let (a, b) = (Quat::from_vec4(value(k)), Quat::from_vec4(value(k + 1)));
                    Vec4::from(a.normalize().slerp(b.normalize(), s))
                }
                Interpolation::Linear => value(k) + (value(k + 1) - value(k)) * s,
                Interpolation::CubicSpline => {
                    let dt = t1 - t0;
                    let (p0, m0) = (value(k), self.values[3 * k + 2] * dt);
                    let (p1, m1) = (value(k + 1), self.values[3 * (k + 1)] * dt);
                    let (s2, s3) = (s * s, s * s * s);
                    // p0·h00 + p1·h01 written as p0 + (p1 − p0)·h01 (h00 + h01 = 1): exact
                    // for a constant track.
                    p0 + (p1 - p0) * (-2.0 * s3 + 3.0 * s2)
                        + m0 * (s3 - 2.0 * s2 + s)
                        + m1 * (s3 - s2)
                }
            }
        };
        if self.rotation { out.normalize() } else { out }
    }
}

/// A node's animated parts at one time; `None` where no track animates that part.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    pub translation: Option<Vec3>,
    pub rotation: Option<Quat>,
    pub scale: Option<Vec3>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(times: &[f32], values: &[[f32; 4]], interpolation: Interpolation) -> Track {
        Track {
            times: times.to_vec(),
            values: values.iter().map(|v| Vec4::from_array(*v)).collect(),
            interpolation,
            rotation: false,
        }
    }

    #[test]
    fn step_linear_and_clamped_ends() {
        let keys = [
            [0.0, 0.0, 5.0, 0.0],
            [2.0, 0.0, 5.0, 0.0],
            [2.0, 4.0, 5.0, 0.0],
        ];
        let lin = track(&[0.0, 2.0, 3.0], &keys, Interpolation::Linear);
        assert_eq!(lin.problem(), None);
        assert_eq!(lin.sample(1.0), Vec4::new(1.0, 0.0, 5.0, 0.0));
        assert_eq!(lin.sample(2.5), Vec4::new(2.0, 2.0, 5.0, 0.0));
        assert_eq!(lin.sample(-1.0), Vec4::from_array(keys[0]));
        assert_eq!(lin.sample(9.0), Vec4::from_array(keys[2]));
        assert_eq!(lin.sample(2.0), Vec4::from_array(keys[1]));
        let step = track(&[0.0, 2.0, 3.0], &keys, Interpolation::Step);
        assert_eq!(step.sample(1.99), Vec4::from_array(keys[0]));
        assert_eq!(step.sample(2.0), Vec4::from_array(keys[1]));
    }

    #[test]
    fn cubic_spline_is_hermite_with_tangents_scaled_by_the_key_interval() {
        // Zero tangents: smoothstep between the values.
        let z = [0.0; 4];
        let flat = track(
            &[0.0, 2.0],
            &[z, [0.0; 4], z, z, [8.0, 0.0, 0.0, 0.0], z],
            Interpolation::CubicSpline,
        );
        assert_eq!(flat.problem(), None);
        let s: f32 = 0.25;
        let smooth = 8.0 * (3.0 * s * s - 2.0 * s * s * s);
        assert!((flat.sample(0.5).x - smooth).abs() < 1e-6);
        // Tangents of a straight line at unit speed (value per second) reproduce the line.
        let one = [1.0, 0.0, 0.0, 0.0];
        let line = track(
            &[1.0, 3.0],
            &[
                one,
                [1.0, 0.0, 0.0, 0.0],
                one,
                one,
                [3.0, 0.0, 0.0, 0.0],
                one,
            ],
            Interpolation::CubicSpline,
        );
        for t in [1.0, 1.5, 2.2, 3.0] {
            assert!((line.sample(t).x - t).abs() < 1e-5, "{t}");
        }
    }

    #[test]
    fn constant_tracks_give_their_value_bit_for_bit() {
        let v = [0.1, 0.3, 1.7, 0.0];
        let z = [0.0; 4];
        for (interp, values) in [
            (Interpolation::Linear, vec![v, v]),
            (Interpolation::CubicSpline, vec![z, v, z, z, v, z]),
        ] {
            let c = track(&[0.0, 1.0], &values, interp);
            for t in [0.3, 0.7, 0.123_456] {
                assert_eq!(c.sample(t), Vec4::from_array(v), "{interp:?} at {t}");
            }
        }
        let q = Quat::from_rotation_z(0.3).to_array();
        let mut r = track(&[0.0, 1.0], &[q, q], Interpolation::Linear);
        r.rotation = true;
        assert_eq!(r.sample(0.7), Vec4::from(Quat::from_array(q).normalize()));
        // A NaN time takes the first key rather than panicking.
        assert_eq!(r.sample(f32::NAN), r.sample(0.0));
    }

    #[test]
    fn rotations_interpolate_on_the_sphere() {
        let quarter = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
        let mut r = track(
            &[0.0, 1.0],
            &[Quat::IDENTITY.to_array(), quarter.to_array()],
            Interpolation::Linear,
        );
        r.rotation = true;
        assert_eq!(r.problem(), None);
        let half = Quat::from_vec4(r.sample(0.5));
        let want = Quat::from_rotation_y(std::f32::consts::FRAC_PI_4);
        assert!(half.angle_between(want) < 1e-5, "{half:?}");
        r.values[1] = Vec4::ZERO;
        assert!(r.problem().unwrap().contains("not a rotation"));
    }

    #[test]
    fn malformed_tracks_say_why() {
        let v = [[0.0; 4], [1.0, 0.0, 0.0, 0.0]];
        let back = track(&[1.0, 0.5], &v, Interpolation::Linear);
        assert!(back.problem().unwrap().contains("must increase"));
        let short = track(&[0.0, 1.0], &v, Interpolation::CubicSpline);
        assert!(short.problem().unwrap().contains("3 per key"));
        let nan = track(&[0.0, f32::NAN], &v, Interpolation::Linear);
        assert!(nan.problem().unwrap().contains("not finite"));
        let empty = track(&[], &[], Interpolation::Step);
        assert!(empty.problem().is_some());
    }
}

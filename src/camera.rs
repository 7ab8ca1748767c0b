//! Cameras in Mitsuba's convention: camera space looks down +z, +y is up and +x is *left*
//! (what `lookat` builds), so image x grows towards camera −x.

use crate::math::{Mat4, Ray, Vec2, Vec3};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FovAxis {
    X,
    Y,
    Diagonal,
    Smaller,
    Larger,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// Field of view in degrees along `fov_axis`.
    Perspective { fov: f32, fov_axis: FovAxis },
    /// Half-height of the view in world units (YafaRay `scale` / 2).
    Orthographic { half_height: f32 },
}

#[derive(Clone, Debug)]
pub struct Camera {
    pub to_world: Mat4,
    pub projection: Projection,
    pub near_clip: f32,
    pub far_clip: f32,
    /// Thin-lens aperture radius (0: pinhole) and focus distance.
    pub aperture_radius: f32,
    pub focus_distance: f32,
}

impl Default for Camera {
    fn default() -> Self {
        Camera {
            to_world: Mat4::IDENTITY,
            projection: Projection::Perspective {
                fov: 45.0,
                fov_axis: FovAxis::X,
            },
            near_clip: 1e-2,
            far_clip: 1e4,
            aperture_radius: 0.0,
            focus_distance: 1.0,
        }
    }
}

impl Camera {
    /// Builds Mitsuba's `lookat` camera-to-world matrix.
    pub fn look_at(origin: Vec3, target: Vec3, up: Vec3) -> Mat4 {
        let dir = (target - origin).normalize();
        let left = up.cross(dir).normalize();
        let new_up = dir.cross(left);
        Mat4::from_cols(
            left.extend(0.0),
            new_up.extend(0.0),
            dir.extend(0.0),
            origin.extend(1.0),
        )
    }

    /// Moves the camera to `from` and/or turns it to look at `to` (without `to` it keeps its
    /// direction), keeping its up direction and its handedness, and sets the perspective field of
    /// view to `fov` degrees along its current axis. An orthographic camera has no field of view.
    pub fn override_view(
        &mut self,
        from: Option<Vec3>,
        to: Option<Vec3>,
        fov: Option<f32>,
    ) -> std::result::Result<(), String> {
        if from.is_some() || to.is_some() {
            let m = self.to_world;
            let origin = m.w_axis.truncate();
            let dir = m.z_axis.truncate().normalize_or_zero();
            let up = m.y_axis.truncate().normalize_or_zero();
            // Without a target the camera moves and keeps its direction (what a file's camera
            // looked at is not kept once its matrix is built).
            let origin = from.unwrap_or(origin);
            let target = to.unwrap_or(origin + dir);
            let new_dir = (target - origin).normalize_or_zero();
            if new_dir == Vec3::ZERO {
                return Err("the camera's position and target coincide".into());
            }
            // Keep the old up unless the new view looks along it.
            let up = if up.cross(new_dir).length() < 1e-3 {
                if Vec3::Y.cross(new_dir).length() < 1e-3 {
                    Vec3::Z
                } else {
                    Vec3::Y
                }
            } else {
                up
            };
            let mut w = Camera::look_at(origin, target, up);
            // A mirrored camera (Mitsuba's `scale x="-1"`) stays mirrored, and a scaled one keeps
            // its scale (an orthographic view's size, the clip distances).
            let (mx, my, mz) = (
                m.x_axis.truncate(),
                m.y_axis.truncate(),
                m.z_axis.truncate(),
            );
            if mx.dot(my.cross(mz)) < 0.0 {
                w.x_axis = -w.x_axis;
            }
            w.x_axis *= mx.length();
            w.y_axis *= my.length();
            w.z_axis *= mz.length();
            self.to_world = w;
            // A thin lens focuses on the new target.
            if to.is_some() && self.aperture_radius > 0.0 {
                self.focus_distance = (target - origin).length();
            }
        }
        if let Some(f) = fov {
            match &mut self.projection {
                Projection::Perspective { fov, .. } => *fov = f,
                Projection::Orthographic { .. } => {
                    return Err("--fov: the scene's camera is orthographic".into());
                }
            }
        }
        Ok(())
    }

    /// Half extents of the image plane at z = 1 for a film of `w`×`h` pixels.
    fn half_extent(&self, w: u32, h: u32) -> Vec2 {
        let aspect = w as f32 / h as f32;
        match self.projection {
            Projection::Perspective { fov, fov_axis } => {
                let t = (fov.to_radians() * 0.5).tan();
                let axis = match fov_axis {
                    FovAxis::Smaller => {
                        if aspect > 1.0 {
                            FovAxis::Y
                        } else {
                            FovAxis::X
                        }
                    }
                    FovAxis::Larger => {
                        if aspect > 1.0 {
                            FovAxis::X
                        } else {
                            FovAxis::Y
                        }
                    }
                    a => a,
                };
                match axis {
                    FovAxis::X => Vec2::new(t, t / aspect),
                    FovAxis::Y => Vec2::new(t * aspect, t),
                    _ => {
                        let diag = (1.0 + aspect * aspect).sqrt();
                        Vec2::new(t * aspect / diag, t / diag)
                    }
                }
            }
            Projection::Orthographic { half_height } => {
                Vec2::new(half_height * aspect, half_height)
            }
        }
    }

    /// Primary ray through film position `film` (pixels, (0,0) = top-left corner) of a `w`×`h` film;
    /// `lens` is a unit-square sample for the aperture.
    pub fn generate_ray(&self, film: Vec2, w: u32, h: u32, lens: Vec2) -> Ray {
        let e = self.half_extent(w, h);
        let sx = 1.0 - 2.0 * film.x / w as f32;
        let sy = 1.0 - 2.0 * film.y / h as f32;
        let (o_cam, d_cam) = match self.projection {
            Projection::Perspective { .. } => {
                let d = Vec3::new(sx * e.x, sy * e.y, 1.0).normalize();
                if self.aperture_radius > 0.0 {
                    let focus = d * (self.focus_distance / d.z);
                    let l = crate::sampling::square_to_concentric_disc(lens) * self.aperture_radius;
                    let o = Vec3::new(l.x, l.y, 0.0);
                    (o, (focus - o).normalize())
                } else {
                    (Vec3::ZERO, d)
                }
            }
            Projection::Orthographic { .. } => (Vec3::new(sx * e.x, sy * e.y, 0.0), Vec3::Z),
        };
        // Start at the near plane, as Mitsuba does; the far plane bounds the ray.
        let o = self.to_world.transform_point3(o_cam);
        let d = self.to_world.transform_vector3(d_cam);
        let scale = d.length();
        let d = d / scale;
        let near_t = self.near_clip / d_cam.z.max(1e-6) * scale;
        let far_t = self.far_clip / d_cam.z.max(1e-6) * scale;
        Ray {
            o: o + d * near_t,
            d,
            tmax: far_t - near_t,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn centre_ray_looks_at_target_and_left_is_left() {
        let m = Camera::look_at(Vec3::new(0.0, 0.0, 5.0), Vec3::ZERO, Vec3::Y);
        let cam = Camera {
            to_world: m,
            near_clip: 0.0,
            ..Default::default()
        };
        let r = cam.generate_ray(Vec2::new(50.0, 50.0), 100, 100, Vec2::ZERO);
        assert!((r.d - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
        // The left edge of the image must look towards world -x when looking down -z with y up.
        let left = cam.generate_ray(Vec2::new(0.0, 50.0), 100, 100, Vec2::ZERO);
        assert!(left.d.x < 0.0);
        let top = cam.generate_ray(Vec2::new(50.0, 0.0), 100, 100, Vec2::ZERO);
        assert!(top.d.y > 0.0);
    }

    /// `--camera-from` / `--camera-to` / `--fov` move a file's camera: the centre ray then runs
    /// from the new place to the new target, a mirrored camera stays mirrored, and from alone
    /// keeps the direction.
    #[test]
    fn override_view_moves_turns_and_keeps_handedness() {
        let centre = |c: &Camera| c.generate_ray(Vec2::new(50.0, 50.0), 100, 100, Vec2::ZERO);
        let left = |c: &Camera| c.generate_ray(Vec2::new(0.0, 50.0), 100, 100, Vec2::ZERO);
        for mirrored in [false, true] {
            let mut m = Camera::look_at(Vec3::new(0.0, 0.0, 5.0), Vec3::ZERO, Vec3::Y);
            if mirrored {
                m *= Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
            }
            let mut cam = Camera {
                to_world: m,
                near_clip: 0.0,
                ..Default::default()
            };
            let side_before = left(&cam).d.x;
            cam.override_view(
                Some(Vec3::new(3.0, 1.0, 0.0)),
                Some(Vec3::new(0.0, 1.0, 0.0)),
                Some(30.0),
            )
            .unwrap();
            let r = centre(&cam);
            assert!((r.o - Vec3::new(3.0, 1.0, 0.0)).length() < 1e-5);
            assert!((r.d - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-5);
            // Looking down −x with y up, the image's left is +z (−x before: looking down −z);
            // mirrored, the other way round in both views.
            assert_eq!(
                left(&cam).d.z > 0.0,
                side_before < 0.0,
                "mirrored {mirrored}"
            );
            assert!(matches!(cam.projection, Projection::Perspective { fov, .. } if fov == 30.0));
            cam.override_view(Some(Vec3::new(3.0, 2.0, 0.0)), None, None)
                .unwrap();
            assert!((centre(&cam).d - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-5);
            assert!(
                cam.override_view(None, Some(Vec3::new(3.0, 2.0, 0.0)), None)
                    .is_err()
            );
        }
        let mut ortho = Camera {
            projection: Projection::Orthographic { half_height: 1.0 },
            ..Default::default()
        };
        assert!(ortho.override_view(None, None, Some(40.0)).is_err());
        // A scaled camera (an orthographic view 5× as wide) keeps its scale when moved.
        ortho.to_world = Camera::look_at(Vec3::new(0.0, 0.0, 5.0), Vec3::ZERO, Vec3::Y)
            * Mat4::from_scale(Vec3::splat(5.0));
        ortho.near_clip = 0.0;
        let edge = |c: &Camera| c.generate_ray(Vec2::new(0.0, 50.0), 100, 100, Vec2::ZERO);
        let before = edge(&ortho).o - centre(&ortho).o;
        ortho
            .override_view(Some(Vec3::new(0.0, 0.0, 9.0)), None, None)
            .unwrap();
        let after = edge(&ortho).o - centre(&ortho).o;
        assert!(
            (before.length() - after.length()).abs() < 1e-4,
            "{before} {after}"
        );
        // A thin lens refocuses on the new target.
        let mut lens = Camera {
            aperture_radius: 0.1,
            focus_distance: 1.0,
            ..Default::default()
        };
        lens.override_view(Some(Vec3::new(0.0, 0.0, 4.0)), Some(Vec3::ZERO), None)
            .unwrap();
        assert!((lens.focus_distance - 4.0).abs() < 1e-5);
    }
}

//! YafaRay lights and backgrounds.
//!
//! Units: YafaRay's surface BSDFs evaluate to π × the physical value (Lambert gives ρ, not ρ/π) and
//! its direct-light estimator is `f · L · |cos| / pdf` with the light's own colour and pdf. Matching
//! its estimates term by term gives physical quantities:
//! - `pointlight`, `spotlight`: intensity I = π · color · power (W/sr);
//! - `sunlight`, `directional`: irradiance E = π · color · power;
//! - `arealight`, `meshlight`/`objectlight` (their colour is scaled by π and their pdf too):
//!   radiance L = π · color · power;
//! - `spherelight` (its pdf is π × the solid-angle pdf, its colour is not scaled): L = color · power;
//! - emissive materials (`light_mat`, `shinydiffusemat` emit) are radiance as written;
//! - backgrounds: radiance = colour · power.
//!
//! Backgrounds with `ibl` (or `background_light`) become lights; without, YafaRay shows them to camera
//! rays only, which is [`Scene::backdrop`](crate::scene::Scene::backdrop).

use super::Builder;
use super::geometry::sphere_mesh;
use super::parse::Section;
use crate::error::Result;
use crate::light::{EnvMap, Light};
use crate::material::Material;
use crate::math::{Mat3, PI, Rgb, Vec2, Vec3};
use crate::texture::{ColorSpace, Image};
use std::collections::HashMap;

/// YafaRay is z-up; our environment maps are y-up: map +y → world +z, map x → world x.
fn env_to_world() -> Mat3 {
    Mat3::from_cols(Vec3::X, Vec3::Z, -Vec3::Y)
}

/// A lat-long image in [`EnvMap`]'s layout, each texel the background radiance `f(world dir)`.
fn bake_env(w: usize, h: usize, f: impl Fn(Vec3) -> Rgb) -> Image {
    let m = env_to_world();
    let mut rgb = Vec::with_capacity(w * h);
    for y in 0..h {
        let theta = PI * (y as f32 + 0.5) / h as f32;
        for x in 0..w {
            let phi = 2.0 * PI * (x as f32 + 0.5) / w as f32;
            let d = Vec3::new(
                phi.sin() * theta.sin(),
                theta.cos(),
                -phi.cos() * theta.sin(),
            );
            let c = f(m * d);
            rgb.push(if c.is_finite() {
                c.max(Rgb::ZERO)
            } else {
                Rgb::ZERO
            });
        }
    }
    Image::new(w, h, rgb, None)
}

/// Preetham, Shirley & Smits (1999) daylight, as YafaRay's `sunsky` evaluates it: xyY from the
/// Perez distributions, luminance scaled by 1/15000, faded below the horizon, clamped to [0, 1].
pub struct Preetham {
    sun: Vec3,
    theta_s: f32,
    zenith: [f32; 3],
    perez: [[f32; 5]; 3],
}

impl Preetham {
    pub fn new(sun_dir: Vec3, turbidity: f32, vars: [f32; 5]) -> Self {
        let sun = sun_dir.normalize_or(Vec3::Z);
        let t = turbidity;
        let ts = sun.z.clamp(-1.0, 1.0).acos();
        let (t2, t3) = (ts * ts, ts * ts * ts);
        let chi = (4.0 / 9.0 - t / 120.0) * (PI - 2.0 * ts);
        let zy = ((4.0453 * t - 4.9710) * chi.tan() - 0.2155 * t + 2.4192) * 1000.0;
        let zx = (0.00165 * t3 - 0.00375 * t2 + 0.00209 * ts) * t * t
            + (-0.02903 * t3 + 0.06377 * t2 - 0.03202 * ts + 0.00394) * t
            + (0.11693 * t3 - 0.21196 * t2 + 0.06052 * ts + 0.25886);
        let zyy = (0.00275 * t3 - 0.00610 * t2 + 0.00317 * ts) * t * t
            + (-0.04214 * t3 + 0.08970 * t2 - 0.04153 * ts + 0.00516) * t
            + (0.15346 * t3 - 0.26756 * t2 + 0.06670 * ts + 0.26688);
        let coef = |a: [f32; 5], b: [f32; 5]| -> [f32; 5] {
            std::array::from_fn(|i| (a[i] * t + b[i]) * vars[i])
        };
        let py = coef(
            [0.17872, -0.35540, -0.02266, 0.12064, -0.06696],
            [-1.46303, 0.42749, 5.32505, -2.57705, 0.37027],
        );
        let px = coef(
            [-0.01925, -0.06651, -0.00041, -0.06409, -0.00325],
            [-0.25922, 0.00081, 0.21247, -0.89887, 0.04517],
        );
        let pyy = coef(
            [-0.01669, -0.09495, -0.00792, -0.04405, -0.01092],
            [-0.26078, 0.00921, 0.21023, -1.65369, 0.05291],
        );
        Preetham {
            sun,
            theta_s: ts,
            zenith: [zy, zx, zyy],
            perez: [py, px, pyy],
        }
    }

    fn perez(&self, l: &[f32; 5], theta: f32, gamma: f32, zenith: f32) -> f32 {
        let e = |x: f32| x.min(80.0).exp();
        let f = |th: f32, g: f32| {
            (1.0 + l[0] * e(l[1] / th.cos().max(1e-3)))
                * (1.0 + l[2] * e(l[3] * g) + l[4] * g.cos() * g.cos())
        };
        zenith * f(theta, gamma) / f(0.0, self.theta_s)
    }

    pub fn eval(&self, d: Vec3) -> Rgb {
        let d = d.normalize_or(Vec3::Z);
        let mut theta = d.z.clamp(-1.0, 1.0).acos();
        let mut fade = 1.0;
        if theta > 0.5 * PI {
            let h = 1.0 - (theta / PI - 0.5) * 2.0;
            fade = h * h * (3.0 - 2.0 * h);
            theta = 0.5 * PI;
        }
        if self.theta_s > 0.5 * PI && theta <= 0.5 * PI {
            let mut n = 1.0 - (0.5 - theta / PI) * 2.0;
            n *= 1.0 - (self.theta_s / PI - 0.5) * 2.0;
            fade *= n * n * (3.0 - 2.0 * n);
        }
        // Below the horizon the horizon's colour is stretched down (and faded).
        let phi = if d.x == 0.0 && d.y == 0.0 {
            0.5 * PI
        } else {
            d.y.atan2(d.x)
        };
        let dir = Vec3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        );
        let gamma = dir.dot(self.sun).clamp(-1.0, 1.0).acos();
        let x = self.perez(&self.perez[1], theta, gamma, self.zenith[1]);
        let y = self.perez(&self.perez[2], theta, gamma, self.zenith[2]);
        let yy = self.perez(&self.perez[0], theta, gamma, self.zenith[0]) * fade / 15000.0;
        if y <= 0.0 {
            return Rgb::ZERO;
        }
        let xx = x / y * yy;
        let zz = (1.0 - x - y) / y * yy;
        Rgb::new(
            3.240479 * xx - 1.537_15 * yy - 0.498535 * zz,
            -0.969256 * xx + 1.875992 * yy + 0.041556 * zz,
            0.055648 * xx - 0.204043 * yy + 1.057311 * zz,
        )
        .clamp(Rgb::ZERO, Rgb::ONE)
    }
}

impl Builder<'_> {
    /// Light material for emitter geometry we create (area quads, sphere lights).
    fn emitter_material(&mut self) -> u32 {
        if let Some(id) = self.emitter_mat {
            return id;
        }
        let id = self.scene.materials.len() as u32;
        self.scene
            .materials
            .push(Material::diffuse("yafaray light", Rgb::ZERO));
        self.emitter_mat = Some(id);
        id
    }

    fn light_enabled(&self, s: &Section) -> Result<bool> {
        s.params.at(self.file).bool("light_enabled", true)
    }

    /// Emission overrides for meshes that a light names as its shape (meshlight, objectlight,
    /// a spherelight with an object), by mesh name.
    pub fn mesh_lights(&mut self) -> Result<HashMap<String, (Rgb, bool)>> {
        let mut out = HashMap::new();
        let doc = self.doc;
        for s in &doc.lights {
            if !self.light_enabled(s)? {
                continue;
            }
            let l = s.params.at(self.file);
            let ty = l.str("type", "")?;
            let col = l.color("color", Rgb::ONE)? * l.float_at_least("power", 1.0, 0.0)?;
            let object = match (l.str_opt("object_name")?, l.map.get("object")) {
                (Some(n), _) if !n.is_empty() => Some(n.to_string()),
                (_, Some(_)) => Some(l.int("object", 0)?.to_string()),
                _ => None,
            };
            let (radiance, two_sided) = match ty {
                "meshlight" | "objectlight" => (col * PI, l.bool("double_sided", false)?),
                // The file's sphere mesh may be wound either way; both sides emit (the inside is
                // closed off, so this only costs samples).
                "spherelight" => (col, true),
                _ => continue,
            };
            let Some(obj) = object else {
                if ty != "spherelight" {
                    return Err(l.err(format!("{ty} names no object (object / object_name)")));
                }
                continue;
            };
            if !doc.meshes.iter().any(|m| m.name == obj) {
                if ty == "spherelight" {
                    continue;
                }
                return Err(self.err(
                    l.map.line,
                    format!("light '{}' refers to unknown object '{obj}'", s.name),
                ));
            }
            out.insert(obj, (radiance, two_sided));
        }
        // v4 objects that name their light.
        for m in &doc.meshes {
            if let Some(ln) = &m.light_name {
                if out.contains_key(&m.name) {
                    continue;
                }
                match doc.lights.iter().find(|s| &s.name == ln) {
                    Some(_) => {}
                    None => {
                        let msg = format!("object '{}' names unknown light '{ln}'", m.name);
                        self.warn(m.line, msg);
                    }
                }
            }
        }
        Ok(out)
    }

    pub fn build_lights(&mut self, mesh_lights: &HashMap<String, (Rgb, bool)>) -> Result<()> {
        let doc = self.doc;
        for s in &doc.lights {
            if !self.light_enabled(s)? {
                continue;
            }
            let l = s.params.at(self.file);
            let ty = l.str("type", "")?;
            let col = l.color("color", Rgb::ONE)? * l.float_at_least("power", 1.0, 0.0)?;
            match ty {
                "pointlight" => self.scene.lights.push(Light::Point {
                    pos: l.point("from", Vec3::ZERO)?,
                    intensity: col * PI,
                }),
                "spotlight" | "ieslight" => {
                    if ty == "ieslight" {
                        self.warn(s.params.line, format!("light '{}': ieslight is approximated by a spotlight (no IES profile)", s.name));
                    }
                    let from = l.point("from", Vec3::ZERO)?;
                    let to = l.point("to", Vec3::new(0.0, 0.0, -1.0))?;
                    let dir = (to - from).normalize_or_zero();
                    if dir == Vec3::ZERO {
                        return Err(l.err("spotlight 'from' and 'to' coincide"));
                    }
                    let angle = l
                        .float_within(
                            "cone_angle",
                            if ty == "ieslight" { 180.0 } else { 45.0 },
                            0.0,
                            180.0,
                        )?
                        .max(0.01)
                        .to_radians();
                    let blend = l.float_within("blend", 0.15, 0.0, 1.0)?;
                    self.scene.lights.push(Light::Spot {
                        pos: from,
                        dir,
                        intensity: col * PI,
                        cos_cutoff: angle.cos(),
                        cos_falloff: (angle * (1.0 - blend)).cos(),
                    });
                }
                "sunlight" | "directional" => {
                    let d = l.point("direction", Vec3::Z)?.normalize_or_zero();
                    if d == Vec3::ZERO {
                        return Err(l.err("light direction is zero"));
                    }
                    if ty == "directional" && !l.bool("infinite", true)? {
                        self.warn(s.params.line, format!("light '{}': a radius-limited directional light is treated as infinite", s.name));
                    }
                    self.scene.lights.push(Light::Directional {
                        dir: -d,
                        irradiance: col * PI,
                    });
                }
                "arealight" => {
                    let c = l.point("corner", Vec3::ZERO)?;
                    let p1 = l.point("point1", Vec3::ZERO)?;
                    let p2 = l.point("point2", Vec3::ZERO)?;
                    let quad = [c, p1, p1 + p2 - c, p2];
                    let mat = self.emitter_material();
                    let first = self.scene.triangles.len();
                    let dropped =
                        self.scene
                            .add_mesh(&quad, &[], &[], &[[0, 1, 2], [0, 2, 3]], mat, true);
                    if dropped == 2 {
                        return Err(l.err("arealight corner, point1 and point2 span no area"));
                    }
                    self.scene.make_area_lights(first, col * PI, false);
                }
                "spherelight" => {
                    let named = l
                        .str_opt("object_name")?
                        .filter(|s| !s.is_empty())
                        .map(String::from)
                        .or(l
                            .map
                            .get("object")
                            .map(|_| l.int("object", 0).unwrap_or(0).to_string()));
                    if named.as_ref().is_some_and(|n| mesh_lights.contains_key(n)) {
                        continue; // that mesh is the light
                    }
                    if let Some(n) = &named {
                        // Else a second light came silently beside the one meant.
                        self.warn(
                            s.params.line,
                            format!(
                                "light '{}': spherelight names object '{n}', which is no light \
                                 mesh; its own sphere (from, radius) is used",
                                s.name
                            ),
                        );
                    }
                    let r = l.float("radius", 1.0)?;
                    if r <= 0.0 {
                        return Err(l.err("spherelight radius must be positive"));
                    }
                    let (p, n, idx) = sphere_mesh(l.point("from", Vec3::ZERO)?, r, 24, 48);
                    let mat = self.emitter_material();
                    let first = self.scene.triangles.len();
                    self.scene.add_mesh(&p, &n, &[], &idx, mat, false);
                    self.scene.make_area_lights(first, col, false);
                }
                "meshlight" | "objectlight" => {} // made in mesh_lights
                "bglight" | "bgPortalLight" => {
                    self.warn(
                        s.params.line,
                        format!(
                            "light '{}': {ty} is implied by the background's ibl setting; skipped",
                            s.name
                        ),
                    );
                }
                other => {
                    return Err(self.err(
                        l.line_of("type"),
                        format!("light '{}' has unknown type '{other}' (known: pointlight, spotlight, sunlight, directional, arealight, spherelight, meshlight, objectlight)", s.name),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The background named by the render settings (or the only one), as a light or a backdrop.
    pub fn build_background(&mut self, name: Option<&str>) -> Result<()> {
        let doc = self.doc;
        let sec = match name {
            Some(n) => match doc.backgrounds.iter().find(|b| b.name == n) {
                Some(b) => b,
                None => {
                    let line = self.render_line("background_name");
                    return Err(
                        self.err(line, format!("background_name '{n}' names no <background>"))
                    );
                }
            },
            None => match doc.backgrounds.first() {
                Some(b) => b,
                None => return Ok(()),
            },
        };
        let l = sec.params.at(self.file);
        let power = l.float_at_least("power", 1.0, 0.0)?;
        let ibl = l.bool("ibl", false)? || l.bool("background_light", false)?;
        let ty = l.str("type", "constant")?;
        let light = match ty {
            "constant" => Light::Constant {
                radiance: l.color("color", Rgb::ZERO)? * power,
            },
            "gradientback" => {
                let hz = l.color("horizon_color", Rgb::ONE)?;
                let ze = l.color("zenith_color", Rgb::new(0.4, 0.5, 1.0))?;
                let hg = l.color("horizon_ground_color", hz)?;
                let zg = l.color("zenith_ground_color", ze)?;
                let img = bake_env(256, 128, |d| {
                    if d.z >= 0.0 {
                        (ze * d.z + hz * (1.0 - d.z)) * power
                    } else {
                        (zg * -d.z + hg * (1.0 + d.z)) * power
                    }
                });
                Light::Env(Box::new(EnvMap::new(img, 1.0, env_to_world())))
            }
            "textureback" => {
                let tname = l
                    .str_opt("texture")?
                    .ok_or_else(|| l.err("textureback has no texture"))?;
                let img = self.background_image(tname, l.line_of("texture"))?;
                let rot = l.float("rotation", 0.0)? / 360.0;
                let angular = matches!(l.str("mapping", "sphere")?, "angular" | "probe");
                let src = &self.scene.images[img as usize];
                let (w, h) = if angular {
                    (1024, 512)
                } else {
                    (src.width.clamp(8, 4096), src.height.clamp(4, 2048))
                };
                let (sr, cr) = ((2.0 * PI * rot).sin(), (2.0 * PI * rot).cos());
                let baked = bake_env(w, h, |d| {
                    let uv = if angular {
                        // Light probe: the image disc looks along +y.
                        let q = Vec3::new(d.x * cr + d.y * sr, -d.x * sr + d.y * cr, d.z);
                        let r = (q.x * q.x + q.z * q.z).sqrt();
                        let k = if r > 0.0 {
                            q.y.clamp(-1.0, 1.0).acos() / PI / r
                        } else {
                            0.0
                        };
                        // YafaRay flips y between texture space and image rows.
                        Vec2::new(0.5 * q.x * k + 0.5, 0.5 * q.z * k + 0.5)
                    } else {
                        let mut az = d.y.atan2(d.x);
                        if az < 0.0 {
                            az += 2.0 * PI;
                        }
                        let u = (1.0 - az / (2.0 * PI) + rot).rem_euclid(1.0);
                        let v_top = d.z.clamp(-1.0, 1.0).acos() / PI;
                        Vec2::new(u, 1.0 - v_top)
                    };
                    src.eval(uv) * power
                });
                Light::Env(Box::new(EnvMap::new(baked, 1.0, env_to_world())))
            }
            "sunsky" | "darksky" => {
                if ty == "darksky" {
                    self.warn(sec.params.line, "darksky is approximated by the Preetham sky of sunsky (no night sky, no spectral exposure)");
                }
                let from = l.point("from", Vec3::ONE)?;
                let vars = [
                    l.float("a_var", 1.0)?,
                    l.float("b_var", 1.0)?,
                    l.float("c_var", 1.0)?,
                    l.float("d_var", 1.0)?,
                    l.float("e_var", 1.0)?,
                ];
                let sky = Preetham::new(from, l.float("turbidity", 4.0)?.clamp(1.0, 30.0), vars);
                let scale = power
                    * if ty == "darksky" {
                        l.float("bright", 1.0)?
                    } else {
                        1.0
                    };
                let img = bake_env(256, 128, |d| sky.eval(d) * scale);
                if l.bool("add_sun", false)? {
                    self.warn(sec.params.line, "add_sun: the sun is a white directional light of irradiance π·sun_power (no spectral attenuation)");
                    self.scene.lights.push(Light::Directional {
                        dir: -from.normalize_or(Vec3::Z),
                        irradiance: Rgb::splat(PI * l.float("sun_power", 1.0)?),
                    });
                }
                Light::Env(Box::new(EnvMap::new(img, 1.0, env_to_world())))
            }
            other => {
                return Err(self.err(
                    l.line_of("type"),
                    format!("background '{}' has unknown type '{other}' (known: constant, gradientback, textureback, sunsky, darksky)", sec.name),
                ));
            }
        };
        if ibl {
            self.scene.lights.push(light);
        } else {
            self.scene.backdrop = Some(light);
        }
        Ok(())
    }

    fn background_image(&mut self, tname: &str, line: u32) -> Result<u32> {
        let doc = self.doc;
        let Some(t) = doc.textures.iter().find(|t| t.name == tname) else {
            return Err(self.err(line, format!("unknown texture '{tname}'")));
        };
        let tl = t.params.at(self.file);
        let (params, what) = match tl.str_opt("image_name")? {
            Some(i) => match doc.images.iter().find(|x| x.name == i) {
                Some(x) => (&x.params, "image"),
                None => {
                    return Err(self.err(tl.line_of("image_name"), format!("unknown image '{i}'")));
                }
            },
            None => (&t.params, "texture"),
        };
        let pl = params.at(self.file);
        let f = pl
            .str_opt("filename")?
            .ok_or_else(|| pl.err(format!("{what} has no filename")))?;
        let cs = if pl.str("color_space", "sRGB")?.eq_ignore_ascii_case("srgb") {
            ColorSpace::Srgb
        } else {
            ColorSpace::Linear
        };
        self.load_image(f, cs, pl.line_of("filename"))
    }
}

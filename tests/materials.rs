//! Statistical and analytic tests of every BSDF: chi² goodness of fit of each lobe's sampler and
//! of the whole-BSDF sampler against their pdfs, inverse-map round trips, weight consistency,
//! energy bounds, reciprocity and two-sided handling.

use microrender::material::{Bsdf, BsdfCtx, Coating, LobeKind, Material, Microfacet};
use microrender::math::{PI, Rgb, Vec2, Vec3};
use microrender::sampling::Pcg32;
use microrender::texture::Tex;

fn ctx() -> BsdfCtx<'static> {
    BsdfCtx {
        images: &[],
        uv: Vec2::ZERO,
    }
}

fn mat(bsdf: Bsdf) -> Material {
    Material {
        name: "test".into(),
        bsdf,
        two_sided: false,
        opacity: None,
        normal_detail: None,
    }
}

fn c(v: f32) -> Tex {
    Tex::Const(Rgb::splat(v))
}

fn dir(theta_deg: f32, phi_deg: f32) -> Vec3 {
    let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
    Vec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
}

fn conductor(alpha: f32, d: Microfacet) -> Bsdf {
    Bsdf::Conductor {
        eta: Rgb::new(0.2, 0.92, 1.1),
        k: Rgb::new(3.9, 2.45, 2.14),
        specular: Rgb::ONE,
        alpha,
        distribution: d,
        schlick_f0: None,
        multiscatter: false,
    }
}

fn plastic(alpha: f32, d: Microfacet, rho: f32, nonlinear: bool) -> Bsdf {
    Bsdf::Plastic {
        diffuse: c(rho),
        specular: Rgb::ONE,
        eta: 1.5,
        alpha,
        nonlinear,
        distribution: d,
        coating: Coating::Interface,
    }
}

/// glTF's dielectric (albedo-scaled), with coat weight `specular`.
fn mix_plastic(alpha: f32, d: Microfacet, rho: f32, specular: f32) -> Bsdf {
    Bsdf::Plastic {
        diffuse: c(rho),
        specular: Rgb::splat(specular),
        eta: 1.5,
        alpha,
        nonlinear: false,
        distribution: d,
        coating: Coating::AlbedoScaled,
    }
}

fn coated(base: Bsdf, weight: f32, alpha: f32) -> Bsdf {
    base.with_clear_coat(Some((weight, alpha)))
}

fn glass(alpha: f32, d: Microfacet) -> Bsdf {
    Bsdf::Dielectric {
        eta: 1.5,
        alpha,
        reflect: Rgb::ONE,
        transmit: Rgb::ONE,
        distribution: d,
    }
}

/// A representative set of non-delta materials (name, material).
fn rough_materials() -> Vec<(String, Material)> {
    let mut v = vec![
        (
            "diffuse".to_string(),
            mat(Bsdf::Diffuse {
                reflectance: c(0.7),
            }),
        ),
        (
            "oren-nayar 0.3".into(),
            mat(Bsdf::OrenNayar {
                reflectance: c(0.8),
                sigma: 0.3,
            }),
        ),
        (
            "oren-nayar 1.0".into(),
            mat(Bsdf::OrenNayar {
                reflectance: c(0.8),
                sigma: 1.0,
            }),
        ),
    ];
    for a in [0.05f32, 0.2, 0.8] {
        v.push((
            format!("ggx conductor {a}"),
            mat(conductor(a, Microfacet::Ggx)),
        ));
        v.push((
            format!("ggx roughplastic {a}"),
            mat(plastic(a, Microfacet::Ggx, 0.5, a > 0.1)),
        ));
        v.push((
            format!("ggx roughglass {a}"),
            mat(glass(a, Microfacet::Ggx)),
        ));
        v.push((
            format!("ggx albedo-scaled plastic {a}"),
            mat(mix_plastic(a, Microfacet::Ggx, 0.6, 1.0)),
        ));
    }
    for a in [0.1f32, 0.5] {
        v.push((
            format!("beckmann conductor {a}"),
            mat(conductor(a, Microfacet::Beckmann)),
        ));
        v.push((
            format!("beckmann roughplastic {a}"),
            mat(plastic(a, Microfacet::Beckmann, 0.3, false)),
        ));
        v.push((
            format!("beckmann roughglass {a}"),
            mat(glass(a, Microfacet::Beckmann)),
        ));
    }
    v.push((
        "principled (Disney) plastic 0.5".into(),
        mat(Bsdf::Plastic {
            diffuse: c(0.5),
            specular: Rgb::ONE,
            eta: 1.5,
            alpha: 0.25,
            nonlinear: false,
            distribution: Microfacet::Ggx,
            coating: Coating::Disney { roughness: 0.5 },
        }),
    ));
    v.push((
        "smooth plastic".into(),
        mat(plastic(0.0, Microfacet::Ggx, 0.6, false)),
    ));
    for (name, base, weight, alpha) in [
        (
            "diffuse",
            Bsdf::Diffuse {
                reflectance: c(0.6),
            },
            1.0,
            0.1,
        ),
        (
            "ggx conductor 0.2",
            conductor(0.2, Microfacet::Ggx),
            0.7,
            0.05,
        ),
        (
            "albedo-scaled plastic 0.5",
            mix_plastic(0.5, Microfacet::Ggx, 0.4, 1.0),
            1.0,
            0.3,
        ),
        ("ggx roughglass 0.3", glass(0.3, Microfacet::Ggx), 0.5, 0.05),
    ] {
        v.push((
            format!("clear coat {alpha} over {name}"),
            mat(coated(base, weight, alpha)),
        ));
    }
    v.push((
        "blend diffuse/ggx conductor".into(),
        mat(Bsdf::Blend {
            a: Box::new(Bsdf::Diffuse {
                reflectance: c(0.5),
            }),
            b: Box::new(conductor(0.3, Microfacet::Ggx)),
            weight: c(0.3),
        }),
    ));
    v
}

fn wos(m: &Material) -> Vec<Vec3> {
    let mut v = vec![
        dir(0.0, 0.0),
        dir(35.0, 20.0),
        dir(70.0, 200.0),
        dir(85.0, 90.0),
    ];
    if matches!(m.bsdf, Bsdf::Dielectric { .. }) {
        // From inside the glass, below and beyond the critical angle.
        v.push(-dir(30.0, 60.0));
        v.push(-dir(60.0, 300.0));
    }
    v
}

// ---------- chi² machinery ----------

const NT: usize = 20; // cos θ bins over [-1, 1] (equal solid angle)
const NP: usize = 40; // φ bins
const SUB: usize = 16; // sub-samples per bin side for integrating the pdf

/// Histogram frame. The surface normal is the pole when the lobe's peak `c` is away from it, so
/// that the horizon (where pdfs are discontinuous) is a bin boundary; a peak near the normal
/// gets a pole perpendicular to it instead, so that the peak sits where cells are regular.
struct Hist {
    e1: Vec3,
    e2: Vec3,
    pole: Vec3,
}

impl Hist {
    fn around(c: Vec3) -> Hist {
        if c.z.abs() < 0.8 {
            return Hist {
                e1: Vec3::X,
                e2: Vec3::Y,
                pole: Vec3::Z,
            };
        }
        let helper = if c.x.abs() < 0.6 { Vec3::X } else { Vec3::Y };
        let pole = c.cross(helper).normalize();
        let e1 = c.normalize();
        let e2 = pole.cross(e1);
        Hist { e1, e2, pole }
    }

    fn bin_of(&self, w: Vec3) -> usize {
        let (x, y, z) = (w.dot(self.e1), w.dot(self.e2), w.dot(self.pole));
        let t = (((z.clamp(-1.0, 1.0) + 1.0) * 0.5 * NT as f32) as usize).min(NT - 1);
        let mut phi = y.atan2(x);
        if phi < 0.0 {
            phi += 2.0 * PI;
        }
        let p = ((phi / (2.0 * PI) * NP as f32) as usize).min(NP - 1);
        t * NP + p
    }

    /// Integral of `pdf` over bin `(t, p)` by the midpoint rule on a `sub`² grid.
    fn integrate_bin(&self, pdf: &dyn Fn(Vec3) -> f32, t: usize, p: usize, sub: usize) -> f64 {
        let dz = 2.0 / (NT * sub) as f64;
        let dp = 2.0 * std::f64::consts::PI / (NP * sub) as f64;
        let mut s = 0.0;
        for i in 0..sub {
            let z = -1.0 + ((t * sub + i) as f64 + 0.5) * dz;
            let r = (1.0 - z * z).max(0.0).sqrt();
            for j in 0..sub {
                let phi = ((p * sub + j) as f64 + 0.5) * dp;
                let w = self.e1 * (r * phi.cos()) as f32
                    + self.e2 * (r * phi.sin()) as f32
                    + self.pole * z as f32;
                s += pdf(w) as f64;
            }
        }
        s * dz * dp
    }

    /// Expected probability of each bin under `pdf`; bins holding much mass are re-integrated
    /// on a finer grid (peaks of narrow lobes).
    fn integrate(&self, pdf: &dyn Fn(Vec3) -> f32) -> Vec<f64> {
        let mut out = vec![0.0f64; NT * NP];
        for t in 0..NT {
            for p in 0..NP {
                let mut v = self.integrate_bin(pdf, t, p, SUB);
                if v > 2e-3 {
                    v = self.integrate_bin(pdf, t, p, SUB * 4);
                }
                out[t * NP + p] = v;
            }
        }
        out
    }
}

/// Pearson chi² of observed counts vs expected probabilities, with bins of small expectation
/// pooled, and one extra "rest" category (failed / delta samples) of probability 1 − Σ p.
/// Returns the Wilson–Hilferty z-score of the statistic (≈ N(0,1) when the fit holds).
fn chi2_z(obs: &[u64], rest_obs: u64, exp_p: &[f64], n: u64) -> (f64, f64) {
    let total_p: f64 = exp_p.iter().sum();
    let mut cats: Vec<(f64, f64)> = obs
        .iter()
        .zip(exp_p)
        .map(|(&o, &p)| (o as f64, p * n as f64))
        .collect();
    cats.push((rest_obs as f64, ((1.0 - total_p).max(0.0)) * n as f64));
    cats.sort_by(|a, b| a.1.partial_cmp(&b.1).unwrap());
    let mut stat = 0.0;
    let mut dof = 0i64;
    let (mut po, mut pe) = (0.0, 0.0);
    for (o, e) in cats {
        if e < 5.0 {
            po += o;
            pe += e;
            continue;
        }
        stat += (o - e) * (o - e) / e;
        dof += 1;
    }
    if pe > 0.0 {
        stat += (po - pe) * (po - pe) / pe.max(1.0);
        dof += 1;
    }
    let k = (dof - 1).max(1) as f64;
    let z = ((stat / k).powf(1.0 / 3.0) - (1.0 - 2.0 / (9.0 * k))) / (2.0 / (9.0 * k)).sqrt();
    (z, total_p)
}

/// The lobe's centre direction (`u = 0`), or the mirror direction when it has none.
fn lobe_centre(m: &Material, lobe: usize, wo: Vec3) -> Vec3 {
    m.lobe_sample(&ctx(), lobe, wo, Vec2::ZERO)
        .map(|s| s.0)
        .unwrap_or(Vec3::new(-wo.x, -wo.y, wo.z))
}

const N_SAMPLES: u64 = 200_000;
/// z = 4.5 is a one-sided p of ~3e-6: with a few hundred tests, a false alarm is unlikely.
const Z_MAX: f64 = 4.5;

#[test]
fn chi2_lobes() {
    let ctx = ctx();
    let mut failures = vec![];
    for (name, m) in rough_materials() {
        for wo in wos(&m) {
            for lobe in 0..m.lobe_count() {
                // Refraction from grazing wo through microfacets seen edge-on (wo·h → 0⁺)
                // concentrates a little probability into a sliver at the critical direction,
                // thinner than any integration grid; such wo are left to the other tests.
                if m.lobe_transmits(lobe) && wo.z.abs() < 0.2 {
                    continue;
                }
                let h = Hist::around(lobe_centre(&m, lobe, wo));
                let mut rng = Pcg32::new(1234, lobe as u64);
                let mut obs = vec![0u64; NT * NP];
                let mut rest = 0u64;
                for _ in 0..N_SAMPLES {
                    match m.lobe_sample(&ctx, lobe, wo, rng.next_2d()) {
                        Some((wi, _, _)) => obs[h.bin_of(wi)] += 1,
                        None => rest += 1,
                    }
                }
                let exp = h.integrate(&|wi| m.lobe_pdf(&ctx, lobe, wo, wi));
                let (z, tp) = chi2_z(&obs, rest, &exp, N_SAMPLES);
                if z > Z_MAX || tp > 1.01 {
                    failures.push(format!(
                        "{name} lobe {lobe} wo {wo}: z {z:.2}, ∫pdf {tp:.4}"
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn chi2_whole_bsdf() {
    let ctx = ctx();
    let mut failures = vec![];
    for (name, m) in rough_materials() {
        for wo in wos(&m) {
            // The sharpest part is the first lobe (glossy where there is one).
            let h = Hist::around(lobe_centre(&m, 0, wo));
            let mut rng = Pcg32::new(99, 7);
            let mut obs = vec![0u64; NT * NP];
            let mut rest = 0u64;
            for _ in 0..N_SAMPLES {
                let ul = rng.next_f32();
                match m.sample(&ctx, wo, ul, rng.next_2d()) {
                    Some(s) if !s.delta => obs[h.bin_of(s.wi)] += 1,
                    _ => rest += 1,
                }
            }
            let exp = h.integrate(&|wi| m.pdf(&ctx, wo, wi));
            let (z, tp) = chi2_z(&obs, rest, &exp, N_SAMPLES);
            if z > Z_MAX || tp > 1.01 {
                failures.push(format!("{name} wo {wo}: z {z:.2}, ∫pdf {tp:.4}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The chi² test must be able to fail: a pdf that is off by a mild factor is rejected.
#[test]
fn chi2_detects_wrong_pdf() {
    let ctx = ctx();
    let m = mat(conductor(0.3, Microfacet::Ggx));
    let wo = dir(40.0, 0.0);
    let h = Hist::around(lobe_centre(&m, 0, wo));
    let mut rng = Pcg32::new(1, 1);
    let mut obs = vec![0u64; NT * NP];
    let mut rest = 0;
    for _ in 0..N_SAMPLES {
        match m.lobe_sample(&ctx, 0, wo, rng.next_2d()) {
            Some((wi, _, _)) => obs[h.bin_of(wi)] += 1,
            None => rest += 1,
        }
    }
    // Same lobe shape, but as if alpha were 10 % larger.
    let wrong = mat(conductor(0.33, Microfacet::Ggx));
    let exp = h.integrate(&|wi| wrong.lobe_pdf(&ctx, 0, wo, wi));
    let (z, _) = chi2_z(&obs, rest, &exp, N_SAMPLES);
    assert!(z > 10.0, "wrong pdf accepted: z = {z}");
}

#[test]
fn lobe_inverse_round_trip() {
    let ctx = ctx();
    let mut bad = vec![];
    let mut total = 0;
    let mut lobes = 0;
    for (name, m) in rough_materials() {
        for wo in wos(&m) {
            for lobe in 0..m.lobe_count() {
                lobes += 1;
                let mut rng = Pcg32::new(77, 3);
                let mut ok = 0;
                for _ in 0..5000 {
                    let u = rng.next_2d();
                    let Some((wi, _, _)) = m.lobe_sample(&ctx, lobe, wo, u) else {
                        continue;
                    };
                    let Some(b) = m.lobe_inverse(&ctx, lobe, wo, wi) else {
                        bad.push(format!("{name} lobe {lobe} wo {wo}: no inverse for {wi}"));
                        break;
                    };
                    // Compare as points of the polar disc (φ is meaningless at its centre).
                    let disc = |p: Vec2| {
                        let (s, c) = (2.0 * PI * p.y).sin_cos();
                        Vec2::new(c, s) * p.x.sqrt()
                    };
                    // u1 is ill-conditioned where the map compresses (tails); compare there in
                    // direction space.
                    let (wi2, _, _) = m.lobe_sample(&ctx, lobe, wo, b).expect("resample");
                    let dir_ok = (wi2 - wi).length() < 2e-3;
                    let u_ok = u.x > 0.99 || (disc(b) - disc(u)).length() < 2e-3;
                    // The same point of the pixels' square, by the shortcut the traversal takes.
                    let sq = m.lobe_inverse_square(&ctx, lobe, wo, wi);
                    let sq_ok = sq.is_some_and(|sq| {
                        (sq - microrender::sampling::polar_params_to_square(b)).length() < 1e-3
                    });
                    if !(dir_ok && u_ok && sq_ok) {
                        bad.push(format!("{name} lobe {lobe} wo {wo}: {u} -> {b}"));
                        break;
                    }
                    ok += 1;
                }
                // Beyond the critical angle a narrow transmission lobe has almost no samples.
                total += ok;
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
    assert!(
        total > lobes * 3000,
        "only {total} round trips over {lobes} lobes"
    );
}

#[test]
fn sample_weights_match_eval_over_pdf() {
    let ctx = ctx();
    for (name, m) in rough_materials() {
        for wo in wos(&m) {
            let mut rng = Pcg32::new(5, 11);
            for _ in 0..3000 {
                let ul = rng.next_f32();
                let u = rng.next_2d();
                if let Some(s) = m.sample(&ctx, wo, ul, u) {
                    if s.delta {
                        continue;
                    }
                    let p = m.pdf(&ctx, wo, s.wi);
                    let e = m.eval(&ctx, wo, s.wi);
                    assert!(
                        (p - s.pdf).abs() <= 1e-3 * p.max(1e-3),
                        "{name}: pdf {p} vs {}",
                        s.pdf
                    );
                    let w = e / p;
                    assert!(
                        (w - s.weight).abs().max_element() <= 1e-3 * w.max_element().max(1e-3),
                        "{name}: weight {} vs {w}",
                        s.weight
                    );
                }
                for lobe in 0..m.lobe_count() {
                    if let Some((wi, w, p)) = m.lobe_sample(&ctx, lobe, wo, u) {
                        let p2 = m.lobe_pdf(&ctx, lobe, wo, wi);
                        let e = m.lobe_eval(&ctx, lobe, wo, wi);
                        assert!(
                            (p - p2).abs() <= 2e-3 * p2.max(1e-3),
                            "{name} {lobe}: {p} {p2}"
                        );
                        let w2 = e / p2;
                        assert!(
                            (w - w2).abs().max_element() <= 2e-3 * w2.max_element().max(1e-3),
                            "{name} lobe {lobe}: weight {w} vs {w2}"
                        );
                    }
                }
            }
            // The lobes add up to the BSDF.
            let mut rng = Pcg32::new(8, 1);
            for _ in 0..200 {
                let wi = microrender::sampling::square_to_uniform_sphere(rng.next_2d());
                let sum: Rgb = (0..m.lobe_count())
                    .map(|l| m.lobe_eval(&ctx, l, wo, wi))
                    .sum();
                let e = m.eval(&ctx, wo, wi);
                assert!((sum - e).abs().max_element() <= 1e-4 * e.max_element().max(1.0));
            }
        }
    }
}

/// Monte Carlo albedo: E[weight · η²] over the whole-BSDF sampler, delta parts included
/// (η² undoes the radiance compression of refraction, so that it measures energy).
fn albedo(m: &Material, wo: Vec3, n: u32, seed: u64) -> Rgb {
    let ctx = ctx();
    let mut rng = Pcg32::new(seed, 2);
    let mut s = Rgb::ZERO;
    for _ in 0..n {
        let ul = rng.next_f32();
        if let Some(b) = m.sample(&ctx, wo, ul, rng.next_2d()) {
            s += b.weight * (b.eta * b.eta);
        }
    }
    s / n as f32
}

#[test]
fn energy_bounds() {
    let mut all = rough_materials();
    all.push(("smooth glass".into(), mat(glass(0.0, Microfacet::Ggx))));
    all.push((
        "thin".into(),
        mat(Bsdf::ThinDielectric {
            eta: 1.5,
            reflect: Rgb::ONE,
            transmit: Rgb::ONE,
        }),
    ));
    all.push(("mirror".into(), mat(Bsdf::Mirror { color: Rgb::ONE })));
    all.push(("null".into(), mat(Bsdf::Null)));
    for a in [0.0f32, 0.05, 0.3] {
        all.push((
            format!("white plastic {a}"),
            mat(plastic(a, Microfacet::Ggx, 1.0, false)),
        ));
        all.push((
            format!("white conductor none {a}"),
            mat(Bsdf::Conductor {
                eta: Rgb::ZERO,
                k: Rgb::ONE,
                specular: Rgb::ONE,
                alpha: a,
                distribution: Microfacet::Ggx,
                schlick_f0: None,
                multiscatter: false,
            }),
        ));
    }
    all.push((
        "white oren-nayar 1.0".into(),
        mat(Bsdf::OrenNayar {
            reflectance: c(1.0),
            sigma: 1.0,
        }),
    ));
    let mut report = vec![];
    for (name, m) in &all {
        for wo in wos(m) {
            let a = albedo(m, wo, 100_000, 3).max_element();
            report.push(format!(
                "{name:32} θo {:5.1}: {a:.4}",
                wo.z.acos().to_degrees()
            ));
            assert!(a <= 1.015, "{name} wo {wo}: albedo {a}");
        }
    }
    println!("{}", report.join("\n"));
}

#[test]
fn analytic_albedos() {
    let m = mat(Bsdf::Diffuse {
        reflectance: Tex::Const(Rgb::new(0.2, 0.5, 0.8)),
    });
    let a = albedo(&m, dir(30.0, 0.0), 1000, 1);
    assert!(
        (a - Rgb::new(0.2, 0.5, 0.8)).abs().max_element() < 1e-5,
        "{a}"
    );
    // Smooth dielectric: R + T = 1 exactly from either side, and the split matches Fresnel.
    let g = mat(glass(0.0, Microfacet::Ggx));
    for wo in [
        dir(0.0, 0.0),
        dir(50.0, 10.0),
        -dir(20.0, 0.0),
        -dir(60.0, 0.0),
    ] {
        let a = albedo(&g, wo, 20_000, 2);
        assert!((a - Rgb::ONE).abs().max_element() < 1e-4, "{wo}: {a}");
    }
    let n = 100_000;
    let mut rng = Pcg32::new(4, 4);
    let wo = dir(60.0, 0.0);
    let mut refl = 0;
    for _ in 0..n {
        let s = g.sample(&ctx(), wo, rng.next_f32(), rng.next_2d()).unwrap();
        if s.wi.z > 0.0 {
            refl += 1;
        }
    }
    let f = microrender::material::fresnel::dielectric(0.5, 1.5).0;
    let fr = refl as f32 / n as f32;
    assert!((fr - f).abs() < 0.005, "{fr} vs {f}");
    // Thin sheet: reflect + transmit = 1.
    let t = mat(Bsdf::ThinDielectric {
        eta: 1.5,
        reflect: Rgb::ONE,
        transmit: Rgb::ONE,
    });
    assert!(
        (albedo(&t, dir(40.0, 0.0), 1000, 1) - Rgb::ONE)
            .abs()
            .max_element()
            < 1e-5
    );
    // Smooth plastic with a white base loses only what Mitsuba's Fdr fits do not balance.
    let p = mat(plastic(0.0, Microfacet::Ggx, 1.0, false));
    let a = albedo(&p, dir(20.0, 0.0), 200_000, 5).x;
    assert!((a - 1.0).abs() < 0.01, "white smooth plastic albedo {a}");
}

#[test]
fn rough_albedo_converges_to_smooth() {
    // A very smooth microfacet model reflects like its smooth counterpart.
    let wo = dir(45.0, 0.0);
    let cs = mat(conductor(0.0, Microfacet::Ggx));
    let cr = mat(conductor(0.002, Microfacet::Ggx));
    let (a, b) = (albedo(&cs, wo, 1000, 1), albedo(&cr, wo, 50_000, 1));
    assert!((a - b).abs().max_element() < 0.01, "{a} vs {b}");
    let gs = mat(glass(0.0, Microfacet::Ggx));
    let gr = mat(glass(0.002, Microfacet::Beckmann));
    for wo in [dir(45.0, 0.0), -dir(30.0, 0.0)] {
        let (a, b) = (albedo(&gs, wo, 1000, 1), albedo(&gr, wo, 50_000, 1));
        assert!((a - b).abs().max_element() < 0.01, "{wo}: {a} vs {b}");
    }
    let ps = mat(plastic(0.0, Microfacet::Ggx, 0.5, true));
    let pr = mat(plastic(0.002, Microfacet::Ggx, 0.5, true));
    let (a, b) = (albedo(&ps, wo, 100_000, 1), albedo(&pr, wo, 100_000, 2));
    assert!((a - b).abs().max_element() < 0.01, "plastic {a} vs {b}");
}

#[test]
fn coating_tables_match_smooth_fresnel_when_nearly_smooth() {
    use microrender::material::{fresnel, plastic};
    let t = plastic::tables(Microfacet::Ggx, 0.001, 1.5);
    for mu in [0.2f32, 0.5, 0.8, 1.0] {
        let f = fresnel::dielectric(mu, 1.5).0;
        assert!(
            (t.transmittance(mu) - (1.0 - f)).abs() < 3e-3,
            "t({mu}) = {} vs {}",
            t.transmittance(mu),
            1.0 - f
        );
    }
    let fdr = fresnel::diffuse_reflectance(1.0 / 1.5);
    assert!(
        (t.int_reflectance - fdr).abs() < 0.01,
        "{} vs {fdr}",
        t.int_reflectance
    );
    // Rough coatings transmit less at grazing angles and reflect more internally.
    let r = plastic::tables(Microfacet::Ggx, 0.3, 1.5);
    assert!(r.transmittance(1.0) < t.transmittance(1.0) + 1e-3);
}

#[test]
fn reciprocity_of_reflection() {
    let ctx = ctx();
    let mut rng = Pcg32::new(3, 3);
    for (name, m) in rough_materials() {
        for _ in 0..2000 {
            let mut a = microrender::sampling::square_to_uniform_hemisphere(rng.next_2d());
            let mut b = microrender::sampling::square_to_uniform_hemisphere(rng.next_2d());
            if matches!(m.bsdf, Bsdf::Dielectric { .. }) && rng.next_f32() < 0.5 {
                a.z = -a.z;
                b.z = -b.z;
            }
            let fab = m.eval(&ctx, a, b) / b.z.abs();
            let fba = m.eval(&ctx, b, a) / a.z.abs();
            let tol = 2e-3 * fab.abs().max_element().max(fba.abs().max_element()) + 1e-6;
            // The plastic's table interpolation is symmetric; the specular sampling weight is
            // not part of eval.
            assert!(
                (fab - fba).abs().max_element() <= tol,
                "{name}: {a} {b}: {fab} vs {fba}"
            );
        }
    }
}

#[test]
fn two_sided_and_back_faces() {
    let ctx = ctx();
    let base = Bsdf::Plastic {
        diffuse: c(0.5),
        specular: Rgb::ONE,
        eta: 1.5,
        alpha: 0.2,
        nonlinear: false,
        distribution: Microfacet::Ggx,
        coating: Coating::Interface,
    };
    let one = mat(base.clone());
    let two = Material {
        two_sided: true,
        ..mat(base)
    };
    let wo = dir(40.0, 30.0);
    let wi = dir(30.0, 200.0);
    let flip = |v: Vec3| Vec3::new(v.x, v.y, -v.z);
    // One-sided: black from behind.
    assert_eq!(one.eval(&ctx, flip(wo), flip(wi)), Rgb::ZERO);
    assert!(one.sample(&ctx, flip(wo), 0.5, Vec2::splat(0.3)).is_none());
    // Two-sided: the back mirrors the front.
    let f = two.eval(&ctx, wo, wi);
    assert!(f.max_element() > 0.0);
    assert!((two.eval(&ctx, flip(wo), flip(wi)) - f).abs().max_element() < 1e-6);
    assert!((two.pdf(&ctx, flip(wo), flip(wi)) - two.pdf(&ctx, wo, wi)).abs() < 1e-5);
    let mut rng = Pcg32::new(1, 9);
    for _ in 0..1000 {
        let (ul, u) = (rng.next_f32(), rng.next_2d());
        let a = two.sample(&ctx, wo, ul, u);
        let b = two.sample(&ctx, flip(wo), ul, u);
        match (a, b) {
            (Some(a), Some(b)) => {
                assert!((flip(a.wi) - b.wi).length() < 1e-5 && b.wi.z < 0.0);
                assert!((a.weight - b.weight).abs().max_element() < 1e-5);
            }
            (None, None) => {}
            _ => panic!("two-sided asymmetry"),
        }
        for l in 0..two.lobe_count() {
            if let Some((wi, _, _)) = two.lobe_sample(&ctx, l, flip(wo), u) {
                assert!(wi.z < 0.0);
                let inv = two.lobe_inverse(&ctx, l, flip(wo), wi).unwrap();
                assert!((inv - u).abs().max_element() < 2e-3 || u.x > 0.99);
            }
        }
    }
}

#[test]
fn delta_materials() {
    let ctx = ctx();
    let wo = dir(50.0, 70.0);
    let none = mat(Bsdf::Conductor {
        eta: Rgb::ZERO,
        k: Rgb::ONE,
        specular: Rgb::ONE,
        alpha: 0.0,
        distribution: Microfacet::Ggx,
        schlick_f0: None,
        multiscatter: false,
    });
    let s = none.sample(&ctx, wo, 0.5, Vec2::splat(0.5)).unwrap();
    assert!(s.delta && s.kind == LobeKind::Specular);
    assert!((s.weight - Rgb::ONE).abs().max_element() < 1e-6);
    assert!((s.wi - Vec3::new(-wo.x, -wo.y, wo.z)).length() < 1e-6);
    assert_eq!(none.lobe_count(), 0);
    assert!(none.is_delta());
    let null = mat(Bsdf::Null);
    let s = null.sample(&ctx, wo, 0.1, Vec2::splat(0.5)).unwrap();
    assert!(s.delta && s.wi == -wo && s.weight == Rgb::ONE);
    assert_eq!(null.lobe_count(), 0);
    let m = mat(Bsdf::Mirror {
        color: Rgb::new(0.9, 0.8, 0.7),
    });
    let s = m.sample(&ctx, wo, 0.1, Vec2::splat(0.5)).unwrap();
    assert_eq!(s.weight, Rgb::new(0.9, 0.8, 0.7));
    // Smooth glass refracts by Snell and reports the IOR crossed.
    let g = mat(glass(0.0, Microfacet::Ggx));
    let s = g.sample(&ctx, wo, 0.999, Vec2::ZERO).unwrap();
    let sin_o = (1.0 - wo.z * wo.z).sqrt();
    let sin_i = (1.0 - s.wi.z * s.wi.z).sqrt();
    assert!(s.wi.z < 0.0 && (sin_o - 1.5 * sin_i).abs() < 1e-5 && s.eta == 1.5);
    assert!((s.weight.x - 1.0 / 2.25).abs() < 1e-5);
}

#[test]
fn blend_mixes_components() {
    let ctx = ctx();
    let a = Bsdf::Diffuse {
        reflectance: c(0.5),
    };
    let b = conductor(0.3, Microfacet::Ggx);
    let m = mat(Bsdf::Blend {
        a: Box::new(a.clone()),
        b: Box::new(b.clone()),
        weight: c(0.25),
    });
    assert_eq!(m.lobe_count(), 2);
    let wo = dir(30.0, 0.0);
    let wi = dir(40.0, 180.0);
    let e = m.eval(&ctx, wo, wi);
    let ex = a.eval(&ctx, wo, wi) * 0.75 + b.eval(&ctx, wo, wi) * 0.25;
    assert!((e - ex).abs().max_element() < 1e-6);
    assert!(
        (m.lobe_eval(&ctx, 1, wo, wi) - b.eval(&ctx, wo, wi) * 0.25)
            .abs()
            .max_element()
            < 1e-6
    );
    // Mixed with a mirror: delta samples keep their throughput and report the choice probability.
    let mm = mat(Bsdf::Blend {
        a: Box::new(a),
        b: Box::new(Bsdf::Mirror { color: Rgb::ONE }),
        weight: c(0.4),
    });
    let s = mm.sample(&ctx, wo, 0.1, Vec2::splat(0.5)).unwrap();
    assert!(s.delta && (s.pdf - 0.4).abs() < 1e-6 && s.weight == Rgb::ONE);
    let alb = albedo(&mm, wo, 100_000, 4).x;
    assert!((alb - (0.6 * 0.5 + 0.4)).abs() < 0.005, "{alb}");
}

#[test]
fn diffuse_reflectance_values() {
    let ctx = ctx();
    let d = mat(Bsdf::Diffuse {
        reflectance: c(0.3),
    });
    assert_eq!(d.diffuse_reflectance(&ctx), Rgb::splat(0.3));
    assert_eq!(
        mat(glass(0.0, Microfacet::Ggx)).diffuse_reflectance(&ctx),
        Rgb::ZERO
    );
    // Smooth plastic: π f(n, n) = ρ/(1 − Fdr) (1 − F0)² / η².
    let p = mat(plastic(0.0, Microfacet::Ggx, 0.5, false));
    let f0 = 0.04f32;
    let fdr = microrender::material::fresnel::diffuse_reflectance(1.0 / 1.5);
    let ex = 0.5 / (1.0 - fdr) * (1.0 - f0) * (1.0 - f0) / 2.25;
    assert!((p.diffuse_reflectance(&ctx).x - ex).abs() < 1e-5);
}

/// Oren–Nayar with σ = 0 is Lambert; with any σ, ρ it is never negative (the full model's C2
/// term is not, at grazing opposite directions: the code clamps it).
#[test]
fn oren_nayar_limits() {
    use microrender::material::oren_nayar;
    let ctx = ctx();
    let mut rng = Pcg32::new(5, 9);
    let rho = Rgb::new(0.2, 0.5, 0.9);
    let lambert = mat(Bsdf::Diffuse {
        reflectance: Tex::Const(rho),
    });
    for _ in 0..20_000 {
        let wo = microrender::sampling::square_to_uniform_hemisphere(rng.next_2d());
        let wi = microrender::sampling::square_to_uniform_hemisphere(rng.next_2d());
        let (on, l) = (
            oren_nayar::eval(rho, 0.0, wo, wi),
            lambert.eval(&ctx, wo, wi),
        );
        assert!(
            (on - l).abs().max_element() <= 1e-6,
            "{wo} {wi}: {on} vs {l}"
        );
    }
    // The model's negative region is small (both θ ≳ 75°, Δφ near 180°, σ ≳ 0.7, low ρ): 200k
    // uniform pairs hit it over a thousand times for each σ ≥ 1 (and 5 times at σ 0.7).
    let rho = Rgb::new(0.01, 0.1, 0.3);
    for sigma in [0.1f32, 0.3, 0.7, 1.0, 1.5, 3.0] {
        for _ in 0..200_000 {
            let wo = microrender::sampling::square_to_uniform_hemisphere(rng.next_2d());
            let wi = microrender::sampling::square_to_uniform_hemisphere(rng.next_2d());
            let f = oren_nayar::eval(rho, sigma, wo, wi);
            assert!(f.min_element() >= 0.0, "σ {sigma}, {wo} {wi}: {f}");
        }
    }
}

/// Oren–Nayar against the full model of Oren & Nayar, "Generalization of Lambert's Reflectance
/// Model" (SIGGRAPH 1994), which `oren_nayar.rs` implements (as Mitsuba's `roughdiffuse`), with
/// α = max(θi, θo), β = min(θi, θo), c = cos(φi − φo), s = σ²:
///   f·cos θi = ρ/π·cos θi·[C1 + c·C2·tan β + (1 − |c|)·C3·tan((α + β)/2)]
///            + 0.17·ρ²/π·cos θi·s/(s + 0.13)·[1 − c·(2β/π)²],
///   C1 = 1 − 0.5·s/(s + 0.33),  C3 = 0.125·s/(s + 0.09)·(4αβ/π²)²,
///   C2 = 0.45·s/(s + 0.09)·sin α  (c ≥ 0),  0.45·s/(s + 0.09)·(sin α − (2β/π)³)  (c < 0),
/// clamped at 0. Expected values computed in f64 Python from the angles (tan((α+β)/2) directly,
/// not the code's sine form); 1e-4 relative leaves room for the f32 evaluation (c4 = 0.12 for 0.17
/// moves the first case by 1.4%).
#[test]
fn oren_nayar_matches_the_published_model() {
    use microrender::material::oren_nayar;
    // (ρ, σ, θo, φo, θi, φi in degrees, expected f·cos θi)
    let cases: [(f32, f32, f32, f32, f32, f32, f32); 7] = [
        (0.8, 0.3, 30.0, 0.0, 60.0, 0.0, 0.1343028),
        (0.8, 1.0, 45.0, 0.0, 20.0, 180.0, 0.1545231),
        // c = 0: C3 in full, no C2.
        (0.5, 0.5, 70.0, 0.0, 40.0, 90.0, 0.1043742),
        (0.8, 1.0, 10.0, 0.0, 80.0, 135.0, 0.0307399),
        // Seen from the normal: β = 0, C1 and C4 only.
        (0.6, 0.7, 0.0, 0.0, 50.0, 0.0, 0.0959804),
        (0.8, 0.5, 60.0, 30.0, 60.0, 210.0, 0.0747656),
        // The model gives −0.0013235 here: clamped.
        (0.3, 1.5, 89.0, 0.0, 80.0, 180.0, 0.0),
    ];
    for (rho, sigma, to, po, ti, pi, expect) in cases {
        let f = oren_nayar::eval(Rgb::splat(rho), sigma, dir(to, po), dir(ti, pi));
        assert!(
            (f.x - expect).abs() <= 1e-4 * expect && f.x == f.z,
            "ρ {rho} σ {sigma} ({to}, {po}) → ({ti}, {pi}): {} vs {expect}",
            f.x
        );
    }
}

// ---------- agreement with Mitsuba 3 ----------

fn v3(j: &serde_json::Value) -> Vec3 {
    Vec3::new(
        j[0].as_f64().unwrap() as f32,
        j[1].as_f64().unwrap() as f32,
        j[2].as_f64().unwrap() as f32,
    )
}

/// The BSDF our Mitsuba loader makes of a `principled` case (its mapping is what is tested).
fn principled_via_loader(p: &serde_json::Value) -> Bsdf {
    let b = v3(&p["base_color"]);
    let mut params = format!(
        r#"<rgb name="base_color" value="{},{},{}"/><float name="roughness" value="{}"/>"#,
        b.x, b.y, b.z, p["roughness"]
    );
    for key in ["metallic", "spec_trans", "eta", "specular"] {
        if let Some(v) = p[key].as_f64() {
            params += &format!(r#"<float name="{key}" value="{v}"/>"#);
        }
    }
    let xml = format!(
        r#"<scene version="3.0.0"><emitter type="constant"/>
           <shape type="rectangle"><bsdf type="principled">{params}</bsdf></shape></scene>"#
    );
    let dir = std::env::temp_dir().join(format!("mr-principled-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!(
        "{:016x}.xml",
        microrender::hash::slices_hash(&[xml.as_bytes()])
    ));
    std::fs::write(&path, &xml).unwrap();
    let scene = microrender::scene::load::load(&path, &Default::default()).unwrap();
    let _ = std::fs::remove_file(&path);
    scene.materials[scene.triangles[0].material as usize]
        .bsdf
        .clone()
}

fn mitsuba_case(p: &serde_json::Value) -> Bsdf {
    if p["kind"] == "principled" {
        return principled_via_loader(p);
    }
    let f = |k: &str| p[k].as_f64().unwrap() as f32;
    let dist = || match p["distribution"].as_str() {
        Some("beckmann") => Microfacet::Beckmann,
        _ => Microfacet::Ggx,
    };
    match p["kind"].as_str().unwrap() {
        "diffuse" => Bsdf::Diffuse {
            reflectance: Tex::Const(v3(&p["rho"])),
        },
        "conductor" => Bsdf::Conductor {
            eta: v3(&p["eta"]),
            k: v3(&p["k"]),
            specular: v3(&p["specular"]),
            alpha: f("alpha"),
            distribution: dist(),
            schlick_f0: None,
            multiscatter: false,
        },
        "plastic" => Bsdf::Plastic {
            diffuse: Tex::Const(v3(&p["rho"])),
            specular: v3(&p["specular"]),
            eta: f("eta"),
            alpha: f("alpha"),
            nonlinear: p["nonlinear"].as_bool().unwrap(),
            distribution: dist(),
            coating: Coating::Interface,
        },
        "dielectric" => Bsdf::Dielectric {
            eta: f("eta"),
            alpha: f("alpha"),
            reflect: v3(&p["reflect"]),
            transmit: v3(&p["transmit"]),
            distribution: dist(),
        },
        "thindielectric" => Bsdf::ThinDielectric {
            eta: f("eta"),
            reflect: v3(&p["reflect"]),
            transmit: v3(&p["transmit"]),
        },
        k => panic!("unknown case {k}"),
    }
}

/// eval (f·cos), pdf (same visible-normal sampling as Mitsuba), delta sample weights, pdfs and
/// IOR ratios agree with Mitsuba 3.9.1 for every model it has.
#[test]
fn agrees_with_mitsuba3() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mitsuba_bsdf.json");
    let data: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let ctx = ctx();
    let mut bad = vec![];
    let mut n = 0;
    for case in data["cases"].as_array().unwrap() {
        let p = &case["params"];
        let m = mat(mitsuba_case(p));
        for pair in case["pairs"].as_array().unwrap() {
            let (wo, wi) = (v3(&pair["wo"]), v3(&pair["wi"]));
            let e_ref = v3(&pair["eval"]);
            let e = m.eval(&ctx, wo, wi);
            // Plastic tables are computed by the same quadrature as Mitsuba.
            let tol = 5e-4 * e_ref.max_element().max(1e-2) + 1e-6;
            if (e - e_ref).abs().max_element() > tol {
                bad.push(format!("{p}: eval {wo} {wi}: {e} vs mitsuba {e_ref}"));
            }
            // Principled: our own lobe selection, so another (chi²-tested) pdf.
            if p["kind"] == "principled" {
                n += 1;
                continue;
            }
            let pdf_ref = pair["pdf"].as_f64().unwrap() as f32;
            let pdf = m.pdf(&ctx, wo, wi);
            // Beckmann: our pdf normalises by the exact Smith G1 (see `pdf_m`), Mitsuba's by
            // its rational fit, 0.35 % at most apart.
            let beckmann = p["distribution"].as_str() == Some("beckmann");
            let ptol = if beckmann { 4e-3 } else { 5e-4 };
            if (pdf - pdf_ref).abs() > ptol * pdf_ref.max(1e-2) + 1e-6 {
                bad.push(format!("{p}: pdf {wo} {wi}: {pdf} vs mitsuba {pdf_ref}"));
            }
            n += 1;
        }
        for s in case["delta_samples"].as_array().unwrap() {
            let wo = v3(&s["wo"]);
            let u_lobe = s["u_lobe"].as_f64().unwrap() as f32;
            let Some(b) = m.sample(&ctx, wo, u_lobe, Vec2::new(0.3, 0.6)) else {
                bad.push(format!("{p}: no sample for {wo} {u_lobe}"));
                continue;
            };
            let (wi_ref, w_ref) = (v3(&s["wi"]), v3(&s["weight"]));
            let pdf_ref = s["pdf"].as_f64().unwrap() as f32;
            let eta_ref = s["eta"].as_f64().unwrap() as f32;
            if !b.delta
                || (b.wi - wi_ref).length() > 1e-4
                || (b.weight - w_ref).abs().max_element() > 1e-4 * w_ref.max_element().max(1.0)
                || (b.pdf - pdf_ref).abs() > 1e-4
                || (b.eta - eta_ref).abs() > 1e-5
            {
                bad.push(format!(
                    "{p}: delta sample {wo} {u_lobe}: {b:?} vs mitsuba wi {wi_ref} w {w_ref} pdf {pdf_ref} eta {eta_ref}"
                ));
            }
            n += 1;
        }
    }
    assert!(n > 500);
    assert!(
        bad.is_empty(),
        "{} mismatches:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

/// The metallic–roughness dielectric (glTF, `principled`) keeps a white base's light: albedo 1
/// from every direction and at every roughness, where Mitsuba's plastic (the same coat over
/// the same base, which glTF files used to get) keeps 0.98–0.86 at α = 0.01–0.1 and 0.40–0.24
/// at α = 0.8 (measured here, θo = 0–85°). And the base's share is `ρ·a(θo)`: albedo(ρ) =
/// ρ·(1 − E) + E, with E the coat's own albedo (ρ = 0). Measured: within 1.3·10⁻³ of both.
#[test]
fn albedo_scaled_plastic_keeps_a_white_base_s_light() {
    for a in [0.01f32, 0.1, 0.3, 0.8] {
        for theta in [0.0f32, 45.0, 75.0, 85.0] {
            let wo = dir(theta, 30.0);
            let albedo_of = |rho: f32| {
                albedo(
                    &mat(mix_plastic(a, Microfacet::Ggx, rho, 1.0)),
                    wo,
                    200_000,
                    9,
                )
                .x
            };
            let (white, coat, half) = (albedo_of(1.0), albedo_of(0.0), albedo_of(0.5));
            assert!(
                (white - 1.0).abs() < 3e-3,
                "α {a} θo {theta}: white base reflects {white}"
            );
            let expected = 0.5 * (1.0 - coat) + coat;
            assert!(
                (half - expected).abs() < 3e-3,
                "α {a} θo {theta}: ρ 0.5 reflects {half}, not ρ(1 − E) + E = {expected}"
            );
        }
    }
}

/// A clear coat takes from its base what it reflects, and no more: over a white Lambert base,
/// a white albedo-scaled plastic (glTF's dielectric) or a white mirror everything comes back; over a black base exactly the coat's reflectance
/// `E(θo)`, over a grey one `ρ(1 − E) + E`; at weight 0 it is its base. A rough metal under it
/// (the min(a(θo), a(θi)) rule, exact only for narrow lobes) reflects `A(1 − E) + E` of its
/// own albedo `A` within 0.05 (α 0.3 under a coat of α 0.01 loses 0.034 at θo 45°), never more.
#[test]
fn clear_coat_keeps_white_bases_light() {
    let lambert = |rho: f32| Bsdf::Diffuse {
        reflectance: c(rho),
    };
    let white_metal = |alpha: f32| Bsdf::Conductor {
        eta: Rgb::ZERO,
        k: Rgb::ONE,
        specular: Rgb::ONE,
        alpha,
        distribution: Microfacet::Ggx,
        schlick_f0: Some(Rgb::ONE),
        multiscatter: false,
    };
    let mut report = vec![];
    for a in [0.01f32, 0.1, 0.3] {
        for theta in [0.0f32, 45.0, 75.0, 85.0] {
            let wo = dir(theta, 30.0);
            let reflects =
                |base: Bsdf, weight: f32| albedo(&mat(coated(base, weight, a)), wo, 200_000, 9).x;
            let white = reflects(lambert(1.0), 1.0);
            let coat = reflects(lambert(0.0), 1.0);
            let half = reflects(lambert(0.5), 1.0);
            let mirror = reflects(Bsdf::Mirror { color: Rgb::ONE }, 1.0);
            let half_weight = reflects(lambert(1.0), 0.5);
            // glTF's coated dielectric: a white albedo-scaled base keeps its light too.
            let white_plastic = reflects(mix_plastic(0.01, Microfacet::Ggx, 1.0, 1.0), 1.0);
            // (Its own coat is a narrow lobe: the min rule takes up to 1.3 % at 85°, never gives.)
            assert!(
                white_plastic > 0.985 && white_plastic < 1.003,
                "α {a} θo {theta}: white albedo-scaled plastic under the coat {white_plastic}"
            );
            let rough_metal = reflects(white_metal(0.3), 1.0);
            let bare_metal = albedo(&mat(white_metal(0.3)), wo, 200_000, 9).x;
            let metal_expected = bare_metal * (1.0 - coat) + coat;
            report.push(format!(
                "α {a} θo {theta}: white {white:.4} plastic {white_plastic:.4} coat {coat:.4} half {half:.4} mirror {mirror:.4} metal {rough_metal:.4} (expected {metal_expected:.4})"
            ));
            assert!(
                (white - 1.0).abs() < 3e-3,
                "α {a} θo {theta}: white {white}"
            );
            assert!(
                (mirror - 1.0).abs() < 3e-3,
                "α {a} θo {theta}: mirror {mirror}"
            );
            assert!(
                (half_weight - 1.0).abs() < 3e-3,
                "α {a} θo {theta}: half a coat over white {half_weight}"
            );
            let expected = 0.5 * (1.0 - coat) + coat;
            assert!(
                (half - expected).abs() < 3e-3,
                "α {a} θo {theta}: ρ 0.5 reflects {half}, not ρ(1 − E) + E = {expected}"
            );
            assert!(coat > 0.03 && coat < 1.0, "α {a} θo {theta}: coat {coat}");
            assert!(
                (rough_metal - metal_expected).abs() < 0.05 && rough_metal < metal_expected + 3e-3,
                "α {a} θo {theta}: white rough metal {rough_metal}, not {metal_expected}"
            );
        }
    }
    println!("{}", report.join("\n"));
    // Weight 0: the base itself, lobe by lobe.
    let base = conductor(0.2, Microfacet::Ggx);
    let (plain, bare) = (mat(base.clone()), mat(coated(base, 0.0, 0.1)));
    let ctx = ctx();
    let mut rng = Pcg32::new(5, 1);
    for _ in 0..200 {
        let (wo, wi) = (
            microrender::sampling::square_to_uniform_sphere(rng.next_2d()),
            microrender::sampling::square_to_uniform_sphere(rng.next_2d()),
        );
        let (e0, e1) = (plain.eval(&ctx, wo, wi), bare.eval(&ctx, wo, wi));
        assert!((e0 - e1).abs().max_element() <= 1e-6 * e0.max_element().max(1.0));
        assert_eq!(bare.lobe_eval(&ctx, 0, wo, wi), Rgb::ZERO);
    }
}

/// A Schlick metal with multiple scattering restored: a white one (F0 = 1) reflects all the
/// light within 1 % where single scattering loses up to a third of it (α 0.8, grazing); a
/// coloured one gains less than the white one; a narrow lobe away from grazing is nearly
/// unchanged.
#[test]
fn multiscatter_metal_keeps_the_light_single_scattering_loses() {
    let metal = |f0: f32, alpha: f32, multiscatter: bool| {
        mat(Bsdf::Conductor {
            eta: Rgb::ONE,
            k: Rgb::ZERO,
            specular: Rgb::ONE,
            alpha,
            distribution: Microfacet::Ggx,
            schlick_f0: Some(Rgb::splat(f0)),
            multiscatter,
        })
    };
    let mut report = vec![];
    for alpha in [0.02f32, 0.2, 0.5, 0.8] {
        for theta in [0.0f32, 45.0, 75.0, 85.0] {
            let wo = dir(theta, 30.0);
            let a = |f0: f32, ms: bool| albedo(&metal(f0, alpha, ms), wo, 200_000, 4).x;
            let (white, single) = (a(1.0, true), a(1.0, false));
            let (grey, grey_single) = (a(0.5, true), a(0.5, false));
            report.push(format!(
                "α {alpha} θo {theta}: white {white:.4} (single {single:.4}), F0 0.5 {grey:.4} (single {grey_single:.4})"
            ));
            assert!(
                (white - 1.0).abs() < 0.01,
                "α {alpha} θo {theta}: white {white}"
            );
            assert!(grey >= grey_single && grey - grey_single <= white - single + 1e-3);
            if alpha <= 0.02 && theta <= 45.0 {
                assert!(
                    (white - single).abs() < 0.01,
                    "α {alpha}: {white} vs {single}"
                );
            }
        }
    }
    println!("{}", report.join("\n"));
}

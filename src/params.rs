//! Integrator parameter tables: every user-settable integrator parameter is declared once here,
//! with its name (YafaRay v4 for photon mapping), accepted aliases (YafaRay v3), default, type and
//! one line of meaning. `microrender params <integrator>` prints these tables; scene files
//! (`Scene::integrator.params`) and `--param name=value` set values through [`Params::set`], in that
//! order, so the precedence is defaults < scene file < command line.

use crate::error::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kind {
    Int { min: i64, max: i64 },
    Float { min: f64, max: f64 },
    Bool,
    Choice(&'static [&'static str]),
}

#[derive(Clone, Copy, Debug)]
pub struct ParamDef {
    pub name: &'static str,
    /// Older names (YafaRay v3) accepted for the same parameter.
    pub aliases: &'static [&'static str],
    pub default: &'static str,
    pub kind: Kind,
    pub help: &'static str,
}

const fn int(min: i64, max: i64) -> Kind {
    Kind::Int { min, max }
}
const fn float(min: f64, max: f64) -> Kind {
    Kind::Float { min, max }
}
/// Most photon paths a map may be asked for: each stored photon takes about 32 bytes and a path
/// stores several, so 2³⁰ paths already need tens of GB (10¹¹ ran out of memory silently).
const MAX_PHOTONS: i64 = 1 << 30;

/// YafaRay `photonmapping` (v4 names and defaults; v3 names as aliases). Radii and path lengths are
/// in scene units.
pub const PHOTON: &[ParamDef] = &[
    ParamDef {
        name: "diffuse",
        aliases: &[],
        default: "true",
        kind: Kind::Bool,
        help: "shoot the diffuse (global) photon map; off leaves only direct light and caustics",
    },
    ParamDef {
        name: "diffuse_photons",
        aliases: &["photons"],
        default: "100000",
        kind: int(0, MAX_PHOTONS),
        help: "photon paths emitted from the lights for the diffuse map",
    },
    ParamDef {
        name: "diffuse_radius",
        aliases: &["diffuseRadius"],
        default: "0.1",
        kind: float(0.0, f64::INFINITY),
        help: "largest search radius of a diffuse-map density estimate (scene units; left out by a non-YafaRay file: √(search·area/(π·photons)))",
    },
    ParamDef {
        name: "diffuse_search",
        aliases: &["search"],
        default: "50",
        kind: int(1, 100_000),
        help: "photons gathered per diffuse-map density estimate (k nearest within the radius)",
    },
    ParamDef {
        name: "caustics",
        aliases: &[],
        default: "false",
        kind: Kind::Bool,
        help: "shoot a caustic map (light via specular/glossy bounces onto diffuse surfaces)",
    },
    ParamDef {
        name: "caustic_photons",
        aliases: &["cPhotons"],
        default: "500000",
        kind: int(0, MAX_PHOTONS),
        help: "photon paths emitted from the lights for the caustic map",
    },
    ParamDef {
        name: "caustic_radius",
        aliases: &["causticRadius"],
        default: "0.25",
        kind: float(0.0, f64::INFINITY),
        help: "largest search radius of a caustic-map density estimate (scene units; left out by a non-YafaRay file: 2.5 × diffuse_radius, given or scaled)",
    },
    ParamDef {
        name: "caustic_mix",
        aliases: &[],
        default: "50",
        kind: int(1, 100_000),
        help: "photons gathered per caustic-map density estimate",
    },
    ParamDef {
        name: "bounces",
        aliases: &[],
        default: "3",
        kind: int(0, 1000),
        help: "scattering events a diffuse-map photon may take after its first hit",
    },
    ParamDef {
        name: "caustic_depth",
        aliases: &[],
        default: "10",
        kind: int(0, 1000),
        help: "scattering events a caustic photon may take",
    },
    ParamDef {
        name: "final_gather",
        aliases: &["finalGather"],
        default: "true",
        kind: Kind::Bool,
        help: "indirect light by final gathering; off: density estimate of the diffuse map at the hit",
    },
    ParamDef {
        name: "final_gather_method",
        aliases: &["gather"],
        default: "raytrace",
        kind: Kind::Choice(&["raytrace", "micro"]),
        help: "final gather strategy: ray-traced (radiance-map lookups) or microrendering",
    },
    ParamDef {
        name: "fg_samples",
        aliases: &[],
        default: "32",
        kind: int(1, 1 << 20),
        help: "final gather rays per gather point",
    },
    ParamDef {
        name: "fg_bounces",
        aliases: &[],
        default: "2",
        kind: int(1, 100),
        help: "bounces a gather ray may take through specular or close hits before a lookup",
    },
    ParamDef {
        name: "fg_min_pathlen",
        aliases: &[],
        default: "0.2",
        kind: float(0.0, f64::INFINITY),
        help: "gather paths shorter than this continue instead of reading the radiance map (scene units; left out by a non-YafaRay file: 2 × diffuse_radius, given or scaled)",
    },
    ParamDef {
        name: "show_map",
        aliases: &[],
        default: "false",
        kind: Kind::Bool,
        help: "show the radiance map (nearest pre-gathered point) at the first diffuse hit",
    },
    ParamDef {
        name: "raydepth",
        aliases: &[],
        default: "5",
        kind: int(1, 1000),
        help: "eye-path depth through specular and glossy surfaces",
    },
    ParamDef {
        name: "shadow_depth",
        aliases: &["shadowDepth"],
        default: "4",
        kind: int(0, 1000),
        help: "transparent surfaces a shadow ray may pass when transparent_shadows is on",
    },
    ParamDef {
        name: "transparent_shadows",
        aliases: &["transpShad"],
        default: "false",
        kind: Kind::Bool,
        help: "shadow rays pass null, masked and glass surfaces, filtered by their transmittance",
    },
    // Microrendering final gather (final_gather_method = micro).
    ParamDef {
        name: "micro_points",
        aliases: &[],
        default: "1000000",
        // Leaf ids are 32-bit with the top bit free: at most 2³¹ − 1 points.
        kind: int(1, (1 << 31) - 1),
        help: "microrendering: surface points (discs) in the hierarchy, spread in proportion to area",
    },
    ParamDef {
        name: "micro_density",
        aliases: &[],
        default: "0",
        kind: float(0.0, 1e30),
        help: "microrendering: points per unit area; > 0 overrides micro_points",
    },
    ParamDef {
        name: "micro_resolution",
        aliases: &[],
        default: "16",
        kind: int(4, 32),
        help: "microrendering: micro-buffer resolution R (R×R pixels per lobe; 8…24 usual)",
    },
    ParamDef {
        name: "micro_threshold",
        aliases: &[],
        default: "1.0",
        kind: float(0.01, 1000.0),
        help: "microrendering: refine a node when it covers more than this many pixels",
    },
    ParamDef {
        name: "micro_leaf_rays",
        aliases: &[],
        default: "8",
        kind: int(0, 4096),
        help: "microrendering: light samples and gather rays lighting each diffuse leaf as a close gather hit is lit; 0 reads the photon maps",
    },
    ParamDef {
        name: "micro_cover_masks",
        aliases: &[],
        default: "true",
        kind: Kind::Bool,
        help: "microrendering: curved inner nodes claim only the pixels their leaves cover along the nearest of 13 view lines (8×8 masks); false: their whole coverage disc",
    },
    ParamDef {
        name: "micro_radius_factor",
        aliases: &[],
        default: "1.5",
        kind: float(0.5, 4.0),
        help: "microrendering: disc radius = factor · sqrt(area per point / π); > 1 overlaps discs",
    },
    ParamDef {
        name: "micro_candidates",
        aliases: &[],
        default: "8",
        kind: int(1, 64),
        help: "microrendering: best-candidate candidates per point (1 = plain uniform sampling)",
    },
    ParamDef {
        name: "device",
        aliases: &[],
        default: "auto",
        kind: Kind::Choice(&["auto", "gpu", "opencl-cpu", "all", "cpu"]),
        help: "microrendering: where it runs (auto: GPU, else OpenCL CPU device, else pure Rust)",
    },
    ParamDef {
        name: "cl_device",
        aliases: &[],
        default: "-1",
        kind: int(-1, 1024),
        help: "microrendering: OpenCL device index from --list-devices (-1: by `device`)",
    },
    ParamDef {
        name: "cl_mapping",
        aliases: &[],
        default: "workitem",
        kind: Kind::Choice(&["workitem", "local"]),
        help: "microrendering: OpenCL work mapping (one work-item per buffer; buffers in local memory)",
    },
];

/// YafaRay photon-mapping parameters that exporters write but that have no effect here: accepted
/// (with a warning) so YafaRay scenes load, rather than refused as unknown.
pub const PHOTON_IGNORED: &[&str] = &[
    "type",
    "name",
    "bg_transp",
    "bg_transp_refract",
    "do_AO",
    "AO_samples",
    "AO_distance",
    "AO_color",
    "photon_maps_processing",
    "threads_photons",
    "threads",
    "light_names",
    "shadow_bias_auto",
    "shadow_bias",
    "ray_min_dist_auto",
    "ray_min_dist",
    "time_forced",
    "time_forced_value",
    "use_background",
    "irradiance_cache",
];

/// The path tracer (Mitsuba meaning).
pub const PATH: &[ParamDef] = &[
    ParamDef {
        name: "max_depth",
        aliases: &["maxDepth"],
        default: "-1",
        kind: int(-1, 1 << 20),
        help: "longest path in segments (1: emitters only, 2: direct light, -1: unbounded)",
    },
    ParamDef {
        name: "rr_depth",
        aliases: &["rrDepth"],
        default: "5",
        kind: int(1, 1 << 20),
        help: "path depth at which Russian roulette starts",
    },
    ParamDef {
        name: "hide_emitters",
        aliases: &["hideEmitters"],
        default: "false",
        kind: Kind::Bool,
        help: "camera rays show no emitters and no background (Mitsuba's hide_emitters)",
    },
];

/// The parameter table of an integrator, by its CLI name.
pub fn table(integrator: &str) -> Option<&'static [ParamDef]> {
    match integrator {
        "photon" => Some(PHOTON),
        "path" => Some(PATH),
        _ => None,
    }
}

fn ignored(integrator: &str) -> &'static [&'static str] {
    match integrator {
        "photon" => PHOTON_IGNORED,
        _ => &[],
    }
}

/// Finds a parameter by name or alias (exact first, then ASCII case-insensitive).
pub fn find(defs: &'static [ParamDef], name: &str) -> Option<usize> {
    defs.iter()
        .position(|d| d.name == name || d.aliases.contains(&name))
        .or_else(|| {
            defs.iter().position(|d| {
                d.name.eq_ignore_ascii_case(name)
                    || d.aliases.iter().any(|a| a.eq_ignore_ascii_case(name))
            })
        })
}

/// Parses `text` as a boolean the way scene formats and users write them.
pub fn parse_bool(text: &str) -> Option<bool> {
    match text.trim().to_ascii_lowercase().as_str() {
        "true" | "1" | "yes" | "on" => Some(true),
        "false" | "0" | "no" | "off" => Some(false),
        _ => None,
    }
}

fn check(def: &ParamDef, value: &str) -> std::result::Result<String, String> {
    let v = value.trim();
    match def.kind {
        Kind::Bool => parse_bool(v)
            .map(|b| b.to_string())
            .ok_or_else(|| "expected true or false".into()),
        Kind::Int { min, max } => {
            // Accept "1e5" and "100000.0" (scene formats write integers as floats at times).
            let x: f64 = v.parse().map_err(|_| "expected an integer".to_string())?;
            if x.fract() != 0.0 || !x.is_finite() {
                return Err("expected an integer".into());
            }
            let i = x as i64;
            if i < min || i > max {
                return Err(format!("must be in {min}..={max}"));
            }
            Ok(i.to_string())
        }
        Kind::Float { min, max } => {
            let x: f64 = v.parse().map_err(|_| "expected a number".to_string())?;
            if !x.is_finite() || x < min || x > max {
                return Err(if max.is_finite() {
                    format!("must be a number in [{min}, {max}]")
                } else {
                    format!("must be a finite number >= {min}")
                });
            }
            Ok(v.to_string())
        }
        Kind::Choice(opts) => {
            let l = v.to_ascii_lowercase();
            opts.iter()
                .find(|o| **o == l)
                .map(|o| o.to_string())
                .ok_or_else(|| format!("expected one of: {}", opts.join(", ")))
        }
    }
}

/// Resolved values of one integrator's table (always complete: defaults fill what nobody set).
#[derive(Clone, Debug)]
pub struct Params {
    pub integrator: &'static str,
    pub defs: &'static [ParamDef],
    values: Vec<String>,
    /// Where each value came from ("default", the scene file, "--param").
    pub origin: Vec<String>,
    /// Recognised-but-ignored names met on the way.
    pub warnings: Vec<String>,
}

impl Params {
    /// The defaults of integrator `name` ("photon", "path").
    pub fn defaults(name: &str) -> Result<Self> {
        let defs = table(name).ok_or_else(|| {
            Error::Param(format!(
                "no parameter table for integrator '{name}' (available: photon, path)"
            ))
        })?;
        let integrator = match name {
            "photon" => "photon",
            _ => "path",
        };
        Ok(Params {
            integrator,
            defs,
            values: defs.iter().map(|d| d.default.to_string()).collect(),
            origin: vec!["default".into(); defs.len()],
            warnings: vec![],
        })
    }

    /// Sets `name` (or an alias) to `value`; `origin` names the source in messages.
    pub fn set(&mut self, name: &str, value: &str, origin: &str) -> Result<()> {
        let Some(i) = find(self.defs, name) else {
            if ignored(self.integrator)
                .iter()
                .any(|n| n.eq_ignore_ascii_case(name))
            {
                self.warnings.push(format!(
                    "{origin}: {} parameter '{name}' is not implemented; ignored",
                    self.integrator
                ));
                return Ok(());
            }
            let known: Vec<&str> = self.defs.iter().map(|d| d.name).collect();
            return Err(Error::Param(format!(
                "{origin}: unknown {} parameter '{name}' (known: {}; `microrender params {}` lists them)",
                self.integrator,
                known.join(", "),
                self.integrator
            )));
        };
        let def = &self.defs[i];
        let v = check(def, value).map_err(|e| {
            Error::Param(format!(
                "{origin}: {} parameter {}='{value}': {e}",
                self.integrator, def.name
            ))
        })?;
        self.values[i] = v;
        self.origin[i] = origin.to_string();
        Ok(())
    }

    /// Applies a list of `(name, value)` pairs in order.
    pub fn set_all(&mut self, pairs: &[(String, String)], origin: &str) -> Result<()> {
        for (k, v) in pairs {
            self.set(k, v, origin)?;
        }
        Ok(())
    }

    fn raw(&self, name: &str) -> &str {
        let i = find(self.defs, name).unwrap_or_else(|| {
            panic!("parameter '{name}' is not in the {} table", self.integrator)
        });
        &self.values[i]
    }
    pub fn get_bool(&self, name: &str) -> bool {
        parse_bool(self.raw(name)).expect("validated on set")
    }
    pub fn get_i64(&self, name: &str) -> i64 {
        self.raw(name).parse().expect("validated on set")
    }
    pub fn get_f32(&self, name: &str) -> f32 {
        self.raw(name).parse().expect("validated on set")
    }
    pub fn get_str(&self, name: &str) -> &str {
        self.raw(name)
    }

    /// Whether `name` was left at its built-in default.
    pub fn is_default(&self, name: &str) -> bool {
        find(self.defs, name).is_some_and(|i| self.origin[i] == "default")
    }

    /// `name=value (origin)` for the parameters not at their default, in table order.
    pub fn changed(&self) -> String {
        self.defs
            .iter()
            .zip(&self.values)
            .zip(&self.origin)
            .filter(|(_, o)| o.as_str() != "default")
            .map(|((d, v), o)| {
                let o = match o.as_str() {
                    "--param" => "cli",
                    crate::photon::SCALED_ORIGIN => o,
                    _ => "scene",
                };
                format!("{}={v} ({o})", d.name)
            })
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// `name=value` for every parameter, in table order (for logs and cache keys).
    pub fn summary(&self) -> String {
        self.defs
            .iter()
            .zip(&self.values)
            .map(|(d, v)| format!("{}={v}", d.name))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// The listing `microrender params <integrator>` prints.
pub fn describe(integrator: &str) -> Option<String> {
    // `micro` lists the photon integrator's microrendering parameters.
    let (defs, only_micro) = match integrator {
        "micro" => (PHOTON, true),
        _ => (table(integrator)?, false),
    };
    let defs: Vec<&ParamDef> = defs
        .iter()
        .filter(|d| !only_micro || d.help.starts_with("microrendering:"))
        .collect();
    let mut s = format!("{integrator} integrator parameters (--param name=value):\n");
    let w = defs.iter().map(|d| d.name.len()).max().unwrap_or(0);
    for d in defs {
        let ty = match d.kind {
            Kind::Bool => "bool".to_string(),
            Kind::Int { .. } => "int".to_string(),
            Kind::Float { .. } => "float".to_string(),
            Kind::Choice(o) => o.join("|"),
        };
        let alias = if d.aliases.is_empty() {
            String::new()
        } else {
            format!(" (alias {})", d.aliases.join(", "))
        };
        s += &format!(
            "  {:w$}  {:>9} {:<16} {}{}\n",
            d.name,
            d.default,
            ty,
            d.help,
            alias,
            w = w
        );
    }
    let ign = if only_micro {
        &[][..]
    } else {
        ignored(integrator)
    };
    if !ign.is_empty() {
        s += &format!("  accepted and ignored (YafaRay): {}\n", ign.join(", "));
    }
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn aliases_precedence_and_errors() {
        let mut p = Params::defaults("photon").unwrap();
        assert_eq!(p.get_i64("diffuse_photons"), 100000);
        assert!(!p.get_bool("caustics"));
        p.set_all(&[("photons".into(), "2000".into())], "scene")
            .unwrap();
        p.set("diffuse_photons", "3000", "--param").unwrap();
        assert_eq!(p.get_i64("diffuse_photons"), 3000);
        p.set("cPhotons", "1e4", "x").unwrap();
        assert_eq!(p.get_i64("caustic_photons"), 10000);
        p.set("transpShad", "on", "x").unwrap();
        assert!(p.get_bool("transparent_shadows"));
        assert!(p.set("diffuse_radius", "-1", "x").is_err());
        assert!(p.set("fg_samples", "2.5", "x").is_err());
        assert!(p.set("final_gather", "maybe", "x").is_err());
        let e = p.set("no_such", "1", "--param").unwrap_err().to_string();
        assert!(e.contains("unknown photon parameter 'no_such'"), "{e}");
        p.set("do_AO", "true", "scene").unwrap();
        assert_eq!(p.warnings.len(), 1);
        p.set("final_gather_method", "MICRO", "x").unwrap();
        assert_eq!(p.get_str("final_gather_method"), "micro");
        assert!(describe("photon").unwrap().contains("fg_min_pathlen"));
    }
    #[test]
    fn every_default_parses() {
        for name in ["photon", "path"] {
            for d in table(name).unwrap() {
                check(d, d.default).unwrap_or_else(|e| panic!("{}: {e}", d.name));
            }
        }
    }
}

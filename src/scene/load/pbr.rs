//! The metallic–roughness surface (glTF's core material, Mitsuba 3's `principled`) in our
//! closed set of BSDFs, mixed as glTF's specification mixes its parts:
//! `mix(mix(dielectric, glass, transmission), metal, metallic)`.
//! - dielectric: the base colour under a GGX coat of IOR `eta` (α = roughness²): albedo-scaled
//!   for glTF ([`Coating::AlbedoScaled`]: a white base loses no light), Burley's diffuse beside
//!   the coat for `principled` ([`Coating::Disney`]), or bare Lambert without a coat;
//! - metal: a GGX conductor with Schlick's Fresnel from F0 = the base colour, as both
//!   specifications have it (no complex IOR gives that curve: η = 1, k = 2√(F0/(1 − F0)) rises
//!   sooner where F0 is low, 0.38 at 60° for F0 = 0.3 against 0.32; a real IOR dips at grazing
//!   angles where F0 is high, 0.64 at 85° for F0 = 0.9 against 0.96); glTF's restores the
//!   light that single scattering loses, as Cycles does (principled's, as Mitsuba's, does not);
//! - glass: a rough dielectric of the same IOR and roughness (smooth at roughness 0).

use crate::material::{Bsdf, Coating, Microfacet};
use crate::math::Rgb;
use crate::texture::Tex;

pub struct MetallicRoughness {
    pub base: Tex,
    /// The base colour's mean: the metal's F0 and the glass's tint are constants.
    pub base_mean: Rgb,
    /// The metal's weight: constant, or a texture's (`metal_weight`) where it varies.
    pub metallic: f32,
    pub metal_weight: Option<Tex>,
    /// GGX α of every part, at least 10⁻³.
    pub alpha: f32,
    /// The glass is smooth (the file's roughness is 0).
    pub smooth_glass: bool,
    /// Interior / exterior IOR of the coat and the glass.
    pub eta: f32,
    /// The coat's weight per channel (glTF `specularFactor` × `specularColorFactor`; 0: bare
    /// Lambert), and how it shares the light with the base.
    pub specular: Rgb,
    pub coating: Coating,
    /// The glass's share of the non-metal part, and its tint.
    pub transmission: f32,
    pub transmit_tint: Rgb,
    /// The metal restores what single scattering loses (glTF's and MTL's, as Cycles renders
    /// them; principled's is Mitsuba's single-scattering one).
    pub multiscatter: bool,
}

impl MetallicRoughness {
    pub fn bsdf(&self) -> Bsdf {
        let eta = self.eta.max(1.0001);
        // Without a coat the albedo-scaled base is Lambert's; Burley's stays what it is.
        let dielectric = if self.specular == Rgb::ZERO && self.coating == Coating::AlbedoScaled {
            Bsdf::Diffuse {
                reflectance: self.base,
            }
        } else {
            Bsdf::Plastic {
                diffuse: self.base,
                specular: self.specular,
                eta,
                alpha: self.alpha,
                nonlinear: false,
                distribution: Microfacet::Ggx,
                coating: self.coating,
            }
        };
        let glass = || Bsdf::Dielectric {
            eta,
            alpha: if self.smooth_glass { 0.0 } else { self.alpha },
            reflect: Rgb::ONE,
            transmit: self.transmit_tint,
            distribution: Microfacet::Ggx,
        };
        let non_metal = match self.transmission {
            t if t >= 1.0 => glass(),
            t if t > 0.0 => Bsdf::Blend {
                a: Box::new(dielectric),
                b: Box::new(glass()),
                weight: Tex::Const(Rgb::splat(t)),
            },
            _ => dielectric,
        };
        let metal = || {
            let f0 = self.base_mean.clamp(Rgb::ZERO, Rgb::ONE);
            Bsdf::Conductor {
                eta: Rgb::ONE,
                k: Rgb::ZERO,
                specular: Rgb::ONE,
                alpha: self.alpha,
                distribution: Microfacet::Ggx,
                schlick_f0: Some(f0),
                multiscatter: self.multiscatter,
            }
        };
        let mix = |weight: Tex, non_metal: Bsdf| Bsdf::Blend {
            a: Box::new(non_metal),
            b: Box::new(metal()),
            weight,
        };
        match &self.metal_weight {
            Some(weight) => mix(*weight, non_metal),
            None if self.metallic >= 1.0 => metal(),
            None if self.metallic <= 0.0 => non_metal,
            None => mix(Tex::Const(Rgb::splat(self.metallic)), non_metal),
        }
    }
}

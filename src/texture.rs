//! Image textures: decoded once into linear RGB (+ alpha), looked up bilinearly with wrapping.
//!
//! UV convention of the scene IR: `v = 0` is the *bottom* row of the image (OBJ / OpenGL / Mitsuba's
//! convention after its OBJ loader flips). Loaders whose format puts `v = 0` at the top (glTF) flip.

use crate::error::{Error, Result};
use crate::math::Rgb;
use glam::Vec2;
use std::path::Path;
use std::sync::{Arc, OnceLock};

#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    /// Row-major, row 0 at the top, linear RGB.
    pub rgb: Vec<Rgb>,
    pub alpha: Option<Vec<f32>>,
    /// [`Image::digest`], computed once: an animation's frames share their decoded images
    /// ([`crate::scene::load::reuse`]), so their texels are hashed once, not every frame.
    #[serde(skip)]
    digest: OnceLock<u64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorSpace {
    /// Decode 8/16-bit values with the sRGB curve (Mitsuba's default for LDR files).
    Srgb,
    /// Values are used as stored (`raw=true`, or float formats).
    Linear,
}

pub(crate) fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Refuses a texture of more than [`MAX_TEXELS`] texels.
fn check_texels(w: usize, h: usize, path: &Path) -> Result<()> {
    if w * h > MAX_TEXELS {
        return Err(Error::Image {
            path: path.into(),
            msg: format!(
                "{w}×{h} texels: more than the {MAX_TEXELS} a texture may have (it would take \
                 {} GiB as linear colour)",
                (w * h * 28) >> 30
            ),
        });
    }
    Ok(())
}

/// Whether a JPEG's end-of-image marker (FF D9) follows its scan data. Entropy-coded data never
/// holds it (an FF byte there is followed by 00 or a restart number), so a truncated file lacks
/// it.
fn jpeg_has_end_marker(bytes: &[u8]) -> bool {
    // After the first scan's start (SOS), anywhere: writers pad, and motion photos append a
    // video after the marker. A file without a scan is left to the decoder.
    let Some(sos) = bytes.windows(2).position(|w| w == [0xFF, 0xDA]) else {
        return true;
    };
    bytes[sos..].windows(2).any(|w| w == [0xFF, 0xD9])
}

/// The largest finite half float: what a texel of +∞ reads as.
const HALF_MAX: f32 = 65504.0;

/// Largest texture accepted, in texels (16384², a 16K environment map): a small PNG can declare
/// a huge image, and a 20000² one took 11 GB to load.
pub const MAX_TEXELS: usize = 1 << 28;

/// A clone starts without the digest: its texels are public, and a clone changed after the
/// copy must not carry the original's hash.
impl Clone for Image {
    fn clone(&self) -> Self {
        Image::new(
            self.width,
            self.height,
            self.rgb.clone(),
            self.alpha.clone(),
        )
    }
}

impl Image {
    pub fn new(width: usize, height: usize, rgb: Vec<Rgb>, alpha: Option<Vec<f32>>) -> Self {
        debug_assert_eq!(rgb.len(), width * height);
        Image {
            width,
            height,
            rgb,
            alpha,
            digest: OnceLock::new(),
        }
    }

    pub fn constant(c: Rgb) -> Self {
        Image::new(1, 1, vec![c], None)
    }

    /// Loads PNG, JPEG, TGA, TIFF, HDR, EXR. Float formats are linear whatever `cs` says.
    pub fn load(path: &Path, cs: ColorSpace) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::decode(&bytes, path, cs)
    }

    /// Decodes an image held in memory. `path` names it in errors and, by its extension, gives the
    /// format where the content has no signature (TGA).
    pub fn decode(bytes: &[u8], path: &Path, cs: ColorSpace) -> Result<Self> {
        if bytes.starts_with(&[0xFF, 0xD8]) && !jpeg_has_end_marker(bytes) {
            // The JPEG decoder fills what is missing with grey without a word.
            return Err(Error::Image {
                path: path.into(),
                msg: "JPEG data ends without its end-of-image marker: the file is truncated".into(),
            });
        }
        let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes));
        if let Ok(f) = image::ImageFormat::from_path(path) {
            reader.set_format(f);
        }
        let reader = reader.with_guessed_format().map_err(|e| Error::Image {
            path: path.into(),
            msg: e.to_string(),
        })?;
        // The size the header declares, before anything is decoded (a small PNG can declare
        // 20000²); the check after decoding covers readers that cannot tell it up front.
        if let Ok((w, h)) = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|_| ())
            .and_then(|r| r.into_dimensions().map_err(|_| ()))
        {
            check_texels(w as usize, h as usize, path)?;
        }
        let img = reader.decode().map_err(|e| Error::Image {
            path: path.into(),
            msg: e.to_string(),
        })?;
        let float = matches!(
            img,
            image::DynamicImage::ImageRgb32F(_) | image::DynamicImage::ImageRgba32F(_)
        );
        let has_alpha = img.color().has_alpha();
        let (w, h) = (img.width() as usize, img.height() as usize);
        if w == 0 || h == 0 {
            return Err(Error::Image {
                path: path.into(),
                msg: "empty image".into(),
            });
        }
        check_texels(w, h, path)?;
        let data = img.into_rgba32f();
        let decode = |v: f32| {
            if !float && cs == ColorSpace::Srgb {
                srgb_to_linear(v)
            } else {
                v
            }
        };
        let mut rgb = Vec::with_capacity(w * h);
        let mut alpha = Vec::with_capacity(if has_alpha { w * h } else { 0 });
        // +∞ is a half-float EXR's saturated sun: the largest half stands in for it (finite
        // values, however large, stay). NaN and −∞ mean nothing: they are counted.
        let channel = |v: f32| {
            if v == f32::INFINITY {
                HALF_MAX
            } else {
                decode(v)
            }
        };
        let mut non_finite = 0usize;
        for p in data.pixels() {
            let c = Rgb::new(channel(p[0]), channel(p[1]), channel(p[2]));
            non_finite += !(c.is_finite() && p[3].is_finite()) as usize;
            rgb.push(c);
            if has_alpha {
                alpha.push(p[3]);
            }
        }
        if non_finite > 0 {
            // Read as black, they took whole textured surfaces' light away without a word.
            return Err(Error::Image {
                path: path.into(),
                msg: format!("{non_finite} of {} texels are NaN or −∞", w * h),
            });
        }
        Ok(Image::new(w, h, rgb, has_alpha.then_some(alpha)))
    }

    fn texel(&self, x: i64, y: i64) -> usize {
        let xi = x.rem_euclid(self.width as i64) as usize;
        let yi = y.rem_euclid(self.height as i64) as usize;
        yi * self.width + xi
    }

    /// Bilinear weights and texel indices for `uv` (v = 0 at the bottom, repeat wrap).
    fn footprint(&self, uv: Vec2) -> [(usize, f32); 4] {
        self.footprint_wrap(uv, false)
    }

    /// Bilinear footprint; `clamp_v` clamps rows instead of wrapping them (lat-long maps, whose
    /// top and bottom rows are the poles, not neighbours).
    fn footprint_wrap(&self, uv: Vec2, clamp_v: bool) -> [(usize, f32); 4] {
        let x = uv.x * self.width as f32 - 0.5;
        let mut y = (1.0 - uv.y) * self.height as f32 - 0.5;
        if clamp_v {
            y = y.clamp(0.0, (self.height - 1) as f32);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        [
            (self.texel(x0, y0), (1.0 - fx) * (1.0 - fy)),
            (self.texel(x0 + 1, y0), fx * (1.0 - fy)),
            (self.texel(x0, y0 + 1), (1.0 - fx) * fy),
            (self.texel(x0 + 1, y0 + 1), fx * fy),
        ]
    }

    /// Lookup of a lat-long environment map: u wraps around, v clamps at the poles.
    pub fn eval_latlong(&self, uv: Vec2) -> Rgb {
        if !uv.is_finite() {
            return self.rgb[0];
        }
        self.footprint_wrap(uv, true)
            .iter()
            .map(|&(i, w)| self.rgb[i] * w)
            .sum()
    }

    pub fn eval(&self, uv: Vec2) -> Rgb {
        if !uv.is_finite() {
            return self.rgb[0];
        }
        self.footprint(uv)
            .iter()
            .map(|&(i, w)| self.rgb[i] * w)
            .sum()
    }

    pub fn eval_alpha(&self, uv: Vec2) -> f32 {
        match &self.alpha {
            None => 1.0,
            Some(a) if uv.is_finite() => self.footprint(uv).iter().map(|&(i, w)| a[i] * w).sum(),
            Some(a) => a[0],
        }
    }

    /// Pixel-centre lookup by row and column (row 0 at the top), for environment maps.
    pub fn pixel(&self, x: usize, y: usize) -> Rgb {
        self.rgb[y.min(self.height - 1) * self.width + x.min(self.width - 1)]
    }

    pub fn mean(&self) -> Rgb {
        self.rgb.iter().copied().sum::<Rgb>() / self.rgb.len() as f32
    }

    /// A stable hash of the size and texels (the scene hash's share of a texture).
    pub fn digest(&self) -> u64 {
        *self.digest.get_or_init(|| {
            let size = [self.width as u64, self.height as u64];
            let alpha: &[f32] = self.alpha.as_deref().unwrap_or(&[]);
            crate::hash::slices_hash(&[
                bytemuck::cast_slice(&size),
                bytemuck::cast_slice(&self.rgb),
                bytemuck::cast_slice(alpha),
            ])
        })
    }
}

/// Opacity of alpha `a`: itself, or with a `cutoff` (glTF `MASK`) 1 where it reaches the cutoff
/// and 0 below.
pub fn alpha_coverage(a: f32, cutoff: Option<f32>) -> f32 {
    cutoff.map_or(a, |c| if a >= c { 1.0 } else { 0.0 })
}

/// A colour parameter: a constant or an image (by id in [`crate::scene::Scene::images`]), with a scale.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Tex {
    Const(Rgb),
    Image {
        id: u32,
        scale: Rgb,
    },
    /// The image's alpha channel (Mitsuba `mask` opacity from an RGBA bitmap, glTF `BLEND`);
    /// with `cutoff`, 1 where the alpha reaches it and 0 elsewhere (glTF `MASK`).
    Alpha {
        id: u32,
        cutoff: Option<f32>,
    },
}

impl Tex {
    pub fn eval(&self, images: &[Arc<Image>], uv: Vec2) -> Rgb {
        match *self {
            Tex::Const(c) => c,
            Tex::Image { id, scale } => images[id as usize].eval(uv) * scale,
            Tex::Alpha { id, cutoff } => {
                Rgb::splat(alpha_coverage(images[id as usize].eval_alpha(uv), cutoff))
            }
        }
    }
    /// Mean value over the texture (power estimates, photon flux checks).
    pub fn mean(&self, images: &[Arc<Image>]) -> Rgb {
        match *self {
            Tex::Const(c) => c,
            Tex::Image { id, scale } => images[id as usize].mean() * scale,
            Tex::Alpha { id, cutoff } => {
                let im = &images[id as usize];
                Rgb::splat(
                    im.alpha
                        .as_ref()
                        .map(|a| {
                            a.iter().map(|&x| alpha_coverage(x, cutoff)).sum::<f32>()
                                / a.len() as f32
                        })
                        .unwrap_or(1.0),
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A float image with one texel whose red is `odd`, as an EXR in memory.
    fn exr_with(odd: f32) -> Vec<u8> {
        let mut img = image::Rgb32FImage::from_pixel(2, 2, image::Rgb([0.5, 0.5, 0.5]));
        img.put_pixel(1, 0, image::Rgb([odd, 0.5, 0.5]));
        let mut out = std::io::Cursor::new(Vec::new());
        image::DynamicImage::ImageRgb32F(img)
            .write_to(&mut out, image::ImageFormat::OpenExr)
            .unwrap();
        out.into_inner()
    }

    #[test]
    fn a_truncated_jpeg_is_an_error() {
        let img =
            image::RgbImage::from_fn(64, 64, |x, y| image::Rgb([x as u8 * 4, y as u8 * 4, 7]));
        let mut out = std::io::Cursor::new(Vec::new());
        image::DynamicImage::ImageRgb8(img)
            .write_to(&mut out, image::ImageFormat::Jpeg)
            .unwrap();
        let jpeg = out.into_inner();
        assert!(Image::decode(&jpeg, Path::new("t.jpg"), ColorSpace::Srgb).is_ok());
        // Padding and a video appended after the end marker (motion photos) stay valid.
        let mut padded = jpeg.clone();
        padded.extend(std::iter::repeat_n(0u8, 5000));
        assert!(Image::decode(&padded, Path::new("t.jpg"), ColorSpace::Srgb).is_ok());
        let cut = &jpeg[..jpeg.len() * 2 / 3];
        let e = Image::decode(cut, Path::new("t.jpg"), ColorSpace::Srgb)
            .expect_err("a truncated JPEG loaded");
        assert!(e.to_string().contains("truncated"), "{e}");
    }

    #[test]
    fn nan_texels_are_an_error_naming_the_file() {
        // They read as black before, taking a textured surface's light away without a word.
        let e = Image::decode(&exr_with(f32::NAN), Path::new("t.exr"), ColorSpace::Linear)
            .expect_err("an image with a NaN texel loaded");
        let msg = e.to_string();
        assert!(
            msg.contains("t.exr") && msg.contains("1 of 4 texels"),
            "{msg}"
        );
    }

    #[test]
    fn infinite_texels_read_as_the_largest_half_and_large_ones_stay() {
        let read = |odd: f32| {
            Image::decode(&exr_with(odd), Path::new("t.exr"), ColorSpace::Linear)
                .map(|i| i.rgb[1].x)
        };
        assert_eq!(read(f32::INFINITY).unwrap(), HALF_MAX);
        assert_eq!(read(1e6).unwrap(), 1e6);
        assert!(read(f32::NEG_INFINITY).is_err());
    }
}

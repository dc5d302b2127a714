//! Images used as textures: loaded once, sampled bilinearly in linear colour,
//! or filtered over a footprint (anisotropic trilinear on a mip pyramid).

use std::path::Path;

/// A linear-RGB float image, row 0 at the top, with its mip pyramid.
#[derive(Clone, Debug)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub texels: Vec<[f32; 3]>,
    /// Levels 1, 2, … : each the 2×2 box average of the one before (odd
    /// sizes round up, the last texel repeated), down to 1×1.
    mips: Vec<Level>,
}

#[derive(Clone, Debug)]
struct Level {
    width: usize,
    height: usize,
    texels: Vec<[f32; 3]>,
}

/// Most probes along a footprint's major axis; longer footprints are
/// blurred along their minor axis too.
pub const MAX_ANISOTROPY: usize = 8;

/// How the u coordinate behaves outside [0, 1].
#[derive(Clone, Copy)]
pub enum Wrap {
    /// Equirectangular longitudes wrap around.
    Repeat,
    Clamp,
}

impl Texture {
    /// Load PNG, JPEG, TIFF (8/16-bit, taken as sRGB and linearised), or HDR/EXR (already linear).
    pub fn load(path: &Path) -> Result<Texture, String> {
        let img = image::ImageReader::open(path)
            .map_err(|e| format!("cannot open '{}': {e}", path.display()))?
            .with_guessed_format()
            .map_err(|e| format!("cannot read '{}': {e}", path.display()))?
            .decode()
            .map_err(|e| format!("cannot decode '{}': {e}", path.display()))?;
        let is_float = matches!(img.color(), image::ColorType::Rgb32F | image::ColorType::Rgba32F);
        let rgb = img.to_rgb32f();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        if w == 0 || h == 0 {
            return Err(format!("'{}' is empty", path.display()));
        }
        let texels = rgb
            .pixels()
            .map(|p| {
                let mut c = [p[0], p[1], p[2]];
                for v in &mut c {
                    *v = if !v.is_finite() {
                        0.0
                    } else if is_float {
                        v.max(0.0)
                    } else {
                        srgb_to_linear(*v)
                    };
                }
                c
            })
            .collect();
        Ok(Texture::new(w, h, texels))
    }

    /// A texture from `width × height` texels, row 0 at the top; builds the mip pyramid.
    pub fn new(width: usize, height: usize, texels: Vec<[f32; 3]>) -> Texture {
        assert!(width > 0 && height > 0 && texels.len() == width * height, "texel count is width × height");
        let mut mips: Vec<Level> = Vec::new();
        let (mut w, mut h) = (width, height);
        while w > 1 || h > 1 {
            let src = mips.last().map_or(&texels[..], |l| &l.texels[..]);
            let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
            let mut out = Vec::with_capacity(nw * nh);
            for y in 0..nh {
                let (y0, y1) = (2 * y, (2 * y + 1).min(h - 1));
                for x in 0..nw {
                    let (x0, x1) = (2 * x, (2 * x + 1).min(w - 1));
                    let mut c = [0.0f32; 3];
                    for (xx, yy) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
                        for k in 0..3 {
                            c[k] += 0.25 * src[yy * w + xx][k];
                        }
                    }
                    out.push(c);
                }
            }
            mips.push(Level { width: nw, height: nh, texels: out });
            (w, h) = (nw, nh);
        }
        Texture { width, height, texels, mips }
    }

    /// Number of mip levels, the full-resolution image included.
    pub fn levels(&self) -> usize {
        1 + self.mips.len()
    }

    fn level(&self, k: usize) -> (usize, usize, &[[f32; 3]]) {
        match k {
            0 => (self.width, self.height, &self.texels),
            _ => {
                let l = &self.mips[k - 1];
                (l.width, l.height, &l.texels)
            }
        }
    }

    /// Bilinear lookup at (u, v) ∈ [0,1]², v = 0 at the top row.
    pub fn sample(&self, u: f64, v: f64, wrap: Wrap) -> [f32; 3] {
        bilinear(self.level(0), u, v, wrap)
    }

    /// The texture averaged over a pixel's footprint: the parallelogram
    /// spanned by `du_dx`, `du_dy` (the change of (u, v) from one sample to
    /// the next along the image's x and y) around (u, v). Up to
    /// [`MAX_ANISOTROPY`] trilinear probes along the longer axis, each on
    /// the mip level whose texels match the shorter one (or the longer one
    /// over the probe count). A footprint up to a texel long is the bilinear
    /// lookup, so a texture seen at its own resolution comes back unchanged.
    pub fn sample_footprint(&self, u: f64, v: f64, du_dx: [f64; 2], du_dy: [f64; 2], wrap: Wrap) -> [f32; 3] {
        let (w, h) = (self.width as f64, self.height as f64);
        let len = |d: [f64; 2]| ((d[0] * w).powi(2) + (d[1] * h).powi(2)).sqrt();
        let (lx, ly) = (len(du_dx), len(du_dy));
        let (major, minor, axis) = if lx >= ly { (lx, ly, du_dx) } else { (ly, lx, du_dy) };
        if !(major > 1.0) || !major.is_finite() {
            return self.sample(u, v, wrap);
        }
        // Each probe's lookup covers at least a texel, so a footprint under a
        // texel across needs no more probes than its length in texels.
        let probes = ((major / minor.max(1.0)).round() as usize).clamp(1, MAX_ANISOTROPY);
        let lod = (major / probes as f64).max(minor).max(1.0).log2().min((self.levels() - 1) as f64);
        let (k0, t) = (lod.floor() as usize, (lod - lod.floor()) as f32);
        let k1 = (k0 + 1).min(self.levels() - 1);
        let mut out = [0.0f32; 3];
        let wgt = 1.0 / probes as f32;
        for p in 0..probes {
            let s = (p as f64 + 0.5) / probes as f64 - 0.5;
            let (pu, pv) = (u + s * axis[0], v + s * axis[1]);
            let a = bilinear(self.level(k0), pu, pv, wrap);
            let b = if t > 0.0 { bilinear(self.level(k1), pu, pv, wrap) } else { a };
            for i in 0..3 {
                out[i] += wgt * (a[i] + (b[i] - a[i]) * t);
            }
        }
        out
    }
}

/// Bilinear lookup at (u, v) in one level (width, height, texels).
fn bilinear((width, height, texels): (usize, usize, &[[f32; 3]]), u: f64, v: f64, wrap: Wrap) -> [f32; 3] {
    let fx = u * width as f64 - 0.5;
    let fy = (v * height as f64 - 0.5).clamp(0.0, (height - 1) as f64);
    let x0 = fx.floor();
    let y0 = fy.floor();
    let tx = (fx - x0) as f32;
    let ty = (fy - y0) as f32;
    let xi = |x: f64| -> usize {
        let w = width as i64;
        let x = x as i64;
        match wrap {
            Wrap::Repeat => x.rem_euclid(w) as usize,
            Wrap::Clamp => x.clamp(0, w - 1) as usize,
        }
    };
    let (xa, xb) = (xi(x0), xi(x0 + 1.0));
    let ya = y0 as usize;
    let yb = (ya + 1).min(height - 1);
    let t = |x: usize, y: usize| texels[y * width + x];
    let (a, b, c, d) = (t(xa, ya), t(xb, ya), t(xa, yb), t(xb, yb));
    let mut out = [0.0f32; 3];
    for i in 0..3 {
        let top = a[i] + (b[i] - a[i]) * tx;
        let bottom = c[i] + (d[i] - c[i]) * tx;
        out[i] = top + (bottom - top) * ty;
    }
    out
}

pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

pub fn linear_to_srgb(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.0031308 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Texels of `w × h` with value f(x, y).
    fn texture(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Texture {
        Texture::new(w, h, (0..w * h).map(|k| [f(k % w, k / w); 3]).collect())
    }

    #[test]
    fn mips_average_and_footprints_filter() {
        let checker = texture(64, 32, |x, y| ((x + y) % 2) as f32);
        assert_eq!(checker.levels(), 7);
        let (u, v) = (0.3, 0.55);
        // Under a texel: the bilinear lookup itself.
        let tiny = checker.sample_footprint(u, v, [0.2 / 64.0, 0.0], [0.0, 0.2 / 32.0], Wrap::Repeat);
        assert_eq!(tiny, checker.sample(u, v, Wrap::Repeat));
        // Eight texels wide: the checker's mean.
        let wide = checker.sample_footprint(u, v, [8.0 / 64.0, 0.0], [0.0, 8.0 / 32.0], Wrap::Repeat);
        assert!((wide[0] - 0.5).abs() < 1e-6, "{wide:?}");
        // Stripes across u: a footprint long along v and thin across u stays
        // sharp at a texel's centre; one long along u averages them.
        let stripes = texture(64, 32, |x, _| (x % 2) as f32);
        let at = (10.5 / 64.0, 0.5);
        let along = stripes.sample_footprint(at.0, at.1, [0.1 / 64.0, 0.0], [0.0, 8.0 / 32.0], Wrap::Repeat);
        assert_eq!(along[0], 0.0);
        let across = stripes.sample_footprint(at.0, at.1, [8.0 / 64.0, 0.0], [0.0, 0.1 / 32.0], Wrap::Repeat);
        assert!((across[0] - 0.5).abs() < 0.07, "{across:?}");
    }
}

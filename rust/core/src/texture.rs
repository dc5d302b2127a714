//! Images used as textures: loaded once, sampled bilinearly in linear colour.

use std::path::Path;

/// A linear-RGB float image, row 0 at the top.
#[derive(Clone, Debug)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub texels: Vec<[f32; 3]>,
}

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
        Ok(Texture { width: w, height: h, texels })
    }

    /// Bilinear lookup at (u, v) ∈ [0,1]², v = 0 at the top row.
    pub fn sample(&self, u: f64, v: f64, wrap: Wrap) -> [f32; 3] {
        let fx = u * self.width as f64 - 0.5;
        let fy = (v * self.height as f64 - 0.5).clamp(0.0, (self.height - 1) as f64);
        let x0 = fx.floor();
        let y0 = fy.floor();
        let tx = (fx - x0) as f32;
        let ty = (fy - y0) as f32;
        let xi = |x: f64| -> usize {
            let w = self.width as i64;
            let x = x as i64;
            match wrap {
                Wrap::Repeat => x.rem_euclid(w) as usize,
                Wrap::Clamp => x.clamp(0, w - 1) as usize,
            }
        };
        let (xa, xb) = (xi(x0), xi(x0 + 1.0));
        let ya = y0 as usize;
        let yb = (ya + 1).min(self.height - 1);
        let t = |x: usize, y: usize| self.texels[y * self.width + x];
        let (a, b, c, d) = (t(xa, ya), t(xb, ya), t(xa, yb), t(xb, yb));
        let mut out = [0.0f32; 3];
        for i in 0..3 {
            let top = a[i] + (b[i] - a[i]) * tx;
            let bottom = c[i] + (d[i] - c[i]) * tx;
            out[i] = top + (bottom - top) * ty;
        }
        out
    }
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

//! Measures of picture quality around the photon rings: where a lensed
//! image aliases (the annulus around each shadow), PSNR there against a
//! supersampled reference traced only where it is measured, and the flicker
//! of an animation (the change a half-pixel pan makes).
//!
//! Colours are compared as a viewer sees them: sRGB-encoded, clipped to
//! [0, 1], peak 1.

use crate::camera::{Camera, Projection};
use crate::output::{Cancelled, Image, Progress};
use crate::parallel;
use crate::shader::RayShader;
use crate::texture::linear_to_srgb;
use crate::trace::RayStatus;

/// The pixels within `radius` pixels of a shadow, outside it, and the
/// shadow's own edge (captured pixels with an escaped 4-neighbour): where
/// the photon rings and the higher-order images lie. `status` is a Status
/// pass.
pub fn ring_annulus(status: &Image, radius: f64) -> Vec<bool> {
    let (w, h) = (status.width, status.height);
    let captured = |x: usize, y: usize| status.data[y * w + x] == RayStatus::Captured as u8 as f32;
    let reach = radius.ceil() as isize;
    let mut mask = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            if !captured(x, y) {
                continue;
            }
            let near = |dx: isize, dy: isize| {
                let (nx, ny) = (x as isize + dx, y as isize + dy);
                nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h && !captured(nx as usize, ny as usize)
            };
            if !(near(1, 0) || near(-1, 0) || near(0, 1) || near(0, -1)) {
                continue;
            }
            mask[y * w + x] = true;
            for dy in -reach..=reach {
                for dx in -reach..=reach {
                    if ((dx * dx + dy * dy) as f64) <= radius * radius && near(dx, dy) {
                        mask[(y as isize + dy) as usize * w + (x as isize + dx) as usize] = true;
                    }
                }
            }
        }
    }
    mask
}

/// The pixels (col, row) of `mask` (row-major, `width` wide).
pub fn masked_pixels(mask: &[bool], width: usize) -> Vec<(usize, usize)> {
    mask.iter().enumerate().filter(|(_, &m)| m).map(|(k, _)| (k % width, k / width)).collect()
}

/// The sRGB value a viewer sees of linear `v`.
fn seen(v: f32) -> f64 {
    linear_to_srgb(v.clamp(0.0, 1.0)) as f64
}

/// The RGB of pixel (col, row) of a Combined pass.
pub fn combined_rgb(combined: &Image, (col, row): (usize, usize)) -> [f32; 3] {
    let k = (row * combined.width + col) * combined.channels;
    [combined.data[k], combined.data[k + 1], combined.data[k + 2]]
}

/// Mean squared sRGB difference of two lists of linear RGB.
pub fn mean_squared(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let sum: f64 = a.iter().zip(b).map(|(p, q)| (0..3).map(|c| (seen(p[c]) - seen(q[c])).powi(2)).sum::<f64>()).sum();
    sum / (3 * a.len().max(1)) as f64
}

/// PSNR (dB, peak 1) of `a` against `b`, lists of linear RGB.
pub fn psnr(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    -10.0 * mean_squared(a, b).log10()
}

/// PSNR (dB, peak 1) of two images' linear RGB clipped to [0, 1], as
/// `gravlensx bench` computes it; infinite for identical images.
pub fn image_psnr(a: &Image, b: &Image) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (pa, pb) in a.data.chunks(a.channels).zip(b.data.chunks(b.channels)) {
        for c in 0..3 {
            sum += ((pa[c].clamp(0.0, 1.0) - pb[c].clamp(0.0, 1.0)) as f64).powi(2);
            n += 1;
        }
    }
    if sum == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * (sum / n as f64).log10()
    }
}

/// RMS sRGB change between two lists of linear RGB (the same pixels of two
/// frames).
pub fn rms_change(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    mean_squared(a, b).sqrt()
}

/// `camera` panned right by half a pixel (a lens shift; pinhole only).
pub fn half_pixel_pan(camera: &Camera) -> Camera {
    let mut panned = camera.clone();
    if let Projection::Pinhole { half_width, half_height, ref mut shift_x, .. } = panned.projection {
        // Shift is in units of the larger image extent, 2·max(half extents).
        *shift_x += half_width / (camera.width as f64 * half_width.max(half_height));
    }
    panned
}

/// The reference colour of each pixel in `pixels`: the mean of `n` × `n`
/// rays traced through it by `shader` (every one, no interpolation), each
/// centred in its sub-pixel.
pub fn reference_pixels(
    shader: &dyn RayShader,
    camera: &Camera,
    n: usize,
    pixels: &[(usize, usize)],
    progress: &Progress,
) -> Result<Vec<[f32; 3]>, Cancelled> {
    let chunks: Vec<&[(usize, usize)]> = pixels.chunks(64).collect();
    let out = parallel::try_map(&chunks, &progress.cancel, |chunk| {
        let dirs: Vec<_> = chunk
            .iter()
            .flat_map(|&(col, row)| {
                (0..n * n).map(move |s| {
                    let fx = (col as f64 + ((s % n) as f64 + 0.5) / n as f64) / camera.width as f64;
                    let fy = (row as f64 + ((s / n) as f64 + 0.5) / n as f64) / camera.height as f64;
                    camera.direction(fx, fy)
                })
            })
            .collect();
        let samples = shader.shade_rays(&dirs);
        Ok(samples
            .chunks(n * n)
            .map(|px| {
                let mut rgb = [0.0f32; 3];
                for s in px {
                    for c in 0..3 {
                        rgb[c] += s.rgb[c] / (n * n) as f32;
                    }
                }
                rgb
            })
            .collect::<Vec<_>>())
    })?;
    Ok(out.into_iter().flatten().collect())
}

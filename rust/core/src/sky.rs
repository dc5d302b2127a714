//! The sky sphere: an equirectangular texture looked up at the ray's exit
//! point (as the paper), or a procedural celestial grid when none is given.
//!
//! Mapping (Blender's, so a World HDRI lines up): for the unit vector d from
//! the sky centre to the exit point, u = ½ − atan2(d_y, d_x)/2π and
//! v = acos(d_z)/π (v = 0 at the top row, +z up).

use glam::DVec3;
use std::f64::consts::{PI, TAU};

use crate::texture::{Texture, Wrap};

pub struct Sky {
    pub center: DVec3,
    pub radius: f64,
    pub texture: Option<Texture>,
    pub brightness: f32,
}

/// (u, v) of a unit direction in the equirectangular convention above.
#[inline]
pub fn direction_to_equirect(d: DVec3) -> (f64, f64) {
    let u = 0.5 - d.y.atan2(d.x) / TAU;
    let v = d.z.clamp(-1.0, 1.0).acos() / PI;
    (u.rem_euclid(1.0), v)
}

/// The inverse: the unit direction seen at (u, v).
#[inline]
pub fn equirect_to_direction(u: f64, v: f64) -> DVec3 {
    let phi = (0.5 - u) * TAU;
    let theta = v * PI;
    DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos())
}

impl Sky {
    /// Radiance (linear RGB) for a ray that left through `exit`.
    pub fn radiance(&self, exit: DVec3) -> [f32; 3] {
        let d = (exit - self.center).normalize_or(DVec3::Z);
        let (u, v) = direction_to_equirect(d);
        let c = match &self.texture {
            Some(t) => t.sample(u, v, Wrap::Repeat),
            None => procedural_sky(u, v),
        };
        [c[0] * self.brightness, c[1] * self.brightness, c[2] * self.brightness]
    }

    /// Radiance averaged over a sample's footprint on the sky. A texture is
    /// filtered over it ([`Texture::sample_footprint`]); the procedural sky,
    /// whose detail is many pixels wide at any usual field of view, is point
    /// sampled.
    pub fn radiance_footprint(&self, exit: DVec3, footprint: Footprint) -> [f32; 3] {
        let Some(t) = &self.texture else { return self.radiance(exit) };
        let d = (exit - self.center).normalize_or(DVec3::Z);
        let (u, v) = direction_to_equirect(d);
        let [du_dx, du_dy] = footprint.map(|[a, b]| equirect_step(a, b));
        let c = t.sample_footprint(u, v, du_dx, du_dy, Wrap::Repeat);
        [c[0] * self.brightness, c[1] * self.brightness, c[2] * self.brightness]
    }
}

/// A sample's footprint on the sky: for the image's x and y, a step
/// (from, to) between the unit exit vectors (from the sky's centre) of
/// neighbouring samples, one of them the sample's own.
pub type Footprint = [[DVec3; 2]; 2];

/// The step in (u, v) between the unit directions `a` and `b`, u wrapped the
/// shorter way round: differences of (u, v) rather than the mapping's
/// derivative, so steps near a pole stay exact.
fn equirect_step(a: DVec3, b: DVec3) -> [f64; 2] {
    let ((ua, va), (ub, vb)) = (direction_to_equirect(a), direction_to_equirect(b));
    let du = ub - ua;
    [du - du.round(), vb - va]
}

/// A night-sky celestial grid: a soft checkerboard of 24 × 12 cells in two
/// dim hues that change with longitude, with thin meridian/parallel lines every
/// 30°, so lensing distortions are easy to read, images compare meaningfully,
/// and disks stand out against it.
pub fn procedural_sky(u: f64, v: f64) -> [f32; 3] {
    let cu = u * 24.0;
    let cv = v * 12.0;
    // Smooth checker: sign of sin·sin, softened so edges span a small band.
    let s = (cu * PI).sin() * (cv * PI).sin();
    let check = 0.5 + 0.5 * (s * 6.0).tanh();
    // cos(hue + k) from one sine and cosine of the hue (angle addition).
    let (sin_h, cos_h) = (u * TAU).sin_cos();
    let shifted = |k: f64| cos_h * k.cos() - sin_h * k.sin();
    let warm = [0.20 + 0.10 * cos_h, 0.12 + 0.06 * shifted(2.0), 0.10 + 0.08 * shifted(4.0)];
    let sin_v = (v * PI).sin();
    let cool = [0.02, 0.03 + 0.02 * sin_v, 0.07 + 0.04 * sin_v];
    let line_u = ((u * 12.0).fract() - 0.5).abs();
    let line_v = ((v * 6.0).fract() - 0.5).abs();
    // A Gaussian line profile, 0 beyond 7 widths (e^-49 < 1e-21: invisible).
    let off = (0.5 - line_u.max(line_v)) / 0.012;
    let line = if off < 7.0 { (-off * off).exp() } else { 0.0 };
    let mut c = [0.0f32; 3];
    for i in 0..3 {
        let base = cool[i] + (warm[i] - cool[i]) * check;
        c[i] = (base + (0.45 - base) * line) as f32;
    }
    c
}

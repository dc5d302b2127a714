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
    // u − ⌊u⌋ is rem_euclid(1) without the libm fmod call.
    (u - u.floor(), v)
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
            None => procedural_sky_at(u, v, sky_angles(d), 0.0, 0.0),
        };
        [c[0] * self.brightness, c[1] * self.brightness, c[2] * self.brightness]
    }

    /// Radiance averaged over a sample's footprint on the sky: a texture
    /// filtered over it ([`Texture::sample_footprint`]), the procedural sky
    /// box-filtered analytically ([`procedural_sky_filtered`]).
    pub fn radiance_footprint(&self, exit: DVec3, footprint: Footprint) -> [f32; 3] {
        let d = (exit - self.center).normalize_or(DVec3::Z);
        let (u, v) = direction_to_equirect(d);
        let [du_dx, du_dy] = footprint.map(|[a, b]| equirect_step(d, (u, v), a, b));
        let c = match &self.texture {
            Some(t) => t.sample_footprint(u, v, du_dx, du_dy, Wrap::Repeat),
            // The parallelogram's spread along u and along v: a box of that
            // width has the same variance.
            None => procedural_sky_at(u, v, sky_angles(d), norm(du_dx[0], du_dy[0]), norm(du_dx[1], du_dy[1])),
        };
        [c[0] * self.brightness, c[1] * self.brightness, c[2] * self.brightness]
    }
}

/// A sample's footprint on the sky: for the image's x and y, a step
/// (from, to) between the unit exit vectors (from the sky's centre) of
/// neighbouring samples, one of them the sample's own.
pub type Footprint = [[DVec3; 2]; 2];

/// The step in (u, v) from unit direction `a` to `b`, near `d` (at (u, v)),
/// u wrapped the shorter way round. A step small beside d's distance from
/// the poles is the mapping's derivative at d times b − a (no inverse
/// trigonometry per neighbour); a larger one, near a pole or across a wide
/// footprint, is the exact difference of (u, v).
fn equirect_step(d: DVec3, (u, v): (f64, f64), a: DVec3, b: DVec3) -> [f64; 2] {
    let delta = b - a;
    let rho2 = d.x * d.x + d.y * d.y;
    if delta.length_squared() < LINEAR_STEP * LINEAR_STEP * rho2 {
        // u = ½ − atan2(y, x)/τ and v = acos(z)/π, differentiated.
        return [-(d.x * delta.y - d.y * delta.x) / (TAU * rho2), -delta.z / (PI * rho2.sqrt())];
    }
    let uv = |x: DVec3| if x == d { (u, v) } else { direction_to_equirect(x) };
    let ((ua, va), (ub, vb)) = (uv(a), uv(b));
    let du = ub - ua;
    [du - du.round(), vb - va]
}

/// Largest step, relative to the distance from the sky's axis, that
/// [`equirect_step`] linearises: its relative error is of this order, a few
/// per cent of a filter's width.
const LINEAR_STEP: f64 = 0.05;

/// √(a² + b²), for widths far from overflow (libm's `hypot` guards against
/// it, at several times the cost).
fn norm(a: f64, b: f64) -> f64 {
    (a * a + b * b).sqrt()
}

/// A night-sky celestial grid: a soft checkerboard of 24 × 12 cells in two
/// dim hues that change with longitude, with thin meridian/parallel lines every
/// 30°, so lensing distortions are easy to read, images compare meaningfully,
/// and disks stand out against it.
pub fn procedural_sky(u: f64, v: f64) -> [f32; 3] {
    procedural_sky_filtered(u, v, 0.0, 0.0)
}

/// Width of the checker's soft edges, in cells: the checker is a square wave
/// box-filtered over this much, so edges ramp over ~4 pixels at 1080p.
const CHECKER_SOFTNESS: f64 = 0.15;
/// Half-width of the grid lines' Gaussian profile, in line spacings.
const LINE_WIDTH: f64 = 0.012;

/// [`procedural_sky`] averaged over a box `wu` wide in u and `wv` in v,
/// analytically: what a pixel whose footprint spans that much sees, so the
/// grid cannot alias however much the lensing compresses it. Both widths 0
/// give the point value.
///
/// The checker is the product of two square waves, each box-filtered
/// exactly (its integral is a triangle wave) over the softness and the
/// footprint added in variance; the lines are Gaussians whose box average is
/// a difference of error functions. The slow hue gradients are not filtered.
pub fn procedural_sky_filtered(u: f64, v: f64, wu: f64, wv: f64) -> [f32; 3] {
    procedural_sky_at(u, v, ((u * TAU).sin_cos(), (v * PI).sin()), wu, wv)
}

/// The hue angle's sine and cosine, sin uτ and cos uτ, and sin vπ at the
/// unit direction `d` whose (u, v) [`direction_to_equirect`] gives, from
/// its components (uτ = π − atan2(y, x) modulo τ, vπ = acos z): no libm
/// call for a sky sample that has its direction.
fn sky_angles(d: DVec3) -> ((f64, f64), f64) {
    let rho = (d.x * d.x + d.y * d.y).sqrt();
    // At a pole atan2(0, 0) = 0: uτ = π.
    let hue = if rho > 0.0 { (d.y / rho, -d.x / rho) } else { (0.0, -1.0) };
    (hue, rho)
}

/// [`procedural_sky_filtered`] with sin uτ, cos uτ and sin vπ given.
fn procedural_sky_at(u: f64, v: f64, ((sin_h, cos_h), sin_v): ((f64, f64), f64), wu: f64, wv: f64) -> [f32; 3] {
    let soft = |w: f64| norm(w, CHECKER_SOFTNESS);
    let check = 0.5 + 0.5 * box_square_wave(u * 24.0, soft(24.0 * wu)) * box_square_wave(v * 12.0, soft(12.0 * wv));
    // cos(hue + k) from one sine and cosine of the hue (angle addition).
    let shifted = |k: f64| cos_h * k.cos() - sin_h * k.sin();
    let warm = [0.20 + 0.10 * cos_h, 0.12 + 0.06 * shifted(2.0), 0.10 + 0.08 * shifted(4.0)];
    let cool = [0.02, 0.03 + 0.02 * sin_v, 0.07 + 0.04 * sin_v];
    // Meridians every 30° and parallels every 30°, where 12u and 6v are integers.
    let (lu, lv) = (box_gaussian_comb(u * 12.0, LINE_WIDTH, 12.0 * wu), box_gaussian_comb(v * 6.0, LINE_WIDTH, 6.0 * wv));
    let line = lu + lv - lu * lv;
    let mut c = [0.0f32; 3];
    for i in 0..3 {
        let base = cool[i] + (warm[i] - cool[i]) * check;
        c[i] = (base + (0.45 - base) * line) as f32;
    }
    c
}

/// The square wave sign(sin πx) averaged over a box `w` (> 0) wide centred
/// on x.
fn box_square_wave(x: f64, w: f64) -> f64 {
    // Its integral from 0 is the triangle wave 1 − |(t mod 2) − 1|.
    let integral = |t: f64| 1.0 - (t - 2.0 * (0.5 * t).floor() - 1.0).abs();
    (integral(x + 0.5 * w) - integral(x - 0.5 * w)) / w
}

/// Gaussian lines exp(−((x − k)/a)²) at every integer k, averaged over a box
/// `w` wide centred on x (the point value for w ≪ a).
fn box_gaussian_comb(x: f64, a: f64, w: f64) -> f64 {
    // Lines reach 6a: beyond it a line is below 3e-16, and libm's exp would
    // take its slow underflow path for most of the sky.
    let reach = 6.0 * a;
    if w < 0.01 * a {
        let d = x - x.round();
        return if d.abs() > reach { 0.0 } else { (-(d / a).powi(2)).exp() };
    }
    // Past many lines the average is the comb's mean, a√π per unit.
    if w > 16.0 {
        return a * PI.sqrt();
    }
    // Most of the sky is farther than that from every line.
    if (x - x.round()).abs() > 0.5 * w + reach {
        return 0.0;
    }
    let (lo, hi) = (x - 0.5 * w, x + 0.5 * w);
    let sum: f64 =
        (((lo - reach).floor() as i64)..=((hi + reach).ceil() as i64)).map(|k| erf((hi - k as f64) / a) - erf((lo - k as f64) / a)).sum();
    0.5 * a * PI.sqrt() * sum / w
}

/// The error function, to 1.2e-7 (Numerical Recipes' erfc fit).
fn erf(x: f64) -> f64 {
    // erfc(6) = 2e-17 is below half an ulp of 1: ±1 exactly, and no
    // underflowing exp.
    if x.abs() >= 6.0 {
        return 1f64.copysign(x);
    }
    let t = 1.0 / (1.0 + 0.5 * x.abs());
    let poly = -x * x - 1.26551223
        + t * (1.00002368
            + t * (0.37409196
                + t * (0.09678418
                    + t * (-0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277))))))));
    let erfc = t * poly.exp();
    if x >= 0.0 {
        1.0 - erfc
    } else {
        erfc - 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Box average by quadrature, for the closed forms to be checked against.
    fn quadrature(f: impl Fn(f64) -> f64, x: f64, w: f64) -> f64 {
        let n = 20_000;
        (0..n).map(|k| f(x - 0.5 * w + (k as f64 + 0.5) / n as f64 * w)).sum::<f64>() / n as f64
    }

    #[test]
    fn footprint_steps_match_the_exact_differences_of_u_and_v() {
        let exact = |a: DVec3, b: DVec3| {
            let ((ua, va), (ub, vb)) = (direction_to_equirect(a), direction_to_equirect(b));
            [ub - ua - (ub - ua).round(), vb - va]
        };
        // Small steps (linearised) around the sky, one across u's seam.
        for (theta, phi, h) in [(1.0f64, 0.3f64, 1e-3), (2.5, -2.0, 2e-2), (0.2, 1.0, 5e-3), (1.4, PI - 1e-4, 1e-3)] {
            let d = DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            let b = (d + DVec3::new(0.6 * h, -0.8 * h, 0.3 * h)).normalize();
            let (got, want) = (equirect_step(d, direction_to_equirect(d), d, b), exact(d, b));
            let size = want[0].hypot(want[1]);
            assert!((got[0] - want[0]).hypot(got[1] - want[1]) < 0.05 * size, "{got:?} vs {want:?}");
        }
        // A step past the pole is the exact one.
        let d = DVec3::new(0.01, 0.0, 1.0).normalize();
        let b = DVec3::new(-0.01, 0.0, 1.0).normalize();
        assert_eq!(equirect_step(d, direction_to_equirect(d), d, b), exact(d, b));
    }

    #[test]
    fn sky_angles_are_the_trigonometry_of_u_and_v() {
        // Over the sphere (poles, u's seam and both hemispheres), the
        // components' sines and cosines are those of uτ and vπ, and the
        // sky's colours those of the (u, v) form.
        let mut worst = 0.0f64;
        for k in 0..2000 {
            let theta = PI * (k as f64 * 0.618_033_988_75).fract();
            let phi = TAU * (k as f64 * 0.381_966_011_25).fract() - PI;
            let d = if k == 0 { DVec3::Z } else { DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()) };
            let (u, v) = direction_to_equirect(d);
            let ((sin_h, cos_h), sin_v) = sky_angles(d);
            let (want_sin, want_cos) = (u * TAU).sin_cos();
            for (got, want) in [(sin_h, want_sin), (cos_h, want_cos), (sin_v, (v * PI).sin())] {
                worst = worst.max((got - want).abs());
            }
            let (a, b) = (procedural_sky_at(u, v, sky_angles(d), 1e-3, 2e-3), procedural_sky_filtered(u, v, 1e-3, 2e-3));
            assert!((0..3).all(|i| (a[i] - b[i]).abs() <= 1e-6), "{d}: {a:?} vs {b:?}");
        }
        assert!(worst < 1e-12, "largest difference {worst:e}");
        // The −x direction is u = 0 (the seam), +y is u = ¼.
        assert_eq!(direction_to_equirect(DVec3::NEG_X).0, 0.0);
        let ((s, c), _) = sky_angles(DVec3::Y);
        assert!((s - 1.0).abs() < 1e-15 && c.abs() < 1e-15);
    }

    #[test]
    fn erf_matches_known_values() {
        for (x, want) in
            [(0.0, 0.0), (0.5, 0.5204998778), (1.0, 0.8427007929), (2.0, 0.9953222650), (-1.5, -0.9661051465), (5.9, 1.0), (-8.0, -1.0)]
        {
            assert!((erf(x) - want).abs() < 2e-7, "erf({x}) = {}", erf(x));
        }
    }

    #[test]
    fn filtered_pieces_equal_their_box_averages() {
        let square = |t: f64| (t * PI).sin().signum();
        let comb = |t: f64| (-((t - t.round()) / LINE_WIDTH).powi(2)).exp();
        for &(x, w) in &[(0.3, 0.15), (0.95, 0.4), (1.2, 1.0), (-2.7, 3.3), (5.01, 0.02)] {
            assert!((box_square_wave(x, w) - quadrature(square, x, w)).abs() < 1e-3, "square wave at {x}, {w}");
            assert!((box_gaussian_comb(x, LINE_WIDTH, w) - quadrature(comb, x, w)).abs() < 1e-4, "lines at {x}, {w}");
        }
        // A footprint spanning whole periods sees the means: 0 and a√π.
        assert!(box_square_wave(0.37, 2.0).abs() < 1e-12);
        assert!((box_gaussian_comb(0.37, LINE_WIDTH, 20.0) - LINE_WIDTH * PI.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn the_filtered_sky_is_the_point_sky_for_tiny_footprints_and_its_mean_for_huge_ones() {
        let (u, v) = (0.4123, 0.3377);
        let point = procedural_sky(u, v);
        let tiny = procedural_sky_filtered(u, v, 1e-7, 1e-7);
        assert!((0..3).all(|i| (point[i] - tiny[i]).abs() < 1e-5), "{point:?} {tiny:?}");
        // Over many cells the checker averages to ½ (so no moiré is left).
        let wide = procedural_sky_filtered(u, v, 2.0 / 24.0, 2.0 / 12.0);
        let lines = {
            let (lu, lv) = (box_gaussian_comb(u * 12.0, LINE_WIDTH, 1.0), box_gaussian_comb(v * 6.0, LINE_WIDTH, 1.0));
            lu + lv - lu * lv
        };
        let warm_r = 0.20 + 0.10 * (u * TAU).cos();
        let base = 0.02 + (warm_r - 0.02) * 0.5;
        assert!((wide[0] as f64 - (base + (0.45 - base) * lines)).abs() < 1e-3, "{wide:?}");
    }
}

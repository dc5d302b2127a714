//! Thin accretion disks: their geometry (a flat annulus in the hole's
//! equatorial plane), their emission (a texture or a temperature profile), an
//! optional Keplerian redshift, and the paper's emission–absorption
//! compositing, applied front to back over every crossing.

use glam::{DMat3, DVec3};

use crate::metric::Metric4;
use crate::spacetime::KerrHole;
use crate::texture::{Texture, Wrap};

/// Where a disk is.
#[derive(Clone, Debug)]
pub struct DiskPlane {
    pub center: DVec3,
    /// Columns: in-plane axes u, v and the normal (the hole's spin axis).
    pub frame: DMat3,
    pub inner: f64,
    pub outer: f64,
}

impl DiskPlane {
    #[inline]
    pub fn height(&self, x: DVec3) -> f64 {
        self.frame.z_axis.dot(x - self.center)
    }
    /// In-plane coordinates (u, v) of x relative to the centre.
    #[inline]
    pub fn plane_coords(&self, x: DVec3) -> (f64, f64) {
        let d = x - self.center;
        (self.frame.x_axis.dot(d), self.frame.y_axis.dot(d))
    }
    #[inline]
    pub fn in_annulus(&self, x: DVec3) -> bool {
        let (u, v) = self.plane_coords(x);
        self.annulus_contains([u, v])
    }
    /// Whether `x` lies within the plane's recording window about the
    /// annulus: `HIT_INNER`·inner to `HIT_OUTER`·outer from the centre.
    #[inline]
    pub fn near_annulus(&self, x: DVec3) -> bool {
        let (u, v) = self.plane_coords(x);
        let r2 = u * u + v * v;
        let (lo, hi) = self.recording_window();
        r2 >= lo * lo && r2 <= hi * hi
    }
    /// The radii from the centre between which the lensing map records
    /// crossings of the plane: `HIT_INNER`·inner and `HIT_OUTER`·outer.
    #[inline]
    pub fn recording_window(&self) -> (f64, f64) {
        (HIT_INNER * self.inner, HIT_OUTER * self.outer)
    }
    /// Whether the in-plane point `uv` (see `plane_coords`) lies on the
    /// annulus, its edges included.
    #[inline]
    pub fn annulus_contains(&self, uv: [f64; 2]) -> bool {
        let r2 = uv[0] * uv[0] + uv[1] * uv[1];
        r2 >= self.inner * self.inner && r2 <= self.outer * self.outer
    }
}

/// Disk-plane crossings between `HIT_INNER`·inner and `HIT_OUTER`·outer of
/// a disk's centre are what the lensing map records
/// (`DiskPlane::near_annulus`), inside its annulus or not: the map
/// interpolates their in-plane points and decides per sample whether the
/// point lies on the annulus, so a disk's edges are as sharp as traced ones
/// without refining along them. Crossings farther out or deeper in are not
/// recorded: where a ray's crossing leaves this window its class differs
/// from its neighbours', so the map refines there, away from the annulus.
/// A wider window only moves those boundaries out to where rays that graze
/// the plane far away, or wind into a hole, cross it a varying number of
/// times, and the map traces more rays (benchmarks/map_hit_window.md).
pub const HIT_INNER: f64 = 0.8;
pub const HIT_OUTER: f64 = 1.5;

/// How a disk looks.
pub struct DiskLook {
    pub texture: Option<Texture>,
    pub brightness: f32,
    /// Apply the Keplerian redshift g (I ∝ g⁴, temperature ∝ g).
    pub relativistic: bool,
}

impl DiskLook {
    /// A crossing's rest-frame colour c (the paper composites c·σ with σ = ‖c‖)
    /// and the factor that scales its emission only: g⁴ in relativistic mode,
    /// so beaming changes brightness, not the disk's opacity.
    /// At in-plane coordinates (pu, pv) (see [`DiskPlane::plane_coords`]),
    /// averaged over `footprint` when given: a texture filtered on its mip
    /// pyramid ([`Texture::sample_footprint`]), the procedural look
    /// analytically ([`procedural_disk_filtered`]).
    pub fn emission(&self, plane: &DiskPlane, pu: f64, pv: f64, redshift: f64, footprint: Option<PlaneFootprint>) -> ([f32; 3], f32) {
        let mut c = match &self.texture {
            // Planar lookup: the texture spans the square [−outer, outer]².
            Some(t) => {
                let scale = 0.5 / plane.outer;
                let u = 0.5 + pu * scale;
                let v = 0.5 - pv * scale;
                match footprint {
                    Some([x, y]) => t.sample_footprint(u, v, [x[0] * scale, -x[1] * scale], [y[0] * scale, -y[1] * scale], Wrap::Clamp),
                    None => t.sample(u, v, Wrap::Clamp),
                }
            }
            None => procedural_disk_filtered(pu, pv, plane.inner, redshift, footprint.unwrap_or([[0.0; 2]; 2])),
        };
        for ch in &mut c {
            *ch *= self.brightness;
        }
        let boost = if self.relativistic { (redshift as f32).powi(4) } else { 1.0 };
        (c, boost)
    }
}

/// A sample's footprint on a disk: the steps of its in-plane point (u, v),
/// in M, to its neighbours along the image's x and y.
pub type PlaneFootprint = [[f64; 2]; 2];

/// Shakura–Sunyaev-like profile T ∝ r^{-3/4} (1 − √(r_in/r))^{1/4}, shown as
/// blackbody colour of the observed temperature g·T, with intensity
/// (T/T_peak)² (the square keeps the outer disk visible under the paper's
/// c·σ compositing, which is quadratic in c), and faint spiral streaks so the
/// disk's rotation and its lensed images read clearly. The g⁴ beaming is
/// applied by the compositor to emission only.
///
/// At in-plane point (u, v), averaged over the parallelogram spanned by the
/// in-plane steps `footprint` around it. The streaks are the disk's only
/// fine detail (their phase s = 3φ + 4 ln r winds ever faster towards the
/// hole and in the compressed higher-order images), and with s linear across
/// the footprint their box average is exact: sin² s = (1 − cos 2s)/2, and
/// cos 2s averages to cos 2s̄ · sinc(Δs_x) · sinc(Δs_y), s̄ the mean phase.
/// The smooth radial profile is taken at the centre. Zero steps give the
/// point value.
pub fn procedural_disk_filtered(u: f64, v: f64, inner: f64, redshift: f64, footprint: PlaneFootprint) -> [f32; 3] {
    let r = (u * u + v * v).sqrt().max(1e-9);
    let r_in = inner.max(1e-3);
    let x = (r / r_in).max(1.0);
    // Peak of this profile is at x = 49/36; normalise so it is 1 there.
    let profile = |x: f64| x.powf(-0.75) * (1.0 - x.powf(-0.5)).max(0.0).powf(0.25);
    let t_rel = profile(x) / profile(49.0 / 36.0);
    let t_kelvin = 4000.0 * t_rel * redshift;
    let intensity = t_rel * t_rel;
    let rgb = blackbody_rgb(t_kelvin);
    let k = (intensity * streak(u, v, footprint) * 0.8) as f32;
    [rgb[0] * k, rgb[1] * k, rgb[2] * k]
}

/// The streaks' brightness 0.8 + 0.2 sin² s, box-averaged over the
/// footprint. The phase s = 3φ + 4 ln r is Re(c log z) for z = u + iv and
/// c = 4 − 3i, so along a step w it changes by Re(c w/z) and curves by
/// −Re(c (w/z)²). Its mean over the parallelogram is s plus 1/24 of the
/// curvature along both steps, and its spread about it the linear steps.
fn streak(u: f64, v: f64, footprint: PlaneFootprint) -> f64 {
    let r2 = (u * u + v * v).max(1e-18);
    // w/z = w·z̄/|z|², then its first and second order change of s.
    let change = |[du, dv]: [f64; 2]| {
        let (a, b) = ((u * du + v * dv) / r2, (u * dv - v * du) / r2);
        (4.0 * a + 3.0 * b, -(4.0 * (a * a - b * b) + 6.0 * a * b))
    };
    let [(sx, cx), (sy, cy)] = footprint.map(change);
    let phase = 3.0 * v.atan2(u) + 2.0 * r2.ln() + (cx + cy) / 24.0;
    0.9 - 0.1 * (2.0 * phase).cos() * sinc(sx) * sinc(sy)
}

/// sin(x)/x, 1 at 0.
fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        1.0 - x * x / 6.0
    } else {
        x.sin() / x
    }
}

/// Approximate linear RGB of a blackbody (a fit to the CIE locus of Planck
/// spectra, normalised so the brightest channel is 1).
pub fn blackbody_rgb(t: f64) -> [f32; 3] {
    let t = t.clamp(1000.0, 40000.0) / 100.0;
    let r = if t <= 66.0 { 255.0 } else { 329.698727446 * (t - 60.0).powf(-0.1332047592) };
    let g = if t <= 66.0 { 99.4708025861 * t.ln() - 161.1195681661 } else { 288.1221695283 * (t - 60.0).powf(-0.0755148492) };
    let b = if t >= 66.0 {
        255.0
    } else if t <= 19.0 {
        0.0
    } else {
        138.5177312231 * (t - 10.0).ln() - 305.0447927307
    };
    let lin = |c: f64| crate::texture::srgb_to_linear((c.clamp(0.0, 255.0) / 255.0) as f32);
    let (r, g, b) = (lin(r), lin(g), lin(b));
    let m = r.max(g).max(b).max(1e-6);
    [r / m, g / m, b / m]
}

/// The redshift g = E_received / E_emitted of a photon with covariant
/// momentum `p` (past-directed, as traced) crossing the disk at `x`, emitted
/// by gas on a prograde Keplerian orbit Ω = √m / (r^{3/2} + a√m) and received
/// by an observer with u^t = `observer_ut` at rest (u^i = 0) at the camera:
/// g = u^t_obs / (u^t (1 − Ω b)), b = L/E the photon's impact parameter about
/// the spin axis (`tests/components.rs` checks it against the closed form).
///
/// It returns g = 1, the disk's rest-frame colour, in two cases, and only
/// there:
/// - no timelike circular orbit exists at the crossing's r (∂_t + Ω ∂_φ is
///   not timelike): at and inside the prograde photon orbit, which a disk
///   reaches only when its `inner_radius` is set that small (the default is
///   the ISCO; between the photon orbit and the ISCO the unstable circular
///   orbit still gives g);
/// - the ratio is not a positive finite number: a photon of Killing energy
///   E ≤ 0 while the gas sees a positive one (possible only inside an
///   ergoregion, and no static observer receives it), or a momentum that is
///   no photon's (p_t = 0, non-finite components).
///
/// Such crossings are not counted: the scene's own inner radius says whether
/// the first can happen, and the second needs a momentum no traced ray has.
pub fn keplerian_redshift(hole: &KerrHole, g: &Metric4, x: DVec3, p: [f64; 4], observer_ut: f64) -> f64 {
    let local = hole.to_local(x);
    let m = hole.mass;
    let a = hole.a;
    let r = crate::spacetime::kerr_term_local(m, a, local).r;
    let omega = m.sqrt() / (r.powf(1.5) + a * m.sqrt());
    // ∂_φ about the spin axis, in world components.
    let phi_vec = hole.vec_to_world(DVec3::new(-local.y, local.x, 0.0));
    let k = [1.0, omega * phi_vec.x, omega * phi_vec.y, omega * phi_vec.z];
    let mut norm = 0.0;
    for i in 0..4 {
        for j in 0..4 {
            norm += g[i][j] * k[i] * k[j];
        }
    }
    if !(norm < 0.0) {
        return 1.0;
    }
    let ut = 1.0 / (-norm).sqrt();
    let p_phi = p[1] * phi_vec.x + p[2] * phi_vec.y + p[3] * phi_vec.z;
    // Both energies are −k·u with k = −p; the signs cancel in the ratio.
    let gval = (p[0] * observer_ut) / (ut * (p[0] + omega * p_phi));
    if gval.is_finite() && gval > 0.0 {
        gval
    } else {
        1.0
    }
}

/// Front-to-back emission–absorption (the GravLensX paper, Sun et al., ICCV
/// 2025): each crossing adds c·σ·T and
/// multiplies T by exp(−σ), σ = ‖c‖; the sky then adds sky·T. A relativistic
/// disk scales the emitted c·σ by g⁴ (`boost`), not σ.
#[derive(Clone, Copy, Debug)]
pub struct Compositor {
    pub emitted: [f32; 3],
    pub transmittance: f32,
}

impl Default for Compositor {
    fn default() -> Self {
        Compositor { emitted: [0.0; 3], transmittance: 1.0 }
    }
}

impl Compositor {
    #[inline]
    pub fn add_crossing(&mut self, c: [f32; 3], boost: f32) {
        let sigma = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        for i in 0..3 {
            self.emitted[i] += c[i] * sigma * boost * self.transmittance;
        }
        self.transmittance *= (-sigma).exp();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The streaks' analytic box filter against a quadrature of their point
    /// values over the footprint's parallelogram (where s is not linear),
    /// for footprints from half a per cent of the radius to a third of it.
    #[test]
    fn streaks_filter_to_their_mean_over_the_footprint() {
        let cases: [((f64, f64), PlaneFootprint); 4] = [
            ((40.0, 1.0), [[0.0, 8.0], [0.3, 0.0]]),
            ((-6.5, 4.0), [[1.5, 0.4], [-0.2, 1.2]]),
            ((3.0, -9.0), [[0.05, 0.02], [0.01, -0.04]]),
            ((12.0, 5.0), [[-2.0, 3.0], [0.6, 0.8]]),
        ];
        for ((u, v), [x, y]) in cases {
            let n = 400;
            let mut mean = 0.0;
            for a in 0..n {
                for b in 0..n {
                    let (s, t) = ((a as f64 + 0.5) / n as f64 - 0.5, (b as f64 + 0.5) / n as f64 - 0.5);
                    mean += streak(u + s * x[0] + t * y[0], v + s * x[1] + t * y[1], [[0.0; 2]; 2]);
                }
            }
            mean /= (n * n) as f64;
            let (point, filtered) = (streak(u, v, [[0.0; 2]; 2]), streak(u, v, [x, y]));
            // Exact to second order in the steps: a tenth of point sampling's
            // error, or less, for footprints up to a third of the radius.
            let (error, unfiltered) = ((filtered - mean).abs(), (point - mean).abs());
            assert!(error < 0.1 * unfiltered, "at ({u}, {v}): filtered {filtered}, mean {mean}, point {point}");
            // Zero steps are the point value itself.
            let phase = 3.0 * v.atan2(u) + 4.0 * u.hypot(v).ln();
            assert!((point - (0.8 + 0.2 * phase.sin().powi(2))).abs() < 1e-12);
        }
    }
}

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
    /// Whether the in-plane point `uv` (see `plane_coords`) lies on the
    /// annulus, its edges included.
    #[inline]
    pub fn annulus_contains(&self, uv: [f64; 2]) -> bool {
        let r2 = uv[0] * uv[0] + uv[1] * uv[1];
        r2 >= self.inner * self.inner && r2 <= self.outer * self.outer
    }
}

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
    /// At in-plane coordinates (pu, pv) (see [`DiskPlane::plane_coords`]).
    pub fn emission(&self, plane: &DiskPlane, pu: f64, pv: f64, redshift: f64) -> ([f32; 3], f32) {
        let mut c = match &self.texture {
            // Planar lookup: the texture spans the square [−outer, outer]².
            Some(t) => {
                let u = 0.5 + pu / (2.0 * plane.outer);
                let v = 0.5 - pv / (2.0 * plane.outer);
                t.sample(u, v, Wrap::Clamp)
            }
            None => procedural_disk(pu, pv, plane.inner, redshift),
        };
        for ch in &mut c {
            *ch *= self.brightness;
        }
        let boost = if self.relativistic { (redshift as f32).powi(4) } else { 1.0 };
        (c, boost)
    }
}

/// Shakura–Sunyaev-like profile T ∝ r^{-3/4} (1 − √(r_in/r))^{1/4}, shown as
/// blackbody colour of the observed temperature g·T, with intensity
/// (T/T_peak)² (the square keeps the outer disk visible under the paper's
/// c·σ compositing, which is quadratic in c), and faint spiral streaks so the
/// disk's rotation and its lensed images read clearly. The g⁴ beaming is
/// applied by the compositor to emission only.
pub fn procedural_disk(u: f64, v: f64, inner: f64, redshift: f64) -> [f32; 3] {
    let r = (u * u + v * v).sqrt().max(1e-9);
    let r_in = inner.max(1e-3);
    let x = (r / r_in).max(1.0);
    // Peak of this profile is at x = 49/36; normalise so it is 1 there.
    let profile = |x: f64| x.powf(-0.75) * (1.0 - x.powf(-0.5)).max(0.0).powf(0.25);
    let t_rel = profile(x) / profile(49.0 / 36.0);
    let t_kelvin = 4000.0 * t_rel * redshift;
    let intensity = t_rel * t_rel;
    let phi = v.atan2(u);
    let streak = 0.8 + 0.2 * (3.0 * phi + 4.0 * r.ln()).sin().powi(2);
    let rgb = blackbody_rgb(t_kelvin);
    let k = (intensity * streak * 0.8) as f32;
    [rgb[0] * k, rgb[1] * k, rgb[2] * k]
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

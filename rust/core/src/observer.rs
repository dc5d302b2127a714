//! The camera's observer: how it moves, and what its motion does to the
//! directions and the colour of the light it receives.
//!
//! A camera at rest keeps the pixel convention of [`crate::geodesic::ray_start`]:
//! a pixel's direction is the spatial coordinate direction of its ray (taken
//! in the normal observer's frame inside an ergoregion, where nothing is at
//! rest). Call the observer behind that convention the reference, u₀: the
//! static observer, or the normal observer inside an ergoregion.
//!
//! A moving camera, 4-velocity u at the same event, sees the reference's
//! picture re-mapped by aberration: pixel n shows the photon Λk₀, where k₀
//! is the photon the reference sees at pixel n and Λ the pure boost that
//! takes u₀ to u (identity on the plane orthogonal to both). So the camera's
//! axes are the reference's, boosted without rotation, and in flat space a
//! pixel's direction obeys the special-relativistic aberration formula
//! exactly. The light arrives shifted by D = (k·u)/(k·u₀) relative to what
//! the reference receives from the same photon k.

use glam::DVec3;

use crate::disk::blackbody_rgb;
use crate::metric::{past_directed_vt, Lu4, Metric4};
use crate::spacetime::{kerr_term_local, Spacetime};

/// How the camera moves (resolved into an [`Observer`] at the camera's event).
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Motion {
    /// At rest in the coordinates (the normal observer inside an ergoregion).
    #[default]
    AtRest,
    /// The normal observer of the t = const slices (falls with the frame
    /// dragging; exists everywhere outside the horizons).
    NormalObserver,
    /// Prograde circular orbit about hole `hole`'s spin axis at the Kepler
    /// angular velocity Ω = √m / (r^{3/2} + a√m) of the camera's Boyer–Lindquist
    /// radius r; the camera must lie in that hole's equatorial plane.
    CircularOrbit { hole: usize },
    /// Radial free fall from rest at infinity (Killing energy per unit mass
    /// 1, no angular momentum) towards hole `hole`, which must not spin.
    FreeFall { hole: usize },
    /// A coordinate velocity dx/dt (in units of c).
    Velocity(DVec3),
}

/// How far off its hole's equatorial plane an orbiting camera may be:
/// |cos θ| of its position about the spin axis.
pub const ORBIT_PLANE_TOLERANCE: f64 = 1e-3;

/// Reference colour temperature (K) of the tint a Doppler factor gives an
/// RGB colour: a 6500 K blackbody seen at 6500·D K.
pub const TINT_TEMPERATURE: f64 = 6500.0;

/// The camera's observer at one event: the reference u₀ and the camera's u.
#[derive(Clone, Debug)]
pub struct Observer {
    g: Metric4,
    /// The reference observer's 4-velocity u₀^μ.
    reference: [f64; 4],
    /// The camera's 4-velocity u^μ.
    velocity: [f64; 4],
    /// Lorentz factor γ = −u·u₀ of the camera relative to the reference.
    gamma: f64,
    /// The reference is the normal observer (the camera is in an ergoregion).
    in_ergoregion: bool,
    /// Whether received light is Doppler-shifted (aberration always applies).
    pub shift_light: bool,
}

/// Why a motion cannot be resolved at the camera: the key of `camera.motion`
/// at fault ("" for the motion as a whole) and what is wrong.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionError {
    pub key: &'static str,
    pub message: String,
}

fn refuse(key: &'static str, message: impl Into<String>) -> MotionError {
    MotionError { key, message: message.into() }
}

fn dot(g: &Metric4, a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let mut s = 0.0;
    for i in 0..4 {
        for j in 0..4 {
            s += g[i][j] * a[i] * b[j];
        }
    }
    s
}

/// The normal observer n^μ = −α g^{μt}, α = 1/√(−g^{tt}); None inside a horizon.
fn normal_observer(g: &Metric4) -> Option<[f64; 4]> {
    let inv_t = Lu4::new(g).solve([1.0, 0.0, 0.0, 0.0]);
    if !(inv_t[0] < 0.0) {
        return None;
    }
    let alpha = 1.0 / (-inv_t[0]).sqrt();
    Some(inv_t.map(|c| -alpha * c))
}

/// The unit future-directed vector along the coordinate velocity (1, w),
/// or None where it is not timelike.
fn unit_with_velocity(g: &Metric4, w: DVec3) -> Option<[f64; 4]> {
    let k = [1.0, w.x, w.y, w.z];
    let norm = dot(g, &k, &k);
    (norm < 0.0).then(|| k.map(|c| c / (-norm).sqrt()))
}

impl Observer {
    /// Resolve `motion` at `position` (outside every horizon). None for a
    /// camera at rest, which needs no observer of its own.
    pub fn new(st: &Spacetime, position: DVec3, motion: &Motion, shift_light: bool) -> Result<Option<Observer>, MotionError> {
        let g = st.metric(position);
        let in_ergoregion = !(g[0][0] < 0.0);
        let normal = normal_observer(&g).ok_or_else(|| refuse("", "the camera is inside a horizon"))?;
        let reference = match in_ergoregion {
            true => normal,
            false => unit_with_velocity(&g, DVec3::ZERO).ok_or_else(|| refuse("", "no static observer at the camera"))?,
        };
        let hole = |k: usize| {
            st.holes.get(k).ok_or_else(|| refuse("hole", format!("black_holes[{k}] does not exist (the scene has {})", st.holes.len())))
        };
        let velocity = match motion {
            Motion::AtRest => return Ok(None),
            Motion::NormalObserver => normal,
            Motion::Velocity(w) => unit_with_velocity(&g, *w)
                .ok_or_else(|| refuse("velocity", format!("[{}, {}, {}] is not slower than light at the camera", w.x, w.y, w.z)))?,
            Motion::CircularOrbit { hole: k } => {
                let h = hole(*k)?;
                let local = h.to_local(position);
                let r = kerr_term_local(h.mass, h.a, local).r;
                let cos_theta = local.z / local.length();
                if cos_theta.abs() > ORBIT_PLANE_TOLERANCE {
                    let deg = cos_theta.asin().to_degrees();
                    let why =
                        format!("a circular orbit needs the camera in the equatorial plane of black_holes[{k}] (it is {deg:.3}° off it)");
                    return Err(refuse("", why));
                }
                let omega = h.mass.sqrt() / (r.powf(1.5) + h.a * h.mass.sqrt());
                let phi = h.vec_to_world(DVec3::new(-local.y, local.x, 0.0));
                unit_with_velocity(&g, omega * phi).ok_or_else(|| {
                    refuse("", format!("no circular orbit at r = {r:.4} about black_holes[{k}]: it is inside the photon orbit"))
                })?
            }
            Motion::FreeFall { hole: k } => {
                let h = hole(*k)?;
                if h.a != 0.0 {
                    return Err(refuse("", format!("radial free fall needs a non-spinning hole (black_holes[{k}] has a = {})", h.a)));
                }
                // In Kerr–Schild coordinates the rain observer (u_t = −1,
                // u^r = −s, s = √(2m/r)) has dr/dt = −s(1 + s)/(1 + s + s²).
                let x = position - h.position;
                let s = (2.0 * h.mass / x.length()).sqrt();
                let w = x.normalize() * (-s * (1.0 + s) / (1.0 + s + s * s));
                unit_with_velocity(&g, w).ok_or_else(|| refuse("", "the free fall is not timelike here"))?
            }
        };
        let gamma = -dot(&g, &velocity, &reference);
        if !(gamma.is_finite() && gamma >= 1.0 - 1e-12) {
            return Err(refuse("", "the camera's velocity is not future-directed"));
        }
        Ok(Some(Observer { g, reference, velocity, gamma: gamma.max(1.0), in_ergoregion, shift_light }))
    }

    /// The camera's 4-velocity u^μ.
    pub fn four_velocity(&self) -> [f64; 4] {
        self.velocity
    }

    /// The reference observer's 4-velocity u₀^μ.
    pub fn reference(&self) -> [f64; 4] {
        self.reference
    }

    /// The past-directed null vector the reference sees along `dir` (the
    /// pixel convention of `ray_start`).
    fn convention_ray(&self, dir: DVec3) -> Option<[f64; 4]> {
        if self.in_ergoregion {
            // k = −(n + e) with e = −dir/|dir|_γ, as `ray_start` takes it.
            let d = [dir.x, dir.y, dir.z];
            let mut norm2 = 0.0;
            for i in 0..3 {
                for j in 0..3 {
                    norm2 += self.g[i + 1][j + 1] * d[i] * d[j];
                }
            }
            let n = self.reference;
            let e = dir / norm2.sqrt();
            Some([-n[0], e.x - n[1], e.y - n[2], e.z - n[3]])
        } else {
            Some([past_directed_vt(&self.g, dir)?, dir.x, dir.y, dir.z])
        }
    }

    /// The inverse of `convention_ray`: the pixel direction of a past-directed null vector.
    fn convention_direction(&self, v: [f64; 4]) -> DVec3 {
        let spatial = DVec3::new(v[1], v[2], v[3]);
        if self.in_ergoregion {
            // v = s·(−n + e): s = v·n, e's spatial part is v/s + n.
            let n = self.reference;
            let s = dot(&self.g, &v, &n);
            spatial / s + DVec3::new(n[1], n[2], n[3])
        } else {
            spatial
        }
    }

    /// Λv for the pure boost Λ taking u₀ to u:
    /// Λv = v + ((u + u₀)·v)/(1 + γ) (u + u₀) − 2 (u₀·v) u.
    fn boost(&self, v: [f64; 4]) -> [f64; 4] {
        let (u, u0) = (self.velocity, self.reference);
        let sum: [f64; 4] = std::array::from_fn(|i| u[i] + u0[i]);
        let a = dot(&self.g, &sum, &v) / (1.0 + self.gamma);
        let b = 2.0 * dot(&self.g, &u0, &v);
        std::array::from_fn(|i| v[i] + a * sum[i] - b * u[i])
    }

    /// The unit coordinate direction to trace for the camera's pixel
    /// direction `pixel` (NaN where no null vector has it, which only a
    /// camera inside an ergoregion can meet).
    pub fn ray_direction(&self, pixel: DVec3) -> DVec3 {
        match self.convention_ray(pixel) {
            Some(v) => self.convention_direction(self.boost(v)).normalize(),
            None => DVec3::NAN,
        }
    }

    /// D = (k·u)/(k·u₀) for the ray traced along the coordinate direction
    /// `dir`: the camera receives each frequency D times what the reference
    /// receives from the same photon (1 without `shift_light`).
    pub fn doppler(&self, dir: DVec3) -> f64 {
        if !self.shift_light {
            return 1.0;
        }
        match self.convention_ray(dir) {
            Some(v) => dot(&self.g, &v, &self.velocity) / dot(&self.g, &v, &self.reference),
            None => 1.0,
        }
    }
}

/// An RGB radiance seen with Doppler factor `d`: bolometric intensity scales
/// by d⁴ (I_ν/ν³ is invariant), and the colour is tinted as a
/// `TINT_TEMPERATURE` blackbody's would be, since an RGB colour has no spectrum.
pub fn doppler_shifted(rgb: [f32; 3], d: f64) -> [f32; 3] {
    if d == 1.0 || !(d > 0.0 && d.is_finite()) {
        return rgb;
    }
    let rest = blackbody_rgb(TINT_TEMPERATURE);
    let seen = blackbody_rgb(TINT_TEMPERATURE * d);
    let boost = d.powi(4) as f32;
    std::array::from_fn(|i| rgb[i] * boost * seen[i] / rest[i])
}

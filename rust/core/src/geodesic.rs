//! Null geodesics: initial data from a pixel direction, the ray ODE in
//! path-length form (for the generic steppers of `integrator`), the paper's
//! Euler step, and the invariants used by tests and the stress suite.

use glam::DVec3;

use crate::integrator::{Interp, LaneRhs, Rhs, Step, Y};
use crate::lanes::{Real, F4, LANES, V3};
use crate::metric::{Lu4, Metric4};
// The metric algebra lives in `metric`; these keep `geodesic::` paths working.
pub use crate::metric::{lower, null_momentum, past_directed_vt};
use crate::spacetime::{Phase, Spacetime};

/// A ray ready to integrate: the constant p_t and the phase-space state.
#[derive(Clone, Copy, Debug)]
pub struct RayStart {
    pub p_t: f64,
    pub y: Y,
}

/// Initial data of the past-directed null ray leaving `origin` along the
/// spatial coordinate direction `dir` (normalised here).
///
/// Inside an ergoregion (g_tt ≥ 0) no observer can be at rest in these
/// coordinates, and a coordinate direction may admit no past-directed null
/// vector, or two. There the pixel direction is taken in the frame of the
/// normal observer n (which exists everywhere outside the horizon): the ray is
/// k = −(n + e) with e = −dir/|dir|_γ, so every pixel has exactly one ray.
pub fn ray_start(st: &Spacetime, origin: DVec3, dir: DVec3) -> Option<RayStart> {
    let dir = dir.normalize();
    let g = st.metric(origin);
    let p = if g[0][0] < 0.0 { null_momentum(&g, dir)? } else { lower(&g, normal_observer_ray(&g, dir)?) };
    let y = [origin.x, origin.y, origin.z, p[1], p[2], p[3]];
    if !(p[0].is_finite() && y.iter().all(|c| c.is_finite())) {
        return None;
    }
    Some(RayStart { p_t: p[0], y })
}

/// The past-directed null vector seen along `dir` by the normal observer:
/// k = −(n + e), n^μ = (1, −β^i)/α, e = −dir/|dir|_γ with γ_ij = g_ij.
fn normal_observer_ray(g: &Metric4, dir: DVec3) -> Option<[f64; 4]> {
    let inv_t = Lu4::new(g).solve([1.0, 0.0, 0.0, 0.0]); // g^{μt}
    let gtt_inv = inv_t[0];
    if !(gtt_inv < 0.0) {
        return None; // inside a horizon: t is not a time function here
    }
    let alpha = 1.0 / (-gtt_inv).sqrt();
    let beta = DVec3::new(inv_t[1], inv_t[2], inv_t[3]) * (-1.0 / gtt_inv);
    let d = [dir.x, dir.y, dir.z];
    let mut norm2 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            norm2 += g[i + 1][j + 1] * d[i] * d[j];
        }
    }
    let e = dir * (-1.0 / norm2.sqrt());
    let spatial = beta / alpha - e;
    Some([-1.0 / alpha, spatial.x, spatial.y, spatial.z])
}

/// A ray from (−distance, y, 0) along +x whose impact parameter about the
/// origin, b = |L_z|/|p_t| from its exact initial data, equals `b` (y found by
/// the secant method). For tests and the stress suite around a hole at the origin.
pub fn ray_with_impact_parameter(st: &Spacetime, b: f64, distance: f64) -> (DVec3, DVec3) {
    let impact = |y: f64| {
        ray_start(st, DVec3::new(-distance, y, 0.0), DVec3::X)
            .map_or(f64::NAN, |s| angular_momentum(&s.y, DVec3::ZERO, DVec3::Z).abs() / s.p_t.abs())
    };
    let (mut y0, mut y1) = (b, b * 1.001);
    let (mut f0, mut f1) = (impact(y0) - b, impact(y1) - b);
    for _ in 0..60 {
        if f1 == f0 || f1.abs() < 1e-15 * b || !f1.is_finite() {
            break;
        }
        let y2 = y1 - f1 * (y1 - y0) / (f1 - f0);
        (y0, f0, y1) = (y1, f1, y2);
        f1 = impact(y1) - b;
    }
    (DVec3::new(-distance, y1, 0.0), DVec3::X)
}

/// The ray ODE in Euclidean path length τ: dx/dτ = v/|v|, dp/dτ = (dp/dλ)/|v|.
/// Path length makes the step size a geometric quantity (in M) everywhere.
/// `T = F4` evaluates four rays in lockstep (any number of holes unless
/// `Spacetime::inverse` is `ScalarLu`, no reference formulation: see
/// `PathLengthRhs::lockstep`).
pub struct PathLengthRhs<'a, T = f64> {
    pub spacetime: &'a Spacetime,
    pub p_t: T,
}

/// dy/dτ from the Hamiltonian right-hand side, and the energy α|v^t|.
#[inline(always)]
fn path_length<T: Real>(d: &Phase<T>) -> ([T; 6], T) {
    let speed = (d.v[1] * d.v[1] + d.v[2] * d.v[2] + d.v[3] * d.v[3]).sqrt();
    let inv = T::splat(1.0) / speed;
    ([d.v[1] * inv, d.v[2] * inv, d.v[3] * inv, d.dp.x * inv, d.dp.y * inv, d.dp.z * inv], d.lapse * d.v[0].abs())
}

impl PathLengthRhs<'_> {
    #[inline(always)]
    fn derivative(&self, y: &Y, with_lapse: bool) -> (Y, f64) {
        let x = DVec3::new(y[0], y[1], y[2]);
        let d = self.spacetime.phase_derivative(x, [self.p_t, y[3], y[4], y[5]], with_lapse);
        path_length(&Phase { v: d.v, dp: V3::from_glam(d.dp), lapse: d.lapse })
    }
}

impl Rhs for PathLengthRhs<'_> {
    #[inline]
    fn eval_with_energy(&self, y: &Y) -> (Y, f64) {
        self.derivative(y, true)
    }
    #[inline]
    fn eval(&self, y: &Y) -> Y {
        self.derivative(y, false).0
    }
}

impl<'a> PathLengthRhs<'a, F4> {
    /// Whether four rays of `spacetime` can be evaluated in lockstep.
    pub fn lockstep(spacetime: &'a Spacetime) -> bool {
        !spacetime.force_general_inverse && spacetime.inverse.lockstep(spacetime.holes.len())
    }
}

impl LaneRhs<F4> for PathLengthRhs<'_, F4> {
    #[inline(always)]
    fn eval_lanes(&self, y: &[F4; 6], with_energy: bool) -> ([F4; 6], F4) {
        let st = self.spacetime;
        let x = V3::new(y[0], y[1], y[2]);
        let p = [self.p_t, y[3], y[4], y[5]];
        let (mut d, ok) = st.phase_any::<F4>(x, p, with_energy);
        if !F4::all(ok) {
            scalar_lanes(st, &mut d, x, p, ok, with_energy);
        }
        path_length(&d)
    }
}

/// Lanes where Woodbury's small system is ill-conditioned: the scalar path
/// (its LU) replaces them. Rare, so kept out of the lockstep code.
#[cold]
#[inline(never)]
fn scalar_lanes(st: &Spacetime, d: &mut Phase<F4>, x: V3<F4>, p: [F4; 4], ok: [bool; LANES], with_energy: bool) {
    for i in (0..LANES).filter(|&i| !ok[i]) {
        let di = st.phase(x.lane(i), [p[0].0[i], p[1].0[i], p[2].0[i], p[3].0[i]], with_energy);
        for c in 0..4 {
            d.v[c].0[i] = di.v[c];
        }
        (d.dp.x.0[i], d.dp.y.0[i], d.dp.z.0[i]) = (di.dp.x, di.dp.y, di.dp.z);
        d.lapse.0[i] = di.lapse;
    }
}

/// The paper's baseline, kept faithful so it can serve as the yardstick:
/// one explicit Euler step of (x, unit direction) with a fixed step dτ in
/// coordinate path length (the tracer's default 0.01). It solves the null
/// condition for v^t (the past-directed root), updates the spatial velocity
/// with the Christoffel term, renormalises it to unit Euclidean length, then
/// moves. (It evaluates in f64 where the paper used f32; the truncation
/// error of dτ = 0.01 dominates either way.) Returns the step as a `Step`
/// whose state slots hold (x, direction), with a linear interpolant, or None
/// where the null condition has no past-directed root.
pub fn euler_step(st: &Spacetime, x: DVec3, dir: DVec3, dtau: f64) -> Option<Step> {
    let geometry = st.local_geometry(x);
    let vt = past_directed_vt(&geometry.metric, dir)?;
    let a = geometry.christoffel_acceleration([vt, dir.x, dir.y, dir.z]);
    let v = dir + DVec3::new(a[1], a[2], a[3]) * dtau;
    let n = v.length();
    if !(n > 0.0 && n.is_finite()) {
        return None;
    }
    let d1 = v / n;
    let x1 = x + d1 * dtau;
    let y0: Y = [x.x, x.y, x.z, dir.x, dir.y, dir.z];
    let y1: Y = [x1.x, x1.y, x1.z, d1.x, d1.y, d1.z];
    Some(Step { y0, y1, h: dtau, energy1: vt.abs(), interp: Interp::Linear })
}

/// The Hamiltonian H = ½ g^{μν} p_μ p_ν (zero on a null ray), relative to
/// the Euclidean size of the spatial momentum so drifts compare across rays.
pub fn null_constraint(st: &Spacetime, p_t: f64, y: &Y) -> f64 {
    let x = DVec3::new(y[0], y[1], y[2]);
    let p = [p_t, y[3], y[4], y[5]];
    let v = st.phase_derivative(x, p, false).v;
    let h: f64 = (0..4).map(|i| v[i] * p[i]).sum::<f64>() * 0.5;
    h / (y[3] * y[3] + y[4] * y[4] + y[5] * y[5])
}

/// Angular momentum about the axis `axis` through `center`: L = ((x − c) × p)·axis,
/// conserved for a single hole spinning about `axis`.
pub fn angular_momentum(y: &Y, center: DVec3, axis: DVec3) -> f64 {
    let x = DVec3::new(y[0], y[1], y[2]) - center;
    let p = DVec3::new(y[3], y[4], y[5]);
    x.cross(p).dot(axis)
}

/// The p_t that the null condition H = 0 implies at (x, p_i): the root of
/// g^{tt} p_t² + 2 g^{ti} p_i p_t + g^{ij} p_i p_j = 0 nearest `p_t_ref`.
/// Comparing it with the integrated p_t measures the energy drift of a ray.
pub fn energy_from_null_condition(st: &Spacetime, p_t_ref: f64, y: &Y) -> f64 {
    let x = DVec3::new(y[0], y[1], y[2]);
    let spatial = st.phase_derivative(x, [0.0, y[3], y[4], y[5]], false).v; // g^{μi} p_i
    let a = st.phase_derivative(x, [1.0, 0.0, 0.0, 0.0], false).v[0]; // g^{tt}
    let b = 2.0 * spatial[0];
    let c = spatial[1] * y[3] + spatial[2] * y[4] + spatial[3] * y[5];
    let sq = (b * b - 4.0 * a * c).max(0.0).sqrt();
    let r1 = (-b + sq) / (2.0 * a);
    let r2 = (-b - sq) / (2.0 * a);
    if (r1 - p_t_ref).abs() < (r2 - p_t_ref).abs() {
        r1
    } else {
        r2
    }
}

/// The constants of motion of a photon about one Kerr hole, per unit energy:
/// ξ = L_z/E and η = Q/E² (Carter), from its covariant momentum `p` (world
/// components) at `x`. Kerr–Schild and Boyer–Lindquist share r and θ, and
/// their t and φ differ by functions of r alone, so p_θ and p_φ read off in
/// Kerr–Schild coordinates are the Boyer–Lindquist ones. Exact for a lone
/// hole; around several holes they drift by the others' pull, which is what
/// the neural fields' trust check measures against.
pub fn kerr_constants(hole: &crate::spacetime::KerrHole, x: DVec3, p: [f64; 4]) -> (f64, f64) {
    let local = hole.to_local(x);
    let pl = hole.frame.transpose() * DVec3::new(p[1], p[2], p[3]);
    let energy = -p[0];
    let r = hole.radius_at(x);
    let cos_t = (local.z / r).clamp(-1.0, 1.0);
    let sin2 = (1.0 - cos_t * cos_t).max(1e-300);
    let sin_t = sin2.sqrt();
    let l_z = local.x * pl.y - local.y * pl.x;
    let p_theta = cos_t / sin_t * (local.x * pl.x + local.y * pl.y) - r * sin_t * pl.z;
    let q = p_theta * p_theta + cos_t * cos_t * (l_z * l_z / sin2 - hole.a * hole.a * energy * energy);
    (l_z / energy, q / (energy * energy))
}

/// The radial potential per unit energy² of a photon with constants (ξ, η)
/// about a hole of mass m and spin a (Carter 1968):
/// R(r) = (r² + a² − aξ)² − Δ(η + (ξ − a)²), Δ = r² − 2mr + a², which is
/// (Σ dr/dλ)²/E² along the geodesic, so the photon turns in r only where R = 0.
pub fn radial_potential(m: f64, a: f64, xi: f64, eta: f64, r: f64) -> f64 {
    let delta = r * r - 2.0 * m * r + a * a;
    let k = r * r + a * a - a * xi;
    k * k - delta * (eta + (xi - a) * (xi - a))
}

/// The least of R(r) − `share`·(r² + a²)² on [lo, hi] (`radial_potential`;
/// `share` < 1): positive when the photon keeps at least that share of its
/// radial motion all the way, R/(r² + a²)² being 1 for a radial photon and
/// 0 at a turning point. Expanded, R = r⁴ + (a² − ξ² − η) r² +
/// 2m(η + (ξ − a)²) r − a²η has no cubic term, nor has the difference, so
/// its derivative is a depressed cubic, solved exactly for the interior
/// minima. Returns the least value and the r where it lies.
pub fn least_radial_potential(m: f64, a: f64, xi: f64, eta: f64, share: f64, lo: f64, hi: f64) -> (f64, f64) {
    let a2 = a * a;
    let excess = |r: f64| radial_potential(m, a, xi, eta, r) - share * (r * r + a2) * (r * r + a2);
    let lead = 2.0 * (1.0 - share);
    let p = (a2 - xi * xi - eta - 2.0 * share * a2) / lead;
    let c = m * (eta + (xi - a) * (xi - a)) / lead;
    let (at_lo, at_hi) = (excess(lo), excess(hi));
    let mut least = if at_lo < at_hi { (at_lo, lo) } else { (at_hi, hi) };
    for r in depressed_cubic_roots(p, c).into_iter().flatten() {
        let v = excess(r);
        if r > lo && r < hi && v < least.0 {
            least = (v, r);
        }
    }
    least
}

/// The real roots of r³ + p r + c = 0 (Cardano; three real ones in the
/// trigonometric form).
fn depressed_cubic_roots(p: f64, c: f64) -> [Option<f64>; 3] {
    let disc = 0.25 * c * c + p * p * p / 27.0;
    if disc > 0.0 || p >= 0.0 {
        let s = disc.max(0.0).sqrt();
        return [Some((-0.5 * c + s).cbrt() + (-0.5 * c - s).cbrt()), None, None];
    }
    let amp = 2.0 * (-p / 3.0).sqrt();
    let phi = (3.0 * c / (p * amp)).clamp(-1.0, 1.0).acos() / 3.0;
    let third = 2.0 * std::f64::consts::FRAC_PI_3;
    [Some(amp * phi.cos()), Some(amp * (phi - third).cos()), Some(amp * (phi - 2.0 * third).cos())]
}

/// How close a photon with constants (ξ, η) about a hole of mass m and spin a
/// is to the critical curve (the shadow's edge, the rays that wind about the
/// photon orbits): the minimum over r outside the horizon of the radial
/// potential R(r)/r⁴ (`radial_potential`). Zero on the curve, positive for
/// captured rays, negative for rays that turn back.
pub fn critical_curve_distance(m: f64, a: f64, xi: f64, eta: f64) -> f64 {
    let r_plus = m + (m * m - a * a).max(0.0).sqrt();
    let potential = |r: f64| radial_potential(m, a, xi, eta, r) / (r * r * r * r);
    // Photon orbits lie in [m, 4m]; the potential's minimum for near-critical
    // rays sits there. Grid, then golden-section refinement around the best.
    let (lo, hi) = (r_plus, 6.0 * m);
    let n = 64;
    let h = (hi - lo) / n as f64;
    let (mut best_r, mut best) = (lo, potential(lo));
    for i in 1..=n {
        let r = lo + i as f64 * h;
        let v = potential(r);
        if v < best {
            best = v;
            best_r = r;
        }
    }
    let (mut a_r, mut b_r) = ((best_r - h).max(lo), (best_r + h).min(hi));
    let g = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..60 {
        let c = b_r - g * (b_r - a_r);
        let d = a_r + g * (b_r - a_r);
        if potential(c) < potential(d) {
            b_r = d;
        } else {
            a_r = c;
        }
    }
    potential(0.5 * (a_r + b_r)).min(best)
}

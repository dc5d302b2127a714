//! The spacetime: superposed Kerr black holes in Cartesian Kerr–Schild form,
//!
//!   g = η + Σ_k f_k l_k ⊗ l_k,   η = diag(−1, 1, 1, 1),
//!   f = 2 m r³ / (r⁴ + a² z²),
//!   l = (1, (r x + a y)/(r² + a²), (r y − a x)/(r² + a²), z / r),
//!
//! with (x, y, z) measured from hole k in its own frame (local z along its spin)
//! and r the Kerr–Schild radius. The metric is stationary, so only spatial
//! derivatives exist; all of them are analytic (see `kerr_term_local`).
//!
//! Geodesics are integrated in Hamiltonian form with the covariant momentum p_μ:
//! dx^μ/dλ = g^{μν} p_ν,  dp_i/dλ = ½ ∂_i g_{αβ} v^α v^β.  p_t is a constant of
//! motion of every stationary metric, so it is never integrated.

use glam::{DMat3, DVec3};

use crate::lanes::{Real, V3};
use crate::metric::{lu4_raise, metric_from_parts, metric_lanes, woodbury, woodbury_dyn, WOODBURY_UNROLLED_HOLES};
pub use crate::metric::{metric_from_terms, HoleTerm, Lu4, Metric4};

/// One black hole, as the spacetime sees it.
#[derive(Clone, Debug)]
pub struct KerrHole {
    pub position: DVec3,
    pub mass: f64,
    /// Spin parameter a = |S|/m·m, 0 ≤ a ≤ m, along the local z axis.
    pub a: f64,
    /// Columns are the hole's local x, y, z axes in world coordinates (z = spin axis).
    pub frame: DMat3,
    /// Euclidean capture radius (0 = none; capture then relies on the horizon test).
    pub capture_radius: f64,
    /// True when `frame` is the identity, so rotations can be skipped.
    axis_aligned: bool,
}

impl KerrHole {
    /// A hole with spin vector `spin` (its length is a, its direction the local z axis).
    /// A zero spin uses world z as local z.
    pub fn new(position: DVec3, mass: f64, spin: DVec3, capture_radius: f64) -> Self {
        let a = spin.length();
        let axis = if a > 0.0 { spin / a } else { DVec3::Z };
        Self::oriented(position, mass, a, axis, capture_radius)
    }

    /// A hole with spin parameter `a` ≥ 0 about the unit `axis` (which also
    /// orients a non-spinning hole's equatorial plane, where its disk lies).
    pub fn oriented(position: DVec3, mass: f64, a: f64, axis: DVec3, capture_radius: f64) -> Self {
        let frame = frame_with_z(axis);
        let axis_aligned = frame == DMat3::IDENTITY;
        KerrHole { position, mass, a, frame, capture_radius, axis_aligned }
    }

    /// Outer horizon radius r₊ = m + √(m² − a²) (Kerr–Schild r = Boyer–Lindquist r).
    pub fn horizon_radius(&self) -> f64 {
        self.mass + (self.mass * self.mass - self.a * self.a).max(0.0).sqrt()
    }

    /// Euclidean size of the horizon in the equatorial plane: √(r₊² + a²).
    pub fn horizon_extent(&self) -> f64 {
        let rp = self.horizon_radius();
        (rp * rp + self.a * self.a).sqrt()
    }

    /// The radius around the hole that rays and other objects may not enter:
    /// its capture sphere or the Euclidean extent of its horizon, whichever is larger.
    pub fn exclusion_radius(&self) -> f64 {
        self.capture_radius.max(self.horizon_extent())
    }

    /// Equatorial circular photon orbits (prograde, retrograde) in
    /// Boyer–Lindquist r: 2m(1 + cos(⅔ arccos(∓a/m))).
    pub fn photon_orbits(&self) -> (f64, f64) {
        let chi = (self.a / self.mass).clamp(0.0, 1.0);
        let r = |c: f64| 2.0 * self.mass * (1.0 + ((2.0 / 3.0) * c.acos()).cos());
        (r(-chi), r(chi))
    }

    /// Prograde innermost stable circular orbit (Bardeen–Press–Teukolsky).
    pub fn isco_prograde(&self) -> f64 {
        let m = self.mass;
        let chi = (self.a / m).clamp(0.0, 1.0);
        let z1 = 1.0 + (1.0 - chi * chi).cbrt() * ((1.0 + chi).cbrt() + (1.0 - chi).max(0.0).cbrt());
        let z2 = (3.0 * chi * chi + z1 * z1).sqrt();
        m * (3.0 + z2 - ((3.0 - z1) * (3.0 + z1 + 2.0 * z2)).max(0.0).sqrt())
    }

    /// The Kerr–Schild (= Boyer–Lindquist) radius r of the world point `x`.
    pub fn radius_at(&self, x: DVec3) -> f64 {
        kerr_schild_r2(self.a * self.a, V3::from_glam(self.to_local(x))).sqrt()
    }

    /// World point → hole-local coordinates.
    #[inline]
    pub fn to_local(&self, x: DVec3) -> DVec3 {
        let d = x - self.position;
        if self.axis_aligned {
            d
        } else {
            self.frame.transpose() * d
        }
    }

    /// World vector → hole-local vector.
    #[inline]
    pub fn vec_to_local(&self, v: DVec3) -> DVec3 {
        if self.axis_aligned {
            v
        } else {
            self.frame.transpose() * v
        }
    }

    /// Hole-local vector → world vector.
    #[inline]
    pub fn vec_to_world(&self, v: DVec3) -> DVec3 {
        if self.axis_aligned {
            v
        } else {
            self.frame * v
        }
    }

    /// `to_local` for one ray or several.
    #[inline(always)]
    pub(crate) fn local_point<T: Real>(&self, x: V3<T>) -> V3<T> {
        self.local_vec(x - V3::splat3(self.position))
    }

    /// `vec_to_local` for one ray or several.
    #[inline(always)]
    pub(crate) fn local_vec<T: Real>(&self, v: V3<T>) -> V3<T> {
        if self.axis_aligned {
            v
        } else {
            v.rotate_back(&self.frame)
        }
    }

    /// `vec_to_world` for one ray or several.
    #[inline(always)]
    pub(crate) fn world_vec<T: Real>(&self, v: V3<T>) -> V3<T> {
        if self.axis_aligned {
            v
        } else {
            v.rotate(&self.frame)
        }
    }

    /// This hole's term f l⊗l and its spatial derivatives, in world coordinates.
    #[inline]
    pub fn term(&self, x: DVec3) -> HoleTerm {
        let t = kerr_term_local(self.mass, self.a, self.to_local(x));
        if self.axis_aligned {
            return t;
        }
        let r = self.frame;
        HoleTerm { f: t.f, grad_f: r * t.grad_f, l: r * t.l, jac_l: r * t.jac_l * r.transpose(), r: t.r }
    }
}

/// An orthonormal right-handed frame whose third column is `z`.
pub fn frame_with_z(z: DVec3) -> DMat3 {
    if (z - DVec3::Z).length_squared() < 1e-30 {
        return DMat3::IDENTITY;
    }
    let helper = if z.z.abs() < 0.9 { DVec3::Z } else { DVec3::X };
    let x = helper.cross(z).normalize();
    let y = z.cross(x);
    DMat3::from_cols(x, y, z)
}

/// Kerr–Schild quantities of one hole in its own frame (spin along +z), with
/// analytic first derivatives.
///
/// r² = κ + √(κ² + a² z²), κ = (ρ² − a²)/2 avoids the cancellation of the
/// textbook form. Differentiating r⁴ − (ρ² − a²) r² − a² z² = 0 gives
/// ∂r/∂x = r³x/Q, ∂r/∂y = r³y/Q, ∂r/∂z = r z (r² + a²)/Q with Q = r⁴ + a² z².
/// r² of the Kerr–Schild radius at `p` (hole frame) for spin² `a2`:
/// κ + √(κ² + a² z²), κ = (ρ² − a²)/2.
#[inline(always)]
fn kerr_schild_r2<T: Real>(a2: T, p: V3<T>) -> T {
    let rho2 = p.x * p.x + p.y * p.y + p.z * p.z;
    let kappa = T::splat(0.5) * (rho2 - a2);
    let root = (kappa * kappa + a2 * p.z * p.z).sqrt();
    // Inside the ring's disc (κ < 0): the same root, written without cancellation.
    T::choose(kappa.ge(T::splat(0.0)), || kappa + root, || a2 * p.z * p.z / (root - kappa))
}

#[inline]
pub fn kerr_term_local(m: f64, a: f64, p: DVec3) -> HoleTerm {
    let (x, y, z) = (p.x, p.y, p.z);
    let a2 = a * a;
    let r2 = kerr_schild_r2(a2, V3::from_glam(p));
    let r = r2.sqrt();
    let r3 = r2 * r;
    let z2 = z * z;
    let q = r2 * r2 + a2 * z2;
    let inv_q = 1.0 / q;
    let dr = DVec3::new(r3 * x * inv_q, r3 * y * inv_q, r * z * (r2 + a2) * inv_q);

    // f = 2 m r³ / Q,  ∂f = 2m (3 r² Q ∂r − r³ ∂Q) / Q²,  ∂Q = 4 r³ ∂r + 2 a² z ẑ.
    let f = 2.0 * m * r3 * inv_q;
    let dq = 4.0 * r3 * dr + DVec3::new(0.0, 0.0, 2.0 * a2 * z);
    let grad_f = 2.0 * m * (3.0 * r2 * dr * q - r3 * dq) * inv_q * inv_q;

    let s = r2 + a2;
    let inv_s = 1.0 / s;
    let nx = r * x + a * y;
    let ny = r * y - a * x;
    let l = DVec3::new(nx * inv_s, ny * inv_s, z / r);
    // ∂(n/s) = (∂n s − n ∂s)/s², ∂s = 2 r ∂r.
    let ds = 2.0 * r * dr;
    let dnx = dr * x + DVec3::new(r, a, 0.0);
    let dny = dr * y + DVec3::new(-a, r, 0.0);
    let dlx = (dnx * s - nx * ds) * inv_s * inv_s;
    let dly = (dny * s - ny * ds) * inv_s * inv_s;
    let dlz = (DVec3::new(0.0, 0.0, r) - z * dr) / r2;
    // Rows of the Jacobian are ∂l_x, ∂l_y, ∂l_z; glam stores columns.
    let jac_l = DMat3::from_cols(dlx, dly, dlz).transpose();
    HoleTerm { f, grad_f, l, jac_l, r }
}

/// What one hole's force and Christoffel terms share at a point: the
/// Kerr–Schild radius and its reciprocals, f and l, in the hole's own frame
/// (l also in world coordinates). Built once per hole and evaluation, for one
/// ray (`f64`) or several in lockstep.
#[derive(Clone, Copy, Debug, Default)]
struct HoleCore<T> {
    /// Position relative to the hole, in its frame.
    p: V3<T>,
    a: T,
    r: T,
    r2: T,
    inv_r: T,
    inv_q: T,
    /// s = r² + a² and 1/s.
    s: T,
    inv_s: T,
    f: T,
    /// 2 m r² / Q², so that ∂f = (2 m r²/Q²)(3a²z² − r⁴) ∂r − (2a² f z/Q) ẑ needs no division.
    f_over_rq: T,
    l_local: V3<T>,
    l: V3<T>,
}

impl<T: Real> HoleCore<T> {
    /// r, f and l of a hole of mass `m` and spin `a` at `p` (its frame), as in
    /// `kerr_term_local`: two square roots and three divisions.
    #[inline(always)]
    fn new(m: f64, a: f64, p: V3<T>) -> Self {
        let (x, y, z) = (p.x, p.y, p.z);
        let (m, a) = (T::splat(m), T::splat(a));
        let a2 = a * a;
        let r2 = kerr_schild_r2(a2, p);
        let r = r2.sqrt();
        let r3 = r2 * r;
        let q = r2 * r2 + a2 * z * z;
        let one = T::splat(1.0);
        let inv_q = one / q;
        let two_m = T::splat(2.0) * m;
        let f = two_m * r3 * inv_q;
        let s = r2 + a2;
        let inv_s = one / s;
        let inv_r = one / r;
        let l_local = V3::new((r * x + a * y) * inv_s, (r * y - a * x) * inv_s, z * inv_r);
        let f_over_rq = two_m * r2 * inv_q * inv_q;
        HoleCore { p, a, r, r2, inv_r, inv_q, s, inv_s, f, f_over_rq, l_local, l: l_local }
    }

    /// ∂r (local): (r³x, r³y, r z s)/Q.
    #[inline(always)]
    fn grad_r(&self) -> V3<T> {
        let r3q = self.r2 * self.r * self.inv_q;
        V3::new(r3q * self.p.x, r3q * self.p.y, self.r * self.p.z * self.s * self.inv_q)
    }

    /// ∂f = αf ∂r + βf ẑ: (αf, βf).
    #[inline(always)]
    fn grad_f_coefficients(&self) -> (T, T) {
        let (a2, z) = (self.a * self.a, self.p.z);
        let r4 = self.r2 * self.r2;
        (self.f_over_rq * (T::splat(3.0) * a2 * z * z - r4), T::splat(-2.0) * a2 * self.f * z * self.inv_q)
    }

    /// ∂_i (l·u) at fixed u (local), without the Jacobian of l:
    /// with A = x u_x + y u_y and N/s = l_x u_x + l_y u_y,
    /// ∂(l·u) = [(A − 2 r N/s)/s − z u_z/r²] ∂r + ((r u_x − a u_y)/s, (r u_y + a u_x)/s, u_z/r).
    #[inline(always)]
    fn grad_l_dot(&self, u: V3<T>, dr: V3<T>) -> V3<T> {
        let (p, l, r, a) = (self.p, self.l_local, self.r, self.a);
        let n_over_s = l.x * u.x + l.y * u.y;
        let big_a = p.x * u.x + p.y * u.y;
        let alpha = (big_a - T::splat(2.0) * r * n_over_s) * self.inv_s - l.z * u.z * self.inv_r;
        dr.scale(alpha) + V3::new((r * u.x - a * u.y) * self.inv_s, (r * u.y + a * u.x) * self.inv_s, u.z * self.inv_r)
    }

    /// This hole's share of dp_i/dλ = ½ ∂_i g_{αβ} v^α v^β in its frame, for
    /// v = (vt, u): with s = l_μ v^μ, ½ s² ∂f + f s ∂(l·u).
    #[inline(always)]
    fn force(&self, vt: T, u: V3<T>) -> V3<T> {
        let sk = vt + self.l_local.dot(u);
        let dr = self.grad_r();
        let (af, bf) = self.grad_f_coefficients();
        let c1 = T::splat(0.5) * sk * sk;
        let c2 = self.f * sk;
        let mut out = dr.scale(c1 * af) + self.grad_l_dot(u, dr).scale(c2);
        out.z = out.z + c1 * bf;
        out
    }
}

impl HoleCore<f64> {
    /// This hole's share of w_ν = ∂_α g_{νβ} v^α v^β − ½ ∂_ν g_{αβ} v^α v^β
    /// (t component, spatial part in its frame). With s = l·v, D = (u·∂):
    /// w_t = D f s + f D s',  w_i = (D f s + f D s') l_i + f s D l_i − ½ s² ∂_i f − f s ∂_i(l·u),
    /// D s' = (D l)·u; D l from D r = ∂r·u, D n_x = D r x + r u_x + a u_y, D s = 2 r D r.
    #[inline(always)]
    fn christoffel_w(&self, vt: f64, u: V3<f64>) -> (f64, V3<f64>) {
        let (p, l, r, a) = (self.p, self.l_local, self.r, self.a);
        let sk = vt + l.dot(u);
        let dr = self.grad_r();
        let (af, bf) = self.grad_f_coefficients();
        let d_r = dr.dot(u);
        let d_f = af * d_r + bf * u.z;
        let two_r_dr = 2.0 * r * d_r;
        let d_l = V3::new(
            (d_r * p.x + r * u.x + a * u.y - two_r_dr * l.x) * self.inv_s,
            (d_r * p.y + r * u.y - a * u.x - two_r_dr * l.y) * self.inv_s,
            (u.z - l.z * d_r) * self.inv_r,
        );
        let w_t = d_f * sk + self.f * d_l.dot(u);
        let mut grad_f = dr.scale(af);
        grad_f.z += bf;
        let w = l.scale(w_t) + d_l.scale(self.f * sk) - grad_f.scale(0.5 * sk * sk) - self.grad_l_dot(u, dr).scale(self.f * sk);
        (w_t, w)
    }
}

/// The right-hand side's values for one ray or several: v^μ, dp_i/dλ, lapse.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Phase<T> {
    pub v: [T; 4],
    pub dp: V3<T>,
    pub lapse: T,
}

/// The metric and the per-hole quantities at one point: what the Euler
/// baseline needs for its null condition and its Christoffel term.
pub struct LocalGeometry<'a> {
    pub metric: Metric4,
    holes: &'a [KerrHole],
    cores: SmallList<HoleCore<f64>>,
    general: bool,
    inverse: Inverse,
}

impl LocalGeometry<'_> {
    /// Coordinate acceleration a^μ = −Γ^μ_{αβ} v^α v^β (the paper's form of the
    /// geodesic equation), from g a = −w with
    /// w_ν = ∂_α g_{νβ} v^α v^β − ½ ∂_ν g_{αβ} v^α v^β.
    pub fn christoffel_acceleration(&self, v: [f64; 4]) -> [f64; 4] {
        let vs = V3::new(v[1], v[2], v[3]);
        let mut w = [0.0; 4];
        for (h, c) in self.holes.iter().zip(self.cores.as_slice()) {
            let (wt, wi) = c.christoffel_w(v[0], h.local_vec(vs));
            let wi = h.world_vec(wi);
            w[0] += wt;
            w[1] += wi.x;
            w[2] += wi.y;
            w[3] += wi.z;
        }
        let sol = raise(self.cores.as_slice(), &|| self.metric, w, false, self.general, self.inverse).0;
        [-sol[0], -sol[1], -sol[2], -sol[3]]
    }
}

/// Exact Kerr–Schild inverse of one hole: g^{μν} p_ν with
/// g^{μν} = η^{μν} − f l^μ l^ν, l^μ = (−1, l), and g^{tt} = −1 − f.
#[inline(always)]
fn raise_one<T: Real>(f: T, l: V3<T>, p: [T; 4]) -> ([T; 4], T) {
    let lp = -p[0] + l.x * p[1] + l.y * p[2] + l.z * p[3];
    let c = f * lp;
    ([-p[0] + c, p[1] - c * l.x, p[2] - c * l.y, p[3] - c * l.z], -T::splat(1.0) - f)
}

/// g^{μν} p_ν (and g^{tt} when `want_gtt`) from the hole cores: closed form for
/// one hole, Woodbury where `inverse` takes it for this count, else (or where
/// the small system is ill-conditioned, or `general`) the 4×4 LU of the metric.
#[inline(always)]
fn raise(
    cs: &[HoleCore<f64>],
    metric: &dyn Fn() -> Metric4,
    p: [f64; 4],
    want_gtt: bool,
    general: bool,
    inverse: Inverse,
) -> ([f64; 4], f64) {
    if !general && inverse.woodbury(cs.len()) {
        let woodbury_n = |n: usize| match n {
            0 => None,
            1 => Some(raise_one(cs[0].f, cs[0].l, p)),
            2 => woodbury_cores::<f64, 2>(cs.try_into().unwrap(), p),
            3 => woodbury_cores::<f64, 3>(cs.try_into().unwrap(), p),
            _ => {
                let f: Vec<f64> = cs.iter().map(|c| c.f).collect();
                let l: Vec<V3<f64>> = cs.iter().map(|c| c.l).collect();
                let (v, gtt, ok) = woodbury_dyn(&f, &l, p);
                ok.then_some((v, gtt))
            }
        };
        if let Some((v, gtt)) = woodbury_n(cs.len()) {
            return (v, if want_gtt { gtt } else { f64::NAN });
        }
    }
    let lu = Lu4::new(&metric());
    (lu.solve(p), if want_gtt { lu.solve([1.0, 0.0, 0.0, 0.0])[0] } else { f64::NAN })
}

/// `woodbury` on N scalar cores, None where its pivot check fails.
#[inline(always)]
fn woodbury_cores<T: Real<Mask = bool>, const N: usize>(cs: &[HoleCore<T>; N], p: [T; 4]) -> Option<([T; 4], T)> {
    let (v, gtt, ok) = woodbury::<T, N>(std::array::from_fn(|k| cs[k].f), std::array::from_fn(|k| cs[k].l), p);
    ok.then_some((v, gtt))
}

/// The superposed spacetime.
#[derive(Clone, Debug)]
pub struct Spacetime {
    pub holes: Vec<KerrHole>,
    /// Use the reference formulation everywhere: Jacobians of l and the
    /// general 4×4 solve, even for one hole (tests compare the two paths).
    pub force_general_inverse: bool,
    /// How the velocity is raised for each hole count (default `Inverse::Auto`).
    pub inverse: Inverse,
}

/// How g^{μν} p_ν is computed, by hole count; every choice but `ScalarLu`
/// steps rays four at a time for any count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Inverse {
    /// The closed form for one hole, Woodbury below `LU_FROM_HOLES` holes,
    /// the 4×4 LU of the assembled metric from there (on the lanes): the
    /// cheapest for each count.
    Auto,
    /// Woodbury's N×N system for every count (cost ∝ N³).
    Woodbury,
    /// Woodbury up to three holes; from four, the 4×4 LU one ray at a time
    /// and no lockstep. tests/many_holes.rs and the `many_holes` benchmark
    /// compare the other choices against it in the same process.
    ScalarLu,
}

/// From this many holes `Inverse::Auto` assembles g (linear in N) and
/// factors it 4×4 instead of eliminating Woodbury's N×N system (cubic in N):
/// L has rank ≤ 4, so the small system grows without carrying more.
pub const LU_FROM_HOLES: usize = 4;

impl Inverse {
    /// Whether `n` holes are raised by Woodbury (the closed form for one).
    #[inline(always)]
    pub fn woodbury(self, n: usize) -> bool {
        match self {
            Inverse::Auto => n < LU_FROM_HOLES,
            Inverse::Woodbury => true,
            Inverse::ScalarLu => n <= 3,
        }
    }

    /// Whether rays of `n` holes step four at a time.
    #[inline(always)]
    pub fn lockstep(self, n: usize) -> bool {
        n >= 1 && (self != Inverse::ScalarLu || n <= 3)
    }
}

/// Everything an integrator needs at one point for one momentum.
#[derive(Clone, Copy, Debug)]
pub struct PhaseDerivative {
    /// Contravariant velocity v^μ = g^{μν} p_ν (dx^μ/dλ).
    pub v: [f64; 4],
    /// dp_i/dλ.
    pub dp: DVec3,
    /// Lapse α = 1/√(−g^{tt}) of the normal observer, for the photon's energy
    /// α|v^t|; NaN unless asked for.
    pub lapse: f64,
}

impl Spacetime {
    pub fn new(holes: Vec<KerrHole>) -> Self {
        Spacetime { holes, force_general_inverse: false, inverse: Inverse::Auto }
    }

    /// Per-hole terms with Jacobians at `x` (the reference formulation).
    #[inline]
    fn terms(&self, x: DVec3) -> SmallList<HoleTerm> {
        let mut list = SmallList::default();
        for h in &self.holes {
            list.push(h.term(x));
        }
        list
    }

    /// Per-hole cores at `x`.
    #[inline(always)]
    fn cores(&self, x: DVec3) -> SmallList<HoleCore<f64>> {
        let mut list = SmallList::default();
        for k in 0..self.holes.len() {
            list.push(self.core(k, V3::from_glam(x)));
        }
        list
    }

    /// g_{μν} at `x`.
    pub fn metric(&self, x: DVec3) -> Metric4 {
        metric_from_parts(self.cores(x).as_slice().iter().map(|c| (c.f, c.l.glam())))
    }

    /// The metric and per-hole quantities at `x`, for the Euler baseline.
    #[inline(always)]
    pub fn local_geometry(&self, x: DVec3) -> LocalGeometry<'_> {
        let cores = self.cores(x);
        let metric = metric_from_parts(cores.as_slice().iter().map(|c| (c.f, c.l.glam())));
        LocalGeometry { metric, holes: &self.holes, cores, general: self.force_general_inverse, inverse: self.inverse }
    }

    /// Hole `k`'s core at `x`, for one ray or several.
    #[inline(always)]
    fn core<T: Real>(&self, k: usize, x: V3<T>) -> HoleCore<T> {
        let h = &self.holes[k];
        let mut c = HoleCore::new(h.mass, h.a, h.local_point(x));
        c.l = h.world_vec(c.l_local);
        c
    }

    /// g^{μν} p_ν, dp_i/dλ and (`with_lapse`) the lapse at (x, p), p = (p_t, p_x, p_y, p_z).
    ///
    /// Each hole's r, f and l are computed once (`HoleCore`), the velocity is
    /// raised by the closed form (one hole), Woodbury (any other count) or,
    /// where Woodbury's small system is ill-conditioned, the 4×4 LU, and each
    /// hole's force uses the contracted gradient ∂(l·v) instead of the
    /// Jacobian of l. Up to `WOODBURY_UNROLLED_HOLES` holes the cores live in
    /// an array of the exact count, so the loops unroll.
    #[inline]
    pub fn phase_derivative(&self, x: DVec3, p: [f64; 4], with_lapse: bool) -> PhaseDerivative {
        if self.force_general_inverse {
            return self.phase_derivative_reference(x, p, with_lapse);
        }
        let d = self.phase(V3::from_glam(x), p, with_lapse);
        PhaseDerivative { v: d.v, dp: d.dp.glam(), lapse: d.lapse }
    }

    /// `phase_derivative` on the lane type, no reference formulation.
    #[inline(always)]
    pub(crate) fn phase(&self, x: V3<f64>, p: [f64; 4], with_lapse: bool) -> Phase<f64> {
        let n = self.holes.len();
        if !self.inverse.lockstep(n) {
            return self.phase_lu(x, p, with_lapse);
        }
        let (d, ok) = self.phase_any::<f64>(x, p, with_lapse);
        if ok {
            d
        } else {
            self.phase_lu(x, p, with_lapse)
        }
    }

    /// The right-hand side for one ray or several in lockstep (the closed
    /// form, Woodbury or the 4×4 LU as `inverse` says), and where the Woodbury
    /// pivot check held (everywhere for the LU): `phase_n` for the exact
    /// count up to `WOODBURY_UNROLLED_HOLES`, `phase_dyn` beyond.
    #[inline(always)]
    pub(crate) fn phase_any<T: Real>(&self, x: V3<T>, p: [T; 4], with_lapse: bool) -> (Phase<T>, T::Mask) {
        const _: () = assert!(WOODBURY_UNROLLED_HOLES == 8);
        match self.holes.len() {
            1 => self.phase_n::<T, 1>(x, p, with_lapse),
            2 => self.phase_n::<T, 2>(x, p, with_lapse),
            3 => self.phase_n::<T, 3>(x, p, with_lapse),
            4 => self.phase_n::<T, 4>(x, p, with_lapse),
            5 => self.phase_n::<T, 5>(x, p, with_lapse),
            6 => self.phase_n::<T, 6>(x, p, with_lapse),
            7 => self.phase_n::<T, 7>(x, p, with_lapse),
            8 => self.phase_n::<T, 8>(x, p, with_lapse),
            _ => self.phase_dyn(x, p, with_lapse),
        }
    }

    /// `phase_n` for a count known only at run time (more than
    /// `WOODBURY_UNROLLED_HOLES`), with the cores on the heap.
    #[inline(never)]
    fn phase_dyn<T: Real>(&self, x: V3<T>, p: [T; 4], with_lapse: bool) -> (Phase<T>, T::Mask) {
        let n = self.holes.len();
        let mut cs = Vec::with_capacity(n);
        let mut f = Vec::with_capacity(n);
        let mut l = Vec::with_capacity(n);
        for k in 0..n {
            let c = self.core(k, x);
            f.push(c.f);
            l.push(c.l);
            cs.push(c);
        }
        let (v, gtt, ok) = if self.inverse.woodbury(n) {
            woodbury_dyn::<T>(&f, &l, p)
        } else {
            let (v, gtt) = lu4_raise(&metric_lanes(&f, &l), p, with_lapse);
            (v, gtt, T::ge(T::splat(1.0), T::splat(0.0)))
        };
        (self.phase_from_cores(&cs, v, gtt, with_lapse), ok)
    }

    /// The right-hand side for exactly N holes (closed form or Woodbury), for
    /// one ray or several in lockstep, and where the Woodbury pivot check held.
    #[inline(always)]
    pub(crate) fn phase_n<T: Real, const N: usize>(&self, x: V3<T>, p: [T; 4], with_lapse: bool) -> (Phase<T>, T::Mask) {
        // Loops, not `array::from_fn`: its closures are separate functions that
        // a caller compiled for AVX2 would not inline. `None` entries, not
        // default cores: only their tags are written before the loop fills them.
        let mut cs: [Option<HoleCore<T>>; N] = [None; N];
        let mut f = [T::default(); N];
        let mut l = [V3::default(); N];
        for k in 0..N {
            let c = self.core(k, x);
            f[k] = c.f;
            l[k] = c.l;
            cs[k] = Some(c);
        }
        let (v, gtt, ok) = if N == 1 {
            let (v, gtt) = raise_one(f[0], l[0], p);
            (v, gtt, T::ge(T::splat(1.0), T::splat(0.0)))
        } else if self.inverse.woodbury(N) {
            woodbury::<T, N>(f, l, p)
        } else {
            let (v, gtt) = lu4_raise(&metric_lanes(&f, &l), p, with_lapse);
            (v, gtt, T::ge(T::splat(1.0), T::splat(0.0)))
        };
        (self.phase_from_cores(cs.iter().flatten(), v, gtt, with_lapse), ok)
    }

    /// The right-hand side with the 4×4 LU of the metric, one ray (`ScalarLu`
    /// from four holes, and where Woodbury's small system is ill-conditioned).
    fn phase_lu(&self, x: V3<f64>, p: [f64; 4], with_lapse: bool) -> Phase<f64> {
        let n = self.holes.len();
        let eval = |cs: &[HoleCore<f64>]| {
            let g = metric_from_parts(cs.iter().map(|c| (c.f, c.l.glam())));
            let lu = Lu4::new(&g);
            let gtt = if with_lapse { lu.solve([1.0, 0.0, 0.0, 0.0])[0] } else { f64::NAN };
            self.phase_from_cores(cs, lu.solve(p), gtt, with_lapse)
        };
        if n <= 8 {
            let cs: [HoleCore<f64>; 8] = std::array::from_fn(|k| if k < n { self.core(k, x) } else { HoleCore::default() });
            eval(&cs[..n])
        } else {
            let cs: Vec<HoleCore<f64>> = (0..n).map(|k| self.core(k, x)).collect();
            eval(&cs)
        }
    }

    /// dp from the velocity v = g^{μν} p_ν, and the lapse from g^{tt}.
    #[inline(always)]
    fn phase_from_cores<'c, T: Real + 'c>(
        &self,
        cs: impl IntoIterator<Item = &'c HoleCore<T>>,
        v: [T; 4],
        gtt_inv: T,
        with_lapse: bool,
    ) -> Phase<T> {
        let vs = V3::new(v[1], v[2], v[3]);
        let zero = T::splat(0.0);
        let mut dp = V3::new(zero, zero, zero);
        for (h, c) in self.holes.iter().zip(cs) {
            dp = dp + h.world_vec(c.force(v[0], h.local_vec(vs)));
        }
        let nan = T::splat(f64::NAN);
        let lapse = if with_lapse { T::choose(gtt_inv.lt(zero), || T::splat(1.0) / (-gtt_inv).sqrt(), || nan) } else { nan };
        Phase { v, dp, lapse }
    }

    /// `phase_derivative` in the reference formulation: the Jacobian of l per
    /// hole and the general 4×4 solve (one hole: the exact inverse unless forced).
    pub fn phase_derivative_reference(&self, x: DVec3, p: [f64; 4], with_lapse: bool) -> PhaseDerivative {
        let terms = self.terms(x);
        let ts = terms.as_slice();
        let (v, gtt_inv) = if ts.len() == 1 && !self.force_general_inverse {
            let t = &ts[0];
            let lp = -p[0] + t.l.x * p[1] + t.l.y * p[2] + t.l.z * p[3];
            let c = t.f * lp;
            ([-p[0] + c, p[1] - c * t.l.x, p[2] - c * t.l.y, p[3] - c * t.l.z], -1.0 - t.f)
        } else {
            let g = metric_from_terms(ts);
            let lu = Lu4::new(&g);
            (lu.solve(p), if with_lapse { lu.solve([1.0, 0.0, 0.0, 0.0])[0] } else { f64::NAN })
        };
        let vs = DVec3::new(v[1], v[2], v[3]);
        let mut dp = DVec3::ZERO;
        for t in ts {
            // s = l_μ v^μ;  ½∂_i(f s²) with l fixed, plus f s (∂_i l)·v.
            let s = v[0] + t.l.dot(vs);
            dp += 0.5 * s * s * t.grad_f + t.f * s * (t.jac_l.transpose() * vs);
        }
        let lapse = if with_lapse && gtt_inv < 0.0 { 1.0 / (-gtt_inv).sqrt() } else { f64::NAN };
        PhaseDerivative { v, dp, lapse }
    }

    /// Coordinate acceleration a^μ = −Γ^μ_{αβ} v^α v^β at `x` (see
    /// `LocalGeometry::christoffel_acceleration`; with `force_general_inverse`
    /// the reference formulation with Jacobians and the 4×4 solve).
    pub fn christoffel_acceleration(&self, x: DVec3, v: [f64; 4]) -> [f64; 4] {
        if self.force_general_inverse {
            let terms = self.terms(x);
            let ts = terms.as_slice();
            return christoffel_reference(ts, &metric_from_terms(ts), v);
        }
        self.local_geometry(x).christoffel_acceleration(v)
    }

    /// The square of the smallest distance between the segment from `a`
    /// to `b` and any hole, in that hole's masses, for one segment or four
    /// lanes' (the same operations, so a lane's bits are the scalar's).
    /// Squared, with one division per hole: it runs after every step.
    #[inline(always)]
    pub fn chord_approach_squared<T: Real>(&self, a: V3<T>, b: V3<T>) -> T {
        let (zero, one) = (T::splat(0.0), T::splat(1.0));
        let ab = b - a;
        let len2 = ab.dot(ab);
        let has_length = len2.gt(zero);
        // The nearest so far as a distance² over a mass², compared across.
        let (mut d2_best, mut m2_best) = (T::splat(f64::INFINITY), one);
        for h in &self.holes {
            let p = V3::splat3(h.position);
            let t = T::select(has_length, ((p - a).dot(ab) / len2).max(zero).min(one), zero);
            let off = a + ab.scale(t) - p;
            let (d2, m2) = (off.dot(off), T::splat(h.mass * h.mass));
            let nearer = (d2 * m2_best).lt(d2_best * m2);
            (d2_best, m2_best) = (T::select(nearer, d2, d2_best), T::select(nearer, m2, m2_best));
        }
        d2_best / m2_best
    }

    /// Smallest Euclidean distance from `x` to a hole centre, and that hole's index.
    #[inline]
    pub fn nearest_hole(&self, x: DVec3) -> (f64, usize) {
        let mut best = (f64::INFINITY, 0);
        for (i, h) in self.holes.iter().enumerate() {
            let d2 = (x - h.position).length_squared();
            if d2 < best.0 {
                best = (d2, i);
            }
        }
        (best.0.sqrt(), best.1)
    }
}

/// The Christoffel contraction from hole terms with Jacobians and the 4×4 solve.
fn christoffel_reference(ts: &[HoleTerm], g: &Metric4, v: [f64; 4]) -> [f64; 4] {
    let vs = DVec3::new(v[1], v[2], v[3]);
    let mut w = [0.0; 4];
    for t in ts {
        let s = v[0] + t.l.dot(vs);
        let dl = t.jac_l * vs; // (v·∂) l
        let df = t.grad_f.dot(vs);
        let ds = dl.dot(vs);
        let grad_lv = t.jac_l.transpose() * vs; // ∂_ν (l·v) with v fixed
                                                // ν = t: l_t = 1, no t-derivatives.
        w[0] += df * s + t.f * ds;
        let wi = df * s * t.l + t.f * s * dl + t.f * ds * t.l - 0.5 * s * s * t.grad_f - t.f * s * grad_lv;
        w[1] += wi.x;
        w[2] += wi.y;
        w[3] += wi.z;
    }
    let sol = Lu4::new(g).solve(w);
    [-sol[0], -sol[1], -sol[2], -sol[3]]
}

/// A stack list of per-hole values (scenes rarely have more than a handful of holes).
struct SmallList<T: Copy + Default> {
    inline: [T; 8],
    len: usize,
    spill: Vec<T>,
}

impl<T: Copy + Default> Default for SmallList<T> {
    fn default() -> Self {
        SmallList { inline: [T::default(); 8], len: 0, spill: Vec::new() }
    }
}

impl<T: Copy + Default> SmallList<T> {
    #[inline]
    fn push(&mut self, t: T) {
        if self.len < 8 {
            self.inline[self.len] = t;
        } else {
            if self.spill.is_empty() {
                self.spill.extend_from_slice(&self.inline);
            }
            self.spill.push(t);
        }
        self.len += 1;
    }
    #[inline]
    fn as_slice(&self) -> &[T] {
        if self.len > 8 {
            &self.spill
        } else {
            &self.inline[..self.len]
        }
    }
}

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

    /// Hole-local vector → world vector.
    #[inline]
    pub fn vec_to_world(&self, v: DVec3) -> DVec3 {
        if self.axis_aligned {
            v
        } else {
            self.frame * v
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
        HoleTerm {
            f: t.f,
            grad_f: r * t.grad_f,
            l: r * t.l,
            jac_l: r * t.jac_l * r.transpose(),
            r: t.r,
        }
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

/// One hole's contribution at a point: f, ∇f, the spatial part of l (l_t = 1),
/// its Jacobian (column j = ∂l/∂x_j) and the Kerr–Schild radius.
#[derive(Clone, Copy, Debug)]
pub struct HoleTerm {
    pub f: f64,
    pub grad_f: DVec3,
    pub l: DVec3,
    pub jac_l: DMat3,
    pub r: f64,
}

/// Kerr–Schild quantities of one hole in its own frame (spin along +z), with
/// analytic first derivatives.
///
/// r² = κ + √(κ² + a² z²), κ = (ρ² − a²)/2 avoids the cancellation of the
/// textbook form. Differentiating r⁴ − (ρ² − a²) r² − a² z² = 0 gives
/// ∂r/∂x = r³x/Q, ∂r/∂y = r³y/Q, ∂r/∂z = r z (r² + a²)/Q with Q = r⁴ + a² z².
#[inline]
pub fn kerr_term_local(m: f64, a: f64, p: DVec3) -> HoleTerm {
    let (x, y, z) = (p.x, p.y, p.z);
    let a2 = a * a;
    let rho2 = x * x + y * y + z * z;
    let kappa = 0.5 * (rho2 - a2);
    let r2 = if kappa >= 0.0 {
        kappa + (kappa * kappa + a2 * z * z).sqrt()
    } else {
        // Inside the ring's disc: the same root, written without cancellation.
        a2 * z * z / ((kappa * kappa + a2 * z * z).sqrt() - kappa)
    };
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

/// The metric g_{μν} as a 4×4 array (index 0 = t).
pub type Metric4 = [[f64; 4]; 4];

/// The superposed spacetime.
#[derive(Clone, Debug)]
pub struct Spacetime {
    pub holes: Vec<KerrHole>,
    /// Use the general 4×4 solve even for one hole (tests compare the two paths).
    pub force_general_inverse: bool,
}

/// Everything an integrator needs at one point for one momentum.
#[derive(Clone, Copy, Debug)]
pub struct PhaseDerivative {
    /// Contravariant velocity v^μ = g^{μν} p_ν (dx^μ/dλ).
    pub v: [f64; 4],
    /// dp_i/dλ.
    pub dp: DVec3,
    /// Lapse α = 1/√(−g^{tt}) of the normal observer, for the photon's energy
    /// α|v^t|; NaN unless asked for (it costs a second solve with several holes).
    pub lapse: f64,
}

impl Spacetime {
    pub fn new(holes: Vec<KerrHole>) -> Self {
        Spacetime { holes, force_general_inverse: false }
    }

    /// Per-hole terms at `x` (small, stack-allocated for up to 8 holes).
    #[inline]
    fn terms(&self, x: DVec3) -> TermList {
        let mut list = TermList::default();
        for h in &self.holes {
            list.push(h.term(x));
        }
        list
    }

    /// g_{μν} at `x`.
    pub fn metric(&self, x: DVec3) -> Metric4 {
        metric_from_terms(self.terms(x).as_slice())
    }

    /// g^{μν} p_ν, dp_i/dλ and (`with_lapse`) the lapse at (x, p), p = (p_t, p_x, p_y, p_z).
    #[inline]
    pub fn phase_derivative(&self, x: DVec3, p: [f64; 4], with_lapse: bool) -> PhaseDerivative {
        let terms = self.terms(x);
        let ts = terms.as_slice();
        let (v, gtt_inv) = if ts.len() == 1 && !self.force_general_inverse {
            // Exact Kerr–Schild inverse: g^{μν} = η^{μν} − f l^μ l^ν, l^μ = (−1, l).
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

    /// Coordinate acceleration a^μ = −Γ^μ_{αβ} v^α v^β (the paper's form of the
    /// geodesic equation), from g a = −w with
    /// w_ν = ∂_α g_{νβ} v^α v^β − ½ ∂_ν g_{αβ} v^α v^β.
    pub fn christoffel_acceleration(&self, x: DVec3, v: [f64; 4]) -> [f64; 4] {
        let terms = self.terms(x);
        let ts = terms.as_slice();
        self.christoffel_from_terms(ts, &metric_from_terms(ts), v)
    }

    /// One evaluation of the paper's Euler step at x for the unit spatial
    /// direction `dir`: the past-directed v^t from the null condition and the
    /// acceleration, sharing a single evaluation of the hole terms.
    pub fn euler_kinematics(&self, x: DVec3, dir: DVec3) -> Option<(f64, [f64; 4])> {
        let terms = self.terms(x);
        let ts = terms.as_slice();
        let g = metric_from_terms(ts);
        let vt = crate::geodesic::past_directed_vt(&g, dir)?;
        Some((vt, self.christoffel_from_terms(ts, &g, [vt, dir.x, dir.y, dir.z])))
    }

    fn christoffel_from_terms(&self, ts: &[HoleTerm], g: &Metric4, v: [f64; 4]) -> [f64; 4] {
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
        let sol = if ts.len() == 1 && !self.force_general_inverse {
            let t = &ts[0];
            let lw = -w[0] + t.l.dot(DVec3::new(w[1], w[2], w[3]));
            let c = t.f * lw;
            [-w[0] + c, w[1] - c * t.l.x, w[2] - c * t.l.y, w[3] - c * t.l.z]
        } else {
            Lu4::new(g).solve(w)
        };
        [-sol[0], -sol[1], -sol[2], -sol[3]]
    }

    /// Smallest Euclidean distance from `x` to a hole centre, and that hole's index.
    #[inline]
    pub fn nearest_hole(&self, x: DVec3) -> (f64, usize) {
        let mut best = (f64::INFINITY, 0);
        for (i, h) in self.holes.iter().enumerate() {
            let d = (x - h.position).length();
            if d < best.0 {
                best = (d, i);
            }
        }
        best
    }
}

/// g_{μν} assembled from the hole terms.
#[inline]
pub fn metric_from_terms(ts: &[HoleTerm]) -> Metric4 {
    let mut g = [[0.0; 4]; 4];
    g[0][0] = -1.0;
    g[1][1] = 1.0;
    g[2][2] = 1.0;
    g[3][3] = 1.0;
    for t in ts {
        let l = [1.0, t.l.x, t.l.y, t.l.z];
        for i in 0..4 {
            for j in i..4 {
                g[i][j] += t.f * l[i] * l[j];
            }
        }
    }
    for i in 0..4 {
        for j in 0..i {
            g[i][j] = g[j][i];
        }
    }
    g
}

/// The stack list of hole terms (scenes rarely have more than a handful of holes).
struct TermList {
    inline: [HoleTerm; 8],
    len: usize,
    spill: Vec<HoleTerm>,
}

const ZERO_TERM: HoleTerm =
    HoleTerm { f: 0.0, grad_f: DVec3::ZERO, l: DVec3::ZERO, jac_l: DMat3::ZERO, r: 0.0 };

impl Default for TermList {
    fn default() -> Self {
        TermList { inline: [ZERO_TERM; 8], len: 0, spill: Vec::new() }
    }
}

impl TermList {
    #[inline]
    fn push(&mut self, t: HoleTerm) {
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
    fn as_slice(&self) -> &[HoleTerm] {
        if self.len > 8 {
            &self.spill
        } else {
            &self.inline[..self.len]
        }
    }
}

/// LU factorisation with partial pivoting of a 4×4 matrix.
pub struct Lu4 {
    lu: [[f64; 4]; 4],
    perm: [usize; 4],
}

impl Lu4 {
    pub fn new(a: &Metric4) -> Self {
        let mut lu = *a;
        let mut perm = [0, 1, 2, 3];
        for k in 0..4 {
            let mut piv = k;
            for i in k + 1..4 {
                if lu[i][k].abs() > lu[piv][k].abs() {
                    piv = i;
                }
            }
            lu.swap(k, piv);
            perm.swap(k, piv);
            let d = lu[k][k];
            for i in k + 1..4 {
                let m = lu[i][k] / d;
                lu[i][k] = m;
                for j in k + 1..4 {
                    lu[i][j] -= m * lu[k][j];
                }
            }
        }
        Lu4 { lu, perm }
    }

    pub fn solve(&self, b: [f64; 4]) -> [f64; 4] {
        let mut y = [0.0; 4];
        for i in 0..4 {
            let mut s = b[self.perm[i]];
            for j in 0..i {
                s -= self.lu[i][j] * y[j];
            }
            y[i] = s;
        }
        for i in (0..4).rev() {
            let mut s = y[i];
            for j in i + 1..4 {
                s -= self.lu[i][j] * y[j];
            }
            y[i] = s / self.lu[i][i];
        }
        y
    }
}

//! The metric algebra of a Kerr–Schild spacetime at one point, with no notion
//! of holes, rays or integrators: the 4×4 metric built from the hole terms,
//! lowering and raising an index, and the past-directed null vector along a
//! spatial direction.
//!
//! The superposed metric is a rank-N update of Minkowski,
//!
//!   g = η + L F Lᵀ,   L = [l_1 … l_N] (4×N, l_t = 1),  F = diag(f_k),
//!
//! so by Woodbury (η⁻¹ = η)
//!
//!   g⁻¹ = η − η L (F⁻¹ + Lᵀ η L)⁻¹ Lᵀ η,
//!
//! which needs an N×N solve instead of a general 4×4 one. Each l_k is null for
//! η (l_k·η l_k = 0), so the small system has a unit diagonal once multiplied
//! by F. For one hole it is the closed form g^{μν} = η^{μν} − f l^μ l^ν.

use glam::{DMat3, DVec3};

/// The metric g_{μν} as a 4×4 array (index 0 = t).
pub type Metric4 = [[f64; 4]; 4];

/// One hole's contribution at a point: f, ∇f, the spatial part of l (l_t = 1),
/// its Jacobian (column j = ∂l/∂x_j) and the Kerr–Schild radius.
#[derive(Clone, Copy, Debug, Default)]
pub struct HoleTerm {
    pub f: f64,
    pub grad_f: DVec3,
    pub l: DVec3,
    pub jac_l: DMat3,
    pub r: f64,
}

/// g_{μν} = η_{μν} + Σ_k f_k l_μ l_ν assembled from the hole terms.
#[inline]
pub fn metric_from_terms(ts: &[HoleTerm]) -> Metric4 {
    metric_from_parts(ts.iter().map(|t| (t.f, t.l)))
}

/// g_{μν} from (f_k, spatial l_k) pairs.
#[inline]
pub fn metric_from_parts(parts: impl Iterator<Item = (f64, DVec3)>) -> Metric4 {
    let mut g = [[0.0; 4]; 4];
    g[0][0] = -1.0;
    g[1][1] = 1.0;
    g[2][2] = 1.0;
    g[3][3] = 1.0;
    for (f, l) in parts {
        let l = [1.0, l.x, l.y, l.z];
        for i in 0..4 {
            for j in i..4 {
                g[i][j] += f * l[i] * l[j];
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

/// Lower an index: p_μ = g_{μν} v^ν.
pub fn lower(g: &Metric4, v: [f64; 4]) -> [f64; 4] {
    let mut p = [0.0; 4];
    for mu in 0..4 {
        for nu in 0..4 {
            p[mu] += g[mu][nu] * v[nu];
        }
    }
    p
}

/// The past-directed root v^t < 0 of g_{μν} v^μ v^ν = 0 with v^i = `dir`.
///
/// Outside ergoregions exactly one root is negative. Inside one both roots can
/// share a sign; we take the past-directed root of smaller magnitude, and
/// report None where no past-directed null vector has this spatial direction.
pub fn past_directed_vt(g: &Metric4, dir: DVec3) -> Option<f64> {
    let d = [dir.x, dir.y, dir.z];
    let a = g[0][0];
    let mut b = 0.0;
    let mut c = 0.0;
    for i in 0..3 {
        b += 2.0 * g[0][i + 1] * d[i];
        for j in 0..3 {
            c += g[i + 1][j + 1] * d[i] * d[j];
        }
    }
    let disc = b * b - 4.0 * a * c;
    if !(disc >= 0.0) {
        return None;
    }
    let sq = disc.sqrt();
    // Numerically stable pair of roots.
    let q = -0.5 * (b + b.signum() * sq);
    let roots = if a.abs() < 1e-300 { [-c / b, f64::NAN] } else { [q / a, if q != 0.0 { c / q } else { f64::NAN }] };
    let mut best: Option<f64> = None;
    for r in roots {
        if r < 0.0 && r.is_finite() && best.is_none_or(|b: f64| r.abs() < b.abs()) {
            best = Some(r);
        }
    }
    best
}

/// The covariant momentum p_μ = g_{μν} v^ν of the past-directed null vector
/// with spatial part `dir`: `past_directed_vt`, then `lower`.
pub fn null_momentum(g: &Metric4, dir: DVec3) -> Option<[f64; 4]> {
    let vt = past_directed_vt(g, dir)?;
    Some(lower(g, [vt, dir.x, dir.y, dir.z]))
}

/// Most holes for which `kerr_schild_raise` is used. From four holes on,
/// assembling g (30 FLOP per hole) and factoring it 4×4 costs as much as the
/// N×N elimination or less (L has rank ≤ 4, so the small system grows
/// without carrying more information).
pub const WOODBURY_MAX_HOLES: usize = 3;

/// Smallest pivot, relative to the largest entry of its row, that the N×N
/// elimination accepts. Round-off in the solve grows like the inverse of this
/// ratio, so 1e-4 keeps it near 1e-12; below it the caller falls back to `Lu4`.
pub const WOODBURY_MIN_PIVOT: f64 = 1e-4;

/// v^μ = g^{μν} p_ν by Woodbury for g = η + Σ_k f_k l_k l_kᵀ, and with
/// `want_gtt` also g^{tt} (NaN otherwise). `f` and `l` (spatial parts, l_t = 1)
/// hold at most `WOODBURY_MAX_HOLES` entries.
///
/// With M = I + F Lᵀ η L (M_jj = 1 because l_j is null, M_jk = f_j (l_j·l_k − 1))
/// and y = M⁻¹ F Lᵀ η p, v = η p − η L y, i.e. v^t = −p_t + Σ y_k and
/// v^i = p_i − Σ y_k l_k^i. For g^{tt} take p = e_t: Lᵀ η e_t = −1.
/// None where a pivot falls below `WOODBURY_MIN_PIVOT`: det g = −det M, so
/// that happens only near points where g itself degenerates (inside horizons),
/// and a backward-stable 4×4 LU is the right tool there.
#[inline(always)]
pub fn kerr_schild_raise(f: &[f64], l: &[DVec3], p: [f64; 4], want_gtt: bool) -> Option<([f64; 4], f64)> {
    const N: usize = WOODBURY_MAX_HOLES;
    let n = f.len();
    debug_assert!(n == l.len() && n <= N);
    // Two right-hand sides: F Lᵀ η p and F Lᵀ η e_t.
    let mut m = [[0.0; N]; N];
    let mut b = [[0.0; 2]; N];
    let ps = DVec3::new(p[1], p[2], p[3]);
    for j in 0..n {
        for k in 0..n {
            m[j][k] = if j == k { 1.0 } else { f[j] * (l[j].dot(l[k]) - 1.0) };
        }
        b[j] = [f[j] * (l[j].dot(ps) - p[0]), -f[j]];
    }
    // Gaussian elimination with partial pivoting, pivots checked against the
    // row scale (the largest entry, ≥ 1 from the unit diagonal).
    let mut scale = [0.0; N];
    for j in 0..n {
        scale[j] = m[j][..n].iter().fold(0.0f64, |s, x| s.max(x.abs()));
    }
    for c in 0..n {
        let mut piv = c;
        for i in c + 1..n {
            if m[i][c].abs() > m[piv][c].abs() {
                piv = i;
            }
        }
        m.swap(c, piv);
        b.swap(c, piv);
        scale.swap(c, piv);
        let d = m[c][c];
        if !(d.abs() >= WOODBURY_MIN_PIVOT * scale[c]) {
            return None;
        }
        for i in c + 1..n {
            let q = m[i][c] / d;
            for k in c + 1..n {
                m[i][k] -= q * m[c][k];
            }
            b[i][0] -= q * b[c][0];
            b[i][1] -= q * b[c][1];
        }
    }
    let mut y = [[0.0; 2]; N];
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s[0] -= m[i][k] * y[k][0];
            s[1] -= m[i][k] * y[k][1];
        }
        y[i] = [s[0] / m[i][i], s[1] / m[i][i]];
    }
    let mut v = [-p[0], p[1], p[2], p[3]];
    let mut gtt = -1.0;
    for k in 0..n {
        v[0] += y[k][0];
        v[1] -= y[k][0] * l[k].x;
        v[2] -= y[k][0] * l[k].y;
        v[3] -= y[k][0] * l[k].z;
        gtt += y[k][1];
    }
    Some((v, if want_gtt { gtt } else { f64::NAN }))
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

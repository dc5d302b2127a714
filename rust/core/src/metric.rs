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
//! The elimination costs ∝ N³ while assembling g costs ∝ N and its 4×4 LU is
//! fixed, so from four holes the renderer factors g instead (`lu4_raise`, on
//! lanes with `Lu4`'s bits; which one a spacetime uses is `Spacetime::inverse`).

use glam::{DMat3, DVec3};

use crate::lanes::{Real, V3};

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

/// `metric_from_parts` for one ray or several: the same operations in the
/// same order, so a lane holds the bits the scalar function computes.
#[inline(always)]
pub fn metric_lanes<T: Real>(f: &[T], l: &[V3<T>]) -> [[T; 4]; 4] {
    let (zero, one) = (T::splat(0.0), T::splat(1.0));
    let mut g = [[zero; 4]; 4];
    g[0][0] = -one;
    g[1][1] = one;
    g[2][2] = one;
    g[3][3] = one;
    for (&f, l) in f.iter().zip(l) {
        let l = [one, l.x, l.y, l.z];
        for i in 0..4 {
            for j in i..4 {
                g[i][j] = g[i][j] + f * l[i] * l[j];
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

/// Hole counts up to which `woodbury` (and the right-hand side around it) is
/// instantiated for the exact count, so its loops unroll; more holes take
/// `woodbury_dyn`, the same operations on heap buffers.
pub const WOODBURY_UNROLLED_HOLES: usize = 8;

/// Smallest pivot, relative to the largest entry of its row, that the N×N
/// elimination accepts. Round-off in the solve grows like the inverse of this
/// ratio, so 1e-4 keeps it near 1e-12; below it the caller falls back to `Lu4`.
pub const WOODBURY_MIN_PIVOT: f64 = 1e-4;

/// v^μ = g^{μν} p_ν by Woodbury for g = η + Σ_k f_k l_k l_kᵀ, and with
/// `want_gtt` also g^{tt} (NaN otherwise), for any number of holes. `f` and
/// `l` (spatial parts, l_t = 1) hold one entry per hole. None where a pivot
/// check of `woodbury` fails.
pub fn kerr_schild_raise(f: &[f64], l: &[DVec3], p: [f64; 4], want_gtt: bool) -> Option<([f64; 4], f64)> {
    fn solve<const N: usize>(f: &[f64], l: &[DVec3], p: [f64; 4]) -> ([f64; 4], f64, bool) {
        woodbury::<f64, N>(std::array::from_fn(|k| f[k]), std::array::from_fn(|k| V3::from_glam(l[k])), p)
    }
    assert!(f.len() == l.len());
    let (v, gtt, ok) = match f.len() {
        0 => return Some(([-p[0], p[1], p[2], p[3]], -1.0)),
        1 => solve::<1>(f, l, p),
        2 => solve::<2>(f, l, p),
        3 => solve::<3>(f, l, p),
        4 => solve::<4>(f, l, p),
        5 => solve::<5>(f, l, p),
        6 => solve::<6>(f, l, p),
        7 => solve::<7>(f, l, p),
        8 => solve::<8>(f, l, p),
        _ => woodbury_dyn::<f64>(f, &l.iter().map(|&v| V3::from_glam(v)).collect::<Vec<_>>(), p),
    };
    ok.then_some((v, if want_gtt { gtt } else { f64::NAN }))
}

/// Woodbury for N holes, for one ray or several in lockstep: (v, g^{tt}, ok).
///
/// With M = I + F Lᵀ η L (M_jj = 1 because l_j is null, M_jk = f_j (l_j·l_k − 1))
/// and y = M⁻¹ F Lᵀ η p, v = η p − η L y, i.e. v^t = −p_t + Σ y_k and
/// v^i = p_i − Σ y_k l_k^i. For g^{tt} take p = e_t: Lᵀ η e_t = −1.
/// `ok` is false where a pivot falls below `WOODBURY_MIN_PIVOT` times its
/// row's largest entry: det g = −det M, so that happens only near points where
/// g itself degenerates (inside horizons), and a backward-stable 4×4 LU is the
/// right tool there. Partial pivoting swaps a row up as soon as it beats the
/// pivot candidate (the same pivot as taking the row maximum first).
#[inline(always)]
pub fn woodbury<T: Real, const N: usize>(f: [T; N], l: [V3<T>; N], p: [T; 4]) -> ([T; 4], T, T::Mask) {
    let mut m = [[T::splat(1.0); N]; N];
    let mut rows = [WoodburyRow::new(); N];
    woodbury_in(&f, &l, p, m.as_flattened_mut(), &mut rows)
}

/// `woodbury` for a hole count known only at run time, on heap buffers: the
/// same code ([`woodbury_in`]), so it gives `woodbury::<T, N>`'s bits.
pub fn woodbury_dyn<T: Real>(f: &[T], l: &[V3<T>], p: [T; 4]) -> ([T; 4], T, T::Mask) {
    let n = f.len();
    woodbury_in(f, l, p, &mut vec![T::splat(1.0); n * n], &mut vec![WoodburyRow::new(); n])
}

/// What Woodbury's elimination keeps per row of M besides the row itself.
#[derive(Clone, Copy)]
struct WoodburyRow<T> {
    /// The two right-hand sides' entries.
    rhs: [T; 2],
    /// The row's largest off-diagonal entry (the diagonal is 1).
    scale: T,
    inv_pivot: T,
    /// The two solutions' entries.
    y: [T; 2],
}

impl<T: Real> WoodburyRow<T> {
    fn new() -> Self {
        let one = T::splat(1.0);
        WoodburyRow { rhs: [one; 2], scale: one, inv_pivot: one, y: [one; 2] }
    }
}

/// Woodbury's elimination for n = `f.len()` holes in the caller's buffers:
/// `m` (n × n, row j at `m[j * n..]`) and `rows` (n). Inlined into
/// `woodbury::<T, N>`, where n is a constant and the loops unroll.
#[inline(always)]
fn woodbury_in<T: Real>(f: &[T], l: &[V3<T>], p: [T; 4], m: &mut [T], rows: &mut [WoodburyRow<T>]) -> ([T; 4], T, T::Mask) {
    let n = f.len();
    let one = T::splat(1.0);
    // Two right-hand sides: F Lᵀ η p and F Lᵀ η e_t.
    let ps = V3::new(p[1], p[2], p[3]);
    for j in 0..n {
        for k in 0..n {
            if j != k {
                m[j * n + k] = f[j] * (l[j].dot(l[k]) - one);
                rows[j].scale = rows[j].scale.max(m[j * n + k].abs());
            }
        }
        rows[j].rhs = [f[j] * (l[j].dot(ps) - p[0]), -f[j]];
    }
    let mut ok = T::ge(one, T::splat(0.0));
    for c in 0..n {
        for i in c + 1..n {
            let swap = m[i * n + c].abs().gt(m[c * n + c].abs());
            for k in 0..n {
                let (u, w) = (m[c * n + k], m[i * n + k]);
                m[c * n + k] = T::select(swap, w, u);
                m[i * n + k] = T::select(swap, u, w);
            }
            let (u, w) = (rows[c], rows[i]);
            rows[c].rhs = [T::select(swap, w.rhs[0], u.rhs[0]), T::select(swap, w.rhs[1], u.rhs[1])];
            rows[i].rhs = [T::select(swap, u.rhs[0], w.rhs[0]), T::select(swap, u.rhs[1], w.rhs[1])];
            rows[c].scale = T::select(swap, w.scale, u.scale);
            rows[i].scale = T::select(swap, u.scale, w.scale);
        }
        let d = m[c * n + c];
        ok = T::and(ok, d.abs().ge(T::splat(WOODBURY_MIN_PIVOT) * rows[c].scale));
        rows[c].inv_pivot = one / d;
        for i in c + 1..n {
            let q = m[i * n + c] * rows[c].inv_pivot;
            for k in c + 1..n {
                m[i * n + k] = m[i * n + k] - q * m[c * n + k];
            }
            let rc = rows[c].rhs;
            rows[i].rhs = [rows[i].rhs[0] - q * rc[0], rows[i].rhs[1] - q * rc[1]];
        }
    }
    for i in (0..n).rev() {
        let mut s = rows[i].rhs;
        for k in i + 1..n {
            s[0] = s[0] - m[i * n + k] * rows[k].y[0];
            s[1] = s[1] - m[i * n + k] * rows[k].y[1];
        }
        rows[i].y = [s[0] * rows[i].inv_pivot, s[1] * rows[i].inv_pivot];
    }
    let mut v = [-p[0], p[1], p[2], p[3]];
    let mut gtt = -one;
    for (row, lk) in rows.iter().zip(l) {
        v[0] = v[0] + row.y[0];
        v[1] = v[1] - row.y[0] * lk.x;
        v[2] = v[2] - row.y[0] * lk.y;
        v[3] = v[3] - row.y[0] * lk.z;
        gtt = gtt + row.y[1];
    }
    (v, gtt, ok)
}

/// g⁻¹p and, with `want_gtt`, g^{tt} (NaN otherwise) by `Lu4`'s
/// factorisation and solve, for one ray or several in lockstep: the same
/// pivots (the first row of largest magnitude) and the same operations in
/// the same order, so each lane holds `Lu4`'s bits. A lane's row exchange is
/// a selection: the pivot's row index is carried as a number and each
/// candidate row swaps where it matches.
#[inline(always)]
pub fn lu4_raise<T: Real>(g: &[[T; 4]; 4], p: [T; 4], want_gtt: bool) -> ([T; 4], T) {
    let (zero, one, half) = (T::splat(0.0), T::splat(1.0), T::splat(0.5));
    let mut lu = *g;
    // Right-hand sides carried through the row exchanges: p and e_t.
    let mut rhs = [[p[0], one], [p[1], zero], [p[2], zero], [p[3], zero]];
    for k in 0..4 {
        let mut best = lu[k][k].abs();
        let mut piv = T::splat(k as f64);
        for (i, row) in lu.iter().enumerate().skip(k + 1) {
            let beat = row[k].abs().gt(best);
            best = T::select(beat, row[k].abs(), best);
            piv = T::select(beat, T::splat(i as f64), piv);
        }
        for i in k + 1..4 {
            let at = T::splat(i as f64);
            let swap = T::and(piv.gt(at - half), piv.lt(at + half));
            for j in 0..4 {
                let (u, w) = (lu[k][j], lu[i][j]);
                lu[k][j] = T::select(swap, w, u);
                lu[i][j] = T::select(swap, u, w);
            }
            for j in 0..2 {
                let (u, w) = (rhs[k][j], rhs[i][j]);
                rhs[k][j] = T::select(swap, w, u);
                rhs[i][j] = T::select(swap, u, w);
            }
        }
        let d = lu[k][k];
        for i in k + 1..4 {
            let m = lu[i][k] / d;
            lu[i][k] = m;
            for j in k + 1..4 {
                lu[i][j] = lu[i][j] - m * lu[k][j];
            }
        }
    }
    (lu_solve(&lu, &rhs, 0), if want_gtt { lu_solve(&lu, &rhs, 1)[0] } else { T::splat(f64::NAN) })
}

/// Forward and back substitution of `Lu4::solve` for right-hand side `c`.
/// A function, not a closure: a caller compiled for AVX2 inlines it.
#[inline(always)]
fn lu_solve<T: Real>(lu: &[[T; 4]; 4], rhs: &[[T; 2]; 4], c: usize) -> [T; 4] {
    let mut y = [T::splat(0.0); 4];
    for i in 0..4 {
        let mut s = rhs[i][c];
        for j in 0..i {
            s = s - lu[i][j] * y[j];
        }
        y[i] = s;
    }
    for i in (0..4).rev() {
        let mut s = y[i];
        for j in i + 1..4 {
            s = s - lu[i][j] * y[j];
        }
        y[i] = s / lu[i][i];
    }
    y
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

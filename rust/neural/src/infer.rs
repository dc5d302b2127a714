//! Plain-Rust f32 inference of a field on the CPU: the function
//! `FieldNet::forward` computes (matched to tch in the tests), with the
//! weights read once from the VarStore.
//!
//! At rendering sizes a tch call spends most of its time outside the layers'
//! multiply–adds: dozens of operations per call, each allocating a tensor
//! the size of the batch and passing over memory once. Here a call walks its
//! samples in blocks that stay in cache, runs each layer as one `sgemm`
//! (matrixmultiply: AVX2/FMA kernels picked at run time), and needs no lock
//! (plain data is `Sync`), so the film's threads run their network calls side
//! by side instead of one at a time.

use matrixmultiply::sgemm;
use multiversion::multiversion;
use rayon::prelude::*;

/// Samples per block: a block's hidden states (samples × width) stay in L2.
const BLOCK_SAMPLES: usize = 256;

/// One linear layer as tch stores it: weights [out, in] row-major, bias [out].
pub struct Dense {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub inputs: usize,
    pub outputs: usize,
}

impl Dense {
    /// `y` (n × outputs) = `x` (n × inputs) · wᵀ + b.
    fn apply(&self, x: &[f32], y: &mut [f32], n: usize) {
        for row in y.chunks_exact_mut(self.outputs) {
            row.copy_from_slice(&self.b);
        }
        // Safety: the slices hold n × inputs, outputs × inputs and n × outputs
        // values, laid out by the strides given.
        unsafe {
            sgemm(
                n,
                self.inputs,
                self.outputs,
                1.0,
                x.as_ptr(),
                self.inputs as isize,
                1,
                self.w.as_ptr(),
                1,
                self.inputs as isize,
                1.0,
                y.as_mut_ptr(),
                self.outputs as isize,
                1,
            );
        }
    }
}

/// A field's network and the fixed parts of its function (see `network`).
pub struct HostNet {
    pub first: Dense,
    pub tau_weight: Vec<f32>,
    pub blocks: Vec<(Dense, Dense)>,
    pub out: Dense,
    pub frequencies: usize,
    pub center: [f32; 3],
    pub scale: f32,
    pub tau_scale: f32,
    /// Weak-field prior: (centre, mass, b_min²) per hole; empty: none.
    pub prior: Vec<([f32; 3], f32, f32)>,
    /// Hole frame: (spin, pull) in world axes.
    pub frame: Option<([f32; 3], [f32; 3])>,
}

type V3 = [f32; 3];

fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn scaled(a: V3, s: f32) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// softplus(x) = ln(1 + eˣ) = max(x, 0) + ln(1 + e^−|x|), branch-free so the
/// loop vectorises (AVX-512 where there is one: 16 lanes): e^−|x| as Cephes' expf (2ⁿ·polynomial), ln(1 + u) for
/// u ∈ (0, 1] as 2 atanh(u / (2 + u)), whose series in s = u/(2 + u) ≤ 1/3
/// converges to 1e-9 in nine terms. Off by e^−40 beyond |x| = 40; NaN stays NaN.
#[inline(always)]
fn softplus(x: f32) -> f32 {
    // Below −40, e^a stays clear of subnormals (slow on x86) for s² below.
    let a = (-x.abs()).max(-40.0);
    // e^a = 2ⁿ e^r, n = round(a / ln 2) by adding 1.5·2²³: the sum's low
    // mantissa bits are n itself (integer operations only, so it vectorises).
    const MAGIC: f32 = 12_582_912.0;
    let t = a * std::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC;
    let two_n = f32::from_bits((((t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32) + 127) << 23) as u32);
    let r = a - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_2e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let e = (p * r * r + r + 1.0) * two_n;
    let s = e / (2.0 + e);
    let s2 = s * s;
    let mut q = 1.0 / 17.0;
    for c in [1.0 / 15.0, 1.0 / 13.0, 1.0 / 11.0, 1.0 / 9.0, 1.0 / 7.0, 1.0 / 5.0, 1.0 / 3.0, 1.0] {
        q = q * s2 + c;
    }
    let y = x.max(0.0) + 2.0 * s * q;
    if x.is_nan() {
        x
    } else {
        y
    }
}

/// softplus of every element, in place.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx+avx2+fma", "x86_64+avx+avx2+fma", "aarch64+neon"))]
pub fn softplus_all(xs: &mut [f32]) {
    for x in xs {
        *x = softplus(*x);
    }
}

/// `into` = softplus(`from`), element by element.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx+avx2+fma", "x86_64+avx+avx2+fma", "aarch64+neon"))]
fn softplus_into(from: &[f32], into: &mut [f32]) {
    for (y, &x) in into.iter_mut().zip(from) {
        *y = softplus(x);
    }
}

impl HostNet {
    /// Scalars per ray that are Fourier-encoded: 9 in the hole frame, 6 otherwise.
    fn scalars(&self) -> usize {
        if self.frame.is_some() {
            9
        } else {
            6
        }
    }

    /// Positions for rays (p, d) at their τs (k per ray): 3 values per τ, row
    /// by row, as `FieldNet::positions`.
    pub fn positions(&self, starts: &[[f32; 6]], taus: &[f32], k: usize) -> Vec<f32> {
        if starts.is_empty() || k == 0 || taus.len() != starts.len() * k {
            return Vec::new();
        }
        let mut out = vec![0f32; 3 * taus.len()];
        let per = (BLOCK_SAMPLES / k).max(1);
        out.par_chunks_mut(3 * k * per)
            .zip(starts.par_chunks(per))
            .zip(taus.par_chunks(k * per))
            .for_each(|((o, s), t)| self.block(s, t, k, o));
        out
    }

    /// The encoded inputs of one ray (`FieldNet::encode` of its scalars) and,
    /// in the hole frame, the frame's axes as rows.
    fn features(&self, p: V3, d: V3, feats: &mut [f32]) -> Option<[V3; 3]> {
        let pn = scaled(sub(p, self.center), 1.0 / self.scale);
        let mut scalars = [0f32; 9];
        let axes = match self.frame {
            Some((spin, pull)) => {
                let r = dot(pn, pn).sqrt().max(1e-9);
                let e1 = scaled(pn, 1.0 / r);
                let along = dot(d, e1);
                let helper = if e1[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
                let fixed = sub(helper, scaled(e1, dot(helper, e1)));
                let perp = sub(d, scaled(e1, along));
                let perp = if dot(perp, perp) > 1e-6 { perp } else { fixed };
                let e2 = scaled(perp, 1.0 / dot(perp, perp).sqrt());
                let e3 = cross(e1, e2);
                scalars = [r, along, dot(d, e2), dot(spin, e1), dot(spin, e2), dot(spin, e3), dot(pull, e1), dot(pull, e2), dot(pull, e3)];
                Some([e1, e2, e3])
            }
            None => {
                scalars[..3].copy_from_slice(&pn);
                scalars[3..6].copy_from_slice(&d);
                None
            }
        };
        // Encoded as tch does: each group of scalars (all 9 in the frame; p,
        // then d, in world axes) as [x, sin 2⁰πx, cos 2⁰πx, sin 2¹πx, …].
        let groups: &[&[f32]] = if axes.is_some() { &[&scalars] } else { &[&scalars[..3], &scalars[3..6]] };
        let mut at = 0;
        for &xs in groups {
            feats[at..at + xs.len()].copy_from_slice(xs);
            at += xs.len();
            for f in 0..self.frequencies {
                let w = (std::f64::consts::PI * (1u64 << f) as f64) as f32;
                for (i, &x) in xs.iter().enumerate() {
                    let (s, c) = (x * w).sin_cos();
                    feats[at + i] = s;
                    feats[at + xs.len() + i] = c;
                }
                at += 2 * xs.len();
            }
        }
        axes
    }

    /// One block of rays: `o` gets 3 values per sample.
    fn block(&self, starts: &[[f32; 6]], taus: &[f32], k: usize, o: &mut [f32]) {
        let n = starts.len();
        let m = n * k;
        let w = self.first.outputs;
        let enc = self.first.inputs;
        debug_assert_eq!(enc, self.scalars() * (2 * self.frequencies + 1));
        let mut feats = vec![0f32; n * enc];
        let mut axes = Vec::with_capacity(n);
        for (s, f) in starts.iter().zip(feats.chunks_exact_mut(enc)) {
            axes.push(self.features([s[0], s[1], s[2]], [s[3], s[4], s[5]], f));
        }
        let mut h_ray = vec![0f32; n * w];
        self.first.apply(&feats, &mut h_ray, n);
        // τ enters the first layer linearly: h = h_ray + (τ / τ_scale) w_τ.
        let mut h = vec![0f32; m * w];
        for (j, row) in h.chunks_exact_mut(w).enumerate() {
            let t = taus[j] / self.tau_scale;
            let base = &h_ray[(j / k) * w..(j / k + 1) * w];
            for ((y, &b), &tw) in row.iter_mut().zip(base).zip(&self.tau_weight) {
                *y = b + t * tw;
            }
        }
        let mut a = vec![0f32; m * w];
        let mut y = vec![0f32; m * w];
        for (la, lb) in &self.blocks {
            la.apply(&h, &mut a, m);
            softplus_all(&mut a);
            lb.apply(&a, &mut y, m);
            for (hv, &yv) in h.iter_mut().zip(&y) {
                *hv += yv;
            }
        }
        softplus_into(&h, &mut a);
        let mut bend = vec![0f32; m * 3];
        self.out.apply(&a, &mut bend, m);
        let mut lines = Vec::with_capacity(self.prior.len());
        for (i, (xs, bs)) in o.chunks_mut(3 * k).zip(bend.chunks(3 * k)).enumerate() {
            let s = &starts[i];
            let (p, d) = ([s[0], s[1], s[2]], [s[3], s[4], s[5]]);
            lines.clear();
            lines.extend(self.prior.iter().map(|&h| Line::new(p, d, h)));
            for (q, (x, b)) in xs.chunks_exact_mut(3).zip(bs.chunks_exact(3)).enumerate() {
                // Bending predicted in the hole frame, back to world axes.
                let b: V3 = match &axes[i] {
                    Some(e) => std::array::from_fn(|c| b[0] * e[0][c] + b[1] * e[1][c] + b[2] * e[2][c]),
                    None => [b[0], b[1], b[2]],
                };
                let t = taus[i * k + q];
                for c in 0..3 {
                    x[c] = p[c] + (d[c] + b[c]) * t;
                }
                if !lines.is_empty() {
                    let mut w = [0f32; 3];
                    for l in &lines {
                        let g = l.g(t);
                        for (wc, pc) in w.iter_mut().zip(l.pull) {
                            *wc += g * pc;
                        }
                    }
                    for (xc, wc) in x.iter_mut().zip(w) {
                        *xc += wc;
                    }
                }
            }
        }
    }
}

/// One hole's weak-field bending along one ray's straight line
/// (`network::WeakField`), its per-ray parts computed once.
struct Line {
    sigma0: f32,
    b2: f32,
    inv_r0: f32,
    two_over_b2: f32,
    r0: f32,
    slope: f32,
    /// b · m.
    pull: V3,
}

impl Line {
    fn new(p: V3, d: V3, (c, mass, b_min2): ([f32; 3], f32, f32)) -> Line {
        let rel = sub(p, c);
        let sigma0 = dot(rel, d);
        let b = sub(rel, scaled(d, sigma0));
        let b2 = dot(b, b).max(b_min2);
        let r0 = (b2 + sigma0 * sigma0).sqrt();
        let slope = sigma0 * (b2 * 3.0 + sigma0 * sigma0 * 2.0) / (b2 * (r0 * r0 * r0));
        Line { sigma0, b2, inv_r0: 1.0 / r0, two_over_b2: 1.0 / b2 * 2.0, r0, slope, pull: scaled(b, mass) }
    }

    /// The bending's factor g(τ): w = Σ g · b m.
    fn g(&self, tau: f32) -> f32 {
        let r1 = (self.b2 + (tau + self.sigma0) * (tau + self.sigma0)).sqrt();
        1.0 / r1 - self.inv_r0 - (r1 - self.r0) * self.two_over_b2 + tau * self.slope
    }
}

#[cfg(test)]
mod tests {
    use super::softplus;

    #[test]
    fn softplus_matches_the_closed_form() {
        let mut worst = 0f64;
        for i in -4000..=4000 {
            let x = i as f32 * 0.01;
            let exact = (x as f64).exp().ln_1p();
            let rel = (softplus(x) as f64 - exact).abs() / exact.max(1e-30);
            worst = worst.max(rel);
        }
        assert!(worst < 1e-6, "softplus relative error {worst:e}");
        assert!(softplus(f32::NAN).is_nan());
        assert_eq!(softplus(200.0), 200.0);
        assert!(softplus(-200.0) >= 0.0 && softplus(-200.0) < 1e-17);
    }
}

//! Plain-Rust f32 inference of a field on the CPU: the function
//! `FieldNet::forward` computes (matched to tch in the tests), with the
//! weights read once from the VarStore.
//!
//! At rendering sizes a tch call spends most of its time outside the layers'
//! multiply–adds: dozens of operations per call, each allocating a tensor
//! the size of the batch and passing over memory once. Here a call walks its
//! samples in blocks that stay in cache, runs each layer with its bias and
//! activation in one pass (`kernels`: AVX-512 or AVX2 tiles picked at run
//! time, matrixmultiply's sgemm elsewhere), and needs no lock
//! (plain data is `Sync`), so the film's threads run their network calls side
//! by side instead of one at a time.

use rayon::prelude::*;

pub use crate::kernels::Dense;
use crate::kernels::{softplus_all, Epilogue, Kernels};
use crate::prior::Prior;

/// Samples per block: a block's hidden states (samples × width) stay in L2.
const BLOCK_SAMPLES: usize = 256;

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
    /// The field's weak-field prior (None: none).
    pub prior: Option<Prior>,
    /// Hole frame: (spin, pull) in world axes.
    pub frame: Option<([f32; 3], [f32; 3])>,
    /// The layers' kernels (`Kernels::detect()`; the tests try each).
    pub kernels: Kernels,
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
        // Hidden rows are `ws` floats (the width padded for the SIMD tiles).
        let kern = self.kernels;
        let ws = self.first.stride();
        let mut h_ray = vec![0f32; n * ws];
        self.first.apply(kern, &feats, enc, &mut h_ray, n, Epilogue::Linear);
        // τ enters the first layer linearly: h = h_ray + (τ / τ_scale) w_τ.
        let mut h = vec![0f32; m * ws];
        for (j, row) in h.chunks_exact_mut(ws).enumerate() {
            let t = taus[j] / self.tau_scale;
            let base = &h_ray[(j / k) * ws..(j / k) * ws + w];
            for ((y, &b), &tw) in row.iter_mut().zip(base).zip(&self.tau_weight) {
                *y = b + t * tw;
            }
        }
        let mut a = vec![0f32; m * ws];
        for (la, lb) in &self.blocks {
            la.apply(kern, &h, ws, &mut a, m, Epilogue::Softplus);
            lb.apply(kern, &a, ws, &mut h, m, Epilogue::Accumulate);
        }
        // The hidden state is not needed after the last layer: its softplus in place.
        softplus_all(kern, &mut h);
        let bend_stride = self.out.stride();
        let mut bend = vec![0f32; m * bend_stride];
        self.out.apply(kern, &h, ws, &mut bend, m, Epilogue::Linear);
        let mut w = vec![0f32; 3 * k];
        for (i, (xs, bs)) in o.chunks_mut(3 * k).zip(bend.chunks(bend_stride * k)).enumerate() {
            let s = &starts[i];
            let (p, d) = ([s[0], s[1], s[2]], [s[3], s[4], s[5]]);
            if let Some(prior) = &self.prior {
                prior.ray_offsets(s, &taus[i * k..(i + 1) * k], &mut w);
            }
            for (q, (x, b)) in xs.chunks_exact_mut(3).zip(bs.chunks_exact(bend_stride)).enumerate() {
                // Bending predicted in the hole frame, back to world axes.
                let b: V3 = match &axes[i] {
                    Some(e) => std::array::from_fn(|c| b[0] * e[0][c] + b[1] * e[1][c] + b[2] * e[2][c]),
                    None => [b[0], b[1], b[2]],
                };
                let t = taus[i * k + q];
                for c in 0..3 {
                    x[c] = p[c] + (d[c] + b[c]) * t + w[3 * q + c];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::filled;
    use crate::prior::{PointMass, PriorKind};

    fn net(width: usize, frame: bool) -> HostNet {
        let frequencies = 3;
        let enc = if frame { 9 } else { 6 } * (2 * frequencies + 1);
        let dense =
            |i: usize, o: usize, seed: u32| Dense::new(filled(i * o, seed, 1.0 / (i as f32).sqrt()), filled(o, seed + 1, 0.1), i, o);
        HostNet {
            first: dense(enc, width, 1),
            tau_weight: filled(width, 3, 0.5),
            blocks: (0..2).map(|b| (dense(width, width, 10 + 4 * b), dense(width, width, 12 + 4 * b))).collect(),
            out: dense(width, 3, 30),
            frequencies,
            center: [1.0, -2.0, 0.5],
            scale: 10.0,
            tau_scale: 20.0,
            prior: Prior::new(PriorKind::Integrated, &[PointMass::new([0.0, 0.0, 0.0], 1.0, 4.0)]),
            frame: frame.then_some(([0.0, 0.0, 1.0], [0.3, 0.1, 0.0])),
            kernels: Kernels::Portable,
        }
    }

    /// The SIMD kernels give the sgemm path's positions (that path is matched
    /// to tch in tests/neural/render.rs), through the padded hidden rows, in world
    /// axes and in the hole frame, at widths that do not fill a vector.
    #[test]
    fn every_kernel_set_gives_the_same_positions() {
        let k = 5;
        let rays = 301;
        let starts: Vec<[f32; 6]> = (0..rays)
            .map(|i| {
                let a = i as f32 * 0.37;
                let d = [a.sin(), -(0.9 * a).cos(), 0.3];
                let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                [12.0 * a.cos(), 9.0 * (1.3 * a).sin(), 4.0, d[0] / l, d[1] / l, d[2] / l]
            })
            .collect();
        let taus: Vec<f32> = (0..rays * k).map(|i| 0.5 + (i % k) as f32 * 3.3).collect();
        for (width, frame) in [(96, true), (40, false), (20, true)] {
            let mut n = net(width, frame);
            let want = n.positions(&starts, &taus, k);
            assert_eq!(want.len(), 3 * taus.len());
            for kernels in Kernels::available() {
                n.kernels = kernels;
                let got = n.positions(&starts, &taus, k);
                let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs() / (1.0 + b.abs())).fold(0f32, f32::max);
                assert!(worst < 1e-5, "{kernels:?}, width {width}, frame {frame}: difference {worst:e}");
            }
        }
    }
}

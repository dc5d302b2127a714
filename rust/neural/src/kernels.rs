//! SIMD kernels of the host inference (`infer`): a dense layer with its bias
//! and activation in one pass, and softplus, for AVX-512 and AVX2 + FMA,
//! picked once from the CPU; `Kernels::Portable` is matrixmultiply's sgemm
//! and an auto-vectorised softplus, the path of every other CPU.
//!
//! Why not sgemm alone: at a field's sizes (a block of 256 samples times a
//! 96-wide layer) the layer is small enough that how its result is used
//! matters as much as the product. Here a tile of rows × outputs is
//! accumulated in registers from weights packed input-major (each input's
//! weights one contiguous row, read once per tile), and the bias, the
//! softplus or the residual sum are applied to the registers before the one
//! store. The softplus is written with the instructions that make it cheap
//! (AVX-512: scalef for 2ⁿ, an approximate reciprocal refined once).

use std::sync::OnceLock;

/// The kernels of this process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernels {
    Avx512,
    Avx2,
    Portable,
}

/// What the layer does with `x · Wᵀ + b` before storing it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Epilogue {
    /// y = x · Wᵀ + b.
    Linear,
    /// y = softplus(x · Wᵀ + b).
    Softplus,
    /// y += x · Wᵀ + b (a residual block's sum).
    Accumulate,
}

impl Kernels {
    /// The fastest kernels this CPU runs (detected once).
    pub fn detect() -> Kernels {
        static DETECTED: OnceLock<Kernels> = OnceLock::new();
        *DETECTED.get_or_init(|| Kernels::available()[0])
    }

    /// Every kernel set this CPU runs, fastest first (the tests compare them).
    pub fn available() -> Vec<Kernels> {
        [Kernels::Avx512, Kernels::Avx2, Kernels::Portable].into_iter().filter(|k| k.runs_here()).collect()
    }

    /// Whether this CPU has the instructions of these kernels (std caches
    /// the CPU's answer: one atomic load).
    pub fn runs_here(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2 => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            Kernels::Portable => true,
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// These kernels if this CPU runs them, else the portable ones (so a
    /// caller that names kernels can never run instructions the CPU lacks).
    fn or_portable(self) -> Kernels {
        if self.runs_here() {
            self
        } else {
            Kernels::Portable
        }
    }
}

/// Outputs of a layer are stored in rows of this many floats' multiple, so
/// every SIMD width tiles them exactly (the extra columns hold zeros' images
/// and are never read as inputs: their packed weights are zero).
pub const ROW_ALIGN: usize = 16;

/// `n` rounded up to `ROW_ALIGN`.
pub fn padded(n: usize) -> usize {
    n.div_ceil(ROW_ALIGN) * ROW_ALIGN
}

/// One linear layer, stored both as tch does (weights [out, in] row-major,
/// for sgemm) and packed for the SIMD tiles (weights [in, padded out]).
pub struct Dense {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub inputs: usize,
    pub outputs: usize,
    packed: Vec<f32>,
    packed_bias: Vec<f32>,
}

impl Dense {
    /// A layer from tch's weights `w` ([outputs, inputs]) and bias `b`.
    pub fn new(w: Vec<f32>, b: Vec<f32>, inputs: usize, outputs: usize) -> Dense {
        let stride = padded(outputs);
        let mut packed = vec![0f32; inputs * stride];
        let mut packed_bias = vec![0f32; stride];
        if w.len() == inputs * outputs && b.len() == outputs {
            for o in 0..outputs {
                for i in 0..inputs {
                    packed[i * stride + o] = w[o * inputs + i];
                }
            }
            packed_bias[..outputs].copy_from_slice(&b);
        }
        Dense { w, b, inputs, outputs, packed, packed_bias }
    }

    /// Floats per output row (`padded(outputs)`).
    pub fn stride(&self) -> usize {
        padded(self.outputs)
    }

    /// `y` (n rows of `stride()`) from `x` (n rows of `x_stride` ≥ inputs),
    /// with `epilogue`. Out-of-shape slices leave `y` as it is.
    pub fn apply(&self, kernels: Kernels, x: &[f32], x_stride: usize, y: &mut [f32], n: usize, epilogue: Epilogue) {
        let ys = self.stride();
        if n == 0 || x_stride < self.inputs || x.len() < (n - 1) * x_stride + self.inputs || y.len() < n * ys {
            return;
        }
        match kernels.or_portable() {
            // Safety: the shapes were checked above, and `or_portable` the CPU's features.
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512 => unsafe { x86::dense_avx512(self, x, x_stride, y, n, epilogue) },
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2 => unsafe { x86::dense_avx2(self, x, x_stride, y, n, epilogue) },
            _ => self.apply_portable(x, x_stride, y, n, epilogue),
        }
    }

    fn apply_portable(&self, x: &[f32], x_stride: usize, y: &mut [f32], n: usize, epilogue: Epilogue) {
        let ys = self.stride();
        let out = &mut y[..n * ys];
        // sgemm adds into its output (β = 1): the bias goes in first, onto
        // the residual for `Accumulate`.
        for row in out.chunks_exact_mut(ys) {
            let row = &mut row[..self.outputs];
            if epilogue == Epilogue::Accumulate {
                for (r, &b) in row.iter_mut().zip(&self.b) {
                    *r += b;
                }
            } else {
                row.copy_from_slice(&self.b);
            }
        }
        // Safety: x holds n rows of x_stride ≥ inputs, w outputs × inputs,
        // out n rows of ys ≥ outputs (checked by `apply`).
        unsafe {
            matrixmultiply::sgemm(
                n,
                self.inputs,
                self.outputs,
                1.0,
                x.as_ptr(),
                x_stride as isize,
                1,
                self.w.as_ptr(),
                1,
                self.inputs as isize,
                1.0,
                out.as_mut_ptr(),
                ys as isize,
                1,
            );
        }
        if epilogue == Epilogue::Softplus {
            softplus_portable(out);
        }
    }
}

/// softplus of every element of `xs`, in place.
pub fn softplus_all(kernels: Kernels, xs: &mut [f32]) {
    match kernels.or_portable() {
        // Safety: `or_portable` checked the CPU's features.
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx512 => unsafe { x86::softplus_avx512(xs) },
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx2 => unsafe { x86::softplus_avx2(xs) },
        _ => softplus_portable(xs),
    }
}

fn softplus_portable(xs: &mut [f32]) {
    for x in xs {
        *x = softplus(*x);
    }
}

/// The softplus coefficients, shared by every kernel: e^a as Cephes' expf
/// (2ⁿ times a polynomial in the remainder r), and ln(1 + u) for
/// u = e^−|x| ∈ (0, 1] as 2 atanh(s), s = u / (2 + u) ≤ 1/3, by its series.
mod coef {
    pub const LN2_HI: f32 = 0.693_359_4;
    pub const LN2_LO: f32 = -2.121_944_4e-4;
    /// e^r − 1 − r = r² (P₀ r⁵ + … + P₅), highest power first.
    pub const EXP: [f32; 6] = [1.987_569_1e-4, 1.398_2e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 0.5];
    /// atanh(s)/s = Σ s²ⁱ / (2i + 1), highest power first; nine terms reach 1e-9 at s = 1/3.
    pub const ATANH: [f32; 9] = [1.0 / 17.0, 1.0 / 15.0, 1.0 / 13.0, 1.0 / 11.0, 1.0 / 9.0, 1.0 / 7.0, 1.0 / 5.0, 1.0 / 3.0, 1.0];
    /// Below this, e^a stays clear of subnormals (slow on x86) in s² below;
    /// softplus is then off by less than e^−40.
    pub const FLOOR: f32 = -40.0;
}

/// softplus(x) = ln(1 + eˣ) = max(x, 0) + ln(1 + e^−|x|) (see `coef`),
/// branch-free so the loop vectorises; NaN stays NaN.
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    let a = (-x.abs()).max(coef::FLOOR);
    // n = round(a / ln 2) by adding 1.5·2²³: the sum's low mantissa bits are
    // n itself (integer operations only, so it vectorises).
    const MAGIC: f32 = 12_582_912.0;
    let t = a * std::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC;
    let two_n = f32::from_bits((((t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32) + 127) << 23) as u32);
    let r = a - n * coef::LN2_HI - n * coef::LN2_LO;
    let p = coef::EXP[1..].iter().fold(coef::EXP[0], |p, &c| p * r + c);
    let e = (p * r * r + r + 1.0) * two_n;
    let s = e / (2.0 + e);
    let s2 = s * s;
    let q = coef::ATANH[1..].iter().fold(coef::ATANH[0], |q, &c| q * s2 + c);
    let y = x.max(0.0) + 2.0 * s * q;
    if x.is_nan() {
        x
    } else {
        y
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{coef, Dense, Epilogue};
    use std::arch::x86_64::*;

    /// The vector operations the tiles need, for one register width.
    trait Lanes: Copy {
        const N: usize;
        /// Rows per tile (4 or 6) and the most output vectors per tile: the
        /// accumulators, a row of weights and a broadcast fit the register file.
        const ROWS: usize;
        const MAX_VECTORS: usize;
        unsafe fn splat(v: f32) -> Self;
        unsafe fn load(p: *const f32) -> Self;
        unsafe fn store(self, p: *mut f32);
        unsafe fn mul_add(a: Self, b: Self, c: Self) -> Self;
        unsafe fn add(a: Self, b: Self) -> Self;
        unsafe fn softplus(x: Self) -> Self;
    }

    #[derive(Clone, Copy)]
    struct Avx512(__m512);
    #[derive(Clone, Copy)]
    struct Avx2(__m256);

    impl Lanes for Avx512 {
        const N: usize = 16;
        // 4 × 6 accumulators and 6 weight vectors of 32 registers.
        const ROWS: usize = 4;
        const MAX_VECTORS: usize = 6;
        #[inline(always)]
        unsafe fn splat(v: f32) -> Self {
            Avx512(_mm512_set1_ps(v))
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            Avx512(_mm512_loadu_ps(p))
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            _mm512_storeu_ps(p, self.0)
        }
        #[inline(always)]
        unsafe fn mul_add(a: Self, b: Self, c: Self) -> Self {
            Avx512(_mm512_fmadd_ps(a.0, b.0, c.0))
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            Avx512(_mm512_add_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn softplus(x: Self) -> Self {
            // (No closures or iterator adaptors here: a closure is a function
            // of its own, without this one's target features, so the
            // intrinsics in it would be calls instead of instructions.)
            let x = x.0;
            // −|x| by setting the sign bit (integer OR: AVX-512F has no float OR).
            let neg = _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(x), _mm512_set1_epi32(i32::MIN)));
            let a = _mm512_max_ps(neg, _mm512_set1_ps(coef::FLOOR));
            let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm512_mul_ps(
                a,
                _mm512_set1_ps(std::f32::consts::LOG2_E),
            ));
            let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(coef::LN2_LO), _mm512_fnmadd_ps(n, _mm512_set1_ps(coef::LN2_HI), a));
            let mut p = _mm512_set1_ps(coef::EXP[0]);
            for &k in &coef::EXP[1..] {
                p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(k));
            }
            let e = _mm512_scalef_ps(_mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, _mm512_set1_ps(1.0))), n);
            // s = e / (2 + e): a 14-bit reciprocal and one Newton step (28 bits).
            let d = _mm512_add_ps(e, _mm512_set1_ps(2.0));
            let inv = _mm512_rcp14_ps(d);
            let inv = _mm512_mul_ps(inv, _mm512_fnmadd_ps(d, inv, _mm512_set1_ps(2.0)));
            let s = _mm512_mul_ps(e, inv);
            let s2 = _mm512_mul_ps(s, s);
            let mut q = _mm512_set1_ps(coef::ATANH[0]);
            for &k in &coef::ATANH[1..] {
                q = _mm512_fmadd_ps(q, s2, _mm512_set1_ps(k));
            }
            let y = _mm512_fmadd_ps(_mm512_add_ps(s, s), q, _mm512_max_ps(x, _mm512_setzero_ps()));
            Avx512(_mm512_mask_blend_ps(_mm512_cmp_ps_mask::<_CMP_UNORD_Q>(x, x), y, x))
        }
    }

    impl Lanes for Avx2 {
        const N: usize = 8;
        // 6 × 2 accumulators, 2 weight vectors and a broadcast of 16 registers
        // (the shape of BLIS's Haswell kernel).
        const ROWS: usize = 6;
        const MAX_VECTORS: usize = 2;
        #[inline(always)]
        unsafe fn splat(v: f32) -> Self {
            Avx2(_mm256_set1_ps(v))
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            Avx2(_mm256_loadu_ps(p))
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            _mm256_storeu_ps(p, self.0)
        }
        #[inline(always)]
        unsafe fn mul_add(a: Self, b: Self, c: Self) -> Self {
            Avx2(_mm256_fmadd_ps(a.0, b.0, c.0))
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            Avx2(_mm256_add_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn softplus(x: Self) -> Self {
            // (No closures: see the AVX-512 softplus.)
            let x = x.0;
            let a = _mm256_max_ps(_mm256_or_ps(x, _mm256_set1_ps(-0.0)), _mm256_set1_ps(coef::FLOOR));
            let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
                a,
                _mm256_set1_ps(std::f32::consts::LOG2_E),
            ));
            let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(coef::LN2_LO), _mm256_fnmadd_ps(n, _mm256_set1_ps(coef::LN2_HI), a));
            let mut p = _mm256_set1_ps(coef::EXP[0]);
            for &k in &coef::EXP[1..] {
                p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(k));
            }
            // 2ⁿ from n's bits (n ≥ −58 by the floor: a normal number).
            let two_n = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127))));
            let e = _mm256_mul_ps(_mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0))), two_n);
            let s = _mm256_div_ps(e, _mm256_add_ps(e, _mm256_set1_ps(2.0)));
            let s2 = _mm256_mul_ps(s, s);
            let mut q = _mm256_set1_ps(coef::ATANH[0]);
            for &k in &coef::ATANH[1..] {
                q = _mm256_fmadd_ps(q, s2, _mm256_set1_ps(k));
            }
            let y = _mm256_fmadd_ps(_mm256_add_ps(s, s), q, _mm256_max_ps(x, _mm256_setzero_ps()));
            Avx2(_mm256_blendv_ps(y, x, _mm256_cmp_ps::<_CMP_UNORD_Q>(x, x)))
        }
    }

    /// Where one call's operands are: x (rows of `xs` floats, `k` inputs
    /// read), packed weights and bias (rows of `ws`), y (rows of `ws`).
    #[derive(Clone, Copy)]
    struct Operands {
        x: *const f32,
        xs: usize,
        k: usize,
        w: *const f32,
        b: *const f32,
        y: *mut f32,
        ws: usize,
    }

    /// `R` rows × `V` vectors of outputs (`R` × `V` ≤ 24): accumulated over the inputs in
    /// registers, then the epilogue, then one store each.
    #[inline(always)]
    unsafe fn tile<L: Lanes, const R: usize, const V: usize>(o: Operands, col: usize, epilogue: Epilogue) {
        let mut acc = [[L::splat(0.0); V]; R];
        for i in 0..o.k {
            let mut w = [L::splat(0.0); V];
            for (v, wv) in w.iter_mut().enumerate() {
                *wv = L::load(o.w.add(i * o.ws + col + v * L::N));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xb = L::splat(*o.x.add(r * o.xs + i));
                for (a, &wv) in row.iter_mut().zip(&w) {
                    *a = L::mul_add(xb, wv, *a);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, &a) in row.iter().enumerate() {
                let at = o.y.add(r * o.ws + col + v * L::N);
                let z = L::add(a, L::load(o.b.add(col + v * L::N)));
                let z = match epilogue {
                    Epilogue::Linear => z,
                    Epilogue::Softplus => L::softplus(z),
                    Epilogue::Accumulate => L::add(z, L::load(at)),
                };
                z.store(at);
            }
        }
    }

    /// All output columns of `R` rows, in tiles of as many vectors as fit.
    #[inline(always)]
    unsafe fn rows<L: Lanes, const R: usize>(o: Operands, epilogue: Epilogue) {
        let vectors = o.ws / L::N;
        let mut v = 0;
        while v < vectors {
            let col = v * L::N;
            let take = match (vectors - v).min(L::MAX_VECTORS) {
                1 => {
                    tile::<L, R, 1>(o, col, epilogue);
                    1
                }
                2 => {
                    tile::<L, R, 2>(o, col, epilogue);
                    2
                }
                3 => {
                    tile::<L, R, 3>(o, col, epilogue);
                    3
                }
                4 | 5 => {
                    tile::<L, R, 4>(o, col, epilogue);
                    4
                }
                _ => {
                    tile::<L, R, 6>(o, col, epilogue);
                    6
                }
            };
            v += take;
        }
    }

    #[inline(always)]
    unsafe fn dense<L: Lanes>(layer: &Dense, x: &[f32], xs: usize, y: &mut [f32], n: usize, epilogue: Epilogue) {
        let ws = layer.stride();
        let (xp, yp) = (x.as_ptr(), y.as_mut_ptr());
        let at = |r: usize| Operands {
            x: xp.add(r * xs),
            xs,
            k: layer.inputs,
            w: layer.packed.as_ptr(),
            b: layer.packed_bias.as_ptr(),
            y: yp.add(r * ws),
            ws,
        };
        let mut r = 0;
        while r + L::ROWS <= n {
            if L::ROWS == 6 {
                rows::<L, 6>(at(r), epilogue);
            } else {
                rows::<L, 4>(at(r), epilogue);
            }
            r += L::ROWS;
        }
        while r < n {
            rows::<L, 1>(at(r), epilogue);
            r += 1;
        }
    }

    /// Safety: AVX-512F present; `x` holds n rows of `xs` ≥ inputs, `y` n rows of the layer's stride.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn dense_avx512(layer: &Dense, x: &[f32], xs: usize, y: &mut [f32], n: usize, epilogue: Epilogue) {
        dense::<Avx512>(layer, x, xs, y, n, epilogue)
    }

    /// Safety: AVX2 and FMA present; shapes as `dense_avx512`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dense_avx2(layer: &Dense, x: &[f32], xs: usize, y: &mut [f32], n: usize, epilogue: Epilogue) {
        dense::<Avx2>(layer, x, xs, y, n, epilogue)
    }

    #[inline(always)]
    unsafe fn softplus_lanes<L: Lanes>(xs: &mut [f32]) {
        let mut chunks = xs.chunks_exact_mut(L::N);
        for c in &mut chunks {
            L::softplus(L::load(c.as_ptr())).store(c.as_mut_ptr());
        }
        for x in chunks.into_remainder() {
            *x = super::softplus(*x);
        }
    }

    /// Safety: AVX-512F present.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn softplus_avx512(xs: &mut [f32]) {
        softplus_lanes::<Avx512>(xs)
    }

    /// Safety: AVX2 and FMA present.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn softplus_avx2(xs: &mut [f32]) {
        softplus_lanes::<Avx2>(xs)
    }
}

/// `n` values in [−scale, scale) from a linear congruential generator (test data).
#[cfg(test)]
pub(crate) fn filled(n: usize, seed: u32, scale: f32) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            ((s >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 2.0 * scale
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softplus_matches_the_closed_form() {
        for kernels in Kernels::available() {
            let mut xs: Vec<f32> = (-4000..=4000).map(|i| i as f32 * 0.01).collect();
            let exact: Vec<f64> = xs.iter().map(|&x| (x as f64).exp().ln_1p()).collect();
            softplus_all(kernels, &mut xs);
            let worst = xs.iter().zip(&exact).map(|(&y, &e)| (y as f64 - e).abs() / e.max(1e-30)).fold(0.0, f64::max);
            assert!(worst < 1e-6, "{kernels:?}: softplus relative error {worst:e}");
            let mut edge = vec![f32::NAN, 200.0, -200.0, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0];
            softplus_all(kernels, &mut edge);
            assert!(edge[0].is_nan(), "{kernels:?}");
            assert_eq!(edge[1], 200.0, "{kernels:?}");
            assert!(edge[2] >= 0.0 && edge[2] < 1e-17, "{kernels:?}: {}", edge[2]);
            assert_eq!(edge[3], f32::INFINITY, "{kernels:?}");
            assert!(edge[4] >= 0.0 && edge[4] < 1e-17, "{kernels:?}");
            assert!((edge[5] - std::f32::consts::LN_2).abs() < 1e-7 && (edge[6] - std::f32::consts::LN_2).abs() < 1e-7);
        }
    }

    /// Every kernel set computes the plain triple loop, for every epilogue, at
    /// widths that do and do not fill the vectors and row counts that do and
    /// do not fill the tiles.
    #[test]
    fn dense_layers_match_the_triple_loop() {
        for (inputs, outputs, n) in [(117, 96, 37), (96, 96, 256), (96, 3, 9), (33, 200, 5), (8, 40, 1)] {
            let layer = Dense::new(filled(inputs * outputs, 1, 0.3), filled(outputs, 2, 0.5), inputs, outputs);
            let xs = inputs + 3;
            let x = filled(n * xs, 3, 2.0);
            let ys = layer.stride();
            let start = filled(n * ys, 4, 1.0);
            for kernels in Kernels::available() {
                for epilogue in [Epilogue::Linear, Epilogue::Softplus, Epilogue::Accumulate] {
                    let mut y = start.clone();
                    layer.apply(kernels, &x, xs, &mut y, n, epilogue);
                    let mut worst = 0f64;
                    for r in 0..n {
                        for o in 0..outputs {
                            let z: f64 =
                                layer.b[o] as f64 + (0..inputs).map(|i| x[r * xs + i] as f64 * layer.w[o * inputs + i] as f64).sum::<f64>();
                            let want = match epilogue {
                                Epilogue::Linear => z,
                                Epilogue::Softplus => z.exp().ln_1p(),
                                Epilogue::Accumulate => z + start[r * ys + o] as f64,
                            };
                            worst = worst.max((y[r * ys + o] as f64 - want).abs() / (1.0 + want.abs()));
                        }
                    }
                    assert!(worst < 1e-5, "{kernels:?} {epilogue:?} {inputs}×{outputs}, {n} rows: error {worst:e}");
                }
            }
        }
    }
}

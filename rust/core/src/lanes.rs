//! Numbers that are one ray (`f64`) or four rays in lockstep (`F4`), so the
//! right-hand side and the Dormand–Prince stage arithmetic are written once.
//!
//! `F4` is four `f64` lanes whose operations are lane-wise IEEE operations in
//! the same order as the scalar code: a lane of the batched path computes the
//! bits the scalar path computes (no fused multiply-adds: Rust never contracts
//! `a * b + c`). Inside a function compiled for x86-64-v3 (see
//! `integrator::lockstep`) LLVM turns the lane loops into AVX2 instructions;
//! elsewhere they are plain scalar code. A crate such as `wide` picks its
//! instructions at compile time (`cfg(target_feature)`), so under runtime
//! detection it would run its SSE2 path; plain lane arrays do not have that
//! problem.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// A real number or a bundle of lanes, with lane-wise comparisons.
pub trait Real:
    Copy + Default + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// One truth value per lane.
    type Mask: Copy;
    fn splat(x: f64) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    /// Lane-wise `f64::max`.
    fn max(self, o: Self) -> Self;
    fn min(self, o: Self) -> Self;
    fn ge(self, o: Self) -> Self::Mask;
    fn gt(self, o: Self) -> Self::Mask;
    fn lt(self, o: Self) -> Self::Mask;
    fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    fn all(m: Self::Mask) -> bool;
    fn any(m: Self::Mask) -> bool;
    /// `a` where `m`, else `b` (both evaluated).
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// Lane-wise [`ln_pos`] (the same bits as the scalar function).
    fn ln_pos(self) -> Self;
    /// Lane-wise [`exp_small`].
    fn exp_small(self) -> Self;
    /// `a()` where `m`, else `b()`; each is evaluated only if some lane needs it.
    #[inline(always)]
    fn choose(m: Self::Mask, a: impl FnOnce() -> Self, b: impl FnOnce() -> Self) -> Self {
        if Self::all(m) {
            a()
        } else if !Self::any(m) {
            b()
        } else {
            Self::select(m, a(), b())
        }
    }
}

impl Real for f64 {
    type Mask = bool;
    #[inline(always)]
    fn splat(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        f64::min(self, o)
    }
    #[inline(always)]
    fn ge(self, o: Self) -> bool {
        self >= o
    }
    #[inline(always)]
    fn gt(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn lt(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn and(a: bool, b: bool) -> bool {
        a && b
    }
    #[inline(always)]
    fn all(m: bool) -> bool {
        m
    }
    #[inline(always)]
    fn any(m: bool) -> bool {
        m
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        if m {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    fn ln_pos(self) -> Self {
        ln_pos(self)
    }
    #[inline(always)]
    fn exp_small(self) -> Self {
        exp_small(self)
    }
}

/// Lanes stepped together.
pub const LANES: usize = 4;

/// Four f64 lanes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(align(32))]
pub struct F4(pub [f64; LANES]);

impl F4 {
    #[inline(always)]
    fn map2(self, o: F4, f: impl Fn(f64, f64) -> f64) -> F4 {
        F4([f(self.0[0], o.0[0]), f(self.0[1], o.0[1]), f(self.0[2], o.0[2]), f(self.0[3], o.0[3])])
    }
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> F4 {
        F4([f(self.0[0]), f(self.0[1]), f(self.0[2]), f(self.0[3])])
    }
    #[inline(always)]
    fn cmp(self, o: F4, f: impl Fn(f64, f64) -> bool) -> [bool; LANES] {
        [f(self.0[0], o.0[0]), f(self.0[1], o.0[1]), f(self.0[2], o.0[2]), f(self.0[3], o.0[3])]
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F4 {
            type Output = F4;
            #[inline(always)]
            fn $f(self, o: F4) -> F4 {
                self.map2(o, |a, b| a $op b)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for F4 {
    type Output = F4;
    #[inline(always)]
    fn neg(self) -> F4 {
        self.map(|a| -a)
    }
}

impl Real for F4 {
    type Mask = [bool; LANES];
    #[inline(always)]
    fn splat(x: f64) -> Self {
        F4([x; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        self.map2(o, f64::max)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        self.map2(o, f64::min)
    }
    #[inline(always)]
    fn ge(self, o: Self) -> Self::Mask {
        self.cmp(o, |a, b| a >= b)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> Self::Mask {
        self.cmp(o, |a, b| a > b)
    }
    #[inline(always)]
    fn lt(self, o: Self) -> Self::Mask {
        self.cmp(o, |a, b| a < b)
    }
    #[inline(always)]
    fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask {
        [a[0] & b[0], a[1] & b[1], a[2] & b[2], a[3] & b[3]]
    }
    #[inline(always)]
    fn all(m: Self::Mask) -> bool {
        m[0] & m[1] & m[2] & m[3]
    }
    #[inline(always)]
    fn any(m: Self::Mask) -> bool {
        m[0] | m[1] | m[2] | m[3]
    }
    #[inline(always)]
    fn select(m: Self::Mask, a: Self, b: Self) -> Self {
        F4([
            if m[0] { a.0[0] } else { b.0[0] },
            if m[1] { a.0[1] } else { b.0[1] },
            if m[2] { a.0[2] } else { b.0[2] },
            if m[3] { a.0[3] } else { b.0[3] },
        ])
    }
    #[inline(always)]
    fn ln_pos(self) -> Self {
        self.map(ln_pos)
    }
    #[inline(always)]
    fn exp_small(self) -> Self {
        self.map(exp_small)
    }
}

/// A 3-vector of reals (glam's `DVec3` for one lane or four).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V3<T> {
    pub x: T,
    pub y: T,
    pub z: T,
}

impl<T: Real> V3<T> {
    #[inline(always)]
    pub fn new(x: T, y: T, z: T) -> Self {
        V3 { x, y, z }
    }
    #[inline(always)]
    pub fn splat3(v: glam::DVec3) -> Self {
        V3::new(T::splat(v.x), T::splat(v.y), T::splat(v.z))
    }
    /// (x·x + y·y) + z·z, glam's order.
    #[inline(always)]
    pub fn dot(self, o: Self) -> T {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    pub fn scale(self, s: T) -> Self {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
    /// m·self for a 3×3 matrix given by columns (glam's `DMat3 * DVec3` order).
    #[inline(always)]
    pub fn rotate(self, m: &glam::DMat3) -> Self {
        let (c0, c1, c2) = (m.x_axis, m.y_axis, m.z_axis);
        let s = T::splat;
        V3::new(
            s(c0.x) * self.x + s(c1.x) * self.y + s(c2.x) * self.z,
            s(c0.y) * self.x + s(c1.y) * self.y + s(c2.y) * self.z,
            s(c0.z) * self.x + s(c1.z) * self.y + s(c2.z) * self.z,
        )
    }
    /// mᵀ·self: each component is a column of m dotted with self.
    #[inline(always)]
    pub fn rotate_back(self, m: &glam::DMat3) -> Self {
        let s = T::splat;
        let d = |c: glam::DVec3| s(c.x) * self.x + s(c.y) * self.y + s(c.z) * self.z;
        V3::new(d(m.x_axis), d(m.y_axis), d(m.z_axis))
    }
}

impl V3<f64> {
    #[inline(always)]
    pub fn from_glam(v: glam::DVec3) -> Self {
        V3::new(v.x, v.y, v.z)
    }
    #[inline(always)]
    pub fn glam(self) -> glam::DVec3 {
        glam::DVec3::new(self.x, self.y, self.z)
    }
}

impl V3<F4> {
    /// Lane `i` as a scalar vector.
    #[inline(always)]
    pub fn lane(self, i: usize) -> V3<f64> {
        V3::new(self.x.0[i], self.y.0[i], self.z.0[i])
    }
}

impl<T: Real> Add for V3<T> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl<T: Real> Sub for V3<T> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

// The step-size controller's ln and exp: it needs them smooth, monotone and
// the same bits on every platform (no libm), not accurate, so short
// polynomials with short dependency chains serve (they run once per step).

/// ln x for finite x > 0, to about 3e-8 absolute: x = 2^k m with
/// m ∈ [√½, √2), ln m = 2 atanh(s), s = (m − 1)/(m + 1), by its odd series
/// to s⁷ (|s| ≤ 0.1716: the first omitted term, 2s⁹/9, is below 3e-8).
#[inline(always)]
pub fn ln_pos(x: f64) -> f64 {
    let bits = x.to_bits();
    let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    // Selects, not a branch, so four lanes' chains can overlap.
    let high = m > std::f64::consts::SQRT_2;
    let k = ((bits >> 52) & 0x7ff) as i64 - 1023 + high as i64;
    let m = if high { m * 0.5 } else { m };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = (1.0 + s2 * (1.0 / 3.0)) + (s2 * s2) * (1.0 / 5.0 + s2 * (1.0 / 7.0));
    k as f64 * std::f64::consts::LN_2 + 2.0 * s * series
}

/// eˣ for |x| < 700, to about 1e-8 relative: 2^k e^r with |r| ≤ ln 2 / 2,
/// e^r by its Taylor polynomial to r⁷ (Estrin's scheme; the first omitted
/// term, r⁸/8!, is below 6e-9).
#[inline(always)]
pub fn exp_small(x: f64) -> f64 {
    // k = x/ln2 rounded half away from zero (`as` truncates; no libm call).
    let k = ((x * std::f64::consts::LOG2_E) + 0.5f64.copysign(x)) as i64 as f64;
    let r = x - k * std::f64::consts::LN_2;
    let (r2, r4) = (r * r, r * r * (r * r));
    let low = (1.0 + r) + r2 * (1.0 / 2.0 + r * (1.0 / 6.0));
    let high = (1.0 / 24.0 + r * (1.0 / 120.0)) + r2 * (1.0 / 720.0 + r * (1.0 / 5040.0));
    (low + r4 * high) * f64::from_bits(((k as i64 + 1023) as u64) << 52)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_and_exp_match_libm() {
        let mut worst: f64 = 0.0;
        for i in 0..20000 {
            let x = 10f64.powf(-12.0 + 14.0 * i as f64 / 20000.0);
            worst = worst.max((ln_pos(x) - x.ln()).abs() / x.ln().abs().max(1.0));
            let y = -30.0 + 60.0 * i as f64 / 20000.0;
            worst = worst.max((exp_small(y) - y.exp()).abs() / y.exp());
        }
        assert!(worst < 3e-8, "worst relative error {worst:e}");
    }
}

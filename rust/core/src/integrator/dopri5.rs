//! Dormand–Prince 5(4) with error control and its fourth-order dense output
//! (Hairer, Nørsett & Wanner, "Solving ODEs I", code DOPRI5). FSAL: six new
//! evaluations per accepted step.

use super::{finite, Interp, LaneRhs, Rhs, Step, Y};
use crate::lanes::{Real, F4};

const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const A71: f64 = 35.0 / 384.0;
const A73: f64 = 500.0 / 1113.0;
const A74: f64 = 125.0 / 192.0;
const A75: f64 = -2187.0 / 6784.0;
const A76: f64 = 11.0 / 84.0;
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;
const D1: f64 = -12715105075.0 / 11282082432.0;
const D3: f64 = 87487479700.0 / 32700410799.0;
const D4: f64 = -10690763975.0 / 1880347072.0;
const D5: f64 = 701980252875.0 / 199316789632.0;
const D6: f64 = -1453857185.0 / 822651844.0;
const D7: f64 = 69997945.0 / 29380423.0;

/// Adaptive Dormand–Prince stepper. Error is measured per component against
/// `tol` for positions (absolute, plus the caller's round-off floor) and
/// `tol·|p|` for the second vector (relative), so the tolerance means
/// "position error per step" (in M, for rays).
pub struct Dopri5 {
    pub tol: f64,
    /// Step size proposed for the next step.
    pub h: f64,
    /// F(y) at the current state (first stage, FSAL).
    f0: Option<(Y, f64)>,
    /// ln of the previous accepted error norm, for the PI controller.
    ln_err_prev: f64,
}

/// Why an adaptive step failed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepFailure {
    NonFinite,
    StepTooSmall,
}

/// A step under way: its start, first stage and the size to try next.
#[derive(Clone, Copy, Debug)]
pub struct Trial {
    pub y0: Y,
    pub k1: Y,
    pub h: f64,
    /// Added to the position tolerance (see `Dopri5::step`).
    pub x_floor: f64,
    /// This step's tolerance: the stepper's, unless the caller loosens it
    /// for a stretch whose errors cannot change what the ray becomes.
    pub tol: f64,
    /// The stepper's memory of the last accepted error, for `attempt`.
    pub ln_err_prev: f64,
    pnorm0: f64,
    /// Evaluations spent on this step so far.
    pub evaluations: u32,
}

/// The stages of one attempt of a step, for one state or several in
/// lockstep, and what judging it needs: computed lane-wise here, so four
/// lanes' step control overlaps instead of running one lane at a time.
#[derive(Clone, Copy, Debug)]
pub struct Attempt<T> {
    pub y1: [T; 6],
    /// k7 = F(y1), the next step's first stage.
    pub k7: [T; 6],
    /// The right-hand side's energy at y1.
    pub e7: T,
    /// Weighted RMS error estimate (≤ 1: accept).
    pub err: T,
    /// ln of the error estimate (floored at 1e-10), the next step's
    /// `Trial::ln_err_prev` on acceptance.
    pub ln_err: T,
    /// The next step size over this one if accepted (PI control, before
    /// clamping), and this one's factor if rejected.
    pub grow: T,
    pub shrink: T,
    /// The dense output's coefficients r3, r4, r5 (`Interp::Dopri`).
    pub dense: [[T; 6]; 3],
}

impl Attempt<F4> {
    /// Lane `i` as a one-state attempt.
    #[inline(always)]
    pub fn lane(&self, i: usize) -> Attempt<f64> {
        let six = |v: &[F4; 6]| {
            let mut out = [0.0; 6];
            for c in 0..6 {
                out[c] = v[c].0[i];
            }
            out
        };
        Attempt {
            y1: six(&self.y1),
            k7: six(&self.k7),
            e7: self.e7.0[i],
            err: self.err.0[i],
            ln_err: self.ln_err.0[i],
            grow: self.grow.0[i],
            shrink: self.shrink.0[i],
            dense: [six(&self.dense[0]), six(&self.dense[1]), six(&self.dense[2])],
        }
    }
}

/// One attempted step of size `h` from `y0` with first stage `k1`: six
/// evaluations, the error estimate and the step-size factors (`ln_err_prev`:
/// the previous accepted step's `Attempt::ln_err`). The same operations for
/// one state or several, so a lane of the batched path reproduces the
/// scalar step.
#[inline(always)]
pub fn attempt<T: Real, R: LaneRhs<T>>(rhs: &R, y0: &[T; 6], k1: &[T; 6], h: T, tol: T, x_floor: T, ln_err_prev: T) -> Attempt<T> {
    let c = T::splat;
    // Loops, not `array::from_fn`: its closures are separate functions that
    // a caller compiled for AVX2 would not inline.
    let stage = |ks: &[(&[T; 6], f64)]| -> [T; 6] {
        let mut out = *y0;
        for i in 0..6 {
            let mut acc = c(ks[0].1) * ks[0].0[i];
            for (k, a) in &ks[1..] {
                acc = acc + c(*a) * k[i];
            }
            out[i] = y0[i] + h * acc;
        }
        out
    };
    let k2 = rhs.eval_lanes(&stage(&[(k1, A21)]), false).0;
    let k3 = rhs.eval_lanes(&stage(&[(k1, A31), (&k2, A32)]), false).0;
    let k4 = rhs.eval_lanes(&stage(&[(k1, A41), (&k2, A42), (&k3, A43)]), false).0;
    let k5 = rhs.eval_lanes(&stage(&[(k1, A51), (&k2, A52), (&k3, A53), (&k4, A54)]), false).0;
    let k6 = rhs.eval_lanes(&stage(&[(k1, A61), (&k2, A62), (&k3, A63), (&k4, A64), (&k5, A65)]), false).0;
    let y1 = stage(&[(k1, A71), (&k3, A73), (&k4, A74), (&k5, A75), (&k6, A76)]);
    let (k7, e7) = rhs.eval_lanes(&y1, true);
    // Error estimate y1 − ŷ1, weighted.
    let norm = |y: &[T; 6]| (y[3] * y[3] + y[4] * y[4] + y[5] * y[5]).sqrt();
    let inv_p = c(1.0) / (tol * norm(y0).max(norm(&y1)));
    let inv_x = c(1.0) / (tol + x_floor);
    let mut err2 = c(0.0);
    for i in 0..6 {
        let e = h * (c(E1) * k1[i] + c(E3) * k3[i] + c(E4) * k4[i] + c(E5) * k5[i] + c(E6) * k6[i] + c(E7) * k7[i]);
        let w = e * if i < 3 { inv_x } else { inv_p };
        err2 = err2 + w * w;
    }
    let err = (err2 * c(1.0 / 6.0)).sqrt();
    // PI step-size control (Gustafsson), exponents as in DOPRI5: 0.9
    // err^(−0.7/5) err_prev^(0.4/5) on acceptance, 0.9 err^(−1/5) on
    // rejection (err > 1, where the floor does not bind), from logarithms.
    let ln_err = err.max(c(1e-10)).ln_pos();
    let grow = c(0.9) * (c(-0.14) * ln_err + c(0.08) * ln_err_prev).exp_small();
    let shrink = c(0.9) * (c(-0.2) * ln_err).exp_small();
    let mut dense = [[c(0.0); 6]; 3];
    for i in 0..6 {
        let r2 = y1[i] - y0[i];
        let r3 = h * k1[i] - r2;
        dense[0][i] = r3;
        dense[1][i] = r2 - h * k7[i] - r3;
        dense[2][i] = h * (c(D1) * k1[i] + c(D3) * k3[i] + c(D4) * k4[i] + c(D5) * k5[i] + c(D6) * k6[i] + c(D7) * k7[i]);
    }
    Attempt { y1, k7, e7, err, ln_err, grow, shrink, dense }
}

/// What became of an attempt. (Returned by value once per attempt: boxing
/// the step would allocate on every step.)
#[allow(clippy::large_enum_variant)]
pub enum Verdict {
    /// The step, and the evaluations it took.
    Accept(Step, u32),
    /// Try again with the trial's new (smaller) h.
    Retry,
    Fail(StepFailure, u32),
}

impl Dopri5 {
    pub fn new(tol: f64, h0: f64) -> Self {
        Dopri5 { tol, h: h0, f0: None, ln_err_prev: ERR_PREV_MIN.ln() }
    }

    /// Use `k`, with energy `e`, as F at the state the next step starts from
    /// (the caller has evaluated it already).
    pub fn seed(&mut self, k: Y, e: f64) {
        self.f0 = Some((k, e));
    }

    /// Start a step from `y0` no longer than `h_max` (see `step`).
    #[inline]
    pub fn begin(&mut self, rhs: &impl Rhs, y0: &Y, h_max: f64, x_floor: f64) -> Result<Trial, (StepFailure, u32)> {
        let mut evaluations = 0;
        let k1 = match self.f0 {
            Some((k, _)) => k,
            None => {
                evaluations += 1;
                rhs.eval(y0)
            }
        };
        let pnorm0 = (y0[3] * y0[3] + y0[4] * y0[4] + y0[5] * y0[5]).sqrt();
        let t = Trial { y0: *y0, k1, h: self.h.min(h_max), x_floor, tol: self.tol, ln_err_prev: self.ln_err_prev, pnorm0, evaluations };
        if t.too_small() {
            return Err((StepFailure::StepTooSmall, evaluations));
        }
        Ok(t)
    }

    /// Accept `a` (an attempt of `t`), or shrink `t.h` for another, or give up.
    #[inline]
    pub fn judge(&mut self, t: &mut Trial, a: &Attempt<f64>) -> Verdict {
        t.evaluations += 6;
        let (err, y0, y1, h) = (a.err, &t.y0, &a.y1, t.h);
        if !err.is_finite() || !finite(y1) {
            // Shrink hard and retry; a genuinely singular state fails on step size.
            t.h *= 0.1;
            if t.evaluations > 600 {
                return Verdict::Fail(StepFailure::NonFinite, t.evaluations);
            }
            return if t.too_small() { Verdict::Fail(StepFailure::StepTooSmall, t.evaluations) } else { Verdict::Retry };
        }
        if err <= 1.0 {
            self.ln_err_prev = a.ln_err.max(ERR_PREV_MIN.ln());
            self.h = h * a.grow.clamp(0.2, 5.0);
            self.f0 = Some((a.k7, a.e7));
            let [r3, r4, r5] = a.dense;
            let step = Step { y0: *y0, y1: *y1, h, energy1: a.e7, interp: Interp::Dopri { r3, r4, r5 } };
            return Verdict::Accept(step, t.evaluations);
        }
        t.h *= a.shrink.clamp(0.1, 0.9);
        if t.too_small() {
            Verdict::Fail(StepFailure::StepTooSmall, t.evaluations)
        } else {
            Verdict::Retry
        }
    }

    /// Take one accepted step no longer than `h_max`; returns it and the
    /// evaluations spent. `x_floor` is added to the position tolerance: the
    /// caller's estimate of coordinate round-off, so states far out keep
    /// growing their steps.
    pub fn step<R: Rhs>(&mut self, rhs: &R, y0: &Y, h_max: f64, x_floor: f64) -> Result<(Step, u32), (StepFailure, u32)> {
        let mut t = self.begin(rhs, y0, h_max, x_floor)?;
        loop {
            let a = attempt(rhs, &t.y0, &t.k1, t.h, t.tol, t.x_floor, t.ln_err_prev);
            match self.judge(&mut t, &a) {
                Verdict::Accept(step, n) => return Ok((step, n)),
                Verdict::Retry => {}
                Verdict::Fail(f, n) => return Err((f, n)),
            }
        }
    }
}

/// Smallest previous error the controller remembers.
const ERR_PREV_MIN: f64 = 1e-4;

impl Trial {
    /// The step size has collapsed below round-off.
    #[inline]
    fn too_small(&self) -> bool {
        !(self.h > 1e-14 * (1.0 + self.pnorm0.recip().min(1.0)))
    }
}

//! Dormand–Prince 5(4) with error control and its fourth-order dense output
//! (Hairer, Nørsett & Wanner, "Solving ODEs I", code DOPRI5). FSAL: six new
//! evaluations per accepted step.

use super::{finite, Interp, Rhs, Step, Y};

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
/// `tol` for positions (absolute, in M, plus the caller's round-off
/// floor) and `tol·|p|` for momenta (relative), so the tolerance means
/// "position error per step in units of M".
pub struct Dopri5 {
    pub tol: f64,
    /// Step size proposed for the next step.
    pub h: f64,
    /// F(y) at the current state (first stage, FSAL).
    f0: Option<(Y, f64)>,
    /// Previous accepted error norm, for the PI controller.
    err_prev: f64,
}

/// Why an adaptive step failed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepFailure {
    NonFinite,
    StepTooSmall,
}

impl Dopri5 {
    pub fn new(tol: f64, h0: f64) -> Self {
        Dopri5 { tol, h: h0, f0: None, err_prev: 1e-4 }
    }

    /// Take one accepted step no longer than `h_max`; returns it and the
    /// evaluations spent. `x_floor` is added to the position tolerance: the
    /// caller's estimate of coordinate round-off, so rays far out (skies of
    /// 1e15 M) keep growing their steps.
    pub fn step(&mut self, rhs: &impl Rhs, y0: &Y, h_max: f64, x_floor: f64) -> Result<(Step, u32), (StepFailure, u32)> {
        let mut evals = 0u32;
        let k1 = match self.f0 {
            Some((k, _)) => k,
            None => {
                evals += 1;
                rhs.eval(y0)
            }
        };
        let pnorm0 = (y0[3] * y0[3] + y0[4] * y0[4] + y0[5] * y0[5]).sqrt();
        let mut h = self.h.min(h_max);
        loop {
            if !(h > 1e-14 * (1.0 + pnorm0.recip().min(1.0))) {
                return Err((StepFailure::StepTooSmall, evals));
            }
            let mut y = *y0;
            for i in 0..6 {
                y[i] = y0[i] + h * A21 * k1[i];
            }
            let k2 = rhs.eval(&y);
            for i in 0..6 {
                y[i] = y0[i] + h * (A31 * k1[i] + A32 * k2[i]);
            }
            let k3 = rhs.eval(&y);
            for i in 0..6 {
                y[i] = y0[i] + h * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i]);
            }
            let k4 = rhs.eval(&y);
            for i in 0..6 {
                y[i] = y0[i] + h * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i]);
            }
            let k5 = rhs.eval(&y);
            for i in 0..6 {
                y[i] = y0[i] + h * (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i]);
            }
            let k6 = rhs.eval(&y);
            let mut y1 = *y0;
            for i in 0..6 {
                y1[i] = y0[i] + h * (A71 * k1[i] + A73 * k3[i] + A74 * k4[i] + A75 * k5[i] + A76 * k6[i]);
            }
            let (k7, e7) = rhs.eval_with_energy(&y1);
            evals += 6;

            // Error estimate y1 − ŷ1, weighted.
            let pnorm1 = (y1[3] * y1[3] + y1[4] * y1[4] + y1[5] * y1[5]).sqrt();
            let pscale = self.tol * pnorm0.max(pnorm1);
            let xscale = self.tol + x_floor;
            let mut err2 = 0.0;
            for i in 0..6 {
                let e = h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]);
                let sc = if i < 3 { xscale } else { pscale };
                err2 += (e / sc) * (e / sc);
            }
            let err = (err2 / 6.0).sqrt();
            if !err.is_finite() || !finite(&y1) {
                // Shrink hard and retry; a genuinely singular state fails on step size.
                h *= 0.1;
                if evals > 600 {
                    return Err((StepFailure::NonFinite, evals));
                }
                continue;
            }
            if err <= 1.0 {
                // PI step-size control (Gustafsson), exponents as in DOPRI5.
                let fac = 0.9 * err.max(1e-10).powf(-0.7 / 5.0) * self.err_prev.powf(0.4 / 5.0);
                self.err_prev = err.max(1e-4);
                self.h = h * fac.clamp(0.2, 5.0);
                self.f0 = Some((k7, e7));
                let mut r3 = [0.0; 6];
                let mut r4 = [0.0; 6];
                let mut r5 = [0.0; 6];
                for i in 0..6 {
                    let r2 = y1[i] - y0[i];
                    r3[i] = h * k1[i] - r2;
                    r4[i] = r2 - h * k7[i] - r3[i];
                    r5[i] = h * (D1 * k1[i] + D3 * k3[i] + D4 * k4[i] + D5 * k5[i] + D6 * k6[i] + D7 * k7[i]);
                }
                let step = Step { y0: *y0, y1, h, energy1: e7, interp: Interp::Dopri { r3, r4, r5 } };
                return Ok((step, evals));
            }
            h *= (0.9 * err.powf(-0.2)).clamp(0.1, 0.9);
        }
    }
}

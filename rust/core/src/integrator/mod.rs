//! Generic steppers for an ODE  dy/dτ = F(y), y = (x, p) ∈ R⁶: RK4 with a
//! fixed step, Dormand–Prince 5(4) with error control, and its attempts for
//! four states in lockstep. Nothing here knows what F is (the ray equations
//! are `geodesic`'s). Each stepper returns accepted `Step`s that carry an
//! interpolant, so a caller can locate events inside a step instead of at
//! its end.

pub mod dopri5;
pub mod lockstep;
pub mod rk4;

/// The state: a position (0..3) and a second vector (3..6), which the
/// adaptive error norm measures relative to its length.
pub type Y = [f64; 6];

/// A right-hand side F. Beside dy/dτ it gives a scalar of the state that a
/// caller watches at step ends (its "energy": the tracer's is the photon's
/// normal-observer energy).
pub trait Rhs {
    /// dy/dτ and the energy at y.
    fn eval_with_energy(&self, y: &Y) -> (Y, f64);
    /// dy/dτ alone: what the inner stages of a step need.
    fn eval(&self, y: &Y) -> Y {
        self.eval_with_energy(y).0
    }
}

/// The right-hand side for one state (`T = f64`) or several in lockstep.
pub trait LaneRhs<T> {
    /// dy/dτ, and with `with_energy` the energy (NaN otherwise).
    fn eval_lanes(&self, y: &[T; 6], with_energy: bool) -> ([T; 6], T);
}

impl<R: Rhs> LaneRhs<f64> for R {
    #[inline(always)]
    fn eval_lanes(&self, y: &Y, with_energy: bool) -> (Y, f64) {
        if with_energy {
            self.eval_with_energy(y)
        } else {
            (self.eval(y), f64::NAN)
        }
    }
}

/// How to evaluate the state inside an accepted step, θ ∈ [0, 1].
#[derive(Clone, Copy, Debug)]
pub enum Interp {
    /// y(θ) = y0 + θ (y1 − y0).
    Linear,
    /// Cubic Hermite from the end states and their derivatives (scaled by h).
    Hermite { hf0: Y, hf1: Y },
    /// Dormand–Prince fourth-order continuous extension (Hairer's rcont3..5).
    Dopri { r3: Y, r4: Y, r5: Y },
}

/// One accepted step from y0 to y1 over path length h.
#[derive(Clone, Copy, Debug)]
pub struct Step {
    pub y0: Y,
    pub y1: Y,
    pub h: f64,
    /// The right-hand side's energy at y1 (`Rhs::eval_with_energy`).
    pub energy1: f64,
    pub interp: Interp,
}

impl Step {
    /// The state at fraction θ of the step.
    #[inline]
    pub fn at(&self, theta: f64) -> Y {
        let mut out = [0.0; 6];
        match &self.interp {
            Interp::Linear => {
                for i in 0..6 {
                    out[i] = self.y0[i] + theta * (self.y1[i] - self.y0[i]);
                }
            }
            Interp::Hermite { hf0, hf1 } => {
                let t = theta;
                let t2 = t * t;
                let t3 = t2 * t;
                let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
                let h10 = t3 - 2.0 * t2 + t;
                let h01 = -2.0 * t3 + 3.0 * t2;
                let h11 = t3 - t2;
                for i in 0..6 {
                    out[i] = h00 * self.y0[i] + h10 * hf0[i] + h01 * self.y1[i] + h11 * hf1[i];
                }
            }
            Interp::Dopri { r3, r4, r5 } => {
                let t = theta;
                let t1 = 1.0 - t;
                for i in 0..6 {
                    let r2 = self.y1[i] - self.y0[i];
                    out[i] = self.y0[i] + t * (r2 + t1 * (r3[i] + t * (r4[i] + t1 * r5[i])));
                }
            }
        }
        out
    }

    #[inline]
    pub fn position_at(&self, theta: f64) -> glam::DVec3 {
        let y = self.at(theta);
        glam::DVec3::new(y[0], y[1], y[2])
    }
}

#[inline]
pub(crate) fn axpy(y: &Y, h: f64, k: &Y) -> Y {
    let mut o = *y;
    for i in 0..6 {
        o[i] += h * k[i];
    }
    o
}

#[inline]
pub(crate) fn finite(y: &Y) -> bool {
    y.iter().all(|v| v.is_finite())
}

//! Classical fourth-order Runge–Kutta with a fixed step in path length.

use super::{axpy, Interp, Rhs, Step, Y};

pub struct Rk4 {
    pub h: f64,
    /// F(y) at the current state, reused as the first stage (and for Hermite output).
    f0: Option<(Y, f64)>,
}

impl Rk4 {
    pub fn new(h: f64) -> Self {
        Rk4 { h, f0: None }
    }

    /// Use `k`, with energy `e`, as F at the state the next step starts from.
    pub fn seed(&mut self, k: Y, e: f64) {
        self.f0 = Some((k, e));
    }

    /// One step of length min(h, h_max); returns the step and the evaluations spent.
    pub fn step(&mut self, rhs: &impl Rhs, y0: &Y, h_max: f64) -> (Step, u32) {
        let h = self.h.min(h_max);
        let mut evaluations = 3;
        let k1 = match self.f0 {
            Some((k, _)) => k,
            None => {
                evaluations += 1;
                rhs.eval(y0)
            }
        };
        let k2 = rhs.eval(&axpy(y0, 0.5 * h, &k1));
        let k3 = rhs.eval(&axpy(y0, 0.5 * h, &k2));
        let k4 = rhs.eval(&axpy(y0, h, &k3));
        let mut y1 = *y0;
        for i in 0..6 {
            y1[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        // F(y1) is the next step's first stage, so the Hermite interpolant is free.
        let (f1, e1) = rhs.eval_with_energy(&y1);
        evaluations += 1;
        self.f0 = Some((f1, e1));
        let mut hf0 = k1;
        let mut hf1 = f1;
        for i in 0..6 {
            hf0[i] *= h;
            hf1[i] *= h;
        }
        (Step { y0: *y0, y1, h, energy1: e1, interp: Interp::Hermite { hf0, hf1 } }, evaluations)
    }
}

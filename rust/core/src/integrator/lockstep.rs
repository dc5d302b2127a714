//! Four states' Dormand–Prince attempts in lockstep: the stages of `attempt`
//! on `F4` lanes, compiled once more for x86-64-v3 (AVX2, FMA) and picked at
//! run time, with the baseline build as the fallback. Each lane has its own
//! state and step size; the caller judges every lane on its own
//! (`Dopri5::judge`), so accept/reject is per lane; the step-size factors
//! and dense coefficients `judge` uses are computed here, lane-wise.

use multiversion::multiversion;

use super::dopri5::{attempt, Attempt};
use super::LaneRhs;
use crate::lanes::F4;

/// `attempt` for four states of a right-hand side that evaluates four lanes at once.
#[multiversion(targets("x86_64+avx+avx2+fma", "aarch64+neon"))]
pub fn attempt4<R: LaneRhs<F4>>(rhs: &R, y0: &[F4; 6], k1: &[F4; 6], h: F4, tol: F4, x_floor: F4, ln_err_prev: F4) -> Attempt<F4> {
    attempt(rhs, y0, k1, h, tol, x_floor, ln_err_prev)
}

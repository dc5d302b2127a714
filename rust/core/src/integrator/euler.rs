//! The paper's baseline, kept faithful so it can serve as the yardstick:
//! explicit Euler with a fixed step dτ (default 0.01) in coordinate path length.
//! Each step solves the null condition for v^t (the past-directed root), updates
//! the spatial velocity with the Christoffel term, renormalises it to unit
//! Euclidean length, then moves. (We evaluate in f64 where the paper used f32;
//! the truncation error of dτ = 0.01 dominates either way.)

use glam::DVec3;

use super::{Interp, Step, Y};
use crate::metric::past_directed_vt;
use crate::spacetime::Spacetime;

/// Advance (x, unit direction) by one Euler step. Returns the step as a
/// `Step` whose state slots hold (x, direction), with a linear interpolant,
/// or None where the null condition has no past-directed root.
pub fn euler_step(st: &Spacetime, x: DVec3, dir: DVec3, dtau: f64) -> Option<Step> {
    let geometry = st.local_geometry(x);
    let vt = past_directed_vt(&geometry.metric, dir)?;
    let a = geometry.christoffel_acceleration([vt, dir.x, dir.y, dir.z]);
    let v = dir + DVec3::new(a[1], a[2], a[3]) * dtau;
    let n = v.length();
    if !(n > 0.0 && n.is_finite()) {
        return None;
    }
    let d1 = v / n;
    let x1 = x + d1 * dtau;
    let y0: Y = [x.x, x.y, x.z, dir.x, dir.y, dir.z];
    let y1: Y = [x1.x, x1.y, x1.z, d1.x, d1.y, d1.z];
    Some(Step { y0, y1, h: dtau, energy1: vt.abs(), interp: Interp::Linear })
}

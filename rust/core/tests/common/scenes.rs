//! Scenes and random states shared by tests/rhs.rs and examples/rhs_bench.rs
//! (included by path in both).

use glam::DVec3;
use gravlensx_core::spacetime::{KerrHole, Spacetime};

/// Deterministic uniform numbers in [0, 1).
pub struct Lcg(pub u64);
impl Lcg {
    pub fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    /// A random unit vector.
    pub fn unit(&mut self) -> DVec3 {
        loop {
            let v = DVec3::new(self.next(), self.next(), self.next()) * 2.0 - 1.0;
            let n = v.length();
            if n > 0.1 && n < 1.0 {
                return v / n;
            }
        }
    }
}

/// 1 hole (a = 0.9, off the origin), 2 (the paper's), 3 (the paper's
/// triangle) or n on a ring of radius 40; `tilted` turns every spin axis away
/// from z. Capture spheres of 1.6 m.
pub fn scene(n: usize, tilted: bool) -> Spacetime {
    let layout: Vec<(DVec3, f64, f64)> = match n {
        1 => vec![(DVec3::new(0.5, -0.3, 0.2), 1.0, 0.9)],
        2 => vec![(DVec3::new(-30.0, 0.0, 0.0), 1.0, 1.0), (DVec3::new(30.0, 0.0, 0.0), 0.5, -0.5)],
        3 => vec![
            (DVec3::new(30.0, 17.32, 0.0), 1.0, 1.0),
            (DVec3::new(-30.0, 17.32, 0.0), 1.0, -1.0),
            (DVec3::new(0.0, -34.64, 0.0), 1.0, 1.0),
        ],
        _ => (0..n)
            .map(|k| {
                let phi = k as f64 * std::f64::consts::TAU / n as f64;
                let m = 0.5 + 0.5 * (k % 2) as f64;
                (40.0 * DVec3::new(phi.cos(), phi.sin(), 0.0), m, if k % 3 == 0 { -0.9 * m } else { 0.7 * m })
            })
            .collect(),
    };
    let holes = layout
        .into_iter()
        .enumerate()
        .map(|(k, (pos, m, a))| {
            let axis = if tilted { DVec3::new(0.3 + 0.2 * k as f64, -0.5, 1.0 - 0.1 * k as f64).normalize() } else { DVec3::Z };
            KerrHole::new(pos, m, axis * a, 1.6 * m)
        })
        .collect();
    Spacetime::new(holes)
}

//! Regions of a scene: a near-field ball around each hole and the far field
//! (inside the sky sphere, outside the balls), and where a ray leaves them.

use glam::DVec3;
use gravlensx_core::scene::{InputError, Scene};
use serde::{Deserialize, Serialize};

use crate::config::FieldConfig;
use crate::prior::PointMass;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Region {
    Near(usize),
    Far,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NearRegion {
    pub hole: usize,
    pub center: [f64; 3],
    pub radius: f64,
    /// The hole's mass (for the far field's weak-field prior; 0 in files
    /// written before it existed, which had no prior).
    #[serde(default)]
    pub mass: f64,
    /// The hole's spin vector over its mass, a/m along the spin axis (for
    /// the near field's hole frame; 0 in files written before it existed).
    #[serde(default)]
    pub spin: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    pub near: Vec<NearRegion>,
    pub sky_center: [f64; 3],
    pub sky_radius: f64,
    pub margin: f64,
}

fn v3(a: [f64; 3]) -> DVec3 {
    DVec3::from_array(a)
}

impl Layout {
    /// The regions for `scene`: near balls of the configured radius, shrunk to
    /// 0.45 of the distance to the nearest other hole (so balls never touch)
    /// and kept inside the sky. Errors name the offending hole.
    pub fn new(scene: &Scene, cfg: &FieldConfig) -> Result<Layout, InputError> {
        let holes = &scene.spacetime.holes;
        let sky_c = scene.sky.center;
        let sky_r = scene.sky.radius;
        let mut near = Vec::new();
        for (k, h) in holes.iter().enumerate() {
            let mut r = cfg.near_radius;
            for (j, o) in holes.iter().enumerate() {
                if j != k {
                    r = r.min(0.45 * (h.position - o.position).length());
                }
            }
            r = r.min(sky_r - (h.position - sky_c).length() - 4.0 * cfg.margin);
            let inner = h.exclusion_radius();
            // Too small, or NaN.
            if r.partial_cmp(&(2.0 * inner + cfg.margin)) != Some(std::cmp::Ordering::Greater) {
                return Err(InputError::new(
                    format!("black_holes[{k}]"),
                    format!(
                        "no room for a near field (radius would be {r:.3} M, needs more than {:.3}): \
                         holes too close to each other or to the sky sphere",
                        2.0 * inner + cfg.margin
                    ),
                ));
            }
            let spin = h.frame.z_axis * (h.a / h.mass);
            near.push(NearRegion { hole: k, center: h.position.to_array(), radius: r, mass: h.mass, spin: spin.to_array() });
        }
        Ok(Layout { near, sky_center: sky_c.to_array(), sky_radius: sky_r, margin: cfg.margin })
    }

    pub fn regions(&self) -> Vec<Region> {
        let mut v: Vec<Region> = (0..self.near.len()).map(Region::Near).collect();
        v.push(Region::Far);
        v
    }

    pub fn center(&self, k: usize) -> DVec3 {
        v3(self.near[k].center)
    }

    /// The region containing x (inside a near ball, else far).
    pub fn region_of(&self, x: DVec3) -> Region {
        for (k, n) in self.near.iter().enumerate() {
            if (x - v3(n.center)).length() < n.radius {
                return Region::Near(k);
            }
        }
        Region::Far
    }

    /// How far x is past the boundary of `region` (positive: it has left).
    /// Boundaries sit `margin` outside a near ball and inside it for the far
    /// field, so consecutive segments overlap. `came_from`: the near ball a
    /// far segment started from, whose boundary it cannot cross again (a ray
    /// leaving a lone hole's ball, far outside its photon orbits, is past its
    /// last radial turning point: it never turns back).
    pub fn past_boundary(&self, region: Region, x: DVec3, came_from: Option<usize>) -> f64 {
        match region {
            Region::Near(k) => (x - self.center(k)).length() - (self.near[k].radius + self.margin),
            Region::Far => {
                let mut s = (x - v3(self.sky_center)).length() - self.sky_radius;
                for (k, n) in self.near.iter().enumerate() {
                    if came_from != Some(k) {
                        s = s.max(n.radius - self.margin - (x - v3(n.center)).length());
                    }
                }
                s
            }
        }
    }

    /// Straight-line length from p along unit d to the first near ball
    /// boundary (radius − margin) it would enter, other than `came_from`'s,
    /// else to the sky sphere.
    pub fn far_jump(&self, p: DVec3, d: DVec3, came_from: Option<usize>) -> f64 {
        let mut best = ray_sphere_exit(p - v3(self.sky_center), d, self.sky_radius);
        for (k, n) in self.near.iter().enumerate() {
            if came_from == Some(k) {
                continue;
            }
            if let Some(t) = ray_sphere_entry(p - v3(n.center), d, n.radius - self.margin) {
                best = best.min(t);
            }
        }
        best.max(0.0)
    }

    /// The holes as the weak-field prior sees them: centre, mass, smallest
    /// closest approach used (half the near radius) and spin vector. (A
    /// near-field prior in first order was tried: its networks came out less
    /// accurate and took twice as long to train, the closed form being wrong
    /// where near fields work; the integrated forms are not, outside their cores.)
    pub fn prior_holes(&self) -> Vec<PointMass> {
        self.near.iter().map(|n| PointMass::new(n.center, n.mass, 0.5 * n.radius).spinning(n.spin.map(|s| s * n.mass))).collect()
    }

    /// What a near field's hole frame needs: the hole's spin over its mass,
    /// and the unit direction of the Newtonian pull of the other holes at
    /// its centre (zero for a lone hole).
    pub fn hole_frame(&self, k: usize) -> ([f64; 3], [f64; 3]) {
        (self.near[k].spin, self.pull_of_others(k).normalize_or_zero().to_array())
    }

    /// The Newtonian pull of the other holes at hole k's centre (Σ m r/r³).
    fn pull_of_others(&self, k: usize) -> DVec3 {
        let c = self.center(k);
        let mut pull = DVec3::ZERO;
        for (j, n) in self.near.iter().enumerate() {
            if j != k {
                let r = v3(n.center) - c;
                pull += r * (n.mass / r.length().powi(3));
            }
        }
        pull
    }

    /// How hole k sees each other hole: (mass, distance, and the cosines of
    /// its direction with k's spin axis, with the others' pull and with
    /// their cross product). These pin the neighbours down up to a rotation
    /// that keeps the spin and the pull, and tell a neighbourhood from its
    /// mirror image (whose spin would turn the other way).
    fn neighbourhood(&self, k: usize) -> Vec<[f64; 5]> {
        let s = v3(self.near[k].spin).normalize_or_zero();
        let p = self.pull_of_others(k).normalize_or_zero();
        let q = s.cross(p);
        let c = self.center(k);
        let others = self.near.iter().enumerate().filter(|&(j, _)| j != k);
        others
            .map(|(_, n)| {
                let r = v3(n.center) - c;
                let u = r.normalize_or_zero();
                [n.mass, r.length(), s.dot(u), p.dot(u), q.dot(u)]
            })
            .collect()
    }

    /// Whether holes j and k look alike to a near field in its hole frame:
    /// equal mass, spin magnitude and near radius (to 1e-6), and
    /// neighbourhoods that a rotation taking j's spin and pull to k's takes
    /// onto each other (masses to 1e-6, distances and angles to 1e-3: the
    /// other holes bend rays inside a ball far less than the network errs,
    /// so a triangle given to four digits still counts as equilateral). The
    /// frame's inputs (radius, angle, spin and pull in the ray's frame) then
    /// mean the same bending for both, up to the other holes' own spins,
    /// which the rotation need not keep (their frame dragging falls off as
    /// a/r²). The paper's triangle, spins 1, −1, 1, is one such case.
    pub fn alike(&self, j: usize, k: usize) -> bool {
        let (a, b) = (&self.near[j], &self.near[k]);
        let rel = |x: f64, y: f64, tol: f64| (x - y).abs() <= tol * x.abs().max(y.abs());
        if !(rel(a.mass, b.mass, 1e-6) && rel(a.radius, b.radius, 1e-6) && (v3(a.spin).length() - v3(b.spin).length()).abs() <= 1e-6) {
            return false;
        }
        let same =
            |x: &[f64; 5], y: &[f64; 5]| rel(x[0], y[0], 1e-6) && rel(x[1], y[1], 1e-3) && (2..5).all(|i| (x[i] - y[i]).abs() <= 1e-3);
        let mut unmatched = self.neighbourhood(k);
        for x in self.neighbourhood(j) {
            match unmatched.iter().position(|y| same(&x, y)) {
                Some(i) => {
                    unmatched.swap_remove(i);
                }
                None => return false,
            }
        }
        unmatched.is_empty()
    }

    /// Per near field, the first hole whose network it shares (itself if
    /// none before it is `alike`). Without sharing, every hole its own.
    pub fn near_leaders(&self, share: bool) -> Vec<usize> {
        (0..self.near.len()).map(|k| if share { (0..k).find(|&j| self.alike(j, k)).unwrap_or(k) } else { k }).collect()
    }

    /// (centre, length scale, τ scale) that normalise a region's network inputs.
    pub fn normalisation(&self, region: Region, far_run_in: f64) -> (DVec3, f64, f64) {
        match region {
            Region::Near(k) => (self.center(k), self.near[k].radius, 2.0 * self.near[k].radius),
            Region::Far => (v3(self.sky_center), self.sky_radius + far_run_in, 2.0 * self.sky_radius),
        }
    }
}

/// Entry distance into a sphere of radius r about the origin, for a line
/// from o along unit d (None if it misses or the sphere is behind).
pub fn ray_sphere_entry(o: DVec3, d: DVec3, r: f64) -> Option<f64> {
    let b = o.dot(d);
    let c = o.length_squared() - r * r;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t >= 0.0).then_some(t)
}

/// Exit distance from a sphere of radius r about the origin (0 if outside it).
pub fn ray_sphere_exit(o: DVec3, d: DVec3, r: f64) -> f64 {
    let b = o.dot(d);
    let c = o.length_squared() - r * r;
    let disc = (b * b - c).max(0.0);
    (-b + disc.sqrt()).max(0.0)
}

//! The fields' weak-field prior: what the holes do to a ray where their
//! field is weak, in closed form or by a cheap integration, added to the
//! network's output so that the network learns only what it misses (beyond
//! the paper).
//!
//! Every kind describes rays by their start (p, d), d the unit coordinate
//! direction at p, and gives the offset w(τ) = x(τ) − (p + τ d) at Euclidean
//! path lengths τ in the Kerr–Schild coordinates the fields use.
//!
//! - [`PriorKind::FirstOrder`]: each hole bends the straight line to first
//!   order in m/r (closed form, see `FirstOrderLine`). It misses the
//!   second-order self-terms m²/b² and, with several holes, the coupling of
//!   the superposed metric: camera rays of the three-hole scene that meet
//!   no near ball leave the sky 3.3° off the exact ray (median; 2.7° off the
//!   exact spinless one), against 0.34° for one of those holes alone.
//! - [`PriorKind::Integrated`]: the null geodesic of the scene's own
//!   superposed Kerr–Schild metric with every spin set to zero (the core's
//!   `Spacetime`, so every order of each hole's bending and of the holes'
//!   coupling), integrated by RK4 in τ with steps of 0.4 of the distance to
//!   the nearest hole (0.5–32 M) and interpolated by cubic Hermite: about
//!   ten steps per far segment; against the exact spinless ray (three
//!   holes, `examples/far_prior.rs`) 0.0025° median exit error, 0.005 M
//!   where a ray reaches a near ball. It leaves the spins' share (frame
//!   dragging, the Kerr shape of each field): 0.65° against the exact ray.
//! - [`PriorKind::IntegratedWithSpins`]: the same integration of the
//!   scene's metric, spins included, at the same cost (9 µs per camera ray
//!   to 144 M on one core): 0.0025° against the exact ray. Outside the cores
//!   a network then learns only the steps' error; inside them (the strong
//!   field, the photon orbits) all the bending, as without a prior.
//!
//! A ray that comes within a core radius (half the near radius, at least
//! 8 m) of a hole goes on along its tangent from there, so the prior stays
//! finite and smooth for a line through a hole, and a near field (which
//! may add the prior too, `FieldConfig::near_prior`) is left the part
//! where coarse steps would not do. Paths are cached by start, so a
//! segment's later samples reuse them.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use glam::DVec3;
use gravlensx_core::geodesic::ray_start;
use gravlensx_core::spacetime::{KerrHole, Spacetime};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which prior a field adds (`FieldConfig::weak_field_form`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PriorKind {
    /// First-order bending of the straight line by each hole.
    #[default]
    FirstOrder,
    /// The spinless holes' geodesics, integrated.
    Integrated,
    /// The scene's own geodesics, spins included, integrated the same way
    /// (outside the cores the network then learns only the integration's
    /// error).
    IntegratedWithSpins,
}

/// One hole as the prior sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointMass {
    pub center: DVec3,
    pub mass: f64,
    /// The first-order form's smallest closest approach, and the integrated
    /// forms' core radius (there at least 8 m).
    pub soft: f64,
    /// The spin vector (a along the axis, in M; only `IntegratedWithSpins` reads it).
    pub spin: DVec3,
}

impl PointMass {
    /// A hole at `center` of `mass`, `soft` as above, no spin.
    pub fn new(center: [f64; 3], mass: f64, soft: f64) -> PointMass {
        PointMass { center: DVec3::from_array(center), mass, soft, spin: DVec3::ZERO }
    }

    /// The same hole spinning with spin vector `spin` (a along the axis).
    pub fn spinning(self, spin: [f64; 3]) -> PointMass {
        PointMass { spin: DVec3::from_array(spin), ..self }
    }
}

/// The prior of one field.
pub struct Prior {
    pub kind: PriorKind,
    pub holes: Vec<PointMass>,
    /// The metric the integrated forms follow (the holes without their
    /// spins, or with them).
    metric: Option<Spacetime>,
    cache: Mutex<PathCache>,
}

impl Clone for Prior {
    fn clone(&self) -> Prior {
        Prior { kind: self.kind, holes: self.holes.clone(), metric: self.metric.clone(), cache: Mutex::default() }
    }
}

impl std::fmt::Debug for Prior {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Prior").field("kind", &self.kind).field("holes", &self.holes).finish()
    }
}

/// Rays with fewer τs than this are offset one by one, without rayon.
const PARALLEL_RAYS: usize = 64;

impl Prior {
    /// None when no hole has mass (a file written before the prior existed).
    pub fn new(kind: PriorKind, holes: &[PointMass]) -> Option<Prior> {
        if holes.iter().all(|h| h.mass == 0.0) {
            return None;
        }
        let spin = |h: &PointMass| if kind == PriorKind::IntegratedWithSpins { h.spin } else { DVec3::ZERO };
        let metric = (kind != PriorKind::FirstOrder)
            .then(|| Spacetime::new(holes.iter().map(|h| KerrHole::new(h.center, h.mass, spin(h), 0.0)).collect()));
        Some(Prior { kind, holes: holes.to_vec(), metric, cache: Mutex::default() })
    }

    /// Offsets w (R·K·3, f32) of rays `starts` (p then d) at their K τs each.
    pub fn offsets(&self, starts: &[[f32; 6]], taus: &[f32], k: usize) -> Vec<f32> {
        let mut out = vec![0f32; starts.len() * k * 3];
        let one = |(s, (t, o)): (&[f32; 6], (&[f32], &mut [f32]))| self.ray_offsets(s, t, o);
        if starts.len() < PARALLEL_RAYS {
            starts.iter().zip(taus.chunks(k).zip(out.chunks_mut(3 * k))).for_each(one);
        } else {
            starts.par_iter().zip(taus.par_chunks(k).zip(out.par_chunks_mut(3 * k))).for_each(one);
        }
        out
    }

    /// One ray's offsets at `taus` into `out` (3 per τ). A ray whose
    /// integration fails (not seen outside the cores) or whose τs are not
    /// finite keeps the straight line.
    pub fn ray_offsets(&self, start: &[f32; 6], taus: &[f32], out: &mut [f32]) {
        let p = DVec3::new(start[0] as f64, start[1] as f64, start[2] as f64);
        let d = DVec3::new(start[3] as f64, start[4] as f64, start[5] as f64);
        match self.kind {
            PriorKind::FirstOrder => {
                let lines: Vec<FirstOrderLine> = self.holes.iter().map(|h| FirstOrderLine::new(p, d, h)).collect();
                for (&t, o) in taus.iter().zip(out.chunks_exact_mut(3)) {
                    let w = lines.iter().fold(DVec3::ZERO, |w, l| w + l.pull * l.g(t as f64));
                    o.copy_from_slice(&w.as_vec3().to_array());
                }
            }
            PriorKind::Integrated | PriorKind::IntegratedWithSpins => {
                let (lo, hi) = taus.iter().fold((0f32, 0f32), |(lo, hi), &t| (lo.min(t), hi.max(t)));
                let ahead = self.cached_path(start, p, d, hi as f64);
                let behind = if lo < 0.0 { self.cached_path(start, p, d, lo as f64) } else { ahead.clone() };
                let (Some(ahead), Some(behind)) = (ahead, behind) else {
                    out.fill(0.0);
                    return;
                };
                for (&t, o) in taus.iter().zip(out.chunks_exact_mut(3)) {
                    let t = t as f64;
                    let x = if t >= 0.0 { ahead.at(t) } else { behind.at(t) };
                    let w = x - (p + d * t);
                    o.copy_from_slice(&(if w.is_finite() { w } else { DVec3::ZERO }).as_vec3().to_array());
                }
            }
        }
    }

    /// `path`, from the cache when it already reaches `end`: a segment's
    /// coarse and fine samples, and the trust checks, come in separate
    /// calls. Paths never shorten their last step to `end`, so a longer
    /// path's nodes begin with a shorter one's, and a cached answer is the
    /// same as a fresh one.
    fn cached_path(&self, start: &[f32; 6], p: DVec3, d: DVec3, end: f64) -> Option<Arc<Path>> {
        let key = (start.map(f32::to_bits), end < 0.0);
        let covers = |path: &Arc<Path>| path.reach >= end.abs();
        if let Ok(cache) = self.cache.lock() {
            if let Some(hit) = cache.get(&key).filter(|path| covers(path)) {
                return Some(hit);
            }
        }
        let path = Arc::new(self.path(p, d, end)?);
        if let Ok(mut cache) = self.cache.lock() {
            cache.put(key, path.clone());
        }
        Some(path)
    }

    /// The integrated ray from τ = 0 to `end` (either sign) or a little
    /// beyond, or None where the start admits no past-directed null ray or
    /// the integration goes non-finite.
    fn path(&self, p: DVec3, d: DVec3, end: f64) -> Option<Path> {
        if !end.is_finite() {
            return None;
        }
        let st = self.metric.as_ref()?;
        let start = ray_start(st, p, d)?;
        let p_t = start.p_t;
        let y0 = start.y;
        let mut y = State { x: p, p: DVec3::new(y0[3], y0[4], y0[5]) };
        let sign = if end < 0.0 { -1.0 } else { 1.0 };
        let mut tau = 0.0;
        let mut nodes = vec![Node { tau, x: p, u: d }];
        // k1 of each step is the rate at the node before it (which also gives the node's u).
        let mut k1 = rate(st, p_t, &y)?;
        while tau * sign < end * sign {
            let (nearest, core) = self
                .holes
                .iter()
                .map(|h| ((y.x - h.center).length(), core_radius(h)))
                .fold((f64::INFINITY, 0.0), |a, b| if b.0 - b.1 < a.0 - a.1 { b } else { a });
            if nearest < core {
                // Inside a core: on along the tangent from the last node.
                return Some(Path { nodes, reach: f64::INFINITY });
            }
            if nodes.len() > MAX_STEPS {
                return Some(Path { nodes, reach: f64::INFINITY });
            }
            // At most 32 M, or a fifth of the distance beyond 160 M, so a
            // sky of 10⁶ M takes some fifty more steps, not thirty thousand.
            let h = (0.4 * nearest).clamp(0.5, (0.2 * nearest).max(32.0)) * sign;
            let k2 = rate(st, p_t, &y.add(&k1, 0.5 * h))?;
            let k3 = rate(st, p_t, &y.add(&k2, 0.5 * h))?;
            let k4 = rate(st, p_t, &y.add(&k3, h))?;
            y = State {
                x: y.x + (k1.x + (k2.x + k3.x) * 2.0 + k4.x) * (h / 6.0),
                p: y.p + (k1.p + (k2.p + k3.p) * 2.0 + k4.p) * (h / 6.0),
            };
            tau += h;
            if !(y.x.is_finite() && y.p.is_finite()) {
                return None;
            }
            k1 = rate(st, p_t, &y)?;
            nodes.push(Node { tau, x: y.x, u: k1.x });
        }
        Some(Path { nodes, reach: tau.abs() })
    }
}

/// Where the integrated prior stops bending a ray that heads into hole h.
fn core_radius(h: &PointMass) -> f64 {
    h.soft.max(8.0 * h.mass)
}

/// dy/dτ of Hamilton's equations (the core's `phase_derivative`), τ the
/// Euclidean length of dx: dy/dλ divided by |dx/dλ|.
fn rate(st: &Spacetime, p_t: f64, y: &State) -> Option<State> {
    let ph = st.phase_derivative(y.x, [p_t, y.p.x, y.p.y, y.p.z], false);
    let xdot = DVec3::new(ph.v[1], ph.v[2], ph.v[3]);
    let speed = xdot.length();
    if !(speed > 1e-9 && ph.dp.is_finite()) {
        return None;
    }
    Some(State { x: xdot / speed, p: ph.dp / speed })
}

/// Position and covariant spatial momentum.
#[derive(Clone, Copy)]
struct State {
    x: DVec3,
    p: DVec3,
}

impl State {
    fn add(&self, k: &State, h: f64) -> State {
        State { x: self.x + k.x * h, p: self.p + k.p * h }
    }
}

#[derive(Clone, Copy)]
struct Node {
    tau: f64,
    x: DVec3,
    /// dx/dτ (a unit vector).
    u: DVec3,
}

/// An integrated ray: nodes (τ ordered away from 0, either sign), and how
/// far (|τ|) they reach; beyond the last node a ray that went into a core
/// goes straight on (reach ∞).
struct Path {
    nodes: Vec<Node>,
    reach: f64,
}

impl Path {
    /// The position at τ: cubic Hermite between the nodes around it.
    fn at(&self, t: f64) -> DVec3 {
        let nodes = &self.nodes;
        let last = nodes.len() - 1;
        let i = nodes.partition_point(|n| n.tau.abs() < t.abs());
        if last == 0 || i > last {
            let n = &nodes[last];
            return n.x + n.u * (t - n.tau);
        }
        let (a, b) = (&nodes[i.max(1) - 1], &nodes[i.max(1)]);
        let h = b.tau - a.tau;
        let s = (t - a.tau) / h;
        let (s2, s3) = (s * s, s * s * s);
        a.x * (2.0 * s3 - 3.0 * s2 + 1.0) + a.u * (h * (s3 - 2.0 * s2 + s)) + b.x * (-2.0 * s3 + 3.0 * s2) + b.u * (h * (s3 - s2))
    }
}

/// Integrated paths by start (its f32 bits) and side of τ = 0, in two
/// generations of up to `CACHE_PATHS` each: when the newer one fills, the
/// older is dropped (a render's batch asks for its coarse, fine and check
/// samples within a generation or two).
#[derive(Default)]
struct PathCache {
    new: HashMap<([u32; 6], bool), Arc<Path>>,
    old: HashMap<([u32; 6], bool), Arc<Path>>,
}

const CACHE_PATHS: usize = 16_384;

/// Steps after which a path goes straight on (never reached in a sky of
/// 10⁶ M; a guard for absurd inputs).
const MAX_STEPS: usize = 4096;

impl PathCache {
    fn get(&self, key: &([u32; 6], bool)) -> Option<Arc<Path>> {
        self.new.get(key).or_else(|| self.old.get(key)).cloned()
    }

    fn put(&mut self, key: ([u32; 6], bool), path: Arc<Path>) {
        if self.new.len() >= CACHE_PATHS {
            self.old = std::mem::take(&mut self.new);
        }
        self.new.insert(key, path);
    }
}

/// One hole's first-order bending along one ray's straight line. Along
/// p + s d, a mass m at c with closest-approach vector b (at s = −σ0,
/// σ0 = (p − c)·d) and r(σ) = √(b² + σ²), σ = σ0 + s, the past-directed
/// photon's momentum changes by ṗ⊥ = −m b (σ − r)(3σ − r)/r⁵ while its
/// coordinate velocity is tilted by 2m (1 − σ/r) b/r² (ẋ = p − 2H(l·p) n);
/// the two cancel while the traced ray approaches the hole, so all the
/// bending comes after it. Integrated twice from s = 0 (where the velocity
/// is d by definition):
///   w(τ) = m b [1/r1 − 1/r0 − 2(r1 − r0)/b² + τ σ0 (3b² + 2σ0²)/(b² r0³)],
/// r0 = r(σ0), r1 = r(σ0 + τ); over the whole line the deflection is 4m/b.
/// b² is kept above `soft`² so a line through a hole stays finite.
struct FirstOrderLine {
    sigma0: f64,
    b2: f64,
    r0: f64,
    slope: f64,
    /// b · m.
    pull: DVec3,
}

impl FirstOrderLine {
    fn new(p: DVec3, d: DVec3, h: &PointMass) -> FirstOrderLine {
        let rel = p - h.center;
        let sigma0 = rel.dot(d);
        let b = rel - d * sigma0;
        let b2 = b.length_squared().max(h.soft * h.soft);
        let r0 = (b2 + sigma0 * sigma0).sqrt();
        let slope = sigma0 * (3.0 * b2 + 2.0 * sigma0 * sigma0) / (b2 * r0 * r0 * r0);
        FirstOrderLine { sigma0, b2, r0, slope, pull: b * h.mass }
    }

    /// The bending's factor g(τ): w = Σ g · b m.
    fn g(&self, tau: f64) -> f64 {
        let r1 = (self.b2 + (tau + self.sigma0) * (tau + self.sigma0)).sqrt();
        1.0 / r1 - 1.0 / self.r0 - (r1 - self.r0) * 2.0 / self.b2 + tau * self.slope
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_holes(kind: PriorKind) -> Prior {
        Prior::new(kind, &[PointMass::new([30.0, 0.0, 0.0], 1.0, 10.0), PointMass::new([-30.0, 0.0, 0.0], 0.5, 10.0)]).unwrap()
    }

    /// Offsets do not depend on what the cache held: short and long
    /// requests in any order give a fresh prior's numbers, bit for bit.
    #[test]
    fn cached_paths_give_the_fresh_answer() {
        let start = [0.0f32, 60.0, 5.0, 0.3, -0.95, -0.08];
        let short = [0.0f32, 10.0, 37.5, 50.0];
        let long = [30.0f32, 80.0, 120.0, 151.25];
        let fresh = |taus: &[f32]| {
            let mut o = vec![0f32; 3 * taus.len()];
            two_holes(PriorKind::Integrated).ray_offsets(&start, taus, &mut o);
            o
        };
        let prior = two_holes(PriorKind::Integrated);
        for taus in [&short[..], &long[..], &short[..], &long[..]] {
            let mut o = vec![0f32; 3 * taus.len()];
            prior.ray_offsets(&start, taus, &mut o);
            assert_eq!(o, fresh(taus), "taus {taus:?}");
        }
        assert!(fresh(&long)[9..].iter().any(|w| w.abs() > 0.1), "the ray is bent");
    }

    /// A sky of 10⁶ M takes a few hundred steps, and a τ that is not
    /// finite gives the straight line, not a hang.
    #[test]
    fn long_and_infinite_paths_end() {
        let prior = two_holes(PriorKind::Integrated);
        let start = [0.0f32, 60.0, 5.0, 0.3, -0.95, -0.08];
        let path = prior.path(DVec3::new(0.0, 60.0, 5.0), DVec3::new(0.3, -0.95, -0.08).normalize(), 2e6).unwrap();
        assert!(path.nodes.len() < 300 && path.reach >= 2e6, "{} steps", path.nodes.len());
        let mut o = [1f32; 6];
        prior.ray_offsets(&start, &[10.0, f32::INFINITY], &mut o);
        assert_eq!(o, [0.0; 6]);
    }

    /// Both forms keep τ = 0 fixed and a line through a hole finite.
    #[test]
    fn offsets_are_zero_at_the_start_and_finite_through_a_hole() {
        for kind in [PriorKind::FirstOrder, PriorKind::Integrated] {
            let prior = two_holes(kind);
            let mut o = [1f32; 9];
            prior.ray_offsets(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0], &[0.0, 30.0, 90.0], &mut o);
            assert!(o[..3].iter().all(|w| *w == 0.0), "{kind:?}: {o:?}");
            assert!(o.iter().all(|w| w.is_finite()), "{kind:?}: {o:?}");
        }
    }
}

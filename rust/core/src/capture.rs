//! Certain capture: a ray that has come close to one hole, is moving
//! inwards, and has no radial turning point left between it and the horizon
//! falls in, so the trace can end it there instead of following it as it
//! winds down onto the horizon (past-directed rays in ingoing Kerr–Schild
//! coordinates approach the future horizon without ever crossing it, taking
//! ever shorter steps until the capture sphere or the energy limit stops
//! them: in the paper's two-hole scene, nearly half the steps of the rays
//! that pass within 6 masses of a hole).
//!
//! The test uses the hole's own Kerr constants of motion ξ = L_z/E and
//! η = Q/E² (`geodesic::kerr_constants`) and the radial potential R(r)
//! they give (`geodesic::radial_potential`): a photon turns around in r
//! only where R = 0. In a superposition the other holes perturb these
//! constants, by about their potential 2m_j/d_j at this hole, so R must
//! clear zero by a margin that grows with that potential.
//!
//! Only where nothing can still happen to the ray: a ball about the hole
//! that holds no disk's recording window, no other hole's reach and no
//! boundary of the traced region. A ray whose Boyer–Lindquist r only
//! decreases stays inside the ball of Euclidean radius √(r² + a²) about
//! the hole, so that ball must lie inside the clear one.
//!
//! The same constants and margin say when a ray is near a status edge
//! (`near_status_edge`): the tracer asks as a ray with a loose inbound leg
//! enters a hole's reach, and traces such a ray again at the tolerance
//! (`TraceSettings::inbound_slack`).

use glam::DVec3;

use crate::disk::DiskPlane;
use crate::geodesic::{kerr_constants, least_radial_potential};
use crate::integrator::Step;
use crate::spacetime::{KerrHole, Spacetime};

/// The share of radial motion, R/(E²(r² + a²)²), a ray must keep at every
/// radius down to the horizon to count as falling in, for a hole alone...
pub const MARGIN_ALONE: f64 = 0.05;
/// ...plus this many times the other holes' potential Σ 2m_j/d_j at the hole.
pub const MARGIN_PER_POTENTIAL: f64 = 5.0;
/// Beyond this potential from the other holes the hole's Kerr constants say
/// too little about the ray, and the test is off for that hole.
pub const MAX_POTENTIAL: f64 = 0.1;

/// Where and how strictly one hole's certain-capture test applies.
#[derive(Clone, Copy, Debug)]
pub struct CaptureZone {
    /// Euclidean radius about the hole of a ball in which nothing else can
    /// happen to a ray (0: the test is off for this hole).
    pub clear: f64,
    /// R/(E²(r² + a²)²) must exceed `margin` all the way down.
    pub margin: f64,
}

impl CaptureZone {
    /// The zones of `spacetime`'s holes, for rays that report crossings of
    /// `disks` (their recording windows) and end on the sphere of `radius`
    /// about `center`.
    pub fn for_scene(spacetime: &Spacetime, disks: &[DiskPlane], center: DVec3, radius: f64) -> Vec<CaptureZone> {
        let holes = &spacetime.holes;
        holes
            .iter()
            .enumerate()
            .map(|(i, hole)| {
                let c = hole.position;
                let mut clear = radius - (c - center).length();
                for other in holes.iter().enumerate().filter(|&(j, _)| j != i).map(|(_, h)| h) {
                    clear = clear.min(0.5 * (other.position - c).length());
                }
                for disk in disks {
                    clear = clear.min(distance_to_window(disk, c));
                }
                let margin = margin_at(spacetime, i);
                if margin.is_none() || !clear.is_finite() {
                    clear = 0.0;
                }
                CaptureZone { clear: clear.max(0.0), margin: margin.unwrap_or(f64::INFINITY) }
            })
            .collect()
    }

    /// Whether a ray that took `step` (with p_t) is certain to fall into
    /// `hole` (number `index`) from the step's end: inside this zone, moving
    /// inwards in r, with its share of radial motion above the margin
    /// everywhere from its r down to the horizon. A turning point inside the
    /// step would lie below the end's r, where R is checked, so the step's
    /// ends decide the direction. `watch` carries what the last step learnt,
    /// so a ray that cannot fall yet is not tested again at every step.
    /// None outside the zone.
    #[inline]
    pub fn falls_in(&self, index: usize, hole: &KerrHole, step: &Step, p_t: f64, watch: &mut FallWatch) -> Option<bool> {
        // Every step asks; most are outside every zone.
        let x1 = DVec3::new(step.y1[0], step.y1[1], step.y1[2]);
        let inside = (x1 - hole.position).length_squared() < self.clear * self.clear;
        inside.then(|| self.falls_in_near(index, hole, step, p_t, watch))
    }

    #[inline(never)]
    fn falls_in_near(&self, index: usize, hole: &KerrHole, step: &Step, p_t: f64, watch: &mut FallWatch) -> bool {
        let (y0, y1) = (&step.y0, &step.y1);
        let x1 = DVec3::new(y1[0], y1[1], y1[2]);
        let r = hole.radius_at(x1);
        let r_before = if watch.hole == index { watch.r } else { hole.radius_at(DVec3::new(y0[0], y0[1], y0[2])) };
        if !(r < r_before) {
            *watch = FallWatch { hole: index, r, ..FallWatch::default() };
            return false;
        }
        watch.hole = index;
        watch.r = r;
        let s2 = r * r + hole.a * hole.a;
        // While the ray is above a radius where it was short of the margin,
        // that radius is still ahead of it and the test still fails.
        if !(s2 < self.clear * self.clear) || r >= watch.short_at {
            return false;
        }
        let (xi, eta) = kerr_constants(hole, x1, [p_t, y1[3], y1[4], y1[5]]);
        let lo = hole.horizon_radius().min(r);
        let (least, at) = least_radial_potential(hole.mass, hole.a, xi, eta, self.margin, lo, r);
        if least > 0.0 {
            return true;
        }
        watch.short_at = at;
        false
    }
}

/// The margin on the share of radial motion that hole `index`'s Kerr
/// constants must clear to decide a ray's fate: `MARGIN_ALONE` plus
/// `MARGIN_PER_POTENTIAL` times the other holes' potential Σ 2m_j/d_j at
/// it; None beyond `MAX_POTENTIAL`, where they decide nothing.
pub fn margin_at(spacetime: &Spacetime, index: usize) -> Option<f64> {
    let c = spacetime.holes[index].position;
    let potential: f64 = spacetime
        .holes
        .iter()
        .enumerate()
        .filter(|&(j, _)| j != index)
        .map(|(_, other)| 2.0 * other.mass / (other.position - c).length())
        .sum();
    (potential <= MAX_POTENTIAL).then_some(MARGIN_ALONE + MARGIN_PER_POTENTIAL * potential)
}

/// Whether a ray at `x` with momentum `p` (p_t first), moving inwards,
/// may lie within `margin` of the edge between being captured by `hole`
/// and passing it: its share of radial motion R/(E²(r² + a²)²) from the
/// hole's Kerr constants neither stays above `margin` all the way down into
/// the capture sphere (or to the horizon, if that is larger) nor falls below
/// −`margin` somewhere above them (it turns back there). That edge is the
/// critical curve, or where the ray grazes the capture sphere. A ray near it
/// can change status under small errors of its path; one that is not, by
/// about `margin` in its share, cannot.
pub fn near_status_edge(hole: &KerrHole, x: DVec3, p: [f64; 4], margin: f64) -> bool {
    let (xi, eta) = kerr_constants(hole, x, p);
    let r = hole.radius_at(x);
    let (r_plus, a2, sphere) = (hole.horizon_radius(), hole.a * hole.a, hole.capture_radius);
    // Below √(ρ² − a²) in r a point is inside the capture sphere of radius ρ
    // whatever its θ; at or above ρ it is outside.
    let inside = (sphere * sphere - a2).max(0.0).sqrt().max(r_plus).min(r);
    let outside = sphere.max(r_plus).min(r);
    let falls = least_radial_potential(hole.mass, hole.a, xi, eta, margin, inside, r).0 > 0.0;
    let turns = least_radial_potential(hole.mass, hole.a, xi, eta, -margin, outside, r).0 < 0.0;
    !(falls || turns)
}

/// What `CaptureZone::falls_in` remembers of a ray from one step to the
/// next: the hole whose zone it was in, its r there, and a radius at which
/// its share of radial motion was found short of the margin (the test
/// cannot pass until the ray is below it; cleared when the ray moves out,
/// or leaves every zone).
#[derive(Clone, Copy, Debug)]
pub struct FallWatch {
    hole: usize,
    r: f64,
    short_at: f64,
}

impl Default for FallWatch {
    fn default() -> Self {
        FallWatch { hole: usize::MAX, r: f64::INFINITY, short_at: f64::INFINITY }
    }
}

/// Euclidean distance from `x` to `disk`'s recording window: the flat
/// annulus between its `DiskPlane::recording_window` radii.
fn distance_to_window(disk: &DiskPlane, x: DVec3) -> f64 {
    let (u, v) = disk.plane_coords(x);
    let rho = (u * u + v * v).sqrt();
    let (lo, hi) = disk.recording_window();
    let off = if rho < lo {
        lo - rho
    } else if rho > hi {
        rho - hi
    } else {
        0.0
    };
    disk.height(x).hypot(off)
}

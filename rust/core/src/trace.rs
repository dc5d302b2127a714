//! Tracing one ray: drive a stepper, locate events inside each step on its
//! interpolant, and end the ray with a status.
//!
//! Events: disk crossings (reported to the caller, every one of them, so
//! higher-order images are composited), entry into a capture sphere, exit
//! through the sky sphere, and the first surface of the scene's geometry
//! that the path meets. The path inside a step is the stepper's interpolant
//! (the adaptive method's dense output); a surface is met on chords of it,
//! split so that no chord strays from the interpolant by more than
//! `CHORD_SAG` (see `chords`). A ray also ends as captured when the photon's
//! energy measured by the normal observer has grown by `energy_limit` since
//! the camera: it is piling up against a horizon or trapped on an orbit with
//! growing momentum, and whatever it carries arrives redshifted to nothing.

use std::sync::atomic::{AtomicBool, AtomicUsize};

use glam::DVec3;

use crate::capture::{margin_at, near_status_edge, CaptureZone, FallWatch};
use crate::disk::DiskPlane;
use crate::geodesic::{self, euler_step, PathLengthRhs};
use crate::geometry::{Geometry, Nearest};
use crate::integrator::dopri5::{attempt, Attempt, Dopri5, StepFailure, Trial, Verdict};
use crate::integrator::lockstep::attempt4;
use crate::integrator::rk4::Rk4;
use crate::integrator::{finite, Interp, Rhs, Step, Y};
use crate::lanes::{F4, LANES, V3};
use crate::metric::null_momentum;
use crate::output::Cancelled;
use crate::parallel;
use crate::roots::find_root;
use crate::sky::Sky;
use crate::spacetime::Spacetime;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// The paper's baseline: fixed-step explicit Euler on (x, unit velocity).
    Euler,
    /// Classical RK4, fixed step, on the Hamiltonian system.
    Rk4,
    /// Dormand–Prince 5(4) with error control and dense output.
    Adaptive,
}

impl Method {
    pub fn parse(s: &str) -> Option<Method> {
        match s.to_ascii_lowercase().as_str() {
            "euler" => Some(Method::Euler),
            "rk4" => Some(Method::Rk4),
            "adaptive" | "dopri5" => Some(Method::Adaptive),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Method::Euler => "euler",
            Method::Rk4 => "rk4",
            Method::Adaptive => "adaptive",
        }
    }
}

/// How to integrate. `step` is used by euler and rk4, `tolerance` by adaptive.
#[derive(Clone, Copy, Debug)]
pub struct TraceSettings {
    pub method: Method,
    pub step: f64,
    pub tolerance: f64,
    pub max_steps: u32,
    /// Growth of the normal-observer photon energy at which a ray counts as captured.
    pub energy_limit: f64,
    /// Step adaptive rays four at a time where the spacetime allows it
    /// (`Tracer::trace_rays`); the ends are the same either way.
    pub lockstep: bool,
    /// With geometry, the largest angular clearance a ray's end reports
    /// (`RayEnd::clearance`; larger ones are infinite): what the lensing
    /// map asks about ([`crate::sampler::clearance_range`]); 0 measures none.
    pub clearance_cap: f64,
    /// Clearances below this decide nothing more (every cell of the map
    /// they could fail is failed already), so they are not refined.
    pub clearance_floor: f64,
    /// Factor on `tolerance` for the steps of a ray's outbound leg: those
    /// that start moving away from every hole, beyond `OUTBOUND_RADIUS`
    /// times its mass. Outside that radius a photon moving outwards has no
    /// turning point left, so the ray's status and the holes it passed are
    /// decided; the errors of these steps only move its exit point and disk
    /// crossings a little, where errors on the way in are amplified near a
    /// critical curve.
    /// 1 traces every step at `tolerance`.
    pub outbound_slack: f64,
    /// End a ray as captured once it is certain to fall into a hole
    /// (`crate::capture`): close to the hole, moving inwards, with no
    /// radial turning point left above the horizon and nothing else it can
    /// still meet. The Euler baseline keeps the paper's rules.
    pub certain_capture: bool,
    /// Factor on `tolerance` for the steps of a ray's inbound leg: from the
    /// camera until it first comes within `OUTBOUND_RADIUS` masses of a
    /// hole. Its errors shift the ray's impact parameter at the holes ahead
    /// a little, which can change its status only near a status edge (a
    /// critical curve, a capture sphere grazed); so on each entry into a
    /// hole's radius the hole's Kerr constants are asked whether the ray may
    /// lie within the certain-capture margin of one
    /// (`capture::near_status_edge`), and such a ray is traced again from
    /// the camera with every inbound step at `tolerance`: the same path as
    /// with this factor 1. Traces that show their steps (`trace_observed`)
    /// loosen nothing. 1 traces every inbound step at `tolerance`.
    pub inbound_slack: f64,
}

pub const DEFAULT_TOLERANCE: f64 = 1e-6;

/// Default `TraceSettings::inbound_slack`: 30 lengthens inbound steps by
/// about 2× (the fifth root); a disk crossing after such a leg moves by up
/// to about 10⁻³ M, a fiftieth of a pixel at 1080p (benchmarks/inbound.md).
pub const DEFAULT_INBOUND_SLACK: f64 = 30.0;

/// Default `TraceSettings::outbound_slack`: Dormand–Prince steps grow only
/// as the fifth root of the tolerance, so 100 lengthens outbound steps by
/// 2.5×, while exit directions stay within a few 1e-6 rad of the converged
/// trace (benchmarks/outbound.md).
pub const DEFAULT_OUTBOUND_SLACK: f64 = 100.0;

/// How many masses from each hole an outbound leg starts
/// (`TraceSettings::outbound_slack`): twice the largest photon-orbit radius
/// of a Kerr hole (4 M, retrograde and extremal), beyond which an outward
/// photon of any impact parameter escapes that hole alone; the factor two
/// is a margin for the other holes' pull.
pub const OUTBOUND_RADIUS: f64 = 8.0;

impl TraceSettings {
    pub fn new(method: Method) -> Self {
        let (step, max_steps) = match method {
            Method::Euler => (0.01, 80_000), // the paper's dτ and step budget
            Method::Rk4 => (0.1, 200_000),
            Method::Adaptive => (0.0, 50_000),
        };
        TraceSettings {
            method,
            step,
            tolerance: DEFAULT_TOLERANCE,
            max_steps,
            energy_limit: 1e4,
            lockstep: true,
            clearance_cap: crate::geometry::CLEARANCE_CAP,
            clearance_floor: 0.0,
            outbound_slack: DEFAULT_OUTBOUND_SLACK,
            certain_capture: true,
            inbound_slack: DEFAULT_INBOUND_SLACK,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum RayStatus {
    Sky = 0,
    Captured = 1,
    Failed = 2,
    /// The ray met a surface of the scene's geometry.
    Hit = 3,
}

/// How far a chord the tracer intersects with the geometry may stray from
/// the interpolated path (the adaptive method's dense output), M. A step's
/// sag s is estimated from the interpolant at θ = ¼, ½, ¾ against the
/// step's chord (`step_sag`); the step is split into n chords of equal
/// parameter, n = ⌈√(2s / CHORD_SAG)⌉, since the sag of an arc of
/// curvature κ and length L is κL²/8 and falls as 1/n²: each chord's sag
/// is modelled as at most half the bound, the other half a margin for
/// curvature that varies along the step (tests/geometry.rs measures the
/// largest distance of the dense output from its chords over many steps
/// near a hole against the bound). For the Euler baseline the straight
/// step is the path: one chord.
pub const CHORD_SAG: f64 = 1e-3;

/// The most chords a step is split into (the model holds for sags up to
/// `CHORD_SAG`·MAX_CHORDS² / 2, 131 M: far beyond any step's).
pub const MAX_CHORDS: usize = 512;

/// The chords of a step whose sag is `sag` (see `CHORD_SAG`).
#[inline]
pub fn chords(sag: f64) -> usize {
    if !(2.0 * sag > CHORD_SAG) {
        return 1;
    }
    ((2.0 * sag / CHORD_SAG).sqrt().ceil() as usize).clamp(1, MAX_CHORDS)
}

/// A step's sag, M: the largest of the interpolant's distances from the
/// step's chord at θ = ½, and at θ = ¼ and ¾ scaled by 4/3 (an arc's
/// distance there is ¾ of its midpoint sag), so a bend towards one end of
/// the step counts in full. Zero for a straight (linear) step.
#[inline]
pub fn step_sag(step: &Step) -> f64 {
    if matches!(step.interp, Interp::Linear) {
        return 0.0;
    }
    let x0 = DVec3::new(step.y0[0], step.y0[1], step.y0[2]);
    let d = DVec3::new(step.y1[0], step.y1[1], step.y1[2]) - x0;
    let l2 = d.length_squared();
    let off = |theta: f64| {
        let p = step.position_at(theta) - x0;
        let along = if l2 > 0.0 { p.dot(d) / l2 } else { 0.0 };
        (p - along * d).length()
    };
    off(0.5).max(4.0 / 3.0 * off(0.25).max(off(0.75)))
}

/// Why a ray failed (status 2).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Failure {
    /// The ray's origin or direction is not finite, or the direction is zero.
    InvalidRay,
    /// No past-directed null vector along the pixel direction at the camera.
    NoNullDirection,
    /// A state or derivative became NaN or infinite.
    NonFinite,
    /// The adaptive step size collapsed below round-off.
    StepUnderflow,
    /// The step budget (`max_steps`) ran out.
    StepBudget,
}

/// How a ray ended.
#[derive(Clone, Copy, Debug)]
pub struct RayEnd {
    pub status: RayStatus,
    /// Set exactly when `status` is `Failed`.
    pub failure: Option<Failure>,
    /// Exit point on the sky sphere (status 0), else where the ray stopped.
    pub position: DVec3,
    /// Unit spatial direction of travel at the exit (status 0) or at the
    /// surface (status 3: the direction of integration, away from the
    /// camera, into the surface), else zero. Where status is 3, `position`
    /// is the point on the surface.
    pub direction: DVec3,
    /// The object index of the surface met (status 3), else −1.
    pub object: i32,
    pub steps: u32,
    pub evaluations: u32,
    /// Euclidean coordinate path length τ from the camera to where the ray ended.
    pub path_length: f64,
    /// With geometry: the smallest angular clearance (distance over path
    /// length, radians) between the ray's path and the box of any object
    /// but the one it ended on; infinite when none came within
    /// `TraceSettings::clearance_cap`, 0 where not measured (the Euler baseline).
    pub clearance: f64,
    /// The path's closest approach to any hole, in that hole's masses,
    /// measured on the chords of its steps (each no longer than half its
    /// start's distance to the nearest hole, so close to the path, and on
    /// the side the path bends towards); 0 where not measured (failures,
    /// the Euler baseline).
    pub approach: f64,
}

/// A crossing of a disk's plane (inside its annulus, unless asked for all).
#[derive(Clone, Copy, Debug)]
pub struct DiskCrossing {
    pub disk: usize,
    pub position: DVec3,
    /// Covariant photon momentum p_μ there (for the redshift).
    pub momentum: [f64; 4],
}

/// Everything a ray can run into.
pub struct Tracer<'a> {
    pub spacetime: &'a Spacetime,
    pub sky_center: DVec3,
    pub sky_radius: f64,
    pub disks: &'a [DiskPlane],
    /// Surfaces that end a ray where it meets them.
    pub geometry: Option<&'a Geometry>,
    pub settings: TraceSettings,
    /// Per hole, where a ray may end as certainly captured
    /// (`TraceSettings::certain_capture`; empty: nowhere).
    pub capture_zones: Vec<CaptureZone>,
    /// Per hole, the margin on the share of radial motion within which a
    /// ray with a loose inbound leg is traced again as it enters the hole's
    /// reach (`TraceSettings::inbound_slack`; empty: no leg is loosened).
    pub entry_margins: Vec<f64>,
}

/// What an observed trace shows each accepted step to (with the ray's p_t).
type StepObserver<'o> = dyn FnMut(f64, &Step) + 'o;

/// Where and how a ray ends inside a step.
#[derive(Clone, Copy)]
struct Stop {
    status: RayStatus,
    theta: f64,
    /// Status Hit: the point on the surface and the object.
    surface: Option<(DVec3, i32)>,
}

/// Which disk crossings a trace reports.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Crossings {
    /// Inside an annulus: what shading needs.
    InAnnulus,
    /// On a disk's plane within its recording window about the annulus
    /// (`DiskPlane::near_annulus`): what the lensing map classifies by.
    NearAnnulus,
}

/// What the step's state slots 3..6 hold.
#[derive(Clone, Copy)]
enum Slots {
    /// Spatial covariant momentum (p_t given).
    Momentum(f64),
    /// Unit spatial velocity (the Euler baseline).
    Direction,
}

impl RayEnd {
    fn new(status: RayStatus, failure: Option<Failure>, position: DVec3, steps: u32, evaluations: u32, path_length: f64) -> Self {
        RayEnd {
            status,
            failure,
            position,
            direction: DVec3::ZERO,
            object: -1,
            steps,
            evaluations,
            path_length,
            clearance: f64::INFINITY,
            approach: 0.0,
        }
    }
    /// The ray failed for `why` where it stood.
    pub fn failed(why: Failure, position: DVec3, steps: u32, evaluations: u32, path_length: f64) -> Self {
        RayEnd::new(RayStatus::Failed, Some(why), position, steps, evaluations, path_length)
    }
    /// The ray was captured at `position`.
    pub fn captured(position: DVec3, steps: u32, evaluations: u32, path_length: f64) -> Self {
        RayEnd::new(RayStatus::Captured, None, position, steps, evaluations, path_length)
    }
    /// The ray left through the sky sphere at `position` along `direction`.
    pub fn sky(position: DVec3, direction: DVec3, steps: u32, evaluations: u32, path_length: f64) -> Self {
        RayEnd { direction, ..RayEnd::new(RayStatus::Sky, None, position, steps, evaluations, path_length) }
    }
    /// The ray met a surface of object `object` at `position`, travelling along `direction`.
    pub fn hit(position: DVec3, direction: DVec3, object: i32, steps: u32, evaluations: u32, path_length: f64) -> Self {
        RayEnd { direction, object, ..RayEnd::new(RayStatus::Hit, None, position, steps, evaluations, path_length) }
    }
}

impl<'a> Tracer<'a> {
    /// A tracer through `spacetime` out to `sky`, seeing the disks `disks`.
    pub fn new(spacetime: &'a Spacetime, sky: &Sky, disks: &'a [DiskPlane], settings: TraceSettings) -> Self {
        Tracer::to_sphere(spacetime, sky.center, sky.radius, disks, settings)
    }

    /// A tracer that ends rays on the sphere of `radius` about `center`
    /// (a sky, or a neural field's region boundary).
    pub fn to_sphere(spacetime: &'a Spacetime, center: DVec3, radius: f64, disks: &'a [DiskPlane], settings: TraceSettings) -> Self {
        let capture_zones = if settings.certain_capture { CaptureZone::for_scene(spacetime, disks, center, radius) } else { Vec::new() };
        // Where any hole's constants decide nothing, no leg is loosened.
        let loosen = settings.method == Method::Adaptive && settings.inbound_slack != 1.0;
        let margins: Option<Vec<f64>> = (0..spacetime.holes.len()).map(|i| margin_at(spacetime, i)).collect();
        let entry_margins = margins.filter(|_| loosen).unwrap_or_default();
        Tracer { spacetime, sky_center: center, sky_radius: radius, disks, geometry: None, settings, capture_zones, entry_margins }
    }

    /// This tracer, its rays also ending on the surfaces of `geometry`.
    /// Surfaces may stand anywhere, so no ray is ended early as captured.
    pub fn with_geometry(self, geometry: Option<&'a Geometry>) -> Self {
        let capture_zones = if geometry.is_some() { Vec::new() } else { self.capture_zones };
        Tracer { geometry, capture_zones, ..self }
    }

    /// Trace the past-directed null ray leaving `origin` along `dir`.
    /// `on_crossing` sees every disk crossing in order along the ray.
    pub fn trace(&self, origin: DVec3, dir: DVec3, on_crossing: &mut dyn FnMut(&DiskCrossing)) -> RayEnd {
        self.trace_inner(origin, dir, Crossings::InAnnulus, on_crossing, None)
    }

    /// As `trace`, but `on_crossing` sees every crossing of a disk's plane
    /// within its recording window (`DiskPlane::near_annulus`), inside the
    /// annulus or not: the lensing map classifies rays by them.
    pub fn trace_plane_crossings(&self, origin: DVec3, dir: DVec3, on_crossing: &mut dyn FnMut(&DiskCrossing)) -> RayEnd {
        self.trace_inner(origin, dir, Crossings::NearAnnulus, on_crossing, None)
    }

    /// As `trace`, also showing every accepted step to `on_step` with the ray's
    /// p_t (NaN for Euler, whose state holds directions): invariants, plots.
    /// Its inbound leg is traced at the tolerance (no step is shown twice).
    pub fn trace_observed(
        &self,
        origin: DVec3,
        dir: DVec3,
        on_crossing: &mut dyn FnMut(&DiskCrossing),
        on_step: &mut dyn FnMut(f64, &Step),
    ) -> RayEnd {
        self.trace_inner(origin, dir, Crossings::InAnnulus, on_crossing, Some(on_step))
    }

    /// One ray; with `on_step` (an observed trace) no inbound leg is loosened.
    fn trace_inner(
        &self,
        origin: DVec3,
        dir: DVec3,
        which: Crossings,
        on_crossing: &mut dyn FnMut(&DiskCrossing),
        on_step: Option<&mut StepObserver>,
    ) -> RayEnd {
        let loosen = on_step.is_none();
        let mut unseen = |_: f64, _: &Step| {};
        let on_step = on_step.unwrap_or(&mut unseen);
        if !(dir.length_squared() > 0.0) || !origin.is_finite() || !dir.is_finite() {
            return RayEnd::failed(Failure::InvalidRay, origin, 0, 0, 0.0);
        }
        match self.settings.method {
            Method::Euler => {
                // The baseline does not measure clearances: with geometry the map traces every sample near it.
                let end = self.trace_euler(origin, dir.normalize(), which, on_crossing, on_step);
                RayEnd { clearance: if self.geometry.is_some() { 0.0 } else { f64::INFINITY }, ..end }
            }
            Method::Rk4 | Method::Adaptive => {
                let Some(start) = geodesic::ray_start(self.spacetime, origin, dir) else {
                    return RayEnd::failed(Failure::NoNullDirection, origin, 0, 0, 0.0);
                };
                self.trace_hamiltonian(start, loosen, which, on_crossing, on_step)
            }
        }
    }

    fn trace_hamiltonian(
        &self,
        start: geodesic::RayStart,
        loosen: bool,
        which: Crossings,
        on_crossing: &mut dyn FnMut(&DiskCrossing),
        on_step: &mut dyn FnMut(f64, &Step),
    ) -> RayEnd {
        let mut run = self.start_run(start, loosen);
        if let Some(end) = self.begin_step(&mut run) {
            return end;
        }
        loop {
            let end = match (self.settings.method, &run.trial) {
                (Method::Adaptive, Some(t)) => {
                    let a = attempt(&run.rhs, &t.y0, &t.k1, t.h, t.tol, t.x_floor, t.ln_err_prev);
                    let approach = self.spacetime.chord_approach_squared(xyz(&t.y0), xyz(&a.y1));
                    self.judge_attempt(&mut run, &a, approach, which, on_crossing, on_step)
                }
                _ => {
                    let (s, n) = run.rk4.step(&run.rhs, &run.y, run.h_max);
                    run.evaluations += n;
                    let approach = self.spacetime.chord_approach_squared(xyz(&s.y0), xyz(&s.y1));
                    self.finish_step(&mut run, &s, approach, which, on_crossing, on_step).or_else(|| self.begin_step(&mut run))
                }
            };
            if let Some(end) = end {
                return end;
            }
        }
    }

    /// A ray's integration state from its start: the first evaluation gives
    /// the camera energy and is the first stage of the first step (FSAL).
    /// `loosen`: its inbound leg may take `TraceSettings::inbound_slack`.
    fn start_run(&self, start: geodesic::RayStart, loosen: bool) -> RayRun<'a> {
        let rhs = PathLengthRhs { spacetime: self.spacetime, p_t: start.p_t };
        let (k0, e0) = rhs.eval_with_energy(&start.y);
        let (d0, _) = self.spacetime.nearest_hole(DVec3::new(start.y[0], start.y[1], start.y[2]));
        let mut dopri = Dopri5::new(self.settings.tolerance, (0.01 * d0).clamp(1e-3, 1.0));
        dopri.seed(k0, e0);
        let mut rk4 = Rk4::new(self.settings.step);
        rk4.seed(k0, e0);
        RayRun {
            rhs,
            e0,
            y: start.y,
            dopri,
            rk4,
            trial: None,
            h_max: 0.0,
            steps: 0,
            evaluations: 1,
            tau: 0.0,
            near: Nearest::default(),
            approach_squared: f64::INFINITY,
            fall_watch: FallWatch::default(),
            start,
            loose: loosen && !self.entry_margins.is_empty(),
            loosened: false,
            inside: None,
            held: Vec::new(),
        }
    }

    /// Set up the next step of `run` (its bound, and for the adaptive method
    /// its trial), or end the ray if it cannot take one.
    fn begin_step(&self, run: &mut RayRun<'a>) -> Option<RayEnd> {
        let y = run.y;
        let x = DVec3::new(y[0], y[1], y[2]);
        if run.steps >= self.settings.max_steps {
            return Some(RayEnd::failed(Failure::StepBudget, x, run.steps, run.evaluations, run.tau));
        }
        // Never step more than half the distance to the nearest hole: events
        // (capture spheres, disks) cannot be jumped over, and far rays still
        // take steps that grow with their distance.
        let d_nearest = self.spacetime.nearest_hole(x).0;
        run.h_max = 0.5 * d_nearest;
        if self.settings.method != Method::Adaptive {
            return None;
        }
        // Round-off of coordinates this far out, measured from the nearest
        // hole so the error norm is invariant under rigid motions.
        let x_floor = if d_nearest.is_finite() { 1e-14 * d_nearest } else { 1e-14 * x.length() };
        match run.dopri.begin(&run.rhs, &y, run.h_max, x_floor) {
            Ok(mut t) => {
                if self.outbound(x, DVec3::new(t.k1[0], t.k1[1], t.k1[2])) {
                    t.tol *= self.settings.outbound_slack;
                } else if run.loose && run.approach_squared >= OUTBOUND_RADIUS * OUTBOUND_RADIUS && self.hole_in_reach(x).is_none() {
                    t.tol *= self.settings.inbound_slack;
                    run.loosened = true;
                }
                run.trial = Some(t);
                None
            }
            Err((why, n)) => Some(RayEnd::failed(step_failure(why), x, run.steps, run.evaluations + n, run.tau)),
        }
    }

    /// Whether a step from `x` along `velocity` is on the ray's outbound
    /// leg: moving away from every hole, farther than `OUTBOUND_RADIUS`
    /// masses from each (see `TraceSettings::outbound_slack`).
    #[inline]
    fn outbound(&self, x: DVec3, velocity: DVec3) -> bool {
        self.settings.outbound_slack != 1.0
            && self.spacetime.holes.iter().all(|hole| {
                let r = x - hole.position;
                let reach = OUTBOUND_RADIUS * hole.mass;
                r.dot(velocity) > 0.0 && r.length_squared() > reach * reach
            })
    }

    /// The first hole within `OUTBOUND_RADIUS` of its masses of `x`, if any.
    #[inline]
    fn hole_in_reach(&self, x: DVec3) -> Option<usize> {
        self.spacetime.holes.iter().position(|hole| {
            let reach = OUTBOUND_RADIUS * hole.mass;
            (x - hole.position).length_squared() < reach * reach
        })
    }

    /// Judge an attempt of `run`'s trial (`approach_squared`: its chord's
    /// `Spacetime::chord_approach_squared`): on acceptance the step's
    /// events, then the next step; on failure the ray's end.
    fn judge_attempt(
        &self,
        run: &mut RayRun<'a>,
        a: &Attempt<f64>,
        approach_squared: f64,
        which: Crossings,
        on_crossing: &mut dyn FnMut(&DiskCrossing),
        on_step: &mut dyn FnMut(f64, &Step),
    ) -> Option<RayEnd> {
        let t = run.trial.as_mut().expect("a trial under way");
        let end = match run.dopri.judge(t, a) {
            Verdict::Retry => None,
            Verdict::Fail(why, n) => {
                let x = DVec3::new(run.y[0], run.y[1], run.y[2]);
                Some(RayEnd::failed(step_failure(why), x, run.steps, run.evaluations + n, run.tau))
            }
            Verdict::Accept(step, n) => {
                run.evaluations += n;
                run.trial = None;
                self.finish_step(run, &step, approach_squared, which, on_crossing, on_step).or_else(|| self.begin_step(run))
            }
        };
        if end.is_some() {
            // The ray will not be traced again: what it crossed is final.
            run.held.drain(..).for_each(|c| on_crossing(&c));
        }
        end
    }

    /// After an accepted step (`approach_squared`: its chord's): its events,
    /// the energy cut-off, and the state.
    fn finish_step(
        &self,
        run: &mut RayRun<'a>,
        step: &Step,
        approach_squared: f64,
        which: Crossings,
        on_crossing: &mut dyn FnMut(&DiskCrossing),
        on_step: &mut dyn FnMut(f64, &Step),
    ) -> Option<RayEnd> {
        let at = |y: &[f64; 6]| DVec3::new(y[0], y[1], y[2]);
        let p_t = run.rhs.p_t;
        run.steps += 1;
        on_step(p_t, step);
        if !finite(&step.y1) || !step.energy1.is_finite() {
            return Some(RayEnd::failed(Failure::NonFinite, at(&run.y), run.steps, run.evaluations, run.tau));
        }
        run.approach_squared = run.approach_squared.min(approach_squared);
        // A run that may still be traced again holds its crossings back.
        let held = &mut run.held;
        let stop = if run.loose {
            self.events(step, Slots::Momentum(p_t), which, &mut |c| held.push(*c))
        } else {
            self.events(step, Slots::Momentum(p_t), which, on_crossing)
        };
        if let Some(stop) = stop {
            let ye = step.at(stop.theta);
            let path = run.tau + stop.theta * step.h;
            self.note_near(run, step, at(&ye), path);
            let tangent = || {
                let dy = run.rhs.eval(&ye);
                DVec3::new(dy[0], dy[1], dy[2]).normalize()
            };
            let end = match (stop.status, stop.surface) {
                (RayStatus::Sky, _) => RayEnd::sky(at(&ye), tangent(), run.steps, run.evaluations + 1, path),
                (RayStatus::Hit, Some((x, object))) => RayEnd::hit(x, tangent(), object, run.steps, run.evaluations + 1, path),
                _ => RayEnd::captured(at(&ye), run.steps, run.evaluations, path),
            };
            return Some(RayEnd { clearance: run.near.excluding(end.object), approach: run.approach_squared.sqrt(), ..end });
        }
        self.note_near(run, step, at(&step.y1), run.tau + step.h);
        run.tau += step.h;
        if step.energy1 > self.settings.energy_limit * run.e0 || self.falls_in(step, p_t, &mut run.fall_watch) {
            let end = RayEnd::captured(at(&step.y1), run.steps, run.evaluations, run.tau);
            return Some(RayEnd { clearance: run.near.excluding(-1), approach: run.approach_squared.sqrt(), ..end });
        }
        if run.loosened && self.enters_near_status_edge(run, step, p_t) {
            // Again from the camera, every inbound step tight; the work so far counts.
            let (steps, evaluations) = (run.steps, run.evaluations);
            *run = self.start_run(run.start, false);
            run.steps += steps;
            run.evaluations += evaluations;
            return None;
        }
        run.y = step.y1;
        None
    }

    /// Whether `step` of a ray with a loose inbound leg enters a hole's
    /// `OUTBOUND_RADIUS` near one of that hole's status edges
    /// (`TraceSettings::inbound_slack`); `run.inside` follows which hole's
    /// radius the ray is in.
    fn enters_near_status_edge(&self, run: &mut RayRun<'a>, step: &Step, p_t: f64) -> bool {
        let x = DVec3::new(step.y1[0], step.y1[1], step.y1[2]);
        let inside = self.hole_in_reach(x);
        let entered = inside.filter(|&k| run.inside != Some(k));
        run.inside = inside;
        entered.is_some_and(|k| {
            let p = [p_t, step.y1[3], step.y1[4], step.y1[5]];
            near_status_edge(&self.spacetime.holes[k], x, p, self.entry_margins[k])
        })
    }

    /// Whether the ray, at the end of `step`, is certain to fall into a
    /// hole (`CaptureZone::falls_in`).
    fn falls_in(&self, step: &Step, p_t: f64, watch: &mut FallWatch) -> bool {
        for (i, (zone, hole)) in self.capture_zones.iter().zip(&self.spacetime.holes).enumerate() {
            if let Some(falls) = zone.falls_in(i, hole, step, p_t, watch) {
                return falls;
            }
        }
        *watch = FallWatch::default();
        false
    }

    /// Note the objects the step's path (from its start to `end`, path
    /// length `s` there) passes near, for the ray's clearance.
    fn note_near(&self, run: &mut RayRun<'a>, step: &Step, end: DVec3, s: f64) {
        if let Some(g) = self.geometry.filter(|_| self.settings.clearance_cap > 0.0) {
            let start = DVec3::new(step.y0[0], step.y0[1], step.y0[2]);
            let range = (self.settings.clearance_floor, self.settings.clearance_cap);
            g.note_near(start, end, s, step_sag(step), range, &mut run.near);
        }
    }

    /// Whether `trace_rays` steps rays in lockstep with these settings.
    pub fn lockstep(&self) -> bool {
        self.settings.lockstep && self.settings.method == Method::Adaptive && PathLengthRhs::lockstep(self.spacetime)
    }

    /// Trace many rays (origin, direction), as `trace` does one by one (the
    /// same ends, bit for bit); `on_crossing` sees each ray's index and its
    /// crossings in order along it. With `lockstep()`, four rays at a time:
    /// each lane has its own step size and accept/reject, and a lane whose
    /// ray ends takes the next ray.
    pub fn trace_rays(&self, rays: &[(DVec3, DVec3)], on_crossing: &mut dyn FnMut(usize, &DiskCrossing)) -> Vec<RayEnd> {
        self.trace_rays_inner(rays, Crossings::InAnnulus, on_crossing)
    }

    /// `trace_rays` with every crossing of a disk's plane near its annulus (`trace_plane_crossings`).
    pub fn trace_rays_plane_crossings(&self, rays: &[(DVec3, DVec3)], on_crossing: &mut dyn FnMut(usize, &DiskCrossing)) -> Vec<RayEnd> {
        self.trace_rays_inner(rays, Crossings::NearAnnulus, on_crossing)
    }

    fn trace_rays_inner(
        &self,
        rays: &[(DVec3, DVec3)],
        which: Crossings,
        on_crossing: &mut dyn FnMut(usize, &DiskCrossing),
    ) -> Vec<RayEnd> {
        if !self.lockstep() {
            return rays.iter().enumerate().map(|(i, &(o, d))| self.trace_inner(o, d, which, &mut |c| on_crossing(i, c), None)).collect();
        }
        let mut ends: Vec<Option<RayEnd>> = vec![None; rays.len()];
        let mut lanes: [Option<(usize, RayRun<'a>)>; LANES] = Default::default();
        let mut next = 0;
        // The next ray that can take a step, into `lane`; rays that end at once are done.
        let mut refill = |lane: &mut Option<(usize, RayRun<'a>)>, ends: &mut Vec<Option<RayEnd>>| {
            *lane = None;
            while next < rays.len() {
                let (i, (o, d)) = (next, rays[next]);
                next += 1;
                match self.start_ray(o, d) {
                    Ok(run) => {
                        *lane = Some((i, run));
                        return;
                    }
                    Err(end) => ends[i] = Some(end),
                }
            }
        };
        for lane in lanes.iter_mut() {
            refill(lane, &mut ends);
        }
        let none = &mut |_: f64, _: &Step| {};
        loop {
            let active: [bool; LANES] = std::array::from_fn(|l| lanes[l].is_some());
            let Some(first) = (0..LANES).find(|&l| active[l]) else { break };
            if active.iter().filter(|&&a| a).count() == 1 {
                let (i, run) = lanes[first].as_mut().expect("active");
                let i = *i;
                let t = run.trial.as_ref().expect("a trial under way");
                let a = attempt(&run.rhs, &t.y0, &t.k1, t.h, t.tol, t.x_floor, t.ln_err_prev);
                let approach = self.spacetime.chord_approach_squared(xyz(&t.y0), xyz(&a.y1));
                if let Some(end) = self.judge_attempt(run, &a, approach, which, &mut |c| on_crossing(i, c), none) {
                    ends[i] = Some(end);
                    refill(&mut lanes[first], &mut ends);
                }
                continue;
            }
            // Idle lanes repeat an active lane's trial; their results are dropped.
            let (mut y0, mut k1) = ([F4::default(); 6], [F4::default(); 6]);
            let [mut h, mut x_floor, mut p_t, mut tol, mut ln_err_prev] = [F4::default(); 5];
            for l in 0..LANES {
                let run = &lanes[if active[l] { l } else { first }].as_ref().expect("active").1;
                let t = run.trial.as_ref().expect("a trial under way");
                for c in 0..6 {
                    y0[c].0[l] = t.y0[c];
                    k1[c].0[l] = t.k1[c];
                }
                (h.0[l], x_floor.0[l], p_t.0[l], tol.0[l], ln_err_prev.0[l]) = (t.h, t.x_floor, run.rhs.p_t, t.tol, t.ln_err_prev);
            }
            let a = attempt4(&PathLengthRhs { spacetime: self.spacetime, p_t }, &y0, &k1, h, tol, x_floor, ln_err_prev);
            // Every lane's chord at once, accepted or not.
            let approach = self.spacetime.chord_approach_squared(xyz(&y0), xyz(&a.y1));
            for l in (0..LANES).filter(|&l| active[l]) {
                let (i, run) = lanes[l].as_mut().expect("active");
                let i = *i;
                if let Some(end) = self.judge_attempt(run, &a.lane(l), approach.0[l], which, &mut |c| on_crossing(i, c), none) {
                    ends[i] = Some(end);
                    refill(&mut lanes[l], &mut ends);
                }
            }
        }
        ends.into_iter().map(|e| e.expect("every ray ends")).collect()
    }

    /// A ray's run, ready for its first attempt, or its end if it has none.
    fn start_ray(&self, origin: DVec3, dir: DVec3) -> Result<RayRun<'a>, RayEnd> {
        if !(dir.length_squared() > 0.0) || !origin.is_finite() || !dir.is_finite() {
            return Err(RayEnd::failed(Failure::InvalidRay, origin, 0, 0, 0.0));
        }
        let Some(start) = geodesic::ray_start(self.spacetime, origin, dir) else {
            return Err(RayEnd::failed(Failure::NoNullDirection, origin, 0, 0, 0.0));
        };
        let mut run = self.start_run(start, true);
        match self.begin_step(&mut run) {
            Some(end) => Err(end),
            None => Ok(run),
        }
    }

    /// The paper's Euler loop with its own capture rules: the capture sphere,
    /// and its cut-off for trapped rays (path length within 2.4 of a hole
    /// beyond 2.4·2π); the sky is hit at the end of the step that leaves it.
    fn trace_euler(
        &self,
        origin: DVec3,
        dir: DVec3,
        which: Crossings,
        on_crossing: &mut dyn FnMut(&DiskCrossing),
        on_step: &mut dyn FnMut(f64, &Step),
    ) -> RayEnd {
        let st = self.spacetime;
        let dtau = self.settings.step;
        let mut x = origin;
        let mut d = dir;
        let mut near_path = vec![0.0f64; st.holes.len()];
        let mut steps = 0u32;
        let path = |steps: u32| steps as f64 * dtau;
        while steps < self.settings.max_steps {
            let Some(step) = euler_step(st, x, d, dtau) else {
                let why = if steps == 0 { Failure::NoNullDirection } else { Failure::NonFinite };
                return RayEnd::failed(why, x, steps, steps, path(steps));
            };
            steps += 1;
            on_step(f64::NAN, &step);
            if !finite(&step.y1) {
                return RayEnd::failed(Failure::NonFinite, x, steps, steps, path(steps));
            }
            // The Euler step is a straight segment: it is its own chord.
            if let Some((theta, xh, object)) = self.surface_hit(&step, 1.0) {
                self.report_crossings(&step, Slots::Direction, theta, which, on_crossing);
                let dir = DVec3::new(step.y1[3], step.y1[4], step.y1[5]).normalize();
                return RayEnd::hit(xh, dir, object, steps, steps, (steps as f64 - 1.0 + theta) * dtau);
            }
            self.report_crossings(&step, Slots::Direction, 1.0, which, on_crossing);
            x = DVec3::new(step.y1[0], step.y1[1], step.y1[2]);
            d = DVec3::new(step.y1[3], step.y1[4], step.y1[5]);
            if (x - self.sky_center).length() >= self.sky_radius {
                return RayEnd::sky(x, d, steps, steps, path(steps));
            }
            for (k, h) in st.holes.iter().enumerate() {
                let dist = (x - h.position).length();
                if dist < h.capture_radius {
                    return RayEnd::captured(x, steps, steps, path(steps));
                }
                if dist < 2.4 {
                    near_path[k] += dtau;
                    if near_path[k] > 2.4 * std::f64::consts::TAU {
                        return RayEnd::captured(x, steps, steps, path(steps));
                    }
                }
            }
        }
        RayEnd::failed(Failure::StepBudget, x, steps, steps, path(steps))
    }

    /// Trace a ray and report its state at the path lengths `taus` (ascending,
    /// ≥ 0): position and unit direction of travel, read off each step's
    /// interpolant (the adaptive method's dense output), None past the ray's
    /// end. The training data of the neural fields, and ray-path plots.
    pub fn sample_path(&self, origin: DVec3, dir: DVec3, taus: &[f64]) -> (RayEnd, Vec<Option<(DVec3, DVec3)>>) {
        let mut out: Vec<(f64, Option<(DVec3, DVec3)>)> = taus.iter().map(|&t| (t, None)).collect();
        let mut next = 0usize;
        let mut tau0 = 0.0;
        // τ = 0 is the camera itself.
        while next < out.len() && out[next].0 <= 0.0 {
            out[next].1 = Some((origin, dir.normalize()));
            next += 1;
        }
        let mut on_step = |p_t: f64, step: &Step| {
            let tau1 = tau0 + step.h;
            while next < out.len() && out[next].0 <= tau1 {
                let y = step.at(((out[next].0 - tau0) / step.h).clamp(0.0, 1.0));
                let x = DVec3::new(y[0], y[1], y[2]);
                let d = if p_t.is_nan() {
                    DVec3::new(y[3], y[4], y[5]) // Euler slots hold the direction
                } else {
                    let dy = PathLengthRhs { spacetime: self.spacetime, p_t }.eval(&y);
                    DVec3::new(dy[0], dy[1], dy[2])
                };
                out[next].1 = Some((x, d.normalize()));
                next += 1;
            }
            tau0 = tau1;
        };
        let end = self.trace_observed(origin, dir, &mut |_| {}, &mut on_step);
        // Samples taken inside the last step but past where the ray ended are not on it.
        let samples = out.into_iter().map(|(t, s)| if t <= end.path_length + 1e-12 { s } else { None }).collect();
        (end, samples)
    }

    /// Locate capture, sky exit and the first surface inside `step`, report
    /// the disk crossings before them, and say how and where (θ) the ray
    /// ends, if it does.
    fn events(&self, step: &Step, slots: Slots, which: Crossings, on_crossing: &mut dyn FnMut(&DiskCrossing)) -> Option<Stop> {
        let x1 = DVec3::new(step.y1[0], step.y1[1], step.y1[2]);
        let mut stop: Option<(RayStatus, f64)> = None;
        for h in &self.spacetime.holes {
            if h.capture_radius > 0.0 && (x1 - h.position).length_squared() < h.capture_radius * h.capture_radius {
                let c = h.position;
                let r = h.capture_radius;
                let theta = find_root(|t| (step.position_at(t) - c).length() - r);
                if stop.is_none_or(|(_, s)| theta < s) {
                    stop = Some((RayStatus::Captured, theta));
                }
            }
        }
        if (x1 - self.sky_center).length() >= self.sky_radius {
            let (c, r) = (self.sky_center, self.sky_radius);
            let theta = find_root(|t| (step.position_at(t) - c).length() - r);
            if stop.is_none_or(|(_, s)| theta < s) {
                stop = Some((RayStatus::Sky, theta));
            }
        }
        let mut stop = stop.map(|(status, theta)| Stop { status, theta, surface: None });
        if let Some((theta, x, object)) = self.surface_hit(step, stop.map_or(1.0, |s| s.theta)) {
            stop = Some(Stop { status: RayStatus::Hit, theta, surface: Some((x, object)) });
        }
        self.report_crossings(step, slots, stop.map_or(1.0, |s| s.theta), which, on_crossing);
        stop
    }

    /// The first surface the path of `step` meets at or before `theta_stop`:
    /// θ there, the point on the surface and the object. The path is taken
    /// as `chords(sag)` chords between points of the interpolant at equal
    /// steps of θ, each intersected with the geometry in turn.
    fn surface_hit(&self, step: &Step, theta_stop: f64) -> Option<(f64, DVec3, i32)> {
        let g = self.geometry?;
        let x0 = DVec3::new(step.y0[0], step.y0[1], step.y0[2]);
        let x1 = DVec3::new(step.y1[0], step.y1[1], step.y1[2]);
        // Most steps pass far from every surface. τ is Euclidean path
        // length, so every point of the step's path lies within h/2 of one
        // of its ends: the ends' box padded by h/2 holds the path.
        let pad = DVec3::splat(0.5 * step.h.abs() + CHORD_SAG);
        if !g.overlaps(x0.min(x1) - pad, x0.max(x1) + pad) {
            return None;
        }
        let n = chords(step_sag(step));
        let mut a = x0;
        for k in 0..n {
            let theta_a = k as f64 / n as f64;
            if theta_a > theta_stop {
                break;
            }
            let b = if k + 1 == n { x1 } else { step.position_at((k + 1) as f64 / n as f64) };
            if let Some(h) = g.first_hit(a, b) {
                let theta = (k as f64 + h.u) / n as f64;
                return (theta <= theta_stop).then(|| (theta, a + h.u * (b - a), h.object));
            }
            a = b;
        }
        None
    }

    /// Every crossing of a disk annulus (or, if asked, of a disk's plane
    /// near it) in `step` before `theta_stop`, in order.
    fn report_crossings(&self, step: &Step, slots: Slots, theta_stop: f64, which: Crossings, on_crossing: &mut dyn FnMut(&DiskCrossing)) {
        if self.disks.is_empty() {
            return;
        }
        let x0 = DVec3::new(step.y0[0], step.y0[1], step.y0[2]);
        let x1 = DVec3::new(step.y1[0], step.y1[1], step.y1[2]);
        // Most steps cross no plane; a step may cross any number of them.
        let mut found: Vec<(f64, usize)> = Vec::new();
        for (k, disk) in self.disks.iter().enumerate() {
            let (h0, h1) = (disk.height(x0), disk.height(x1));
            if (h0 < 0.0) == (h1 < 0.0) {
                continue;
            }
            let theta =
                if matches!(step.interp, Interp::Linear) { h0 / (h0 - h1) } else { find_root(|t| disk.height(step.position_at(t))) };
            if theta <= theta_stop {
                let xc = step.position_at(theta);
                let reported = match which {
                    Crossings::InAnnulus => disk.in_annulus(xc),
                    Crossings::NearAnnulus => disk.near_annulus(xc),
                };
                if reported {
                    found.push((theta, k));
                }
            }
        }
        found.sort_by(|a, b| a.0.total_cmp(&b.0));
        for &(theta, k) in &found {
            let y = step.at(theta);
            let position = DVec3::new(y[0], y[1], y[2]);
            let momentum = match slots {
                Slots::Momentum(p_t) => [p_t, y[3], y[4], y[5]],
                Slots::Direction => {
                    let g = self.spacetime.metric(position);
                    let dir = DVec3::new(y[3], y[4], y[5]);
                    null_momentum(&g, dir).unwrap_or([f64::NAN; 4])
                }
            };
            on_crossing(&DiskCrossing { disk: k, position, momentum });
        }
    }
}

/// One ray under way in the RK4 or adaptive tracer.
struct RayRun<'a> {
    rhs: PathLengthRhs<'a>,
    /// Normal-observer energy at the camera.
    e0: f64,
    y: Y,
    dopri: Dopri5,
    rk4: Rk4,
    /// The adaptive step under way.
    trial: Option<Trial>,
    /// Bound on the next step.
    h_max: f64,
    steps: u32,
    evaluations: u32,
    tau: f64,
    /// The objects the path has passed nearest (with geometry).
    near: Nearest,
    /// `RayEnd::approach` so far, squared.
    approach_squared: f64,
    /// What the certain-capture test knows from the last step.
    fall_watch: FallWatch,
    /// Where the ray started, should it be traced again.
    start: geodesic::RayStart,
    /// Its inbound leg may take `TraceSettings::inbound_slack`...
    loose: bool,
    /// ...and some step did.
    loosened: bool,
    /// The hole within whose `OUTBOUND_RADIUS` the ray last stood.
    inside: Option<usize>,
    /// Crossings held back while the ray may still be traced again.
    held: Vec<DiskCrossing>,
}

/// The position of a state (or of four lanes' states).
#[inline(always)]
fn xyz<T: Copy>(y: &[T; 6]) -> V3<T> {
    V3 { x: y[0], y: y[1], z: y[2] }
}

fn step_failure(why: StepFailure) -> Failure {
    match why {
        StepFailure::NonFinite => Failure::NonFinite,
        StepFailure::StepTooSmall => Failure::StepUnderflow,
    }
}

/// Trace many rays in parallel (no disks shaded), in lockstep where the
/// tracer can (`Tracer::trace_rays`); `done` counts the rays finished.
pub fn trace_batch(tracer: &Tracer, rays: &[(DVec3, DVec3)], done: &AtomicUsize, cancel: &AtomicBool) -> Result<Vec<RayEnd>, Cancelled> {
    parallel::map_chunks(rays.len(), done, cancel, |ids| tracer.trace_rays(&rays[ids], &mut |_, _| {}))
}

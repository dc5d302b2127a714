//! The neural ray shader (a `RayShader`): camera rays marched region by region with the
//! fields, in batches, for the core's film (so every pass, supersampling and
//! banding are the classical renderer's).
//!
//! Per segment (at most `max_segments` per ray; `segment` runs the steps,
//! batched over every ray in one region):
//! 1. coarse samples along τ (near: up to `near_tau_max`·radius, then as
//!    many windows of that length again as a ray still inside needs, up to
//!    `NEAR_WINDOWS`; far: the straight-line distance to the next near ball or
//!    the sky, plus slack);
//! 2. the first coarse sample past the region's boundary (or inside the
//!    capture sphere) brackets the exit; every sign change of a disk's height
//!    before it brackets a crossing;
//! 3. fine samples inside each bracket, then linear interpolation, locate the
//!    exit and the crossings;
//! 4. the state at the exit (position, finite-difference direction) starts
//!    the next segment. Crossings are composited in order, as classically.
//!
//! Trust checks (see `trust`) flag rays; with fallback they are traced
//! classically, and a flagged ray's march stops at the flag.
//! Each near segment's end is also checked for flow consistency: the network is
//! restarted from its own mid-segment state and must reach the same exit
//! (the check that sees an error of the deflection within the ray's plane).
//!
//! The shader serves both samplers: `shade_rays` (every sample) and
//! `lens_records` (the lensing map). Under the map only the rays the map
//! traces are marched and checked; a flagged one is replaced by its classical
//! record before the map compares or interpolates anything, so the map's
//! refinement test sees the classical geometry there, and a cell that mixes
//! neural and classical nodes is interpolated only where they agree within
//! the map's tolerance. A ray that refines a cell whose corners were all
//! flagged is traced classically without the network (`direct`), so where
//! the fields are not trusted the map is the classical map.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{ClassicalShader, Pass, RaySample, RayShader, Shading};
use gravlensx_core::scene::Scene;
use gravlensx_core::shader::{LensShader, PlaneHit, RayRecord};
use gravlensx_core::trace::{DiskCrossing, RayStatus, TraceSettings};

use crate::fields::Fields;
use crate::layout::Region;
use crate::trust::{self, TrustSettings};

/// Share of the sky radius over which a far-field ray that has nearly reached
/// the sky is finished as a straight line: there the bending is of order
/// M/R per unit length, far below the far network's position error.
const SKY_SNAP: f64 = 0.01;

/// Windows of `near_tau_max` radii a near segment is followed through, each
/// read from the segment's own start: a ray winding about the photon orbits
/// is still inside after the first, and near-field training rays run until
/// they leave, however long that takes. A ray still inside after the last is
/// trapped for the network. What one and three windows leave trapped:
/// [benchmarks/neural_shader_choices.md](../../../benchmarks/neural_shader_choices.md).
pub const NEAR_WINDOWS: usize = 3;

/// Whether trusted rays' sky exits are corrected by their spots' measured errors.
pub const SPOT_CORRECT: bool = true;
/// With correction, the largest sky-exit error a spot may have, in units of
/// `spot_tolerance` (the error is corrected; its spread must be within the tolerance).
pub const SPOT_CORRECTION_LIMIT: f64 = 8.0;

#[derive(Clone, Copy, Debug)]
pub struct NeuralOptions {
    /// Trace flagged rays classically.
    pub fallback: bool,
    pub trust: TrustSettings,
    /// Integrator of the fallback.
    pub classical: TraceSettings,
    /// Camera rays per batch of network evaluations.
    pub batch_rays: usize,
    /// Coarse and fine network samples per segment (steps 1 and 3), in
    /// place of the fields' configured counts (None). Render-time only: the
    /// networks do not depend on them, and fewer cost fewer evaluations
    /// (benchmarks/neural.md measures the trade).
    pub segment_samples: Option<(usize, usize)>,
}

impl NeuralOptions {
    /// The smallest and largest coarse or fine count a render may ask for.
    pub const SEGMENT_SAMPLES: std::ops::RangeInclusive<usize> = 2..=64;
}

/// Counts over a render.
#[derive(Default, Debug)]
pub struct NeuralCounts {
    pub rays: AtomicU64,
    pub flagged: AtomicU64,
    pub flagged_conservation: AtomicU64,
    pub flagged_speed: AtomicU64,
    pub flagged_critical: AtomicU64,
    pub flagged_budget: AtomicU64,
    pub flagged_flow: AtomicU64,
    pub flagged_spot: AtomicU64,
    /// Rays traced classically as spot checks.
    pub spot_checks: AtomicU64,
    /// Rays of the lensing map traced classically without the network,
    /// every corner of their cell flagged (`LensShader::lens_records_refining`).
    pub direct: AtomicU64,
    pub network_samples: AtomicU64,
    /// Network calls, and the rays (p, d) they were given (the per-ray first layer runs once per row).
    pub network_calls: AtomicU64,
    pub network_rows: AtomicU64,
    /// Floating-point operations of the networks' layers (2 per multiply–add).
    pub network_flop: AtomicU64,
    /// Nanoseconds in network evaluations, waiting for the network lock
    /// excluded (summed over threads).
    pub network_ns: AtomicU64,
    /// Nanoseconds waiting for the network lock (summed over threads).
    pub network_wait_ns: AtomicU64,
    /// Nanoseconds tracing flagged rays classically (summed over threads).
    pub fallback_ns: AtomicU64,
    /// Nanoseconds in spot checks (summed over threads).
    pub spot_ns: AtomicU64,
    /// Nanoseconds in `march` overall, network included (summed over threads).
    pub march_ns: AtomicU64,
}

pub struct NeuralShader<'a> {
    fields: &'a Fields,
    scene: &'a Scene,
    /// The view, for the spot checks' image tiles and pixel sizes.
    camera: Camera,
    /// The fallback; its shading and disk planes are this shader's too.
    classical: ClassicalShader<'a>,
    opts: NeuralOptions,
    pub counts: NeuralCounts,
}

/// Why a ray was not trusted (the first check it failed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flag {
    Conservation,
    Speed,
    Critical,
    Budget,
    Flow,
    Spot,
}

struct Ray {
    p: DVec3,
    d: DVec3,
    region: Region,
    /// Disk-plane crossings near the annuli, in order along the ray.
    hits: Vec<PlaneHit>,
    /// The hole whose near field captured the ray.
    hole: u32,
    segments: u32,
    evals: u32,
    flag: Option<Flag>,
    /// Constants about the current near field's hole at entry.
    entry: Option<(f64, f64)>,
    /// The near ball the current far segment started from (not re-entered).
    came_from: Option<usize>,
    done: Option<(RayStatus, DVec3, DVec3)>,
    /// Largest flow-consistency drift of its segments (radians on the sky).
    flow: f64,
}

/// What the fine pass found on one ray.
struct Fine {
    /// τ of the exit, where the ray left the region.
    exit_tau: Option<f64>,
    /// (τ, plane hit), in order along the ray, none past the exit.
    crossings: Vec<(f64, PlaneHit)>,
    /// Network samples spent on this ray.
    evals: u32,
}

/// What the coarse pass found on one ray.
struct Coarse {
    /// τ of the coarse grid, τ[0] = 0.
    taus: Vec<f64>,
    /// The network's positions at `taus` (the segment's start first; past
    /// the exit or a non-finite sample they are not on the ray).
    points: Vec<DVec3>,
    /// Bracket (τ_a, τ_b) of the first sample past the boundary.
    exit: Option<(f64, f64)>,
    captured: bool,
    disks: Vec<(usize, f64, f64)>,
    /// Every sample was finite and none out or captured: a next window
    /// starts at the last of `points`.
    inside: bool,
    /// Windows sampled (near segments; 1 for far ones).
    windows: usize,
}

impl Coarse {
    /// This grid followed by the next window's (which starts at this one's last sample).
    fn extend(&mut self, next: Coarse) {
        self.taus.extend_from_slice(&next.taus[1..]);
        self.points.extend_from_slice(&next.points[1..]);
        self.exit = next.exit;
        self.captured = next.captured;
        self.disks.extend(next.disks);
        self.inside = next.inside;
        self.windows += next.windows;
    }
}

impl<'a> NeuralShader<'a> {
    pub fn new(fields: &'a Fields, scene: &'a Scene, camera: &Camera, passes: &[Pass], opts: NeuralOptions) -> Self {
        NeuralShader {
            fields,
            scene,
            camera: camera.clone(),
            classical: ClassicalShader::new(scene, camera, passes, opts.classical),
            opts,
            counts: NeuralCounts::default(),
        }
    }

    /// Coarse and fine samples per segment: the options' or the fields' own.
    pub fn segment_samples(&self) -> (usize, usize) {
        let cfg = &self.fields.config;
        let (kc, kf) = self.opts.segment_samples.unwrap_or((cfg.coarse_samples, cfg.fine_samples));
        (kc.max(2), kf.max(2))
    }

    fn capture_radius(&self, k: usize) -> f64 {
        let h = &self.scene.spacetime.holes[self.fields.layout.near[k].hole];
        h.exclusion_radius() * 1.05
    }

    /// Where `x` has left `region` (the boundary test of the marching).
    fn left(&self, region: Region, x: DVec3, came_from: Option<usize>) -> f64 {
        self.fields.layout.past_boundary(region, x, came_from)
    }

    fn enter_near(&self, ray: &mut Ray, k: usize) {
        let hole = &self.scene.spacetime.holes[self.fields.layout.near[k].hole];
        ray.region = Region::Near(k);
        ray.came_from = None;
        ray.entry = trust::photon_constants(&self.scene.spacetime, hole, ray.p, ray.d);
        match ray.entry {
            Some(c) if trust::near_critical(hole, c, self.opts.trust.critical_band) => ray.flag = ray.flag.or(Some(Flag::Critical)),
            None => ray.flag = ray.flag.or(Some(Flag::Conservation)),
            _ => {}
        }
    }

    /// Evaluate the region's network at `taus` (k per row) for rows (p, d).
    fn eval(&self, region: Region, rows: &[(DVec3, DVec3)], taus: &[f64], k: usize) -> Vec<DVec3> {
        let starts: Vec<[f32; 6]> =
            rows.iter().map(|(p, d)| [p.x as f32, p.y as f32, p.z as f32, d.x as f32, d.y as f32, d.z as f32]).collect();
        let t: Vec<f32> = taus.iter().map(|&v| v as f32).collect();
        let (out, run) = self.fields.positions_timed(region, &starts, &t, k);
        let c = &self.counts;
        c.network_ns.fetch_add(run.busy_ns, Ordering::Relaxed);
        c.network_wait_ns.fetch_add(run.wait_ns, Ordering::Relaxed);
        c.network_samples.fetch_add(taus.len() as u64, Ordering::Relaxed);
        c.network_calls.fetch_add(1, Ordering::Relaxed);
        c.network_rows.fetch_add(rows.len() as u64, Ordering::Relaxed);
        c.network_flop.fetch_add(self.fields.flop(region, rows.len(), taus.len()) as u64, Ordering::Relaxed);
        if out.len() != 3 * taus.len() {
            return vec![DVec3::NAN; taus.len()];
        }
        out.chunks_exact(3).map(|c| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64)).collect()
    }

    /// One segment for the rays `ids` that are all in `region`: the four
    /// steps of the module doc, each batched over the rays.
    fn segment(&self, rays: &mut [Ray], ids: &[usize], region: Region) {
        let rows: Vec<(DVec3, DVec3)> = ids.iter().map(|&i| (rays[i].p, rays[i].d)).collect();
        let came_from: Vec<Option<usize>> = ids.iter().map(|&i| rays[i].came_from).collect();
        let coarse = self.coarse(region, &rows, &came_from);
        let fine = self.refine(region, &rows, &came_from, &coarse);
        let mut ends = Vec::new();
        for (j, (c, f)) in coarse.iter().zip(fine).enumerate() {
            if let Some(tau) = self.settle(&mut rays[ids[j]], region, c, f) {
                ends.push((j, tau));
            }
        }
        self.advance(rays, ids, region, &rows, &coarse, &ends);
    }

    /// Steps 1–2: coarse samples along each ray, and the brackets of its exit
    /// and of its disk crossings; near rays still inside get further windows.
    fn coarse(&self, region: Region, rows: &[(DVec3, DVec3)], came_from: &[Option<usize>]) -> Vec<Coarse> {
        let cfg = &self.fields.config;
        let layout = &self.fields.layout;
        let kc = self.segment_samples().0;
        let lengths: Vec<f64> = rows
            .iter()
            .zip(came_from)
            .map(|(&(p, d), &from)| match region {
                Region::Near(k) => cfg.near_tau_max * layout.near[k].radius,
                Region::Far => layout.far_jump(p, d, from) * 1.05 + 4.0 * layout.margin,
            })
            .collect();
        let window = |w: usize, l: f64| (1..=kc).map(move |i| l * (w as f64 + i as f64 / kc as f64));
        let taus: Vec<f64> = lengths.iter().flat_map(|&l| window(0, l)).collect();
        let xs = self.eval(region, rows, &taus, kc);
        let at = |j: usize| j * kc..(j + 1) * kc;
        let mut out: Vec<Coarse> =
            (0..rows.len()).map(|j| self.brackets(region, (0.0, rows[j].0), &taus[at(j)], &xs[at(j)], came_from[j])).collect();
        if matches!(region, Region::Near(_)) {
            for w in 1..NEAR_WINDOWS {
                let pending: Vec<usize> = (0..rows.len()).filter(|&j| out[j].inside).collect();
                if pending.is_empty() {
                    break;
                }
                let prows: Vec<(DVec3, DVec3)> = pending.iter().map(|&j| rows[j]).collect();
                let taus: Vec<f64> = pending.iter().flat_map(|&j| window(w, lengths[j])).collect();
                let xs = self.eval(region, &prows, &taus, kc);
                for (n, &j) in pending.iter().enumerate() {
                    let start = (*out[j].taus.last().unwrap_or(&0.0), *out[j].points.last().unwrap_or(&rows[j].0));
                    let next = self.brackets(region, start, &taus[at(n)], &xs[at(n)], came_from[j]);
                    out[j].extend(next);
                }
            }
        }
        out
    }

    /// Step 2 for one window of one ray: `taus`, `xs` are its coarse samples
    /// after `start` = (τ, position) (the segment's start, or the last sample
    /// of the window before).
    fn brackets(&self, region: Region, start: (f64, DVec3), taus: &[f64], xs: &[DVec3], came_from: Option<usize>) -> Coarse {
        let kc = taus.len();
        let mut grid = vec![start.0];
        grid.extend_from_slice(taus);
        let mut pts = vec![start.1];
        pts.extend_from_slice(xs);
        let mut c = Coarse { taus: grid, points: Vec::new(), exit: None, captured: false, disks: Vec::new(), inside: false, windows: 1 };
        let mut last = kc;
        for (i, &x) in pts.iter().enumerate().skip(1) {
            if !x.is_finite() {
                last = i - 1;
                break;
            }
            if let Region::Near(k) = region {
                if (x - self.fields.layout.center(k)).length() < self.capture_radius(k) {
                    c.captured = true;
                    last = i;
                    break;
                }
            }
            if self.left(region, x, came_from) > 0.0 {
                c.exit = Some((c.taus[i - 1], c.taus[i]));
                last = i;
                break;
            }
        }
        // Every sample finite, none out or captured: still inside.
        c.inside = last == kc && !c.captured && c.exit.is_none();
        for (di, plane) in self.classical.planes.iter().enumerate() {
            for i in 1..=last {
                if (plane.height(pts[i - 1]) < 0.0) != (plane.height(pts[i]) < 0.0) {
                    c.disks.push((di, c.taus[i - 1], c.taus[i]));
                }
            }
        }
        c.points = pts;
        c
    }

    /// Step 3: fine samples in every bracket locate each ray's exit and its
    /// disk crossings (sorted along the ray, those past the exit dropped).
    fn refine(&self, region: Region, rows: &[(DVec3, DVec3)], came_from: &[Option<usize>], coarse: &[Coarse]) -> Vec<Fine> {
        let kf = self.segment_samples().1;
        let mut frows = Vec::new();
        let mut ftaus = Vec::new();
        for (j, c) in coarse.iter().enumerate() {
            // The exit's bracket first, then the disks' in order.
            for (a, b) in c.exit.into_iter().chain(c.disks.iter().map(|&(_, a, b)| (a, b))) {
                frows.push(rows[j]);
                ftaus.extend((0..kf).map(|i| a + (b - a) * i as f64 / (kf - 1) as f64));
            }
        }
        let fx = self.eval(region, &frows, &ftaus, kf);
        let mut samples = ftaus.chunks_exact(kf).zip(fx.chunks_exact(kf));
        coarse
            .iter()
            .zip(came_from)
            .map(|(c, &from)| {
                let mut fine = Fine { exit_tau: None, crossings: Vec::new(), evals: 0 };
                if c.exit.is_some() {
                    let Some((t, x)) = samples.next() else { return fine };
                    fine.evals += kf as u32;
                    let s: Vec<f64> = x.iter().map(|&p| self.left(region, p, from)).collect();
                    let i = (1..kf).find(|&i| s[i] > 0.0).unwrap_or(kf - 1);
                    let w = if (s[i - 1] - s[i]).abs() > 0.0 { (s[i - 1] / (s[i - 1] - s[i])).clamp(0.0, 1.0) } else { 1.0 };
                    fine.exit_tau = Some(t[i - 1] + (t[i] - t[i - 1]) * w);
                }
                for &(di, _, _) in &c.disks {
                    let Some((t, x)) = samples.next() else { break };
                    fine.evals += kf as u32;
                    if let Some(crossing) = self.crossing(di, t, x) {
                        if !fine.exit_tau.is_some_and(|te| crossing.0 > te) {
                            fine.crossings.push(crossing);
                        }
                    }
                }
                fine.crossings.sort_by(|a, b| a.0.total_cmp(&b.0));
                fine
            })
            .collect()
    }

    /// Where fine samples `x` at `t` cross disk `di` within the map's
    /// recording window about its annulus (`DiskPlane::near_annulus`): (τ, hit).
    fn crossing(&self, di: usize, t: &[f64], x: &[DVec3]) -> Option<(f64, PlaneHit)> {
        let plane = &self.classical.planes[di];
        let i = (1..x.len()).find(|&i| (plane.height(x[i - 1]) < 0.0) != (plane.height(x[i]) < 0.0))?;
        let (h0, h1) = (plane.height(x[i - 1]), plane.height(x[i]));
        let w = (h0 / (h0 - h1)).clamp(0.0, 1.0);
        let tc = t[i - 1] + (t[i] - t[i - 1]) * w;
        let xc = x[i - 1].lerp(x[i], w);
        if !plane.near_annulus(xc) {
            return None;
        }
        let (u, v) = plane.plane_coords(xc);
        let dir = (x[i] - x[i - 1]).normalize_or_zero();
        let g = self.scene.spacetime.metric(xc);
        let momentum = gravlensx_core::metric::null_momentum(&g, dir)?;
        let redshift = self.classical.shading.crossing_redshift(&DiskCrossing { disk: di, position: xc, momentum });
        Some((tc, PlaneHit { disk: di as u32, uv: [u, v], redshift }))
    }

    /// Composite a ray's crossings and decide how its segment ends: captured,
    /// out of the budget, or (returned) the τ at which to read its next state.
    fn settle(&self, ray: &mut Ray, region: Region, c: &Coarse, f: Fine) -> Option<f64> {
        ray.evals += (c.taus.len() - 1) as u32 + f.evals;
        ray.hits.extend(f.crossings.iter().map(|&(_, h)| h));
        if c.windows > 1 {
            // Still inside after the first window: winding about the photon
            // orbits, where no smooth network is accurate; the classical
            // tracer decides under fallback, the fields alone follow it.
            ray.flag = ray.flag.or(Some(Flag::Budget));
        }
        if c.captured {
            // A capture must agree with the constants the ray entered with:
            // a ray whose radial potential turns it back cannot fall in.
            if let (Region::Near(k), Some(entry)) = (region, ray.entry) {
                let hole = &self.scene.spacetime.holes[self.fields.layout.near[k].hole];
                if !trust::may_be_captured(hole, entry) {
                    ray.flag = ray.flag.or(Some(Flag::Conservation));
                }
            }
            if let Region::Near(k) = region {
                ray.hole = self.fields.layout.near[k].hole as u32;
            }
            ray.done = Some((RayStatus::Captured, ray.p, DVec3::ZERO));
            None
        } else if let Some(te) = f.exit_tau {
            Some(te)
        } else if matches!(region, Region::Far) {
            Some(*c.taus.last().unwrap_or(&0.0))
        } else {
            // Neither out nor captured: still inside after `NEAR_WINDOWS`
            // windows (trapped for the network), or its samples stopped
            // being finite; the classical tracer decides.
            ray.flag = ray.flag.or(Some(Flag::Budget));
            if let Region::Near(k) = region {
                ray.hole = self.fields.layout.near[k].hole as u32;
            }
            ray.done = Some((RayStatus::Captured, ray.p, DVec3::ZERO));
            None
        }
    }

    /// Step 4: the state (position, finite-difference direction) at each
    /// segment end `(row, τ)` starts the ray's next segment, after the trust
    /// checks of the exit; a far segment may end the ray at the sky.
    ///
    /// Flow consistency: the network is also read at τ/2 and restarted from
    /// that state for the remaining τ/2; a field that is a true flow reaches
    /// the same exit. The disagreement of a near segment, as an angle on the
    /// sky (direction angle plus position offset over the sky radius), is
    /// kept per ray.
    fn advance(&self, rays: &mut [Ray], ids: &[usize], region: Region, rows: &[(DVec3, DVec3)], coarse: &[Coarse], ends: &[(usize, f64)]) {
        let cfg = &self.fields.config;
        let layout = &self.fields.layout;
        let fd = cfg.fd_step;
        let srows: Vec<(DVec3, DVec3)> = ends.iter().map(|&(j, _)| rows[j]).collect();
        // Near fields only: there the in-plane errors are; a far segment's
        // drift did not track its error (measured: it flagged the better
        // rays), so far segments skip the check and its four samples. The
        // drift is measured whatever the tolerance: `trace` reports it.
        let check_flow = matches!(region, Region::Near(_));
        let per_end = if check_flow { 4 } else { 2 };
        let mut staus = Vec::with_capacity(per_end * ends.len());
        for &(_, t) in ends {
            staus.extend_from_slice(&[t, t + fd]);
            if check_flow {
                staus.extend_from_slice(&[0.5 * t, 0.5 * t + fd]);
            }
        }
        let sx = self.eval(region, &srows, &staus, per_end);
        // The restarts, from the mid states (a non-finite one restarts from
        // the start instead, which ends short of the exit: a large drift).
        let rx = if check_flow {
            let mids: Vec<(DVec3, DVec3)> = (0..ends.len())
                .map(|n| {
                    let (xm, vm) = (sx[per_end * n + 2], (sx[per_end * n + 3] - sx[per_end * n + 2]) / fd);
                    if xm.is_finite() && vm.is_finite() && vm.length() > 0.0 {
                        (xm, vm.normalize())
                    } else {
                        srows[n]
                    }
                })
                .collect();
            let rtaus: Vec<f64> = ends.iter().flat_map(|&(_, t)| [t - 0.5 * t, t - 0.5 * t + fd]).collect();
            self.eval(region, &mids, &rtaus, 2)
        } else {
            Vec::new()
        };
        for (n, &(j, tau)) in ends.iter().enumerate() {
            let ray = &mut rays[ids[j]];
            ray.evals += if check_flow { 6 } else { 2 };
            let (x0, x1) = (sx[per_end * n], sx[per_end * n + 1]);
            let v = (x1 - x0) / fd;
            if !(x0.is_finite() && v.is_finite()) || v.length() == 0.0 {
                ray.flag = ray.flag.or(Some(Flag::Speed));
                ray.done = Some((RayStatus::Failed, ray.p, DVec3::ZERO));
                continue;
            }
            if (v.length() - 1.0).abs() > self.opts.trust.speed_tolerance {
                ray.flag = ray.flag.or(Some(Flag::Speed));
            }
            if check_flow {
                let (y0, y1) = (rx[2 * n], rx[2 * n + 1]);
                let w = (y1 - y0).normalize_or_zero();
                let drift = v.normalize().angle_between(w) + (y0 - x0).length() / layout.sky_radius;
                ray.flow = ray.flow.max(if drift.is_finite() { drift } else { f64::INFINITY });
            }
            let (p, d) = (x0, v.normalize());
            if let Region::Near(k) = region {
                let hole = &self.scene.spacetime.holes[layout.near[k].hole];
                let st = &self.scene.spacetime;
                let tolerance = self.opts.trust.invariant_tolerance;
                let exit = trust::photon_constants(st, hole, p, d);
                // The constants the entry's become under the other holes'
                // pull along the predicted path; with the check off (`lean`)
                // no drift can exceed the tolerance, so it is not computed.
                let pull = if tolerance.is_finite() {
                    let c = &coarse[j];
                    let mut path: Vec<(f64, DVec3)> =
                        c.taus.iter().zip(&c.points).take_while(|(&t, _)| t < tau).map(|(&t, &x)| (t, x)).collect();
                    path.push((tau, p));
                    trust::pull_along(st, hole, &path, rows[j].1, d)
                } else {
                    Some((0.0, 0.0))
                };
                match (ray.entry, pull, exit) {
                    (Some(a), Some(w), Some(b)) if trust::constants_drift(hole, (a.0 + w.0, a.1 + w.1), b) <= tolerance => {}
                    _ => ray.flag = ray.flag.or(Some(Flag::Conservation)),
                }
                if ray.flow > self.opts.trust.flow_tolerance {
                    ray.flag = ray.flag.or(Some(Flag::Flow));
                }
            }
            ray.p = p;
            ray.d = d;
            ray.segments += 1;
            match region {
                Region::Near(k) => {
                    ray.region = Region::Far;
                    ray.entry = None;
                    ray.came_from = Some(k);
                }
                Region::Far => {
                    let sky_c = DVec3::from_array(layout.sky_center);
                    let to_sky = crate::layout::ray_sphere_exit(p - sky_c, d, layout.sky_radius);
                    let from = ray.came_from;
                    let inside = match layout.region_of(p) {
                        Region::Near(k) if Some(k) != from => Some(k),
                        _ => None,
                    };
                    if let Some(k) = inside {
                        self.enter_near(ray, k);
                    } else if to_sky <= SKY_SNAP * layout.sky_radius && layout.far_jump(p, d, from) >= to_sky {
                        // At, past (to_sky = 0) or within the network's error of the
                        // sky with no ball ahead: finish the last straight stretch.
                        // Otherwise the far field keeps predicting a point just short
                        // of the sky, segment after segment, until the budget runs
                        // out; and an exit a hair outside the sky must not be sent
                        // on to the nearest ball.
                        ray.done = Some((RayStatus::Sky, p + d * to_sky, d));
                    }
                }
            }
            if ray.done.is_none() && ray.segments as usize >= cfg.max_segments {
                ray.flag = ray.flag.or(Some(Flag::Budget));
                ray.done = Some((RayStatus::Failed, p, DVec3::ZERO));
            }
        }
    }

    /// March `dirs` to the end of each ray, or with `stop_flagged` only
    /// until a check flags it (a ray traced classically under fallback
    /// whatever its neural record says: more segments would only cost samples).
    fn march(&self, dirs: &[DVec3], stop_flagged: bool) -> Vec<Ray> {
        let t0 = Instant::now();
        let start_region = self.fields.layout.region_of(self.classical.origin);
        let mut rays: Vec<Ray> = dirs
            .iter()
            .map(|&d| Ray {
                p: self.classical.origin,
                d: d.normalize(),
                region: Region::Far,
                hits: Vec::new(),
                hole: 0,
                segments: 0,
                evals: 0,
                flag: None,
                entry: None,
                came_from: None,
                done: None,
                flow: 0.0,
            })
            .collect();
        if let Region::Near(k) = start_region {
            for r in &mut rays {
                self.enter_near(r, k);
            }
        }
        for _ in 0..=self.fields.config.max_segments {
            let regions = self.fields.layout.regions();
            let mut any = false;
            for region in regions {
                let marching = |r: &Ray| r.done.is_none() && r.region == region && !(stop_flagged && r.flag.is_some());
                let ids: Vec<usize> = (0..rays.len()).filter(|&i| marching(&rays[i])).collect();
                if !ids.is_empty() {
                    any = true;
                    self.segment(&mut rays, &ids, region);
                }
            }
            if !any {
                break;
            }
        }
        for r in &mut rays {
            if r.done.is_none() {
                r.flag = r.flag.or(Some(Flag::Budget));
                r.done = Some((RayStatus::Failed, r.p, DVec3::ZERO));
            }
        }
        self.counts.march_ns.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        rays
    }

    /// The classical records of `dirs`, marked as the fallback's, traced
    /// with the classical tolerance times `slack`.
    fn fallback_records(&self, dirs: &[DVec3], slack: f64) -> Vec<RayRecord> {
        let mut recs = self.classical.lens_records_within(dirs, &[], slack);
        recs.iter_mut().for_each(|r| r.fallback = true);
        recs
    }

    /// The neural record of a marched ray.
    fn record_of(&self, ray: Ray) -> RayRecord {
        let (status, exit_point, direction) = ray.done.unwrap_or((RayStatus::Failed, ray.p, DVec3::ZERO));
        RayRecord {
            status,
            exit_point,
            direction,
            hole: ray.hole,
            hits: ray.hits,
            steps: ray.segments,
            evaluations: ray.evals,
            fallback: false,
            clearance: f64::INFINITY, // neural renders take no geometry
            approach: 0.0,            // not measured by the fields
        }
    }

    /// March the rays along `dirs` with the fields alone: each one's neural
    /// record, the first check it failed (none: trusted), and its largest
    /// flow-consistency drift (radians on the sky). Nothing is counted.
    pub fn trace(&self, dirs: &[DVec3]) -> Vec<(RayRecord, Option<Flag>, f64)> {
        self.trace_until(dirs, false)
    }

    /// `trace`, with `stop_flagged` as in `march` (a flagged ray's record is then partial).
    fn trace_until(&self, dirs: &[DVec3], stop_flagged: bool) -> Vec<(RayRecord, Option<Flag>, f64)> {
        let mut out = Vec::with_capacity(dirs.len());
        for chunk in dirs.chunks(self.opts.batch_rays.max(1)) {
            for ray in self.march(chunk, stop_flagged) {
                let (flag, flow) = (ray.flag, ray.flow);
                out.push((self.record_of(ray), flag, flow));
            }
        }
        out
    }

    /// Classical spot checks by image tile (see `trust`): in each tile of
    /// `spot_spacing` pixels, the trusted ray nearest its centre is traced
    /// classically and its exit error measured in pixels of the view. A
    /// trusted ray is flagged `Spot` unless the spots of the four tiles
    /// around it see what it sees (status, disks crossed), their disk hits
    /// are within `spot_tolerance` and (with `SPOT_CORRECT`) their sky-exit
    /// errors, each up to `SPOT_CORRECTION_LIMIT` tolerances, agree within
    /// it; its sky exit is then turned by their interpolated error (a
    /// control variate). Without correction each spot's sky error must be
    /// within the tolerance itself. Errors of the fields are smooth across
    /// the picture but at edges, where neighbouring spots disagree; this
    /// sees what the fields get wrong consistently, which no self-check can.
    /// Returns the number of spots traced.
    pub fn spot_check(&self, dirs: &[DVec3], traced: &mut [(RayRecord, Option<Flag>, f64)]) -> usize {
        self.spot_check_with(
            dirs,
            traced,
            |spots| self.classical.lens_records(&spots.iter().map(|&i| dirs[i]).collect::<Vec<_>>()),
            SPOT_CORRECT,
        )
    }

    /// `spot_check` with the classical records of the spots (indices into
    /// `dirs`) from `classical`, one call for all of a batch's spots.
    pub fn spot_check_with(
        &self,
        dirs: &[DVec3],
        traced: &mut [(RayRecord, Option<Flag>, f64)],
        classical: impl FnOnce(&[usize]) -> Vec<RayRecord>,
        correct: bool,
    ) -> usize {
        let t = &self.opts.trust;
        let cam = &self.camera;
        let mut placed: Vec<trust::Placed> = Vec::new();
        for (i, (tr, &d)) in traced.iter_mut().zip(dirs).enumerate() {
            if tr.1.is_none() {
                match trust::image_point(cam, d) {
                    Some(q) => placed.push((i, q)),
                    // Nowhere in the view: no spot can vouch for it.
                    None => tr.1 = Some(Flag::Spot),
                }
            }
        }
        let pts: Vec<(f64, f64)> = placed.iter().map(|p| p.1).collect();
        let spacing = trust::batch_spacing(&pts, t.spot_spacing);
        let spots: Vec<(trust::Tile, trust::Placed)> = trust::tile_spots(&placed, spacing).into_iter().collect();
        let records = classical(&spots.iter().map(|&(_, (i, _))| i).collect::<Vec<_>>());
        let origin = self.classical.origin;
        let sky = self.scene.sky.center;
        // Per spot's tile: what the classical ray sees, and None where the
        // spot is off, else the rotation of its sky exit (zero if captured),
        // in pixels.
        type Verdict = ((RayStatus, Vec<u32>), Option<DVec3>);
        let limit = if correct { SPOT_CORRECTION_LIMIT } else { 1.0 } * t.spot_tolerance;
        let verdict: std::collections::HashMap<trust::Tile, Verdict> = spots
            .iter()
            .zip(&records)
            .map(|(&(tile, (i, (x, y))), c)| {
                let n = &traced[i].0;
                let pixel = trust::pixel_angle(cam, x, y);
                let (sky_err, disk_err) = trust::spot_error(self.scene, origin, pixel, n, c);
                let ok = sky_err <= limit && disk_err <= t.spot_tolerance;
                (tile, (trust::signature(self.scene, c), ok.then(|| trust::exit_rotation(sky, n, c).unwrap_or(DVec3::ZERO) / pixel)))
            })
            .collect();
        for &(i, (x, y)) in &placed {
            let tiles = trust::bracketing_tiles(x, y, spacing);
            let seen = trust::signature(self.scene, &traced[i].0);
            let around: Vec<(&Verdict, f64)> = tiles
                .iter()
                .zip(trust::bracketing_weights(x, y, spacing))
                .filter_map(|(tile, w)| verdict.get(tile).map(|v| (v, w)))
                .collect();
            // Flagged where a spot around it is off, or sees another status or
            // other disks than the ray (an edge passes between them).
            let mut off = around.iter().any(|((sig, r), _)| r.is_none() || *sig != seen);
            if !off && correct {
                // Corrected by the spots' interpolated sky-exit error, which
                // must then agree among them within the tolerance.
                let rs: Vec<(DVec3, f64)> = around.iter().map(|((_, r), w)| (r.unwrap_or_default(), *w)).collect();
                let spread = rs.iter().flat_map(|a| rs.iter().map(move |b| (a.0 - b.0).length())).fold(0.0, f64::max);
                // (The rotations are finite: `exit_rotation`.)
                off = spread > t.spot_tolerance;
                let wsum: f64 = rs.iter().map(|r| r.1).sum();
                if !off && wsum > 0.0 && traced[i].0.status == RayStatus::Sky {
                    let r = rs.iter().map(|(r, w)| *r * *w).sum::<DVec3>() / wsum * trust::pixel_angle(cam, x, y);
                    trust::rotate_exit(&mut traced[i].0, sky, r);
                }
            }
            if off {
                traced[i].1 = Some(Flag::Spot);
            }
        }
        spots.len()
    }

    /// Records for `dirs` with the counts kept; `classical` makes what the
    /// flagged rays become under fallback, all in one call (the tracer steps
    /// them in lockstep); spot checks run only with fallback.
    fn serve<T>(&self, dirs: &[DVec3], neural: impl Fn(RayRecord, DVec3) -> T, classical: impl Fn(&[DVec3]) -> Vec<T>) -> Vec<T> {
        // Under fallback a flagged ray's neural record is replaced, so its march stops at the flag.
        let mut traced = self.trace_until(dirs, self.opts.fallback);
        if self.opts.fallback && self.opts.trust.spot_tolerance.is_finite() {
            let t0 = Instant::now();
            let n = self.spot_check(dirs, &mut traced);
            self.counts.spot_checks.fetch_add(n as u64, Ordering::Relaxed);
            self.counts.spot_ns.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        }
        self.counts.rays.fetch_add(dirs.len() as u64, Ordering::Relaxed);
        for f in traced.iter().filter_map(|t| t.1) {
            self.counts.flagged.fetch_add(1, Ordering::Relaxed);
            let slot = match f {
                Flag::Conservation => &self.counts.flagged_conservation,
                Flag::Speed => &self.counts.flagged_speed,
                Flag::Critical => &self.counts.flagged_critical,
                Flag::Budget => &self.counts.flagged_budget,
                Flag::Flow => &self.counts.flagged_flow,
                Flag::Spot => &self.counts.flagged_spot,
            };
            slot.fetch_add(1, Ordering::Relaxed);
        }
        let mut replaced = Vec::new().into_iter();
        if self.opts.fallback {
            let t0 = Instant::now();
            let flagged: Vec<DVec3> = traced.iter().zip(dirs).filter(|(t, _)| t.1.is_some()).map(|(_, &d)| d).collect();
            if !flagged.is_empty() {
                replaced = classical(&flagged).into_iter();
            }
            self.counts.fallback_ns.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        }
        traced
            .into_iter()
            .zip(dirs)
            .map(|((rec, flag, _), &dir)| match (flag, self.opts.fallback) {
                (Some(_), true) => replaced.next().unwrap_or_else(|| neural(rec, dir)),
                _ => neural(rec, dir),
            })
            .collect()
    }

    /// [`LensShader::lens_records_within`] (`slack` 1: `lens_records_refining`).
    fn records_refining(&self, dirs: &[DVec3], fallback_around: &[bool], slack: f64) -> Vec<RayRecord> {
        let own_records = |d: &[DVec3]| self.serve(d, |rec, _| rec, |d| self.fallback_records(d, slack));
        if !self.opts.fallback || !fallback_around.contains(&true) {
            return own_records(dirs);
        }
        let pick = |want: bool| -> Vec<DVec3> { dirs.iter().zip(fallback_around).filter(|(_, &f)| f == want).map(|(&d, _)| d).collect() };
        let (direct, own) = (pick(true), pick(false));
        let t0 = Instant::now();
        let direct_recs = self.fallback_records(&direct, slack);
        self.counts.direct.fetch_add(direct.len() as u64, Ordering::Relaxed);
        self.counts.fallback_ns.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        let own_recs = if own.is_empty() { Vec::new() } else { own_records(&own) };
        let (mut direct_recs, mut own_recs) = (direct_recs.into_iter(), own_recs.into_iter());
        let failed = || RayRecord {
            status: RayStatus::Failed,
            exit_point: self.classical.origin,
            direction: DVec3::ZERO,
            hole: 0,
            hits: Vec::new(),
            steps: 0,
            evaluations: 0,
            fallback: true,
            clearance: f64::INFINITY,
            approach: 0.0,
        };
        // (Each shader answers every ray; `failed` only keeps the count if one did not.)
        fallback_around.iter().map(|&f| if f { direct_recs.next() } else { own_recs.next() }.unwrap_or_else(failed)).collect()
    }
}

impl RayShader for NeuralShader<'_> {
    fn shade_rays(&self, dirs: &[DVec3]) -> Vec<RaySample> {
        let shading = &self.classical.shading;
        self.serve(dirs, |rec, dir| shading.shade_record(&rec, None, &[], shading.doppler(dir)), |d| self.classical.shade_rays(d))
    }
    fn preferred_batch(&self) -> usize {
        self.opts.batch_rays
    }
}

impl LensShader for NeuralShader<'_> {
    fn lens_records(&self, dirs: &[DVec3]) -> Vec<RayRecord> {
        self.serve(dirs, |rec, _| rec, |d| self.fallback_records(d, 1.0))
    }
    /// Under fallback, a ray between flagged corners goes to the classical
    /// tracer at once: flagged regions are wide and smooth (a near field
    /// that does not conserve the constants there), so the network would
    /// most likely be distrusted again, and the map then refines them as
    /// the classical map does. The measurements behind it:
    /// [benchmarks/neural_shader_choices.md](../../../benchmarks/neural_shader_choices.md).
    fn lens_records_refining(&self, dirs: &[DVec3], fallback_around: &[bool]) -> Vec<RayRecord> {
        self.records_refining(dirs, fallback_around, 1.0)
    }
    /// As `lens_records_refining`, the rays traced classically at once (and
    /// those the fallback replaces) at the classical tolerance times
    /// `slack`, as the classical shader traces them; the network's own
    /// rays have no tolerance to loosen.
    fn lens_records_within(&self, dirs: &[DVec3], fallback_around: &[bool], slack: f64) -> Vec<RayRecord> {
        self.records_refining(dirs, fallback_around, slack)
    }
    fn shading(&self) -> &Shading<'_> {
        &self.classical.shading
    }
}

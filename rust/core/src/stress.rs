//! The stress suite: cases where geodesic codes are known to break (extremal
//! and tilted spins, photon-sphere grazing, holes close together or far apart,
//! extreme camera placements and sky sizes, huge renders), each reporting ray
//! counts, failures, non-finite values, the most steps any ray took, time, and
//! invariant drifts. Rays whose exit changes by O(1) under a 1e-12 perturbation
//! of their start are counted as chaotic: honest physics near critical curves,
//! neither failures nor hidden.

use std::time::Instant;

use glam::DVec3;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::disk::DiskPlane;
use crate::geodesic::{self, angular_momentum, energy_from_null_condition, null_constraint};
use crate::integrator::Step;
use crate::output::{Pass, Progress};
use crate::render::{render, RenderOptions};
use crate::scene::Scene;
use crate::shader::ClassicalShader;
use crate::spacetime::{frame_with_z, KerrHole, Spacetime};
use crate::trace::{Failure, Method, RayEnd, RayStatus, TraceSettings, Tracer};

/// What one case measured.
#[derive(Clone, Debug, Default)]
pub struct StressReport {
    pub name: String,
    pub rays: usize,
    pub escaped: usize,
    pub captured: usize,
    pub failed: usize,
    /// Rays that met a NaN or infinity anywhere (must be 0).
    pub non_finite: usize,
    /// Rays whose status contradicts the case's analytic expectation (must be 0).
    pub wrong: usize,
    pub chaotic: usize,
    pub max_steps: u32,
    pub seconds: f64,
    /// Largest |H| / |p|² along any ray (H = ½ g^{μν} p_μ p_ν, zero on null rays).
    pub null_drift: f64,
    /// Single holes: largest drift of the energy implied by the null condition, relative to |p|.
    pub energy_drift: Option<f64>,
    /// Single holes: largest drift of L about the spin axis, relative to |x − c|·|p|.
    pub lz_drift: Option<f64>,
    /// Whole-image cases: renders bit-identical across thread counts and runs.
    pub identical: Option<bool>,
    /// Whole-image cases: peak bytes held for samples while rendering.
    pub peak_band_bytes: Option<usize>,
    pub note: String,
}

/// A ray case: a spacetime, a sky, rays and (optionally) what each must do.
/// Built with `RayCase::new` (sky radius 100 M, no disks, no expectations,
/// the default tolerance) and the methods that change one of those.
struct RayCase {
    spacetime: Spacetime,
    sky_radius: f64,
    disks: Vec<DiskPlane>,
    rays: Vec<(DVec3, DVec3)>,
    expected: Option<Vec<RayStatus>>,
    /// A tolerance this case needs instead of the default, with the reason in `note`.
    tolerance: Option<f64>,
    note: &'static str,
}

impl RayCase {
    fn new(spacetime: Spacetime, rays: Vec<(DVec3, DVec3)>, note: &'static str) -> RayCase {
        RayCase { spacetime, sky_radius: 100.0, disks: Vec::new(), rays, expected: None, tolerance: None, note }
    }

    /// The spacetime, sky and disk planes of a scene (textures do not matter here).
    fn in_scene(scene: Scene, rays: Vec<(DVec3, DVec3)>, note: &'static str) -> RayCase {
        let disks = scene.disks.iter().map(|d| d.plane.clone()).collect();
        RayCase { sky_radius: scene.sky.radius, disks, ..RayCase::new(scene.spacetime, rays, note) }
    }

    fn sky(self, sky_radius: f64) -> RayCase {
        RayCase { sky_radius, ..self }
    }

    fn disks(self, disks: Vec<DiskPlane>) -> RayCase {
        RayCase { disks, ..self }
    }

    /// Each ray's status must be the given one (counted as `wrong` otherwise).
    fn expect(self, expected: Vec<RayStatus>) -> RayCase {
        RayCase { expected: Some(expected), ..self }
    }

    fn tolerance(self, tolerance: f64) -> RayCase {
        RayCase { tolerance: Some(tolerance), ..self }
    }
}

pub struct StressCase {
    pub name: &'static str,
    /// Part of the fast subset run by the tests and CI.
    pub fast: bool,
    kind: CaseKind,
}

enum CaseKind {
    Rays(fn() -> RayCase),
    Render { width: usize, height: usize, check_threads: bool },
}

fn hole(pos: [f64; 3], m: f64, spin: [f64; 3], capture: f64) -> KerrHole {
    KerrHole::new(DVec3::from(pos), m, DVec3::from(spin), capture)
}

/// Rays through an n×n grid of a pinhole camera at `eye` looking at `target`.
fn camera_rays(eye: DVec3, target: DVec3, vfov_deg: f64, n: usize) -> Vec<(DVec3, DVec3)> {
    let up = if (target - eye).normalize().z.abs() > 0.99 { DVec3::Y } else { DVec3::Z };
    let rot = Camera::look_at_rotation(eye, target, up).expect("valid stress camera");
    let cam = Camera::pinhole_vfov(eye, rot, vfov_deg.to_radians(), n, n, (0.0, 0.0));
    (0..n * n).map(|i| (eye, cam.pixel_direction(i % n, i / n))).collect()
}

/// Rays in every direction from `eye` (equirectangular n × n/2).
fn all_sky_rays(eye: DVec3, n: usize) -> Vec<(DVec3, DVec3)> {
    let h = n / 2;
    (0..n * h)
        .map(|i| {
            let (u, v) = (((i % n) as f64 + 0.5) / n as f64, ((i / n) as f64 + 0.5) / h as f64);
            (eye, crate::sky::equirect_to_direction(u, v))
        })
        .collect()
}

fn single(spin: [f64; 3], note: &'static str) -> RayCase {
    let st = Spacetime::new(vec![hole([0.0; 3], 1.0, spin, 0.0)]);
    RayCase::new(st, camera_rays(DVec3::new(0.0, -25.0, 2.0), DVec3::ZERO, 30.0, 40), note)
}

/// One of the paper's scenes from examples/, as the physics tests read them
/// (compiled in, so the suite runs from any directory and from Python).
fn example(name: &str) -> Scene {
    let json = match name {
        "two_black_holes" => include_str!("../../../examples/two_black_holes.json"),
        "three_black_holes" => include_str!("../../../examples/three_black_holes.json"),
        other => panic!("no example scene {other}"),
    };
    crate::scene::parse_scene(json, None).expect("the example scenes are valid")
}

/// The paper's camera: from (0, 60, 5) towards the origin, vertical FOV 60°.
fn paper_camera_rays(n: usize) -> Vec<(DVec3, DVec3)> {
    camera_rays(DVec3::new(0.0, 60.0, 5.0), DVec3::ZERO, 60.0, n)
}

pub fn cases() -> Vec<StressCase> {
    use CaseKind::*;
    let c = |name, fast, f: fn() -> RayCase| StressCase { name, fast, kind: Rays(f) };
    let render = |name, fast, width, height, check_threads| StressCase { name, fast, kind: Render { width, height, check_threads } };
    vec![
        c("spin a = m exactly", true, || single([0.0, 0.0, 1.0], "extremal Kerr, camera at 25 M")),
        c("spin a = 0.999 m", true, || single([0.0, 0.0, 0.999], "near-extremal Kerr")),
        c("negative spin", true, || single([0.0, 0.0, -0.8], "spin along −z")),
        c("tilted spin axis", true, || single([0.45, -0.3, 0.8], "a = 0.96 about a tilted axis")),
        c("paper two-hole scene", true, || {
            RayCase::in_scene(example("two_black_holes"), paper_camera_rays(48), "extremal, opposite spins, disks")
        }),
        c("paper three-hole scene", true, || {
            RayCase::in_scene(example("three_black_holes"), paper_camera_rays(48), "has trapped orbits of the superposed metric")
        }),
        c("photon sphere graze |b − b_c| = 1e-9", true, || {
            let st = Spacetime::new(vec![hole([0.0; 3], 1.0, [0.0; 3], 0.0)]);
            let bc = 27f64.sqrt();
            let mut bs = vec![];
            let mut expected = vec![];
            for k in 1..=8 {
                let eps = 1.25e-10 * k as f64; // 1.25e-10 … 1e-9
                bs.push(bc + eps);
                expected.push(RayStatus::Sky);
                bs.push(bc - eps);
                expected.push(RayStatus::Captured);
            }
            let rays = bs.iter().map(|&b| geodesic::ray_with_impact_parameter(&st, b, 500.0)).collect();
            RayCase::new(st, rays, "b above b_c must escape, below captured; resolving 1e-9 of b_c takes tolerance 1e-13")
                .sky(1000.0)
                .expect(expected)
                .tolerance(1e-13)
        }),
        c("between two holes 12 M apart", true, || {
            let st =
                Spacetime::new(vec![hole([-6.0, 0.0, 0.0], 1.0, [0.0, 0.0, 0.9], 0.0), hole([6.0, 0.0, 0.0], 1.0, [0.0, 0.0, -0.9], 0.0)]);
            RayCase::new(st, camera_rays(DVec3::new(0.0, -30.0, 1.0), DVec3::ZERO, 20.0, 40), "rays through the gap, horizon tests only")
        }),
        c("holes 5 M apart", true, || {
            let st = Spacetime::new(vec![hole([-2.5, 0.0, 0.0], 1.0, [0.0; 3], 0.0), hole([2.5, 0.0, 0.0], 1.0, [0.0; 3], 0.0)]);
            RayCase::new(st, camera_rays(DVec3::new(0.0, -30.0, 3.0), DVec3::ZERO, 25.0, 40), "horizons 1 M apart")
        }),
        c("holes 1e4 M apart", true, || {
            let far = DVec3::new(5000.0, 0.0, 0.0);
            let mut rays = camera_rays(far + DVec3::new(0.0, -30.0, 2.0), far, 30.0, 24);
            rays.extend(camera_rays(far + DVec3::new(0.0, -30.0, 2.0), -far, 0.2, 16));
            let st = Spacetime::new(vec![
                hole([-5000.0, 0.0, 0.0], 1.0, [0.0, 0.0, 0.7], 0.0),
                hole([5000.0, 0.0, 0.0], 1.0, [0.0, 0.0, 0.7], 0.0),
            ]);
            RayCase::new(st, rays, "near one hole, and looking across at the other").sky(2e4)
        }),
        c("camera at 1e4 M", true, || {
            let st = Spacetime::new(vec![hole([0.0; 3], 1.0, [0.0, 0.0, 0.9], 0.0)]);
            RayCase::new(st, camera_rays(DVec3::new(0.0, -1e4, 0.0), DVec3::ZERO, 0.2, 32), "shadow ~0.06° across").sky(2e4)
        }),
        c("camera at 1e6 M, sky 2e6 M", true, || {
            let st = Spacetime::new(vec![hole([0.0; 3], 1.0, [0.0, 0.0, 0.9], 0.0)]);
            RayCase::new(st, camera_rays(DVec3::new(0.0, -1e6, 0.0), DVec3::ZERO, 0.002, 32), "shadow ~6e-4° across").sky(2e6)
        }),
        c("camera just outside a capture sphere", true, || {
            let st = Spacetime::new(vec![hole([0.0; 3], 1.0, [0.0, 0.0, 0.6], 2.5)]);
            RayCase::new(st, all_sky_rays(DVec3::new(0.0, -(2.5 + 1e-6), 0.0), 40), "1e-6 M outside")
        }),
        c("camera inside the ergosphere", true, || {
            let st = Spacetime::new(vec![hole([0.0; 3], 1.0, [0.0, 0.0, 0.99], 0.0)]);
            let eye = DVec3::new((1.6f64 * 1.6 + 0.99 * 0.99).sqrt(), 0.0, 0.0);
            RayCase::new(st, all_sky_rays(eye, 40), "r = 1.6 M on the equator (ergosphere to 2 M): normal-observer directions")
        }),
        c("camera in an edge-on disk's plane", true, || {
            let st = Spacetime::new(vec![hole([0.0; 3], 1.0, [0.0, 0.0, 0.9], 0.0)]);
            let disks = vec![DiskPlane { center: DVec3::ZERO, frame: frame_with_z(DVec3::Z), inner: 3.0, outer: 20.0 }];
            RayCase::new(st, camera_rays(DVec3::new(0.0, -40.0, 0.0), DVec3::ZERO, 40.0, 40), "camera at z = 0 exactly").disks(disks)
        }),
        c("mass ratio 1e-3", true, || {
            let st = Spacetime::new(vec![
                hole([-10.0, 0.0, 0.0], 1.0, [0.0, 0.0, 0.9], 0.0),
                hole([10.0, 0.0, 0.0], 1e-3, [0.0, 0.0, 1e-3], 0.0),
            ]);
            let rays = camera_rays(DVec3::new(10.0, -1.0, 0.0), DVec3::new(10.0, 0.0, 0.0), 30.0, 40);
            RayCase::new(st, rays, "camera 1000 small-hole masses from the small hole")
        }),
        c("sky barely outside the hole", true, || {
            let st = Spacetime::new(vec![hole([0.0; 3], 1.0, [0.0, 0.0, 0.5], 0.0)]);
            RayCase::new(st, all_sky_rays(DVec3::new(0.0, 0.0, 2.1), 40), "sky radius 2.2 M, horizon 1.87 M").sky(2.2)
        }),
        c("sky radius 1e6 M", true, || {
            RayCase::new(example("two_black_holes").spacetime, paper_camera_rays(32), "paper holes, far sky").sky(1e6)
        }),
        c("sky radius 1e15 M", true, || {
            let note = "the largest sky accepted; steps keep growing past coordinate round-off (found by fuzzing)";
            RayCase::new(example("two_black_holes").spacetime, paper_camera_rays(16), note).sky(1e15)
        }),
        render("two-hole render, thread counts and runs", true, 96, 54, true),
        render("4K two-hole render, bounded memory", false, 3840, 2160, false),
    ]
}

/// Exit states differ by O(1): another status, or exit directions more than 0.1 rad apart.
fn differs(a: &RayEnd, b: &RayEnd) -> bool {
    a.status != b.status || (a.status == RayStatus::Sky && a.direction.angle_between(b.direction) > 0.1)
}

pub fn run_case(case: &StressCase, settings: TraceSettings) -> StressReport {
    let t0 = Instant::now();
    let mut report = match &case.kind {
        CaseKind::Rays(build) => run_rays(build(), settings),
        CaseKind::Render { width, height, check_threads } => run_render(*width, *height, *check_threads, settings),
    };
    report.name = case.name.to_string();
    report.seconds = t0.elapsed().as_secs_f64();
    report
}

fn run_rays(case: RayCase, mut settings: TraceSettings) -> StressReport {
    if let Some(t) = case.tolerance {
        settings.tolerance = t;
    }
    let tracer = Tracer::to_sphere(&case.spacetime, DVec3::ZERO, case.sky_radius, &case.disks, settings);
    let single = case.spacetime.holes.len() == 1;
    let (center, axis) = case.spacetime.holes.first().map_or((DVec3::ZERO, DVec3::Z), |h| (h.position, h.frame.z_axis));
    struct One {
        end: RayEnd,
        chaotic: bool,
        non_finite: bool,
        drift: (f64, f64, f64),
    }
    let results: Vec<One> = case
        .rays
        .par_iter()
        .map(|&(o, d)| {
            let mut drift = (0.0f64, 0.0f64, 0.0f64);
            let mut non_finite = false;
            let l0 = geodesic::ray_start(&case.spacetime, o, d).map(|s| angular_momentum(&s.y, center, axis));
            let mut on_step = |p_t: f64, s: &Step| {
                if !s.y1.iter().all(|v| v.is_finite()) {
                    non_finite = true;
                    return;
                }
                // Drifts relative to the momentum's current size: near a horizon
                // p grows by orders of magnitude and absolute errors with it.
                let p = DVec3::new(s.y1[3], s.y1[4], s.y1[5]).length().max(p_t.abs());
                drift.0 = drift.0.max(null_constraint(&case.spacetime, p_t, &s.y1).abs());
                if single {
                    let e = energy_from_null_condition(&case.spacetime, p_t, &s.y1);
                    drift.1 = drift.1.max((e - p_t).abs() / p);
                    if let Some(l0) = l0 {
                        let x = DVec3::new(s.y1[0], s.y1[1], s.y1[2]) - center;
                        let l = angular_momentum(&s.y1, center, axis);
                        drift.2 = drift.2.max((l - l0).abs() / (p * x.length().max(1.0)));
                    }
                }
            };
            let end = tracer.trace_observed(o, d, &mut |_| {}, &mut on_step);
            non_finite |= end.failure == Some(Failure::NonFinite) || !end.position.is_finite() || !end.direction.is_finite();
            // Sensitivity: the same ray started 1e-12 (relative) away.
            let nudge = DVec3::new(1.0, -1.0, 1.0).normalize() * 1e-12 * (1.0 + o.length());
            let twin = tracer.trace(o + nudge, d, &mut |_| {});
            One { end, chaotic: differs(&end, &twin), non_finite, drift }
        })
        .collect();
    let mut r = StressReport { rays: results.len(), note: case.note.to_string(), ..Default::default() };
    let (mut e_drift, mut l_drift) = (0.0f64, 0.0f64);
    for (i, one) in results.iter().enumerate() {
        match one.end.status {
            RayStatus::Sky => r.escaped += 1,
            RayStatus::Captured => r.captured += 1,
            RayStatus::Failed => r.failed += 1,
            // The stress cases have no geometry.
            RayStatus::Hit => {}
        }
        if let Some(exp) = &case.expected {
            if exp[i] != one.end.status {
                r.wrong += 1;
            }
        }
        r.non_finite += one.non_finite as usize;
        r.chaotic += one.chaotic as usize;
        r.max_steps = r.max_steps.max(one.end.steps);
        r.null_drift = r.null_drift.max(one.drift.0);
        e_drift = e_drift.max(one.drift.1);
        l_drift = l_drift.max(one.drift.2);
    }
    if single {
        r.energy_drift = Some(e_drift);
        r.lz_drift = Some(l_drift);
    }
    r
}

fn run_render(width: usize, height: usize, check_threads: bool, settings: TraceSettings) -> StressReport {
    let scene = example("two_black_holes");
    let paper = scene.camera.as_ref().expect("the example has the paper's camera");
    let rot = paper.rotation;
    let cam = Camera::pinhole_vfov(paper.position, rot, 60f64.to_radians(), width, height, (0.0, 0.0));
    let opts = RenderOptions::full(vec![Pass::Combined, Pass::Status], 1);
    let shader = ClassicalShader::new(&scene, &cam, &opts.passes, settings);
    // Stream the image band by band, keeping only a hash and counts: memory
    // stays bounded by one band however large the image.
    let digest = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
        pool.install(|| {
            let mut hash: u64 = 0xcbf29ce484222325;
            let mut counts = [0usize; 3];
            let mut peak = 0usize;
            let progress = Progress::default();
            let stats = render(&shader, &cam, &opts, &progress, &mut |band| {
                peak = peak.max(band.sample_bytes);
                for v in band.passes[0].1.data.iter() {
                    hash = (hash ^ v.to_bits() as u64).wrapping_mul(0x100000001b3);
                }
                for v in band.passes[1].1.data.iter() {
                    counts[*v as usize] += 1;
                }
            })
            .expect("not cancelled");
            (hash, counts, stats, peak)
        })
    };
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()).max(2);
    let (h1, counts, stats, peak) = digest(threads);
    let identical = if check_threads {
        let (h2, ..) = digest(1);
        let (h3, ..) = digest(threads);
        Some(h1 == h2 && h1 == h3)
    } else {
        None
    };
    StressReport {
        rays: stats.rays as usize,
        escaped: counts[0],
        captured: counts[1],
        failed: counts[2],
        max_steps: stats.max_steps as u32,
        identical,
        peak_band_bytes: Some(peak),
        note: format!("{width}×{height}, streamed in bands"),
        ..Default::default()
    }
}

/// The cases to run: all or the fast subset, optionally those whose name contains `filter`.
pub fn selected(fast_only: bool, filter: Option<&str>) -> Vec<StressCase> {
    cases().into_iter().filter(|c| !fast_only || c.fast).filter(|c| filter.is_none_or(|f| c.name.contains(f))).collect()
}

/// The integrator the suite stresses: the default adaptive one.
pub fn settings() -> TraceSettings {
    TraceSettings::new(Method::Adaptive)
}

/// Run the selected cases, showing each report to `on_report` as it finishes.
pub fn run(fast_only: bool, filter: Option<&str>, mut on_report: impl FnMut(&StressReport)) -> Vec<StressReport> {
    selected(fast_only, filter)
        .iter()
        .map(|c| {
            let r = run_case(c, settings());
            on_report(&r);
            r
        })
        .collect()
}

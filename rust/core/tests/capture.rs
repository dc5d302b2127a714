//! Certain capture (`gravlensx_core::capture`): the Kerr radial potential it
//! rests on, the analytic Schwarzschild criterion it must reproduce, and
//! whole frames whose statuses and disk crossings it must leave unchanged.

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::capture::{CaptureZone, FallWatch};
use gravlensx_core::geodesic::{self, kerr_constants, least_radial_potential, radial_potential};
use gravlensx_core::integrator::{Interp, Step};
use gravlensx_core::spacetime::{KerrHole, Spacetime};
use gravlensx_core::trace::{Method, RayEnd, RayStatus, TraceSettings, Tracer};

/// A straight step from `x0` to `x1`, arriving with covariant momentum `p`.
fn step(x0: DVec3, x1: DVec3, p: DVec3) -> Step {
    Step {
        y0: [x0.x, x0.y, x0.z, p.x, p.y, p.z],
        y1: [x1.x, x1.y, x1.z, p.x, p.y, p.z],
        h: (x1 - x0).length(),
        energy1: 1.0,
        interp: Interp::Linear,
    }
}

fn adaptive(tol: f64) -> TraceSettings {
    TraceSettings { tolerance: tol, max_steps: 200_000, ..TraceSettings::new(Method::Adaptive) }
}

/// (ξ, η) of the ray leaving `x` along `dir` about `hole`, and its p_t.
fn constants_along(st: &Spacetime, hole: &KerrHole, x: DVec3, dir: DVec3) -> ((f64, f64), f64) {
    let start = geodesic::ray_start(st, x, dir).expect("a null direction");
    let p = [start.p_t, start.y[3], start.y[4], start.y[5]];
    (kerr_constants(hole, x, p), start.p_t)
}

#[test]
fn the_radial_potential_is_positive_along_a_kerr_ray_and_vanishes_at_its_periapsis() {
    // A tilted a = 0.9 hole and a ray that turns at r ≈ 4.5: R ≥ 0 all along,
    // and R = 0 where r is least. The sign of the aξ term decides the second.
    let axis = DVec3::new(0.3, -0.2, 1.0).normalize();
    let hole = KerrHole::oriented(DVec3::new(1.0, 2.0, -1.0), 1.0, 0.9, axis, 0.0);
    let st = Spacetime::new(vec![hole.clone()]);
    let o = hole.position + DVec3::new(30.0, 3.0, 6.0);
    let d = (hole.position - o + DVec3::new(0.0, 7.0, 2.0)).normalize();
    let ((xi, eta), _) = constants_along(&st, &hole, o, d);
    let taus: Vec<f64> = (0..60_000).map(|i| i as f64 * 1e-3).collect();
    let (end, samples) = Tracer::to_sphere(&st, hole.position, 100.0, &[], adaptive(1e-11)).sample_path(o, d, &taus);
    assert_eq!(end.status, RayStatus::Sky);
    let radii: Vec<f64> = samples.iter().flatten().map(|&(x, _)| hole.radius_at(x)).collect();
    let scale = |r: f64| (r * r + 0.81) * (r * r + 0.81);
    let least = radii.iter().map(|&r| radial_potential(1.0, 0.9, xi, eta, r) / scale(r)).fold(f64::INFINITY, f64::min);
    let r_min = radii.iter().copied().fold(f64::INFINITY, f64::min);
    let at_periapsis = radial_potential(1.0, 0.9, xi, eta, r_min) / scale(r_min);
    assert!(r_min > 3.0 && r_min < 8.0, "periapsis r = {r_min}");
    assert!(least > -1e-9, "R < 0 on the ray: {least:e}");
    assert!(at_periapsis.abs() < 1e-7, "R at the periapsis r = {r_min}: {at_periapsis:e}");
    // With the spin's sign flipped the potential would not vanish there.
    assert!(radial_potential(1.0, -0.9, xi, eta, r_min).abs() / scale(r_min) > 1e-3);
}

#[test]
fn the_least_radial_potential_is_the_minimum_of_a_fine_grid() {
    let mut seed = 7u64;
    let mut next = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..400 {
        let (m, a) = (0.5 + next(), next());
        let a = a * m;
        let (xi, eta, share) = (20.0 * next() - 10.0, 40.0 * next() - 5.0, 0.3 * next());
        let (lo, hi) = (m, m + 6.0 * m * next() + 1e-3);
        let excess = |r: f64| radial_potential(m, a, xi, eta, r) - share * (r * r + a * a).powi(2);
        let grid = (0..=20_000).map(|i| excess(lo + (hi - lo) * i as f64 / 20_000.0)).fold(f64::INFINITY, f64::min);
        let (least, at) = least_radial_potential(m, a, xi, eta, share, lo, hi);
        assert!(at >= lo && at <= hi && (excess(at) - least).abs() <= 1e-12 * (1.0 + least.abs()), "the least lies at r = {at}");
        let scale = (hi * hi + a * a).powi(2);
        // Exact, so never above the grid, and below it only by the grid's coarseness.
        assert!(
            least <= grid + 1e-12 * scale && least > grid - 1e-6 * scale,
            "m {m} a {a} ξ {xi} η {eta} [{lo}, {hi}]: {least} vs grid {grid}"
        );
    }
}

#[test]
fn an_inward_schwarzschild_ray_falls_in_exactly_when_the_analytic_criterion_says() {
    // Schwarzschild: an inward photon falls in if r < 3M (inside the photon
    // sphere nothing turns back) or b < 3√3 M (no turning point at all).
    let st = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, 0.0)]);
    let hole = &st.holes[0];
    let bc = 27f64.sqrt();
    let exact = CaptureZone { clear: 1e3, margin: 0.0 };
    let careful = CaptureZone { clear: 1e3, margin: 0.05 };
    let (mut checked, mut captured) = (0, 0);
    for r in [2.05, 2.5, 2.95, 3.05, 4.0, 6.0, 10.0] {
        for k in 0..=180 {
            // From pointing at the hole to pointing away, in the x–y plane.
            let alpha = k as f64 * std::f64::consts::PI / 180.0;
            let x = DVec3::new(r, 0.0, 0.0);
            let dir = DVec3::new(-alpha.cos(), alpha.sin(), 0.0);
            let ((xi, _), p_t) = constants_along(&st, hole, x, dir);
            let b = xi.abs();
            let start = geodesic::ray_start(&st, x, dir).unwrap();
            let p = DVec3::new(start.y[3], start.y[4], start.y[5]);
            // The step that arrived at x came along dir.
            let x0 = x - 1e-4 * dir;
            let inward = hole.radius_at(x) < hole.radius_at(x0);
            // Skip the borderline: b at the critical value, and a ray moving
            // tangentially, at a turning point where R = 0 itself.
            if (b - bc).abs() < 1e-3 || alpha.cos().abs() < 1e-6 {
                continue;
            }
            let expected = inward && (r < 3.0 || b < bc);
            let falls = |zone: &CaptureZone| zone.falls_in(0, hole, &step(x0, x, p), p_t, &mut FallWatch::default());
            assert_eq!(falls(&exact), Some(expected), "r {r}, α {alpha:.3}, b {b:.4}, inward {inward}");
            // The margin only ever withholds a capture.
            if falls(&careful) == Some(true) {
                assert!(expected, "r {r}, b {b}: captured with the margin, not without");
                captured += 1;
            }
            checked += 1;
        }
    }
    assert!(checked > 1000 && captured > 300, "{checked} states, {captured} captured with the margin");
}

/// Status and crossing count of every pixel of `scene` at `w`×`h`, full
/// trace with `settings`, and the evaluations spent.
fn frame(scene: &gravlensx_core::Scene, w: usize, h: usize, settings: TraceSettings) -> (Vec<RayEnd>, Vec<usize>, u64) {
    let c = scene.camera.clone().unwrap();
    let cam = Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), w, h, (0.0, 0.0));
    let planes: Vec<_> = scene.disks.iter().map(|d| d.plane.clone()).collect();
    let rays: Vec<_> = (0..w * h).map(|i| (cam.position, cam.pixel_direction(i % w, i / w))).collect();
    let mut crossings = vec![0usize; rays.len()];
    let ends =
        Tracer::new(&scene.spacetime, &scene.sky, &planes, settings).trace_rays_plane_crossings(&rays, &mut |i, _| crossings[i] += 1);
    let evaluations = ends.iter().map(|e| e.evaluations as u64).sum();
    (ends, crossings, evaluations)
}

#[test]
fn certain_capture_keeps_every_status_and_crossing_of_the_paper_scenes() {
    let scenes =
        [(include_str!("../../../examples/two_black_holes.json"), 0.98), (include_str!("../../../examples/three_black_holes.json"), 0.95)];
    for (json, most) in scenes {
        let scene = gravlensx_core::parse_scene(json, None).unwrap();
        let on = TraceSettings::new(Method::Adaptive);
        let (a, ca, ea) = frame(&scene, 240, 135, TraceSettings { certain_capture: false, ..on });
        let (b, cb, eb) = frame(&scene, 240, 135, on);
        let st = &scene.spacetime;
        let status = a.iter().zip(&b).filter(|(x, y)| x.status != y.status).count();
        let holes = a
            .iter()
            .zip(&b)
            .filter(|(x, y)| x.status == RayStatus::Captured && st.nearest_hole(x.position).1 != st.nearest_hole(y.position).1)
            .count();
        let crossings = ca.iter().zip(&cb).filter(|(x, y)| x != y).count();
        let captured = a.iter().filter(|e| e.status == RayStatus::Captured).count();
        assert!(captured > 400, "{captured} captured rays");
        assert_eq!((status, holes, crossings), (0, 0, 0), "{json:.40}: status, hole and crossing differences");
        // The exit points of escaping rays are the same trace.
        assert!(a.iter().zip(&b).all(|(x, y)| x.status != RayStatus::Sky || x.position == y.position));
        let share = eb as f64 / ea as f64;
        assert!(share < most, "{json:.40}: {eb} of {ea} evaluations ({share:.3})");
    }
}

#[test]
fn rays_beside_an_extremal_shadow_keep_their_status() {
    // The extremal hole's shadow edge, approached from both sides along b:
    // rays there wind about the photon orbits and come nearest to the
    // test's margin. Each keeps the status of the trace without it.
    let hole = KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, 1.0), 1.6);
    let st = Spacetime::new(vec![hole]);
    let on = adaptive(1e-8);
    let off = TraceSettings { certain_capture: false, ..on };
    let (mut captured, mut fewer, mut edges) = ([0, 0], [0, 0], [0.0, 0.0]);
    for (n, side) in [-1.0, 1.0].into_iter().enumerate() {
        let edge = bisect_edge(&st, off, side);
        edges[n] = edge;
        for k in -40i32..=40 {
            // Denser towards the edge, to 4·10⁻⁴ of it on both sides.
            let b = edge * (1.0 + 1e-5 * k as f64 * k.abs() as f64 / 40.0);
            let (o, d) = geodesic::ray_with_impact_parameter(&st, b, 60.0);
            let d = if side < 0.0 { DVec3::new(d.x, -d.y, d.z) } else { d };
            let o = if side < 0.0 { DVec3::new(o.x, -o.y, o.z) } else { o };
            let tr = |s| Tracer::to_sphere(&st, DVec3::ZERO, 120.0, &[], s).trace(o, d, &mut |_| {});
            let (x, y) = (tr(off), tr(on));
            assert_eq!(x.status, y.status, "b = {b}, side {side}");
            if x.status == RayStatus::Captured {
                captured[n] += 1;
                fewer[n] += usize::from(y.steps < x.steps);
            }
        }
    }
    // Every captured ray by the retrograde edge (b ≈ 6.86) ends sooner; by the
    // prograde one (b ≈ 2.25) the photon orbits hug the horizon, inside the
    // capture sphere, so that sphere ends them first.
    assert!((edges[0] - 6.86).abs() < 0.05 && (edges[1] - 2.25).abs() < 0.05, "edges at b = {edges:?}");
    assert!(captured[0] > 30 && captured[1] > 30 && fewer[0] == captured[0], "{captured:?} captured, {fewer:?} of them ended sooner");
}

/// The impact parameter of the shadow's edge on one side (+1: the ray
/// passes at +y, −1: mirrored), by bisection on the status.
fn bisect_edge(st: &Spacetime, settings: TraceSettings, side: f64) -> f64 {
    let captured = |b: f64| {
        let (o, d) = geodesic::ray_with_impact_parameter(st, b, 60.0);
        let (o, d) = if side < 0.0 { (DVec3::new(o.x, -o.y, o.z), DVec3::new(d.x, -d.y, d.z)) } else { (o, d) };
        Tracer::to_sphere(st, DVec3::ZERO, 120.0, &[], settings).trace(o, d, &mut |_| {}).status == RayStatus::Captured
    };
    let (mut lo, mut hi) = (0.5, 12.0);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if captured(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn a_ray_short_of_the_margin_is_tested_again_only_below_where_it_fell_short() {
    // Schwarzschild, b = 6 (> 3√3): an inward ray at r = 10 has a turning
    // point near r = 4.9 ahead; below it, down to r ≈ 2.37, it could not go.
    let st = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, 0.0)]);
    let hole = &st.holes[0];
    let zone = CaptureZone { clear: 1e3, margin: 0.05 };
    let state = |x: DVec3, dir: DVec3| {
        let s = geodesic::ray_start(&st, x, dir).unwrap();
        (x - 1e-3 * dir, x, DVec3::new(s.y[3], s.y[4], s.y[5]), s.p_t)
    };
    let ask = |(x0, x1, p, p_t): (DVec3, DVec3, DVec3, f64), watch: &mut FallWatch| zone.falls_in(0, hole, &step(x0, x1, p), p_t, watch);
    let (o, d) = geodesic::ray_with_impact_parameter(&st, 6.0, 10.0);
    let mut watch = FallWatch::default();
    assert_eq!(ask(state(o, d), &mut watch), Some(false));
    // Rays aimed straight at the hole fall, from any r...
    let straight_in = |r: f64| state(DVec3::new(r, 0.0, 0.0), -DVec3::X);
    for r in [8.0, 4.5, 2.2] {
        assert_eq!(ask(straight_in(r), &mut FallWatch::default()), Some(true), "r = {r}");
    }
    // ...but after the first ray's answer the watch holds them while they are
    // above where that ray fell short (as if they were that ray further on),
    // and tests again below it.
    assert_eq!(ask(straight_in(8.0), &mut watch), Some(false));
    assert_eq!(ask(straight_in(4.5), &mut watch), Some(false));
    assert_eq!(ask(straight_in(2.2), &mut watch), Some(true));
    // A step outwards clears the watch; outside the zone there is no answer.
    let (x0, x1, p, p_t) = state(DVec3::new(9.0, 0.0, 0.0), DVec3::X);
    assert_eq!(zone.falls_in(0, hole, &step(x0, x1, p), p_t, &mut watch), Some(false));
    assert_eq!(ask(straight_in(8.0), &mut watch), Some(true));
    let small = CaptureZone { clear: 2.0, margin: 0.05 };
    assert_eq!(small.falls_in(0, hole, &step(x0, x1, p), p_t, &mut watch), None);
}

#[test]
fn no_zone_where_something_else_can_happen() {
    // Geometry may stand anywhere; a lone hole's zone reaches its disk's
    // recording window, the traced region's edge, or half-way to another hole.
    let json = include_str!("../../../examples/two_black_holes.json");
    let scene = gravlensx_core::parse_scene(json, None).unwrap();
    let planes: Vec<_> = scene.disks.iter().map(|d| d.plane.clone()).collect();
    let zones = CaptureZone::for_scene(&scene.spacetime, &planes, scene.sky.center, scene.sky.radius);
    // Inner edges at 6 M, recorded from 0.8 of it.
    assert!(zones.iter().all(|z| (z.clear - 4.8).abs() < 1e-12), "{zones:?}");
    // The other hole's potential 2m/60 raises each margin by 5 times it.
    assert!(
        (zones[0].margin - (0.05 + 5.0 * 2.0 * 0.5 / 60.0)).abs() < 1e-12 && (zones[1].margin - (0.05 + 5.0 * 2.0 / 60.0)).abs() < 1e-12
    );
    let bare = CaptureZone::for_scene(&scene.spacetime, &[], scene.sky.center, 40.0);
    assert!((bare[0].clear - 10.0).abs() < 1e-12 && (bare[1].clear - 10.0).abs() < 1e-12, "{bare:?}");
    let tracer = Tracer::new(&scene.spacetime, &scene.sky, &planes, TraceSettings::new(Method::Adaptive));
    assert_eq!(tracer.capture_zones.len(), 2);
    let geometry = gravlensx_core::geometry::Geometry::new(&[]);
    assert!(tracer.with_geometry(Some(&geometry)).capture_zones.is_empty());
    let close = Spacetime::new(vec![
        KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, 0.0),
        KerrHole::new(DVec3::new(15.0, 0.0, 0.0), 1.0, DVec3::ZERO, 0.0),
    ]);
    assert!(CaptureZone::for_scene(&close, &[], DVec3::ZERO, 100.0).iter().all(|z| z.clear == 0.0), "potential 2/15 is past the limit");
}

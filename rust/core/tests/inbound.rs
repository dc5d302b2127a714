//! Loose inbound legs (`TraceSettings::inbound_slack`): the entry test that
//! sends rays near a status edge back to be traced tight
//! (`capture::near_status_edge`) against the analytic Schwarzschild edges,
//! rays beside a shadow's edge and a capture sphere's that must come out as
//! the tight trace, and whole frames of the paper's scenes.

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::capture::near_status_edge;
use gravlensx_core::geodesic;
use gravlensx_core::spacetime::{KerrHole, Spacetime};
use gravlensx_core::trace::{DiskCrossing, Method, RayEnd, RayStatus, TraceSettings, Tracer, DEFAULT_INBOUND_SLACK};

fn settings(inbound_slack: f64) -> TraceSettings {
    TraceSettings { inbound_slack, ..TraceSettings::new(Method::Adaptive) }
}

/// p (p_t first) of the inward ray at `x` along `dir` in `st`.
fn momentum(st: &Spacetime, x: DVec3, dir: DVec3) -> [f64; 4] {
    let s = geodesic::ray_start(st, x, dir).expect("a null direction");
    [s.p_t, s.y[3], s.y[4], s.y[5]]
}

#[test]
fn the_entry_test_finds_the_schwarzschild_status_edges() {
    // Schwarzschild (R/r⁴ = 1 − b²(r − 2)/r³, least at r = 3 or at the
    // capture sphere above it): an inward photon at r = 20 with impact
    // parameter b (about r = 20) is within `margin` of its status edge exactly when
    // |1 − b²/27| ≤ margin without a capture sphere outside r = 3, and
    // |1 − b²/ρ³·(ρ − 2)| ≤ margin with one of radius ρ = 4 (it grazes it).
    let margin = 0.05;
    for sphere in [0.0, 4.0] {
        let least_at = f64::max(3.0, sphere);
        let edge_share = |b: f64| 1.0 - b * b * (least_at - 2.0) / least_at.powi(3);
        let st = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, sphere)]);
        let (mut near, mut checked) = (0, 0);
        for k in 0..600 {
            let b = 3.0 + 5.0 * k as f64 / 600.0;
            let share = edge_share(b);
            if (share.abs() - margin).abs() < 1e-6 {
                continue;
            }
            let (x, dir) = geodesic::ray_with_impact_parameter(&st, b, 20.0);
            let expected = share.abs() <= margin;
            assert_eq!(near_status_edge(&st.holes[0], x, momentum(&st, x, dir), margin), expected, "sphere {sphere}, b {b}");
            near += usize::from(expected);
            checked += 1;
        }
        assert!(near > 10 && checked > 550, "sphere {sphere}: {near} of {checked} near the edge");
    }
}

/// The end of the ray from `o` along `d` and its crossings.
fn traced(tracer: &Tracer, o: DVec3, d: DVec3) -> (RayEnd, Vec<[f64; 3]>) {
    let mut crossings = Vec::new();
    let end = tracer.trace(o, d, &mut |c: &DiskCrossing| crossings.push(c.position.to_array()));
    (end, crossings)
}

#[test]
fn rays_beside_a_status_edge_come_out_as_the_tight_trace() {
    // Both edges of an extremal hole's shadow (b ≈ 6.86 retrograde, 2.25
    // prograde), and a Schwarzschild hole's capture sphere of radius 4 M
    // grazed at b = √32: rays beside each edge, from 60 M. Each is
    // traced again tight from the camera, so its end is the tight trace's
    // bit for bit, at the cost of its loose inbound leg.
    let cases = [
        (KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, 1.0), 1.6), 6.8643, -1.0),
        (KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, 1.0), 1.6), 2.2490, 1.0),
        (KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, 4.0), 32f64.sqrt(), 1.0),
    ];
    // The capture sphere is met at step ends, so rays that graze it by less
    // than a step's sag pass it: its edge is sampled 50× wider.
    let spreads = [1e-5, 1e-5, 5e-4];
    for ((hole, edge, side), spread) in cases.into_iter().zip(spreads) {
        let st = Spacetime::new(vec![hole]);
        let tracer = |slack| Tracer::to_sphere(&st, DVec3::ZERO, 120.0, &[], settings(slack));
        let (tight, loose) = (tracer(1.0), tracer(DEFAULT_INBOUND_SLACK));
        let mut statuses = [0, 0];
        for k in -40i32..=40 {
            let b = edge * (1.0 + spread * k as f64 * k.abs() as f64 / 40.0);
            let (o, d) = geodesic::ray_with_impact_parameter(&st, b, 60.0);
            let flip = |v: DVec3| DVec3::new(v.x, side * v.y, v.z);
            let ((t, _), (l, _)) = (traced(&tight, flip(o), flip(d)), traced(&loose, flip(o), flip(d)));
            assert_eq!((t.status, t.position, t.direction), (l.status, l.position, l.direction), "edge {edge}, b {b}");
            assert!(l.evaluations > t.evaluations, "b {b}: traced again ({} against {})", l.evaluations, t.evaluations);
            statuses[usize::from(t.status == RayStatus::Captured)] += 1;
        }
        assert!(statuses[0] > 10 && statuses[1] > 10, "edge {edge}: {statuses:?} escaping, captured");
    }
}

#[test]
fn the_paper_scenes_keep_every_status_with_fewer_evaluations() {
    // 240×135 through every pixel, in lockstep: statuses and the disks
    // crossed are the tight trace's; exit directions and crossings move by
    // what the loose legs' errors allow; the rays traced again report each
    // crossing once, as the tight trace does.
    let scenes = [
        ("two holes", include_str!("../../../examples/two_black_holes.json")),
        ("three holes", include_str!("../../../examples/three_black_holes.json")),
    ];
    for (name, json) in scenes {
        let scene = gravlensx_core::parse_scene(json, None).unwrap();
        let c = scene.camera.clone().unwrap();
        let (w, h) = (240, 135);
        let cam = Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), w, h, (0.0, 0.0));
        let planes: Vec<_> = scene.disks.iter().map(|d| d.plane.clone()).collect();
        let rays: Vec<_> = (0..w * h).map(|i| (cam.position, cam.pixel_direction(i % w, i / w))).collect();
        let frame = |slack| {
            let mut crossings = vec![Vec::new(); rays.len()];
            let tracer = Tracer::new(&scene.spacetime, &scene.sky, &planes, settings(slack));
            let ends = tracer.trace_rays(&rays, &mut |i, c| crossings[i].push((c.disk, c.position)));
            (ends, crossings)
        };
        let ((te, tc), (le, lc)) = (frame(1.0), frame(DEFAULT_INBOUND_SLACK));
        let (mut again, mut worst_dir, mut worst_cross, mut sum_dir, mut escaped) = (0, 0.0f64, 0.0f64, 0.0, 0);
        for i in 0..rays.len() {
            assert_eq!(te[i].status, le[i].status, "{name} pixel {i}");
            let disks = |c: &Vec<(usize, DVec3)>| c.iter().map(|x| x.0).collect::<Vec<_>>();
            assert_eq!(disks(&tc[i]), disks(&lc[i]), "{name} pixel {i}: disks crossed");
            if te[i].position == le[i].position {
                again += usize::from(le[i].evaluations > te[i].evaluations);
                assert_eq!(tc[i], lc[i], "pixel {i}: a ray traced again reports its crossings once");
            }
            if te[i].status == RayStatus::Sky {
                let off = te[i].direction.angle_between(le[i].direction);
                (worst_dir, sum_dir, escaped) = (worst_dir.max(off), sum_dir + off, escaped + 1);
            }
            for (a, b) in tc[i].iter().zip(&lc[i]) {
                worst_cross = worst_cross.max((a.1 - b.1).length());
            }
        }
        let evals = |e: &[RayEnd]| e.iter().map(|x| x.evaluations as u64).sum::<u64>() as f64;
        let share = evals(&le) / evals(&te);
        assert!(again > 20, "{name}: {again} rays traced again");
        assert!(share < 0.9, "{name}: {share:.3} of the evaluations");
        // A 1080p pixel is 5·10⁻⁴ rad, and about 0.03 M on a disk. The worst
        // exits are rays wound about a photon ring, where the map's own
        // tolerance is 10⁻² rad.
        let mean_dir = sum_dir / escaped as f64;
        println!("{name}: {again} traced again, {share:.3} of the evaluations, exit {mean_dir:.2e} rad mean, {worst_dir:.2e} worst, crossing {worst_cross:.2e} M");
        assert!(
            mean_dir < 2e-5 && worst_dir < 1e-3 && worst_cross < 1e-2,
            "{name}: exit {mean_dir:.2e} (mean), {worst_dir:.2e} rad, crossing {worst_cross:.2e} M"
        );
    }
}

//! The regrouped right-hand side (per-hole cores, contracted gradients of l,
//! the Woodbury inverse) against the reference formulation (Jacobians of l and
//! the general 4×4 LU), and the Woodbury fallback where its small system is
//! ill-conditioned.

use glam::DVec3;
use gravlensx_core::geodesic::{self, ray_start};
use gravlensx_core::metric::{kerr_schild_raise, lower, null_momentum, past_directed_vt, Lu4};
use gravlensx_core::spacetime::{KerrHole, Spacetime};

mod common {
    pub mod scenes;
}
use common::scenes::{scene, Lcg};

fn reference(st: &Spacetime) -> Spacetime {
    let mut r = st.clone();
    r.force_general_inverse = true;
    r
}

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / n
}

/// Points near each hole (1.2 horizon extents to 6 M, where f is of order one)
/// and far (10 to 200 M), with null and with arbitrary momenta.
fn sample_points(st: &Spacetime, rng: &mut Lcg, per_hole: usize) -> Vec<(DVec3, [f64; 4])> {
    let mut out = Vec::new();
    for h in &st.holes {
        for i in 0..per_hole {
            let near = i % 2 == 0;
            let d = if near { h.horizon_extent() * 1.2 + (6.0 - h.horizon_extent() * 1.2) * rng.next() } else { 10.0 + 190.0 * rng.next() };
            let x = h.position + rng.unit() * d;
            let p = if i % 3 == 0 {
                let u = rng.unit();
                [-0.5 - rng.next(), u.x, u.y, u.z]
            } else {
                match ray_start(st, x, rng.unit()) {
                    Some(s) => [s.p_t, s.y[3], s.y[4], s.y[5]],
                    None => continue,
                }
            };
            out.push((x, p));
        }
    }
    out
}

#[test]
fn regrouped_phase_derivative_equals_the_reference_formulation() {
    let mut rng = Lcg(7);
    for n in [1, 2, 3, 8] {
        for tilted in [false, true] {
            let st = scene(n, tilted);
            let rf = reference(&st);
            let mut worst = [0.0f64; 3];
            let pts = sample_points(&st, &mut rng, 200);
            assert!(pts.len() > 150 * n);
            for (x, p) in pts {
                let a = st.phase_derivative(x, p, true);
                let b = rf.phase_derivative(x, p, true);
                worst[0] = worst[0].max(rel(&a.v, &b.v));
                worst[1] = worst[1].max(rel(&a.dp.to_array(), &b.dp.to_array()));
                worst[2] = worst[2].max(((a.lapse - b.lapse) / b.lapse).abs());
            }
            eprintln!("{n} holes, tilted {tilted}: v, dp, lapse rel. errors {worst:?}");
            assert!(worst.iter().all(|w| *w < 1e-12), "{n} holes, tilted {tilted}: v, dp, lapse rel. errors {worst:?}");
        }
    }
}

#[test]
fn regrouped_christoffel_acceleration_equals_the_reference_formulation() {
    let mut rng = Lcg(11);
    for n in [1, 2, 3, 8] {
        for tilted in [false, true] {
            let st = scene(n, tilted);
            let rf = reference(&st);
            let mut worst = 0.0f64;
            for (x, _) in sample_points(&st, &mut rng, 100) {
                let dir = rng.unit();
                let g = st.metric(x);
                let Some(vt) = past_directed_vt(&g, dir) else {
                    continue;
                };
                let v = [vt, dir.x, dir.y, dir.z];
                let a = st.christoffel_acceleration(x, v);
                let b = rf.christoffel_acceleration(x, v);
                worst = worst.max(rel(&a, &b));
                // The Euler baseline's LocalGeometry gives the same metric and acceleration.
                let geo = st.local_geometry(x);
                assert_eq!(geo.metric, g);
                assert_eq!(geo.christoffel_acceleration(v), a);
            }
            eprintln!("{n} holes, tilted {tilted}: Christoffel rel. error {worst:e}");
            assert!(worst < 1e-12, "{n} holes, tilted {tilted}: rel. error {worst:e}");
        }
    }
}

#[test]
fn null_momentum_is_vt_then_lower() {
    let st = scene(2, true);
    let x = DVec3::new(-25.0, 3.0, 1.0);
    let dir = DVec3::new(0.2, -0.9, 0.3).normalize();
    let g = st.metric(x);
    let vt = past_directed_vt(&g, dir).unwrap();
    let p = null_momentum(&g, dir).unwrap();
    assert_eq!(p, lower(&g, [vt, dir.x, dir.y, dir.z]));
    // Null: g^{μν} p_μ p_ν = v·p = 0, and the old paths still resolve.
    let v = st.phase_derivative(x, p, false).v;
    let h: f64 = (0..4).map(|i| v[i] * p[i]).sum();
    assert!(h.abs() < 1e-14, "H = {h:e}");
    assert_eq!(geodesic::past_directed_vt(&g, dir), Some(vt));
}

#[test]
fn exclusion_radius_is_the_larger_of_capture_and_horizon() {
    let h = KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, 0.6), 1.6);
    // r₊ = 1 + √(1 − 0.36) = 1.8, extent √(1.8² + 0.36) = 1.897…
    assert!((h.exclusion_radius() - (3.24f64 + 0.36).sqrt()).abs() < 1e-15);
    let h = KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, 0.6), 2.5);
    assert_eq!(h.exclusion_radius(), 2.5);
}

/// det M of the two-hole Woodbury system, 1 − f₁f₂(l₁·l₂ − 1)² (det g = −det M).
fn det_small_system(st: &Spacetime, x: DVec3) -> f64 {
    let (a, b) = (st.holes[0].term(x), st.holes[1].term(x));
    let g12 = a.l.dot(b.l) - 1.0;
    1.0 - a.f * b.f * g12 * g12
}

#[test]
fn woodbury_falls_back_to_lu_where_its_system_is_ill_conditioned() {
    // Two holes 6 M apart: between them f₁f₂(l₁·l₂ − 1)² exceeds 1, so det g
    // changes sign on a surface around the pair. Search for it along a line
    // from the midpoint outward, then bisect onto it.
    let st = Spacetime::new(vec![
        KerrHole::new(DVec3::new(-3.0, 0.0, 0.0), 1.0, DVec3::new(0.1, 0.2, 0.7), 0.0),
        KerrHole::new(DVec3::new(3.0, 0.0, 0.0), 1.0, DVec3::new(0.0, -0.3, 0.5), 0.0),
    ]);
    let dir = DVec3::new(0.1, 1.0, 0.3).normalize();
    let line = |s: f64| DVec3::new(0.2, 0.0, 0.0) + dir * s;
    let (mut lo, mut hi) = (0.0, f64::NAN);
    assert!(det_small_system(&st, line(lo)) < 0.0, "the midpoint must have det g > 0");
    for i in 1..200 {
        let s = i as f64 * 0.1;
        if det_small_system(&st, line(s)) > 0.0 {
            hi = s;
            break;
        }
        lo = s;
    }
    assert!(hi.is_finite(), "no sign change of det M found");
    let p = [-1.0, 0.3, 0.8, -0.2];
    let mut found = None;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        let x = line(mid);
        let (ta, tb) = (st.holes[0].term(x), st.holes[1].term(x));
        if kerr_schild_raise(&[ta.f, tb.f], &[ta.l, tb.l], p, false).is_none() {
            found = Some(x);
            break;
        }
        if det_small_system(&st, x) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let x = found.expect("bisection reached no point where the Woodbury pivot check fails");
    // Four rays in lockstep, one of them at x: that lane takes the scalar
    // path's LU, the others Woodbury, and each equals its scalar evaluation.
    {
        use gravlensx_core::geodesic::PathLengthRhs;
        use gravlensx_core::integrator::{LaneRhs, Rhs};
        use gravlensx_core::lanes::F4;
        let pts = [line(0.5 * hi + 2.0), x, line(0.3 * lo), x + DVec3::new(0.0, 0.0, 5.0)];
        let y: Vec<[f64; 6]> = pts.iter().map(|q| [q.x, q.y, q.z, p[1], p[2], p[3]]).collect();
        let y4: [F4; 6] = std::array::from_fn(|c| F4(std::array::from_fn(|l| y[l][c])));
        let (d4, e4) = PathLengthRhs { spacetime: &st, p_t: F4([p[0]; 4]) }.eval_lanes(&y4, true);
        for (l, yl) in y.iter().enumerate() {
            let (d, e) = PathLengthRhs { spacetime: &st, p_t: p[0] }.eval_with_energy(yl);
            let dl: [f64; 6] = std::array::from_fn(|c| d4[c].0[l]);
            assert_eq!(dl, d, "lane {l}");
            assert!(e4.0[l] == e || (e.is_nan() && e4.0[l].is_nan()), "lane {l}: energy {} vs {e}", e4.0[l]);
        }
    }
    // There the regrouped RHS takes the 4×4 LU: exactly the reference velocity,
    // with a backward error at round-off though g is nearly singular.
    let g = st.metric(x);
    let v = st.phase_derivative(x, p, false).v;
    assert_eq!(v, Lu4::new(&g).solve(p));
    let gv = lower(&g, v);
    let gnorm = g.iter().flatten().fold(0.0f64, |m, e| m.max(e.abs()));
    let vnorm = v.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    let backward = (0..4).map(|i| (gv[i] - p[i]).abs()).fold(0.0, f64::max) / (gnorm * vnorm);
    assert!(backward < 1e-15, "backward error {backward:e}");
    assert!(vnorm > 1e3, "g should be nearly singular here (|v| = {vnorm:e})");
    // Away from the surface the Woodbury path is taken and agrees with LU.
    let x_ok = line(0.5 * hi + 2.0);
    let (ta, tb) = (st.holes[0].term(x_ok), st.holes[1].term(x_ok));
    let (vw, _) = kerr_schild_raise(&[ta.f, tb.f], &[ta.l, tb.l], p, false).expect("well-conditioned point");
    assert!(rel(&vw, &Lu4::new(&st.metric(x_ok)).solve(p)) < 1e-13);
}

/// The paper's scenes and the single Kerr hole, rays across the camera's
/// frame with the disks' planes: `Tracer::trace_rays` (four rays in lockstep,
/// lanes refilled as rays end) ends every ray where the scalar tracer does,
/// bit for bit: the same end point, exit direction, path length and crossings.
#[test]
fn lockstep_rays_end_as_the_scalar_tracer_ends_them() {
    use gravlensx_core::trace::{DiskCrossing, TraceSettings, Tracer};
    use gravlensx_core::{parse_camera, parse_scene, Method};
    let scenes = [
        include_str!("../../../examples/two_black_holes.json"),
        include_str!("../../../examples/three_black_holes.json"),
        include_str!("../../../examples/single_kerr.json"),
    ];
    for json in scenes {
        let scene = parse_scene(json, None).expect("scene");
        let value: serde_json::Value = serde_json::from_str(json).expect("json");
        let camera = parse_camera(&value["camera"].to_string()).expect("camera");
        let planes: Vec<_> = scene.disks.iter().map(|d| d.plane.clone()).collect();
        let settings = TraceSettings::new(Method::Adaptive);
        let tracer = Tracer::new(&scene.spacetime, &scene.sky, &planes, settings);
        assert!(tracer.lockstep(), "{} holes should step in lockstep", scene.spacetime.holes.len());
        let (nx, ny) = (26, 15);
        let rays: Vec<(DVec3, DVec3)> = (0..nx * ny)
            .map(|k| (camera.position, camera.direction((k % nx) as f64 / (nx - 1) as f64, (k / nx) as f64 / (ny - 1) as f64)))
            .collect();
        type Hit = (usize, [f64; 3], [f64; 4]);
        let hit = |c: &DiskCrossing| (c.disk, c.position.to_array(), c.momentum);
        let mut lock_hits: Vec<Vec<Hit>> = vec![Vec::new(); rays.len()];
        let lock = tracer.trace_rays(&rays, &mut |i, c| lock_hits[i].push(hit(c)));
        let mut statuses = [0; 3];
        for (i, &(o, d)) in rays.iter().enumerate() {
            let mut hits = Vec::new();
            let end = tracer.trace(o, d, &mut |c| hits.push(hit(c)));
            let l = &lock[i];
            assert_eq!((end.status, end.failure, end.steps, end.evaluations), (l.status, l.failure, l.steps, l.evaluations), "ray {i}");
            // Bit for bit: the lanes do the scalar path's arithmetic in its order.
            assert_eq!((end.position, end.direction, end.path_length), (l.position, l.direction, l.path_length), "ray {i}: end differs");
            // The closest approach too: the lanes measure their chords together.
            assert_eq!(end.approach.to_bits(), l.approach.to_bits(), "ray {i}: approach differs");
            assert_eq!(hits, lock_hits[i], "ray {i}: crossings differ");
            statuses[end.status as usize] += 1;
        }
        eprintln!("{} holes: {statuses:?} sky/captured/failed, all {} bit-identical", scene.spacetime.holes.len(), rays.len());
        assert!(statuses[0] > 50 && statuses[2] == 0);
        // The lensing map's variant (every plane crossing) pairs up the same way.
        let mut n_lock = vec![0usize; rays.len()];
        let ends = tracer.trace_rays_plane_crossings(&rays[..40], &mut |i, _| n_lock[i] += 1);
        for (i, &(o, d)) in rays[..40].iter().enumerate() {
            let mut n = 0;
            let end = tracer.trace_plane_crossings(o, d, &mut |_| n += 1);
            assert_eq!((end.status, end.position, n), (ends[i].status, ends[i].position, n_lock[i]), "ray {i}");
        }
    }
}

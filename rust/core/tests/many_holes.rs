//! Any number of holes: Woodbury's N×N inverse and the lane LU against the 4×4
//! LU of the metric for 1 to 10 holes, lockstep rays against one-by-one rays
//! for 4, 8 and 10 holes, and the constants of motion that survive with many
//! holes in the spacetime.

use glam::{DMat3, DVec3};
use gravlensx_core::disk::DiskPlane;
use gravlensx_core::geodesic::{self, null_constraint, ray_start};
use gravlensx_core::metric::{kerr_schild_raise, woodbury, woodbury_dyn, Lu4};
use gravlensx_core::spacetime::{Inverse, KerrHole, Spacetime, LU_FROM_HOLES};
use gravlensx_core::trace::{DiskCrossing, Method, TraceSettings, Tracer};
use gravlensx_core::{parse_camera, parse_scene};

mod common {
    // Only `Lcg` is used here.
    #[allow(dead_code)]
    pub mod scenes;
}
use common::scenes::Lcg;

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / n
}

fn with_inverse(st: &Spacetime, inverse: Inverse) -> Spacetime {
    let mut s = st.clone();
    s.inverse = inverse;
    s
}

/// `n` holes at random in a cube, at least 8 M apart, masses 0.4–1.4, spins
/// up to extremal about random axes.
fn random_spacetime(n: usize, rng: &mut Lcg) -> Spacetime {
    let side = 14.0 * (n as f64).cbrt() + 8.0;
    let mut holes: Vec<KerrHole> = Vec::new();
    while holes.len() < n {
        let x = (DVec3::new(rng.next(), rng.next(), rng.next()) - 0.5) * side;
        if holes.iter().any(|h| (h.position - x).length() < 8.0) {
            continue;
        }
        let m = 0.4 + rng.next();
        holes.push(KerrHole::oriented(x, m, m * rng.next(), rng.unit(), 0.0));
    }
    Spacetime::new(holes)
}

/// Points near each hole (1.2 horizon extents to 6 M) and far (10 to 100 M),
/// with null momenta (a ray start) and arbitrary ones.
fn sample_points(st: &Spacetime, rng: &mut Lcg, per_hole: usize) -> Vec<(DVec3, [f64; 4])> {
    let mut out = Vec::new();
    for h in &st.holes {
        for i in 0..per_hole {
            let e = h.horizon_extent() * 1.2;
            let d = if i % 2 == 0 { e + (6.0 - e) * rng.next() } else { 10.0 + 90.0 * rng.next() };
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

/// Woodbury (any N) and the right-hand side of every `Inverse` against the 4×4
/// LU: for 1 to 10 holes, five random configurations each, every relative
/// error below 1e-11 (measured: below 3e-13 for the inverse, 2e-12 for the
/// right-hand side); `Inverse::Auto` from `LU_FROM_HOLES` holes gives the LU
/// path's bits exactly; Woodbury's pivot check sends a point to the LU
/// nowhere in these configurations.
#[test]
fn inverse_and_right_hand_side_agree_with_the_lu_path_for_1_to_10_holes() {
    let mut rng = Lcg(31);
    for n in 1..=10 {
        let mut worst = [0.0f64; 5];
        let (mut points, mut fallbacks) = (0, 0);
        for _ in 0..5 {
            let st = random_spacetime(n, &mut rng);
            let mut reference = st.clone();
            reference.force_general_inverse = true;
            let (auto, wood, lu) = (st.clone(), with_inverse(&st, Inverse::Woodbury), with_inverse(&st, Inverse::ScalarLu));
            for (x, p) in sample_points(&st, &mut rng, 40) {
                points += 1;
                let g = st.metric(x);
                let lu4 = Lu4::new(&g);
                let (v_lu, gtt_lu) = (lu4.solve(p), lu4.solve([1.0, 0.0, 0.0, 0.0])[0]);
                let terms: Vec<_> = st.holes.iter().map(|h| h.term(x)).collect();
                let f: Vec<f64> = terms.iter().map(|t| t.f).collect();
                let l: Vec<DVec3> = terms.iter().map(|t| t.l).collect();
                match kerr_schild_raise(&f, &l, p, true) {
                    Some((v, gtt)) => {
                        worst[0] = worst[0].max(rel(&v, &v_lu));
                        worst[1] = worst[1].max(((gtt - gtt_lu) / gtt_lu).abs());
                    }
                    None => fallbacks += 1,
                }
                let r = reference.phase_derivative(x, p, true);
                for s in [&auto, &wood, &lu] {
                    let d = s.phase_derivative(x, p, true);
                    worst[2] = worst[2].max(rel(&d.v, &r.v));
                    worst[3] = worst[3].max(rel(&d.dp.to_array(), &r.dp.to_array()));
                    worst[4] = worst[4].max(((d.lapse - r.lapse) / r.lapse).abs());
                }
                if n >= LU_FROM_HOLES {
                    let (a, b) = (auto.phase_derivative(x, p, true), lu.phase_derivative(x, p, true));
                    assert_eq!((a.v, a.dp, a.lapse.to_bits()), (b.v, b.dp, b.lapse.to_bits()), "{n} holes at {x}");
                }
            }
        }
        eprintln!("{n} holes, {points} points: Woodbury v, g^tt; RHS v, dp, lapse rel. errors {worst:?}; {fallbacks} fallbacks");
        assert!(points > 150 * n);
        assert!(worst.iter().all(|w| *w < 1e-11), "{n} holes: rel. errors {worst:?}");
        assert_eq!(fallbacks, 0, "{n} holes");
    }
}

/// The unrolled and the run-time-sized Woodbury compute the same bits.
#[test]
fn woodbury_for_a_run_time_count_equals_the_unrolled_one() {
    let mut rng = Lcg(5);
    let st = random_spacetime(8, &mut rng);
    for (x, p) in sample_points(&st, &mut rng, 10) {
        let terms: Vec<_> = st.holes.iter().map(|h| h.term(x)).collect();
        let f: [f64; 8] = std::array::from_fn(|k| terms[k].f);
        let l: [_; 8] = std::array::from_fn(|k| gravlensx_core::lanes::V3::from_glam(terms[k].l));
        let a = woodbury::<f64, 8>(f, l, p);
        let b = woodbury_dyn::<f64>(&f, &l, p);
        assert_eq!((a.0, a.1.to_bits(), a.2), (b.0, b.1.to_bits(), b.2));
    }
}

/// N holes of mass 1 on a ring of radius 25 (spins 0.9 and −0.6 alternating,
/// every second axis tilted), disks of 4–14 M, camera above the ring: the
/// scene of the `many_holes` benchmark (whose disks span 6–8 M), small.
fn ring_json(n: usize) -> String {
    let holes: Vec<String> = (0..n)
        .map(|k| {
            let phi = k as f64 * std::f64::consts::TAU / n as f64;
            let (a, tilt) = if k % 2 == 0 { (0.9, 0.0) } else { (-0.6, 0.3f64) };
            let axis = [tilt.sin() * phi.cos(), tilt.sin() * phi.sin(), tilt.cos()];
            format!(
                r#"{{"position": [{}, {}, 0], "mass": 1, "spin": [{}, {}, {}], "capture_radius": 1.6, "disk": {{"inner_radius": 4, "outer_radius": 14}}}}"#,
                25.0 * phi.cos(),
                25.0 * phi.sin(),
                a * axis[0],
                a * axis[1],
                a * axis[2]
            )
        })
        .collect();
    format!(
        r#"{{"black_holes": [{}], "sky": {{"radius": 120, "center": [0, 0, 0]}},
            "camera": {{"position": [0, -90, 30], "look_at": [0, 0, 0], "up": [0, 0, 1], "vfov_deg": 60, "width": 64, "height": 36}}}}"#,
        holes.join(", ")
    )
}

/// Rays across the ring's camera: `trace_rays` (four in lockstep) ends every
/// ray bit for bit where `trace` (one by one) does, for 4, 8 and 10 holes and
/// Woodbury or the automatic choice; the automatic choice's rays are bit for
/// bit those of the one-ray 4×4 LU path (`Inverse::ScalarLu`); the null
/// constraint at every disk crossing stays below 1e-5 (tolerance 1e-6;
/// measured below 2e-6).
#[test]
fn lockstep_rays_for_many_holes_are_bit_identical_to_one_by_one_rays() {
    for n in [4, 8, 10] {
        let json = ring_json(n);
        let scene = parse_scene(&json, None).expect("scene");
        let value: serde_json::Value = serde_json::from_str(&json).expect("json");
        let camera = parse_camera(&value["camera"].to_string()).expect("camera");
        let planes: Vec<_> = scene.disks.iter().map(|d| d.plane.clone()).collect();
        let (nx, ny) = (32, 18);
        let rays: Vec<(DVec3, DVec3)> = (0..nx * ny)
            .map(|k| (camera.position, camera.direction((k % nx) as f64 / (nx - 1) as f64, (k / nx) as f64 / (ny - 1) as f64)))
            .collect();
        type Hit = (usize, [f64; 3], [f64; 4]);
        let hit = |c: &DiskCrossing| (c.disk, c.position.to_array(), c.momentum);
        let settings = TraceSettings::new(Method::Adaptive);
        let one_ray_lu = with_inverse(&scene.spacetime, Inverse::ScalarLu);
        let lu_tracer = Tracer::new(&one_ray_lu, &scene.sky, &planes, settings);
        assert!(!lu_tracer.lockstep());
        let lu_ends = lu_tracer.trace_rays(&rays, &mut |_, _| {});
        for inverse in [Inverse::Auto, Inverse::Woodbury] {
            let st = with_inverse(&scene.spacetime, inverse);
            let tracer = Tracer::new(&st, &scene.sky, &planes, settings);
            assert!(tracer.lockstep(), "{n} holes, {inverse:?}");
            let mut lock_hits: Vec<Vec<Hit>> = vec![Vec::new(); rays.len()];
            let lock = tracer.trace_rays(&rays, &mut |i, c| lock_hits[i].push(hit(c)));
            let (mut statuses, mut worst_h, mut crossings) = ([0; 3], 0.0f64, 0);
            for (i, &(o, d)) in rays.iter().enumerate() {
                let mut hits = Vec::new();
                let end = tracer.trace(o, d, &mut |c| hits.push(hit(c)));
                let l = &lock[i];
                let key =
                    |e: &gravlensx_core::RayEnd| (e.status, e.failure, e.steps, e.evaluations, e.position, e.direction, e.path_length);
                assert_eq!(key(&end), key(l), "{n} holes, {inverse:?}, ray {i}");
                assert_eq!(hits, lock_hits[i], "{n} holes, {inverse:?}, ray {i}: crossings differ");
                if inverse == Inverse::Auto {
                    assert_eq!(key(&end), key(&lu_ends[i]), "{n} holes: ray {i} differs from the one-ray LU path");
                }
                for &(_, x, p) in &hits {
                    worst_h = worst_h.max(null_constraint(&st, p[0], &[x[0], x[1], x[2], p[1], p[2], p[3]]).abs());
                    crossings += 1;
                }
                statuses[end.status as usize] += 1;
            }
            eprintln!(
                "{n} holes, {inverse:?}: {statuses:?} sky/captured/failed, {crossings} crossings, |H| ≤ {worst_h:.1e}, all bit-identical"
            );
            assert!(statuses[0] > 200 && statuses[2] == 0, "{n} holes: {statuses:?}");
            assert!(crossings > 30 && worst_h < 1e-5, "{n} holes: {crossings} crossings, |H| {worst_h:e}");
        }
    }
}

/// One Kerr hole among massless ones (f = 0: the spacetime is exactly Kerr,
/// but every evaluation runs the N-hole code): along lockstep rays the
/// constants of motion about the hole, ξ = L_z/E and Carter's η = Q/E², stay
/// those of the ray's start to 1e-6 relative (tolerance 1e-9), p_t is exact,
/// and the null constraint stays below 1e-8; for 4, 8 and 10 holes with
/// Woodbury and with the automatic choice.
#[test]
fn kerr_constants_are_conserved_among_massless_holes() {
    let axis = DVec3::new(0.3, -0.2, 1.0).normalize();
    let kerr = KerrHole::oriented(DVec3::new(1.0, 2.0, -1.0), 1.0, 0.9, axis, 0.0);
    let mut rng = Lcg(17);
    for n in [4, 8, 10] {
        let mut holes = vec![kerr.clone()];
        while holes.len() < n {
            let x = kerr.position + rng.unit() * (10.0 + 20.0 * rng.next());
            holes.push(KerrHole::new(x, 0.0, DVec3::ZERO, 0.0));
        }
        let plane = DiskPlane { center: kerr.position, frame: kerr.frame, inner: 0.0, outer: 1e9 };
        let planes = [plane];
        let mut settings = TraceSettings::new(Method::Adaptive);
        settings.tolerance = 1e-9;
        let rays: Vec<(DVec3, DVec3)> = (0..12)
            .map(|k| {
                let o = kerr.position + DMat3::from_axis_angle(axis, k as f64 * 0.5) * DVec3::new(30.0, 3.0, 6.0);
                let off = DVec3::new(0.0, 5.0 + 0.7 * k as f64, 2.0 - 0.3 * k as f64);
                (o, (kerr.position - o + off).normalize())
            })
            .collect();
        for inverse in [Inverse::Auto, Inverse::Woodbury] {
            let mut st = Spacetime::new(holes.clone());
            st.inverse = inverse;
            let tracer = Tracer::to_sphere(&st, kerr.position, 60.0, &planes, settings);
            assert!(tracer.lockstep());
            let starts: Vec<_> = rays.iter().map(|&(o, d)| ray_start(&st, o, d).expect("ray start")).collect();
            let constants: Vec<(f64, f64)> =
                starts.iter().zip(&rays).map(|(s, &(o, _))| geodesic::kerr_constants(&kerr, o, [s.p_t, s.y[3], s.y[4], s.y[5]])).collect();
            let (mut worst, mut crossings) = ([0.0f64; 3], 0);
            tracer.trace_rays_plane_crossings(&rays, &mut |i, c| {
                let (xi0, eta0) = constants[i];
                let (xi, eta) = geodesic::kerr_constants(&kerr, c.position, c.momentum);
                assert_eq!(c.momentum[0], starts[i].p_t);
                worst[0] = worst[0].max(((xi - xi0) / xi0).abs());
                worst[1] = worst[1].max(((eta - eta0) / eta0).abs());
                let p = c.momentum;
                worst[2] = worst[2].max(null_constraint(&st, p[0], &[c.position.x, c.position.y, c.position.z, p[1], p[2], p[3]]).abs());
                crossings += 1;
            });
            eprintln!("{n} holes, {inverse:?}: {crossings} crossings, ξ, η, H drifts {worst:?}");
            assert!(crossings >= 12, "{n} holes: {crossings} crossings");
            assert!(worst[0] < 1e-6 && worst[1] < 1e-6 && worst[2] < 1e-8, "{n} holes, {inverse:?}: drifts {worst:?}");
        }
    }
}

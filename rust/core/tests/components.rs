//! Integrators, shading and camera pieces checked against closed forms.

use glam::{DMat3, DVec3};
use gravlensx_core::camera::Camera;
use gravlensx_core::disk::{keplerian_redshift, Compositor};
use gravlensx_core::integrator::dopri5::Dopri5;
use gravlensx_core::integrator::rk4::Rk4;
use gravlensx_core::integrator::{Rhs, Y};
use gravlensx_core::metric::null_momentum;
use gravlensx_core::shading::Shading;
use gravlensx_core::sky::{direction_to_equirect, equirect_to_direction};
use gravlensx_core::spacetime::{KerrHole, Spacetime};
use gravlensx_core::trace::DiskCrossing;
use gravlensx_core::Pass;

/// Three uncoupled oscillators x'' = −ω² x written as a 6-vector.
struct Oscillator;
impl Rhs for Oscillator {
    fn eval_with_energy(&self, y: &Y) -> (Y, f64) {
        ([y[3], y[4], y[5], -y[0], -4.0 * y[1], -9.0 * y[2]], 1.0)
    }
}

fn exact(t: f64) -> Y {
    [t.cos(), (2.0 * t).cos(), (3.0 * t).cos(), -t.sin(), -2.0 * (2.0 * t).sin(), -3.0 * (3.0 * t).sin()]
}

#[test]
fn dopri5_meets_its_tolerance_and_dense_output_is_accurate() {
    for tol in [1e-6, 1e-9] {
        let mut stepper = Dopri5::new(tol, 0.01);
        let mut y = exact(0.0);
        let mut t = 0.0;
        let mut worst_dense: f64 = 0.0;
        while t < 10.0 {
            let (step, _) = stepper.step(&Oscillator, &y, 10.0 - t + 1e-12, 0.0).unwrap();
            for theta in [0.25, 0.5, 0.75] {
                let yi = step.at(theta);
                let ye = exact(t + theta * step.h);
                for i in 0..6 {
                    worst_dense = worst_dense.max((yi[i] - ye[i]).abs());
                }
            }
            t += step.h;
            y = step.y1;
        }
        let ye = exact(t);
        let err = (0..6).map(|i| (y[i] - ye[i]).abs()).fold(0.0, f64::max);
        assert!(err < 300.0 * tol, "tol {tol:e}: global error {err:e}");
        assert!(worst_dense < 300.0 * tol, "tol {tol:e}: dense output error {worst_dense:e}");
    }
}

#[test]
fn rk4_converges_at_fourth_order_on_oscillators() {
    let err = |h: f64| {
        let mut s = Rk4::new(h);
        let mut y = exact(0.0);
        let n = (4.0 / h).round() as usize;
        for _ in 0..n {
            y = s.step(&Oscillator, &y, f64::INFINITY).0.y1;
        }
        let ye = exact(n as f64 * h);
        (0..6).map(|i| (y[i] - ye[i]).abs()).fold(0.0, f64::max)
    };
    let order = (err(0.02) / err(0.01)).log2();
    assert!((3.8..4.2).contains(&order), "order {order}");
}

#[test]
fn face_on_keplerian_redshift_matches_closed_form() {
    // A photon with L_z = 0 (it reaches an observer on the axis) leaving gas on a
    // circular equatorial orbit: g = u^t_obs / u^t_em, with the Bardeen u^t.
    for a in [0.0, 0.5, 0.9] {
        let hole = KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, a), 0.0);
        let st = Spacetime::new(vec![hole.clone()]);
        for r in [6.0, 9.0, 14.0] {
            let x = DVec3::new((r * r + a * a).sqrt(), 0.0, 0.0);
            let g = st.metric(x);
            // Momentum with p_φ = 0: p = (p_t, p_x, p_y, p_z) with x p_y − y p_x = 0 → p_y = 0.
            let p = [1.0, 0.3, 0.0, -0.7];
            let ut_obs = 1.02;
            let got = keplerian_redshift(&hole, &g, x, p, ut_obs);
            let sr = r.sqrt();
            let ut_em = (r.powf(1.5) + a) / (r.powf(0.75) * (r.powf(1.5) - 3.0 * sr + 2.0 * a).sqrt());
            let want = ut_obs / ut_em;
            assert!((got - want).abs() < 1e-12, "a {a} r {r}: {got} vs {want}");
        }
    }
}

/// The redshift of prograde Keplerian gas around a Kerr hole (M = 1, spin a),
/// from Boyer–Lindquist closed forms: g = u^t_obs / (u^t (1 − Ω b)), with
/// Ω = 1/(r^{3/2} + a), u^t = (r^{3/2} + a)/(r^{3/4} √(r^{3/2} − 3√r + 2a)),
/// b = L/E the photon's impact parameter about the spin axis (positive when
/// it co-rotates), received by a static observer with u^t_obs (1 at infinity).
fn keplerian_g(a: f64, r: f64, b: f64, ut_obs: f64) -> f64 {
    let omega = 1.0 / (r.powf(1.5) + a);
    let ut = (r.powf(1.5) + a) / (r.powf(0.75) * (r.powf(1.5) - 3.0 * r.sqrt() + 2.0 * a).sqrt());
    ut_obs / (ut * (1.0 - omega * b))
}

#[test]
fn edge_on_keplerian_redshift_has_the_doppler_term() {
    // The disk turns counter-clockwise seen from +z (∂_φ = (−y, x, 0)); the
    // camera sits on −y in the disk plane. At (−R, 0, 0) the gas moves along
    // −y, toward the camera; at (+R, 0, 0) it moves away. Rays traced from
    // the camera move along +y there; the photons they stand for move along
    // −y, toward the camera, so b > 0 on the approaching side.
    for a in [0.0f64, 0.5, 0.9] {
        let json = format!(
            r#"{{"black_holes": [{{"position": [0, 0, 0], "mass": 1.0, "spin": [0, 0, {a}],
                 "disk": {{"inner_radius": 4.0, "outer_radius": 16.0, "relativistic": true}}}}],
                "sky": {{"radius": 100}},
                "camera": {{"position": [0, -50, 0], "look_at": [0, 0, 0], "width": 4, "height": 4}}}}"#
        );
        let scene = gravlensx_core::parse_scene(&json, None).unwrap();
        let camera = scene.camera.clone().unwrap();
        let shading = Shading::new(&scene, &camera, &[Pass::Combined]);
        // A static observer at Boyer–Lindquist r_c on the equator: −g_tt = 1 − 2/r_c.
        let r_cam = (2500.0 - a * a).sqrt();
        let ut_cam = 1.0 / (1.0 - 2.0 / r_cam).sqrt();
        let hole = &scene.spacetime.holes[0];
        for r in [6.0f64, 9.0, 14.0] {
            let big_r = (r * r + a * a).sqrt(); // Kerr–Schild x² + y² = r² + a² on the equator
            for dir in [DVec3::Y, DVec3::new(0.2, 1.0, 0.3), DVec3::new(-0.15, 1.0, -0.4)] {
                let mut g_side = [0.0; 2];
                let mut light = [0.0f32; 2];
                for (side, x) in [DVec3::new(-big_r, 0.0, 0.0), DVec3::new(big_r, 0.0, 0.0)].into_iter().enumerate() {
                    let metric = scene.spacetime.metric(x);
                    let p = null_momentum(&metric, dir).unwrap();
                    let b = -(x.x * p[2] - x.y * p[1]) / p[0];
                    assert_eq!(b > 0.0, side == 0, "a {a} r {r} {dir}: b = {b} on the wrong side");
                    assert!(b.abs() > 0.5 * big_r, "b = {b}: p_φ ≠ 0 is the point of this test");
                    let alone = keplerian_redshift(hole, &metric, x, p, 1.0);
                    let want = keplerian_g(a, r, b, 1.0);
                    assert!((alone / want - 1.0).abs() < 1e-9, "a {a} r {r} b {b}: g {alone} vs closed form {want}");
                    // As the renderer calls it: through the shading, received at the camera.
                    let crossing = DiskCrossing { disk: 0, position: x, momentum: p };
                    let got = shading.crossing_redshift(&crossing);
                    let want = keplerian_g(a, r, b, ut_cam);
                    assert!((got / want - 1.0).abs() < 1e-9, "a {a} r {r} b {b}: shaded g {got} vs closed form {want}");
                    let mut comp = Compositor::default();
                    shading.add_crossing(&mut comp, &crossing, 1.0);
                    light[side] = comp.emitted.iter().sum();
                    let (u, v) = scene.disks[0].plane.plane_coords(x);
                    let (_, boost) = scene.disks[0].look.emission(&scene.disks[0].plane, u, v, got, None);
                    assert!((boost / (got as f32).powi(4) - 1.0).abs() < 1e-5, "I ∝ g⁴: boost {boost}, g {got}");
                    g_side[side] = got;
                }
                // Doppler: the approaching side is blueshifted and brighter.
                assert!(g_side[0] > g_side[1], "a {a} r {r} {dir}: approaching g {} ≤ receding g {}", g_side[0], g_side[1]);
                assert!(light[0] > 2.0 * light[1], "a {a} r {r} {dir}: approaching {} vs receding {}", light[0], light[1]);
                if dir == DVec3::Y {
                    assert!(g_side[0] > 1.0 && g_side[1] < 1.0, "a {a} r {r}: g {g_side:?}");
                }
            }
        }
    }
}

#[test]
fn keplerian_redshift_falls_back_to_one_only_without_a_circular_orbit() {
    // Schwarzschild: circular photon orbit at r = 3, ISCO at 6. Between them
    // the (unstable) circular orbit still exists and the closed form holds;
    // at and inside r = 3 there is none and g is 1.
    let hole = KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, 0.0);
    let st = Spacetime::new(vec![hole.clone()]);
    for (r, exists) in [(4.0, true), (3.2, true), (2.9, false), (2.5, false)] {
        let x = DVec3::new(-r, 0.0, 0.0);
        let metric = st.metric(x);
        let p = null_momentum(&metric, DVec3::new(0.1, 1.0, 0.2)).unwrap();
        let b = -(x.x * p[2] - x.y * p[1]) / p[0];
        let got = keplerian_redshift(&hole, &metric, x, p, 1.0);
        if exists {
            assert!((got / keplerian_g(0.0, r, b, 1.0) - 1.0).abs() < 1e-9, "r {r}: {got}");
        } else {
            assert_eq!(got, 1.0, "r {r}");
        }
    }
    // A momentum with no energy (p_t = 0) has no finite ratio: 1 as well.
    let x = DVec3::new(-8.0, 0.0, 0.0);
    assert_eq!(keplerian_redshift(&hole, &st.metric(x), x, [0.0, 0.0, 1.0, 0.0], 1.0), 1.0);
}

#[test]
fn compositing_follows_the_paper() {
    let mut c = Compositor::default();
    let e = [0.2f32, 0.1, 0.05];
    let sigma = (0.2f32 * 0.2 + 0.01 + 0.0025).sqrt();
    c.add_crossing(e, 1.0);
    c.add_crossing(e, 1.0);
    let t1 = (-sigma).exp();
    for (got, ei) in c.emitted.iter().zip(e) {
        let want = ei * sigma * (1.0 + t1);
        assert!((got - want).abs() < 1e-7);
    }
    assert!((c.transmittance - (-2.0 * sigma).exp()).abs() < 1e-7);
    // Beaming scales emission, not opacity.
    let mut b = Compositor::default();
    b.add_crossing(e, 3.0);
    assert!((b.emitted[0] - 3.0 * e[0] * sigma).abs() < 1e-7);
    assert!((b.transmittance - (-sigma).exp()).abs() < 1e-7);
}

#[test]
fn equirectangular_mapping_round_trips_and_follows_blender() {
    for (u, v) in [(0.1, 0.2), (0.5, 0.5), (0.77, 0.9), (0.99, 0.01)] {
        let d = equirect_to_direction(u, v);
        let (u2, v2) = direction_to_equirect(d);
        assert!((u - u2).abs() < 1e-12 && (v - v2).abs() < 1e-12);
    }
    // Image centre looks along +x, a quarter to the right is −y, the top row is +z.
    assert!((equirect_to_direction(0.5, 0.5) - DVec3::X).length() < 1e-12);
    assert!((equirect_to_direction(0.75, 0.5) - DVec3::NEG_Y).length() < 1e-12);
    assert!((equirect_to_direction(0.3, 0.0) - DVec3::Z).length() < 1e-12);
}

#[test]
fn pinhole_camera_follows_blender_conventions() {
    let pos = DVec3::new(0.0, 60.0, 5.0);
    let rot = Camera::look_at_rotation(pos, DVec3::ZERO, DVec3::Z).unwrap();
    let cam = Camera::pinhole_vfov(pos, rot, 60f64.to_radians(), 160, 90, (0.0, 0.0));
    // The image centre looks at the target, row 0 is the top, and the vertical FOV is exact.
    let centre = cam.direction(0.5, 0.5);
    assert!((centre - (-pos).normalize()).length() < 1e-12);
    let top = cam.direction(0.5, 0.0);
    let bottom = cam.direction(0.5, 1.0);
    assert!(top.z > bottom.z);
    assert!((top.angle_between(bottom) - 60f64.to_radians()).abs() < 1e-12);
    // The camera looks along its local −Z with +Y up, like Blender.
    assert!((rot * DVec3::NEG_Z - (-pos).normalize()).length() < 1e-12);
    // Shift by 0.5 moves the centre by half of the larger image side (the width).
    let shifted = Camera::pinhole_vfov(pos, DMat3::IDENTITY, 60f64.to_radians(), 160, 90, (0.5, 0.0));
    let d = shifted.direction(0.5, 0.5);
    let half_w = (30f64.to_radians()).tan() * 160.0 / 90.0;
    assert!((d.x / -d.z - half_w).abs() < 1e-12);
}

#[test]
fn stress_fast_subset_has_no_failures_nan_or_drift() {
    let reports = gravlensx_core::stress::run(true, None, |_| {});
    assert!(reports.len() >= 18);
    for r in &reports {
        assert!(r.rays > 0, "{}", r.name);
        assert_eq!(r.non_finite, 0, "{}: non-finite values", r.name);
        assert_eq!(r.failed, 0, "{}: failed rays", r.name);
        assert_eq!(r.wrong, 0, "{}: rays contradict the analytic expectation", r.name);
        assert!(r.max_steps < 10_000, "{}: {} steps", r.name, r.max_steps);
        assert!(r.null_drift < 1e-4, "{}: null drift {:e}", r.name, r.null_drift);
        for d in [r.energy_drift, r.lz_drift].into_iter().flatten() {
            assert!(d < 1e-4, "{}: invariant drift {d:e}", r.name);
        }
        assert_ne!(r.identical, Some(false), "{}: renders differ across thread counts", r.name);
    }
    // Chaotic rays are reported, not hidden: the grazing case has them.
    let graze = reports.iter().find(|r| r.name.contains("graze")).unwrap();
    assert!(graze.chaotic > 0 && graze.escaped == 8 && graze.captured == 8);
}

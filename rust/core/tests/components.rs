//! Integrators, shading and camera pieces checked against closed forms.

use glam::{DMat3, DVec3};
use gravlensx_core::camera::Camera;
use gravlensx_core::disk::{keplerian_redshift, Compositor};
use gravlensx_core::integrator::dopri5::Dopri5;
use gravlensx_core::integrator::rk4::Rk4;
use gravlensx_core::integrator::{Rhs, Y};
use gravlensx_core::sky::{direction_to_equirect, equirect_to_direction};
use gravlensx_core::spacetime::{KerrHole, Spacetime};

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

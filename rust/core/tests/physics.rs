//! Physics checks against analytic or independent results. Every test asserts a number.

use glam::{DMat3, DVec3};
use gravlensx_core::geodesic::{self, angular_momentum, energy_from_null_condition, null_constraint, ray_with_impact_parameter};
use gravlensx_core::integrator::Step;
use gravlensx_core::spacetime::{kerr_term_local, KerrHole, Spacetime};
use gravlensx_core::trace::{Method, RayEnd, RayStatus, TraceSettings, Tracer};

fn tracer<'a>(st: &'a Spacetime, sky_radius: f64, settings: TraceSettings) -> Tracer<'a> {
    Tracer::to_sphere(st, DVec3::ZERO, sky_radius, &[], settings)
}

fn adaptive(tol: f64) -> TraceSettings {
    let mut s = TraceSettings::new(Method::Adaptive);
    s.tolerance = tol;
    s.max_steps = 200_000;
    s
}

fn schwarzschild() -> Spacetime {
    Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::ZERO, 0.0)])
}

// ---------------------------------------------------------------- metric

#[test]
fn analytic_derivatives_match_finite_differences() {
    let points = [DVec3::new(3.0, -2.0, 1.5), DVec3::new(-1.2, 0.7, 0.3), DVec3::new(0.4, 2.5, -1.9), DVec3::new(7.0, 1.0, -0.01)];
    let mut worst: f64 = 0.0;
    for a in [0.0, 0.5, 0.999, 1.0] {
        for &p in &points {
            let t = kerr_term_local(1.0, a, p);
            for j in 0..3 {
                let mut e = DVec3::ZERO;
                e[j] = 1e-6;
                let tp = kerr_term_local(1.0, a, p + e);
                let tm = kerr_term_local(1.0, a, p - e);
                let df = (tp.f - tm.f) / 2e-6;
                let dl = (tp.l - tm.l) / 2e-6;
                worst = worst.max((df - t.grad_f[j]).abs() / (1.0 + df.abs()));
                for i in 0..3 {
                    worst = worst.max((dl[i] - t.jac_l.col(j)[i]).abs() / (1.0 + dl[i].abs()));
                }
            }
            // l is null for η and r solves the Kerr–Schild quadric.
            let l = t.l;
            assert!((-1.0 + l.length_squared()).abs() < 1e-12, "l not null: {}", l.length_squared());
            let q = (p.x * p.x + p.y * p.y) / (t.r * t.r + a * a) + p.z * p.z / (t.r * t.r);
            assert!((q - 1.0).abs() < 1e-12);
        }
    }
    assert!(worst < 1e-7, "worst relative derivative error {worst:e}");
}

#[test]
fn tilted_hole_derivatives_match_finite_differences() {
    let h = KerrHole::new(DVec3::new(1.0, -2.0, 0.5), 1.3, DVec3::new(0.4, -0.7, 0.5), 0.0);
    let x = DVec3::new(4.0, 1.0, -2.0);
    let t = h.term(x);
    for j in 0..3 {
        let mut e = DVec3::ZERO;
        e[j] = 1e-6;
        let (tp, tm) = (h.term(x + e), h.term(x - e));
        assert!(((tp.f - tm.f) / 2e-6 - t.grad_f[j]).abs() < 1e-7);
        let dl = (tp.l - tm.l) / 2e-6;
        assert!((dl - t.jac_l.col(j)).length() < 1e-7);
    }
}

#[test]
fn single_hole_superposition_equals_exact_kerr() {
    let hole = KerrHole::new(DVec3::new(0.3, -0.2, 0.1), 1.0, DVec3::new(0.0, 0.0, 0.8), 0.0);
    let exact = Spacetime::new(vec![hole.clone()]);
    let mut general = Spacetime::new(vec![hole]);
    general.force_general_inverse = true;
    let mut worst: f64 = 0.0;
    for &(x, p) in &[
        (DVec3::new(5.0, 1.0, 2.0), [1.0, 0.3, -0.8, 0.2]),
        (DVec3::new(-2.0, 2.5, -0.5), [0.9, -0.6, 0.1, 0.7]),
        (DVec3::new(1.5, 0.0, 0.2), [1.3, 0.2, 0.9, -0.1]),
    ] {
        let a = exact.phase_derivative(x, p, true);
        let b = general.phase_derivative(x, p, true);
        for i in 0..4 {
            worst = worst.max((a.v[i] - b.v[i]).abs());
        }
        worst = worst.max((a.dp - b.dp).length()).max((a.lapse - b.lapse).abs());
        let ca = exact.christoffel_acceleration(x, [-1.0, 0.6, 0.0, 0.8]);
        let cb = general.christoffel_acceleration(x, [-1.0, 0.6, 0.0, 0.8]);
        for i in 0..4 {
            worst = worst.max((ca[i] - cb[i]).abs());
        }
    }
    assert!(worst < 1e-12, "exact and general inverse disagree by {worst:e}");
}

#[test]
fn hamiltonian_force_matches_christoffel_acceleration() {
    // Two formulations of the same geodesic must agree: d/dλ(g v) = dp/dλ.
    let st = Spacetime::new(vec![
        KerrHole::new(DVec3::new(-6.0, 0.0, 0.0), 1.0, DVec3::new(0.0, 0.3, 0.9), 0.0),
        KerrHole::new(DVec3::new(6.0, 1.0, 0.0), 0.5, DVec3::new(0.0, 0.0, -0.5), 0.0),
    ]);
    let x = DVec3::new(0.5, 3.0, 1.0);
    let dir = DVec3::new(0.3, -0.9, 0.2).normalize();
    let start = geodesic::ray_start(&st, x, dir).unwrap();
    let p = [start.p_t, start.y[3], start.y[4], start.y[5]];
    let d = st.phase_derivative(x, p, false);
    let acc = st.christoffel_acceleration(x, d.v);
    // dp_i/dλ = ∂_k g_{iν} v^k v^ν + g_{iν} a^ν; check with a finite difference of g along v.
    let h = 1e-6;
    let vs = DVec3::new(d.v[1], d.v[2], d.v[3]);
    let (gp, gm, g0) = (st.metric(x + vs * h), st.metric(x - vs * h), st.metric(x));
    for i in 1..4 {
        let mut lhs = 0.0;
        for nu in 0..4 {
            lhs += (gp[i][nu] - gm[i][nu]) / (2.0 * h) * d.v[nu] + g0[i][nu] * acc[nu];
        }
        assert!((lhs - d.dp[i - 1]).abs() < 1e-7, "component {i}: {lhs} vs {}", d.dp[i - 1]);
    }
}

// ---------------------------------------------------------------- symmetry

#[test]
fn tilted_spin_gives_rotated_results() {
    let axis = DVec3::new(0.3, -0.5, 0.8).normalize();
    let rot = gravlensx_core::spacetime::frame_with_z(axis); // maps z to axis
    let c = DVec3::new(1.0, 2.0, -1.0);
    let st_z = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, 0.9), 0.0)]);
    let st_t = Spacetime::new(vec![KerrHole::new(c, 1.0, axis * 0.9, 0.0)]);
    let s = adaptive(1e-10);
    let mut worst: f64 = 0.0;
    for (o, d) in [
        (DVec3::new(0.0, -30.0, 2.0), DVec3::new(0.12, 1.0, -0.05)),
        (DVec3::new(20.0, 5.0, -3.0), DVec3::new(-1.0, -0.3, 0.1)),
        (DVec3::new(-4.0, 25.0, 8.0), DVec3::new(0.15, -1.0, -0.33)),
    ] {
        let a = tracer(&st_z, 60.0, s).trace(o, d, &mut |_| {});
        let b = Tracer::to_sphere(&st_t, c, 60.0, &[], s).trace(c + rot * o, rot * d, &mut |_| {});
        assert_eq!(a.status, b.status);
        worst = worst.max((rot * a.position + c - b.position).length());
        worst = worst.max((rot * a.direction - b.direction).length());
    }
    assert!(worst < 1e-7, "rotated scene differs by {worst:e}");
}

// ---------------------------------------------------------------- Schwarzschild

#[test]
fn schwarzschild_critical_impact_parameter_separates_capture_and_escape() {
    let st = schwarzschild();
    let bc = 27f64.sqrt();
    for (eps, expect) in [(1e-3, RayStatus::Sky), (-1e-3, RayStatus::Captured), (1e-6, RayStatus::Sky), (-1e-6, RayStatus::Captured)] {
        let (o, d) = ray_with_impact_parameter(&st, bc * (1.0 + eps), 500.0);
        let end = tracer(&st, 1000.0, adaptive(1e-11)).trace(o, d, &mut |_| {});
        assert_eq!(end.status, expect, "b = b_c(1 {eps:+e}) ended {:?}", end.status);
    }
}

/// φ swept from r = r_a to closest approach: ∫ du / √(1/b² − u² + 2u³).
fn sweep_to_periapsis(b: f64, r_a: f64) -> f64 {
    let p = |u: f64| 1.0 / (b * b) - u * u + 2.0 * u * u * u;
    // Periapsis u0: smallest positive root of p, by bisection below the photon sphere u = 1/3.
    let (mut lo, mut hi) = (0.0, 1.0 / 3.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if p(mid) > 0.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    let u0 = 0.5 * (lo + hi);
    // u = u0 − s² removes the inverse square root: integrand 2s/√p(u0 − s²).
    let smax = (u0 - 1.0 / r_a).sqrt();
    let g = |s: f64| {
        if s == 0.0 {
            2.0 / (2.0 * u0 - 6.0 * u0 * u0).sqrt()
        } else {
            2.0 * s / p(u0 - s * s).sqrt()
        }
    };
    // Composite 5-point Gauss–Legendre.
    let nodes = [0.0, -0.5384693101056831, 0.5384693101056831, -0.906179845938664, 0.906179845938664];
    let weights = [0.5688888888888889, 0.4786286704993665, 0.4786286704993665, 0.2369268850561891, 0.2369268850561891];
    let n = 400;
    let hpanel = smax / n as f64;
    let mut sum = 0.0;
    for k in 0..n {
        let mid = (k as f64 + 0.5) * hpanel;
        for i in 0..5 {
            sum += weights[i] * g(mid + 0.5 * hpanel * nodes[i]);
        }
    }
    sum * 0.5 * hpanel
}

#[test]
fn schwarzschild_deflection_equals_exact_orbit_integral() {
    let st = schwarzschild();
    let (start_r, sky) = (400.0, 1000.0);
    for b in [6.0, 8.0, 15.0, 40.0] {
        let (o, d) = ray_with_impact_parameter(&st, b, start_r);
        let end = tracer(&st, sky, adaptive(1e-11)).trace(o, d, &mut |_| {});
        assert_eq!(end.status, RayStatus::Sky);
        let phi0 = o.y.atan2(o.x);
        let phi1 = end.position.y.atan2(end.position.x);
        let swept = (phi0 - phi1).rem_euclid(std::f64::consts::TAU);
        let exact = sweep_to_periapsis(b, o.length()) + sweep_to_periapsis(b, sky);
        let weak = std::f64::consts::PI + 4.0 / b; // only the leading term, for scale
        assert!((swept - exact).abs() < 1e-7, "b = {b}: swept {swept}, exact {exact} (weak field {weak})");
    }
}

/// The periapsis of a Schwarzschild photon of impact parameter b (M = 1):
/// the largest root of b² = r³/(r − 2), by bisection above the photon orbit.
fn schwarzschild_periapsis(b: f64) -> f64 {
    let (mut lo, mut hi) = (3.0, b);
    for _ in 0..200 {
        let r = 0.5 * (lo + hi);
        if r * r * r / (r - 2.0) > b * b {
            hi = r;
        } else {
            lo = r;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn a_rays_closest_approach_is_the_schwarzschild_periapsis_in_masses() {
    // A hole of mass m: lengths scale with m, the approach is in its masses.
    for m in [1.0, 2.5] {
        let st = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, m, DVec3::ZERO, 0.0)]);
        for b in [5.5, 8.0, 15.0, 40.0] {
            let (o, d) = ray_with_impact_parameter(&st, b * m, 100.0 * m);
            let end = tracer(&st, 200.0 * m, adaptive(1e-6)).trace(o, d, &mut |_| {});
            assert_eq!(end.status, RayStatus::Sky);
            let exact = schwarzschild_periapsis(b);
            // The chords cut inside the bending path: never farther than it,
            // and nearer only by their sag (0.3 % at b = 5.5, near the orbit).
            let (got, sag) = (end.approach, 5e-3 * exact);
            assert!(got <= exact + 1e-9 && got > exact - sag, "m = {m}, b = {b}: approach {got} against periapsis {exact}");
        }
    }
    // Not measured where a ray never steps.
    let st = schwarzschild();
    assert_eq!(tracer(&st, 50.0, adaptive(1e-6)).trace(DVec3::new(0.0, 10.0, 0.0), DVec3::ZERO, &mut |_| {}).approach, 0.0);
}

// ---------------------------------------------------------------- Kerr invariants

#[test]
fn kerr_energy_angular_momentum_and_null_condition_are_conserved() {
    let a = 0.95;
    let st = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, a), 0.0)]);
    for tol in [1e-8, 1e-10] {
        let mut worst = (0.0f64, 0.0f64, 0.0f64);
        for (o, d) in [
            (DVec3::new(0.0, -40.0, 3.0), DVec3::new(0.13, 1.0, -0.07)),
            (DVec3::new(0.0, -40.0, 3.0), DVec3::new(-0.16, 1.0, -0.05)),
            (DVec3::new(25.0, 10.0, -12.0), DVec3::new(-1.0, -0.35, 0.45)),
        ] {
            let start = geodesic::ray_start(&st, o, d).unwrap();
            let l0 = angular_momentum(&start.y, DVec3::ZERO, DVec3::Z);
            let mut on_step = |p_t: f64, s: &Step| {
                let e = energy_from_null_condition(&st, p_t, &s.y1);
                worst.0 = worst.0.max(((e - p_t) / p_t).abs());
                worst.1 = worst.1.max((angular_momentum(&s.y1, DVec3::ZERO, DVec3::Z) - l0).abs() / p_t.abs());
                worst.2 = worst.2.max(null_constraint(&st, p_t, &s.y1).abs());
            };
            let end = tracer(&st, 80.0, adaptive(tol)).trace_observed(o, d, &mut |_| {}, &mut on_step);
            assert_ne!(end.status, RayStatus::Failed);
        }
        let (de, dl, dh) = worst;
        assert!(de < 2e3 * tol && dl < 2e3 * tol && dh < 2e3 * tol, "tol {tol:e}: ΔE {de:e}, ΔLz {dl:e}, H {dh:e}");
    }
}

fn retrograde_photon_radius(a: f64) -> f64 {
    2.0 * (1.0 + ((2.0 / 3.0) * a.acos()).cos())
}

/// Largest |r − r_orbit| over the first `orbits` turns of a ray launched
/// tangentially on the equatorial circle of radius r_orbit, in sense `sense`.
fn orbit_deviation(a: f64, r_orbit: f64, sense: f64, orbits: f64) -> f64 {
    let st = Spacetime::new(vec![KerrHole::new(DVec3::ZERO, 1.0, DVec3::new(0.0, 0.0, a), 0.0)]);
    let rho = (r_orbit * r_orbit + a * a).sqrt();
    let o = DVec3::new(rho, 0.0, 0.0);
    let mut swept = 0.0;
    let mut worst: f64 = 0.0;
    let mut on_step = |_: f64, s: &Step| {
        let (p0, p1) = (s.position_at(0.0), s.position_at(1.0));
        let dphi = (p0.x * p1.y - p0.y * p1.x).atan2(p0.dot(p1));
        if swept < orbits * std::f64::consts::TAU {
            swept += dphi.abs();
            let r = kerr_term_local(1.0, a, p1).r;
            worst = worst.max((r - r_orbit).abs());
        }
    };
    let mut s = adaptive(1e-12);
    s.max_steps = 20_000;
    let _ = tracer(&st, 50.0, s).trace_observed(o, DVec3::new(0.0, sense, 0.0), &mut |_| {}, &mut on_step);
    if swept < orbits * std::f64::consts::TAU {
        return f64::INFINITY;
    }
    worst
}

#[test]
fn past_directed_ray_on_retrograde_photon_orbit_stays_there() {
    for a in [0.5, 0.9, 1.0] {
        let r = retrograde_photon_radius(a);
        let stay = orbit_deviation(a, r, 1.0, 2.0);
        assert!(stay < 1e-5, "a = {a}: r = {r} drifted by {stay:e} within 2 orbits");
        // The opposite sense is not an orbit at that radius: it leaves within a turn.
        let leave = orbit_deviation(a, r, -1.0, 1.0);
        assert!(leave > 0.5, "a = {a}: the prograde sense stayed within {leave}");
    }
}

#[test]
fn photon_sphere_instability_grows_at_the_schwarzschild_lyapunov_rate() {
    // A perturbation of the circular photon orbit r = 3M grows by e^{2π} per
    // orbit (Lyapunov exponent 1/(3√3 M) times the period 6√3π M). The
    // integrator's own error is the seed; its growth must be the physics.
    let (d1, d2) = (orbit_deviation(0.0, 3.0, 1.0, 1.5), orbit_deviation(0.0, 3.0, 1.0, 2.5));
    let growth = d2 / d1;
    let expected = std::f64::consts::TAU.exp();
    assert!((growth / expected - 1.0).abs() < 0.15, "growth per orbit {growth}, expected {expected}");
}

// ---------------------------------------------------------------- convergence

fn reference_exit(st: &Spacetime, o: DVec3, d: DVec3, sky: f64) -> RayEnd {
    tracer(st, sky, adaptive(1e-13)).trace(o, d, &mut |_| {})
}

fn exit_error(a: &RayEnd, b: &RayEnd) -> f64 {
    (a.direction - b.direction).length() + (a.position - b.position).length() / 60.0
}

#[test]
fn rk4_error_falls_as_h_to_the_fourth() {
    let st = schwarzschild();
    let (o, d) = ray_with_impact_parameter(&st, 7.0, 40.0);
    let reference = reference_exit(&st, o, d, 60.0);
    let errs: Vec<f64> = [0.4, 0.2, 0.1]
        .iter()
        .map(|&h| {
            let mut s = TraceSettings::new(Method::Rk4);
            s.step = h;
            exit_error(&tracer(&st, 60.0, s).trace(o, d, &mut |_| {}), &reference)
        })
        .collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!((3.5..4.6).contains(&order), "observed order {order} from {errs:?}");
    }
}

#[test]
fn euler_error_falls_as_h() {
    let st = schwarzschild();
    let (o, d) = ray_with_impact_parameter(&st, 9.0, 40.0);
    let reference = reference_exit(&st, o, d, 60.0);
    let errs: Vec<f64> = [0.04, 0.02, 0.01]
        .iter()
        .map(|&h| {
            let mut s = TraceSettings::new(Method::Euler);
            s.step = h;
            // Compare directions only: Euler stops at the step end past the sky.
            let e = tracer(&st, 60.0, s).trace(o, d, &mut |_| {});
            (e.direction - reference.direction).length()
        })
        .collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!((0.8..1.25).contains(&order), "observed order {order} from {errs:?}");
    }
}

#[test]
fn adaptive_error_falls_with_tolerance() {
    let st = Spacetime::new(vec![
        KerrHole::new(DVec3::new(-30.0, 0.0, 0.0), 1.0, DVec3::new(0.0, 0.0, 1.0), 1.6),
        KerrHole::new(DVec3::new(30.0, 0.0, 0.0), 0.5, DVec3::new(0.0, 0.0, -0.5), 1.6),
    ]);
    let o = DVec3::new(0.0, 60.0, 5.0);
    let rays: Vec<DVec3> = [(-0.42, 0.05), (0.47, -0.04), (0.1, 0.2), (-0.5, -0.1)]
        .iter()
        .map(|&(x, z)| (DVec3::new(x, -1.0, z - 0.08)).normalize())
        .collect();
    let mut prev = f64::INFINITY;
    for tol in [1e-5, 1e-7, 1e-9] {
        let mut worst: f64 = 0.0;
        for &d in &rays {
            let r = reference_exit(&st, o, d, 100.0);
            let e = tracer(&st, 100.0, adaptive(tol)).trace(o, d, &mut |_| {});
            assert_eq!(e.status, r.status);
            worst = worst.max(exit_error(&e, &r));
        }
        assert!(worst < prev / 5.0 || worst < 1e-11, "tol {tol:e}: error {worst:e} did not fall (previous {prev:e})");
        assert!(worst < 1e4 * tol, "tol {tol:e}: error {worst:e}");
        prev = worst;
    }
}

#[test]
fn horizon_pile_up_is_captured_without_a_capture_sphere() {
    // No capture radius: rays aimed at the hole must end as captured by the
    // energy test, quickly, for a = 0 and an extremal tilted spin. Certain
    // capture (off here, to test the energy test) ends them at once.
    for spin in [DVec3::ZERO, DVec3::new(0.6, 0.0, 0.8)] {
        let hole = KerrHole::new(DVec3::ZERO, 1.0, spin, 0.0);
        let st = Spacetime::new(vec![hole.clone()]);
        for d in [DVec3::new(0.0, -1.0, 0.0), DVec3::new(0.05, -1.0, 0.02), DVec3::new(-0.1, -1.0, 0.0)] {
            let o = DVec3::new(0.0, 30.0, 0.0);
            let certain = tracer(&st, 100.0, adaptive(1e-8)).trace(o, d, &mut |_| {});
            assert!(certain.status == RayStatus::Captured && certain.steps <= 2, "{certain:?}");
            let end = tracer(&st, 100.0, TraceSettings { certain_capture: false, ..adaptive(1e-8) }).trace(o, d, &mut |_| {});
            assert_eq!(end.status, RayStatus::Captured);
            assert!(end.steps < 2000 && end.steps > 20, "took {} steps", end.steps);
            let r = kerr_term_local(1.0, hole.a, hole.to_local(end.position)).r;
            let rp = 1.0 + (1.0 - spin.length_squared()).max(0.0).sqrt();
            // Non-extremal holes blueshift exponentially near r₊; the extremal
            // one (κ = 0) only as a power, so its rays stop a little further out.
            assert!(r > rp && r < rp + 0.3, "ended at r = {r}, horizon {rp}");
        }
    }
}

#[test]
fn three_hole_paper_scene_has_no_failed_rays() {
    let json = include_str!("../../../examples/three_black_holes.json");
    let scene = gravlensx_core::parse_scene(json, None).unwrap();
    let mut cam = scene.camera.clone().unwrap();
    cam = gravlensx_core::camera::Camera::pinhole_vfov(cam.position, cam.rotation, 60f64.to_radians(), 96, 54, (0.0, 0.0));
    let opts = gravlensx_core::RenderOptions::full(vec![gravlensx_core::Pass::Status], 1);
    let shader = gravlensx_core::render::ClassicalShader::new(&scene, &cam, &opts.passes, TraceSettings::new(Method::Adaptive));
    let stats = gravlensx_core::render(&shader, &cam, &opts, &Default::default(), &mut |_| {}).unwrap();
    assert_eq!(stats.rays, 96 * 54);
    assert_eq!(stats.failed, 0, "{stats:?}");
    assert!(stats.captured > 50 && stats.escaped > 3000, "{stats:?}");
}

#[test]
fn rotation_helper_is_orthonormal() {
    let f = gravlensx_core::spacetime::frame_with_z(DVec3::new(1.0, 2.0, 3.0).normalize());
    assert!((f.transpose() * f - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-14));
    assert!((f.determinant() - 1.0).abs() < 1e-14);
}

// ---------------------------------------------------------------- sampling along τ

#[test]
fn flat_space_samples_are_straight_lines_parametrised_by_length() {
    let st = Spacetime::new(vec![]);
    let o = DVec3::new(1.0, -2.0, 0.5);
    let d = DVec3::new(0.3, 0.9, -0.2).normalize();
    let taus: Vec<f64> = (0..12).map(|k| 5.0 * k as f64).collect();
    let (end, samples) = tracer(&st, 50.0, adaptive(1e-8)).sample_path(o, d, &taus);
    assert_eq!(end.status, RayStatus::Sky);
    for (tau, s) in taus.iter().zip(&samples) {
        if *tau <= end.path_length {
            let (x, dir) = s.expect("sample on the ray");
            assert!((x - (o + d * *tau)).length() < 1e-9 * (1.0 + tau));
            assert!((dir - d).length() < 1e-12);
        } else {
            assert!(s.is_none(), "τ = {tau} is past the sky at {}", end.path_length);
        }
    }
    assert!(((o + d * end.path_length) - end.position).length() < 1e-9);
}

#[test]
fn curved_samples_follow_the_ray_and_its_length() {
    let st = schwarzschild();
    let (o, d) = ray_with_impact_parameter(&st, 7.0, 40.0);
    // The chord bounds below hold to the integrator's tolerance: every step
    // at 1e-10, the inbound and outbound legs too (as `sample_path` traces).
    let t = tracer(&st, 60.0, TraceSettings { outbound_slack: 1.0, inbound_slack: 1.0, ..adaptive(1e-10) });
    let plain = t.trace(o, d, &mut |_| {});
    let n = 4000;
    let taus: Vec<f64> = (0..=n).map(|k| plain.path_length * k as f64 / n as f64).collect();
    let (end, samples) = t.sample_path(o, d, &taus);
    assert_eq!(end.status, RayStatus::Sky);
    assert!((end.path_length - plain.path_length).abs() < 1e-12 * plain.path_length);
    let pts: Vec<DVec3> = samples.iter().map(|s| s.expect("on the ray").0).collect();
    // The last sample is the exit point; chords never exceed the arc, and
    // their sum converges to the path length (τ is Euclidean length).
    assert!((pts[n] - plain.position).length() < 1e-7);
    let dtau = plain.path_length / n as f64;
    let mut chords = 0.0;
    for w in pts.windows(2) {
        let c = (w[1] - w[0]).length();
        assert!(c <= dtau * (1.0 + 1e-9));
        chords += c;
    }
    assert!((chords / plain.path_length - 1.0).abs() < 1e-6, "chords {chords} vs τ {}", plain.path_length);
    // Directions are unit tangents: (x(τ+δ) − x(τ))/δ ≈ direction.
    let (x0, d0) = samples[n / 2].unwrap();
    let fd = (pts[n / 2 + 1] - x0) / dtau;
    assert!((fd - d0).length() < 1e-3);
}

// ------------------------------------------------- Kerr constants (trust checks)

/// Covariant momentum (any scale) of the ray moving along `dir` at `x`.
fn momentum_along(st: &Spacetime, x: DVec3, dir: DVec3) -> [f64; 4] {
    let g = st.metric(x);
    gravlensx_core::metric::null_momentum(&g, dir).unwrap()
}

#[test]
fn carter_constant_and_axial_momentum_are_conserved_along_a_tilted_kerr_ray() {
    // A tilted a = 0.9 hole, off-plane ray: ξ and η vary along the path only by integration error.
    let axis = DVec3::new(0.3, -0.2, 1.0).normalize();
    let hole = KerrHole::oriented(DVec3::new(1.0, 2.0, -1.0), 1.0, 0.9, axis, 0.0);
    let st = Spacetime::new(vec![hole.clone()]);
    let o = DVec3::new(1.0, 2.0, -1.0) + DVec3::new(25.0, 3.0, 6.0);
    let d = (hole.position - o + DVec3::new(0.0, 6.5, 2.0)).normalize();
    let taus: Vec<f64> = (0..40).map(|i| i as f64 * 1.2).collect();
    let (_, samples) = tracer(&st, 1e3, adaptive(1e-11)).sample_path(o, d, &taus);
    let (xi0, eta0) = geodesic::kerr_constants(&hole, o, momentum_along(&st, o, d));
    assert!(eta0 > 1.0 && xi0.abs() > 0.5, "a generic ray: ξ = {xi0}, η = {eta0}");
    let mut n = 0;
    for (x, dir) in samples.into_iter().flatten() {
        let (xi, eta) = geodesic::kerr_constants(&hole, x, momentum_along(&st, x, dir));
        assert!((xi - xi0).abs() < 1e-6 * xi0.abs(), "ξ drifted: {xi} vs {xi0}");
        assert!((eta - eta0).abs() < 1e-6 * eta0, "η drifted: {eta} vs {eta0}");
        n += 1;
    }
    assert!(n > 30);
}

#[test]
fn schwarzschild_constants_give_the_impact_parameter() {
    // a = 0: ξ² + η = b² for any orientation of the ray.
    let st = schwarzschild();
    let hole = &st.holes[0];
    // The ray lies in the equatorial plane with b = |L_z|/|p_t| = 7.3 from its
    // exact initial data, so ξ = ±b and η = 0 up to round-off.
    let b = 7.3;
    let (o, d) = ray_with_impact_parameter(&st, b, 500.0);
    let (xi, eta) = geodesic::kerr_constants(hole, o, momentum_along(&st, o, d));
    assert!((xi.abs() - b).abs() < 1e-9 * b, "ξ = {xi}, b = {b}");
    assert!(eta.abs() < 1e-9 * b * b, "η = {eta}");
    // Turned out of the plane, the total angular momentum stays b: ξ² + η = b².
    for (axis, angle) in [(DVec3::X, 0.7), (DVec3::new(1.0, 2.0, -0.5).normalize(), 2.1), (DVec3::Y, 1.2)] {
        let rot = DMat3::from_axis_angle(axis, angle);
        let (ro, rd) = (rot * o, rot * d);
        let (xi, eta) = geodesic::kerr_constants(hole, ro, momentum_along(&st, ro, rd));
        assert!(eta > 0.1, "the turned ray is out of the plane: η = {eta}");
        assert!((xi * xi + eta - b * b).abs() < 1e-9 * b * b, "ξ² + η = {} vs b² = {}", xi * xi + eta, b * b);
    }
}

#[test]
fn critical_curve_distance_vanishes_on_the_shadow_edge() {
    // Schwarzschild: b_c = 3√3, ξ² + η = b².
    let bc = 27f64.sqrt();
    assert!(geodesic::critical_curve_distance(1.0, 0.0, 0.0, bc * bc).abs() < 1e-12);
    assert!(geodesic::critical_curve_distance(1.0, 0.0, 3.0, bc * bc - 9.0).abs() < 1e-12);
    assert!(geodesic::critical_curve_distance(1.0, 0.0, 0.0, 0.9 * bc * bc) > 0.0, "inside the shadow");
    assert!(geodesic::critical_curve_distance(1.0, 0.0, 0.0, 1.1 * bc * bc) < 0.0, "outside it");
    // Kerr a = 0.9: the analytic spherical photon orbits r_p give (ξ, η) on the curve.
    let (m, a): (f64, f64) = (1.0, 0.9);
    for r in [1.9, 2.5, 3.0, 3.5] {
        let xi = (r * r * (3.0 * m - r) - a * a * (r + m)) / (a * (r - m));
        let eta = r.powi(3) * (4.0 * a * a * m - r * (r - 3.0 * m).powi(2)) / (a * a * (r - m).powi(2));
        if eta < 0.0 {
            continue;
        }
        let v = geodesic::critical_curve_distance(m, a, xi, eta);
        assert!(v.abs() < 1e-10, "r_p = {r}: distance {v}");
    }
}

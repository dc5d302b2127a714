//! The far field's weak-field priors against exact geodesics: a lone hole's
//! bending and deflection, frame dragging, and three holes' cross terms.

use glam::DVec3;
use gravlensx_core::scene::{parse_scene, Scene};
use gravlensx_core::trace::{Method, RayStatus, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::prior::PriorKind;
use tch::Device;

use crate::common::{camera, example_text};

/// Positions of `prior` (through a far FieldNet whose learned bending is
/// zeroed, so the file's inference path is what is checked) for one ray.
fn prior_positions(form: PriorKind, scene: &Scene, p: DVec3, d: DVec3, taus: &[f64]) -> Vec<DVec3> {
    use gravlensx_neural::layout::{Layout, Region};
    use gravlensx_neural::network::FieldNet;
    use gravlensx_neural::prior::Prior;
    let cfg = FieldConfig::preset(Preset::Test);
    let layout = Layout::new(scene, &cfg).unwrap();
    let prior = Prior::new(form, &layout.prior_holes());
    // Its draws from torch's generator would change a training's running beside it.
    let rng = gravlensx_neural::train::torch_rng();
    let net =
        FieldNet::new(&cfg.far, cfg.frequencies, 0.0, layout.normalisation(Region::Far, cfg.far_run_in), prior, None, Device::Cpu, true);
    drop(rng);
    tch::no_grad(|| {
        for (name, mut t) in net.vs.variables() {
            if name.starts_with("out.") {
                let _ = t.zero_();
            }
        }
    });
    let s = [p.x, p.y, p.z, d.x, d.y, d.z].map(|v| v as f32);
    let t32: Vec<f32> = taus.iter().map(|&t| t as f32).collect();
    let host = net.host().positions(&[s], &t32, t32.len());
    let torch = net.positions(&[s], &t32, t32.len());
    let worst = host.iter().zip(&torch).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(worst < 1e-3, "host and tch priors differ by {worst}");
    host.chunks(3).map(|c| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64)).collect()
}

fn exact_path(scene: &Scene, p: DVec3, d: DVec3, taus: &[f64]) -> Vec<(DVec3, DVec3)> {
    use gravlensx_core::trace::Tracer;
    let mut settings = TraceSettings::new(Method::Adaptive);
    settings.tolerance = 1e-11;
    let tracer = Tracer::to_sphere(&scene.spacetime, DVec3::ZERO, 1e5, &[], settings);
    tracer.sample_path(p, d, taus).1.into_iter().map(|s| s.unwrap()).collect()
}

/// A lone spinless hole: the first-order prior bends a far ray as the exact
/// geodesic does, to first order (its deflection short of the exact one by
/// about the second-order term, 3M/b of it); the integrated prior follows the
/// exact Schwarzschild ray (the same spacetime, in steps of up to 32 M), to
/// 0.2 % of its bending (or 0.005 M) and 0.1 % of its deflection. Neither
/// bends the ray while it approaches (Kerr–Schild coordinates put all the
/// bending after closest approach).
#[test]
fn weak_field_priors_bend_far_rays_as_the_exact_geodesic() {
    let scene = parse_scene(r#"{"black_holes": [{"position": [0, 0, 0], "mass": 1.0, "spin": [0, 0, 0]}], "sky": {"radius": 2000}}"#, None)
        .unwrap();
    for b in [60.0, 24.0] {
        let start = 1500.0;
        let (p, d) = (DVec3::new(-start, b, 0.0), DVec3::X);
        // Directions are chords over the last 100 M (f32 positions this far
        // out resolve a 0.06 M step only to ~1e-3 rad).
        let taus = [500.0, 1500.0, 1700.0, 2400.0, 2500.0];
        let exact = exact_path(&scene, p, d, &taus);
        let exact_deflection = (exact[4].0 - exact[3].0).normalize().angle_between(d);
        for form in [PriorKind::FirstOrder, PriorKind::Integrated] {
            let predicted = prior_positions(form, &scene, p, d, &taus);
            for (i, &tau) in taus.iter().enumerate() {
                let xe = exact[i].0;
                let line = p + d * tau;
                let (bend, prior_bend, left) = ((xe - line).length(), (predicted[i] - line).length(), (xe - predicted[i]).length());
                eprintln!("b {b}, {form:?}, τ {tau}: exact bending {bend:.5} M, prior {prior_bend:.5} M, left {left:.6} M");
                if tau < start {
                    assert!(bend < 1e-3 && prior_bend < 1e-3, "approach: exact {bend}, prior {prior_bend}");
                } else {
                    // The first order misses ~3M/b of the bending (second order).
                    let tol = if form == PriorKind::FirstOrder { 6.0 / b * bend } else { (2e-3 * bend).max(5e-3) };
                    assert!(bend > 0.1 && left < tol, "τ {tau}: bending {bend}, left {left}");
                }
            }
            let deflection = (predicted[4] - predicted[3]).normalize().angle_between(d);
            eprintln!("b {b}, {form:?}: deflection {deflection:.6} rad, 4M/b {:.6}, exact {exact_deflection:.6}", 4.0 / b);
            match form {
                PriorKind::FirstOrder => {
                    // Second order: 15π/4 (M/b)², 3M/b of the first.
                    assert!(exact_deflection > deflection && exact_deflection - deflection < 4.0 / b * exact_deflection)
                }
                PriorKind::Integrated | PriorKind::IntegratedWithSpins => {
                    assert!((deflection - exact_deflection).abs() < 1e-3 * exact_deflection, "deflection {deflection}");
                }
            }
        }
    }
}

/// A lone extremal hole: equatorial rays passing with and against its spin
/// at b = 24 M are deflected differently by frame dragging (to leading order
/// 4M/b ∓ 4aM/b², a difference of 0.014 rad). The prior with spins follows
/// the exact Kerr rays to 0.1 % of their deflection on either side; the
/// spinless one bends both alike, so it misses the difference.
#[test]
fn the_prior_with_spins_holds_frame_dragging() {
    let scene =
        parse_scene(r#"{"black_holes": [{"position": [0, 0, 0], "mass": 1.0, "spin": [0, 0, 1.0]}], "sky": {"radius": 2000}}"#, None)
            .unwrap();
    let taus = [2400.0, 2500.0];
    let deflections = |b: f64| {
        let (p, d) = (DVec3::new(-1500.0, b, 0.0), DVec3::X);
        let exact = exact_path(&scene, p, d, &taus);
        let chord = |x: &[DVec3]| (x[1] - x[0]).normalize().angle_between(d);
        let exact = chord(&[exact[0].0, exact[1].0]);
        let spinless = chord(&prior_positions(PriorKind::Integrated, &scene, p, d, &taus));
        let with_spins = chord(&prior_positions(PriorKind::IntegratedWithSpins, &scene, p, d, &taus));
        eprintln!("b {b}: exact {exact:.6} rad, spinless prior {spinless:.6}, with spins {with_spins:.6}");
        (exact, spinless, with_spins)
    };
    let (plus, minus) = (deflections(24.0), deflections(-24.0));
    assert!((plus.0 - minus.0).abs() > 0.01, "frame dragging: {plus:?} {minus:?}");
    for side in [plus, minus] {
        assert!((side.2 - side.0).abs() < 1e-3 * side.0, "with spins: {side:?}");
    }
    assert!((plus.1 - minus.1).abs() < 1e-3 * plus.0, "spinless: {plus:?} {minus:?}");
}

/// Three spinless holes (the three-hole scene without spins): camera rays
/// that pass between them, outside every near ball, leave the sky sphere in
/// the direction of the exact geodesic to a small part of the first-order
/// prior's error, because the integrated prior holds each hole's bending of
/// the already bent ray (the cross terms the first-order sum misses).
#[test]
fn the_integrated_prior_holds_the_cross_terms_the_first_order_one_misses() {
    use gravlensx_neural::layout::{ray_sphere_exit, Layout};
    let text = example_text("three_black_holes.json");
    let text = text.replace("\"spin\": [0, 0, 1.0]", "\"spin\": [0, 0, 0]").replace("\"spin\": [0, 0, -1.0]", "\"spin\": [0, 0, 0]");
    let scene = parse_scene(&text, None).unwrap();
    assert!(scene.spacetime.holes.iter().all(|h| h.a == 0.0));
    let cfg = FieldConfig::preset(Preset::Test);
    let layout = Layout::new(&scene, &cfg).unwrap();
    let cam = camera(&scene, 24, 14);
    let sky = layout.sky_radius;
    let (mut first, mut integrated, mut rays) = (Vec::new(), Vec::new(), 0);
    for row in 0..cam.height {
        for col in 0..cam.width {
            let (p, d) = (cam.position, cam.pixel_direction(col, row));
            let exit = ray_sphere_exit(p - DVec3::from_array(layout.sky_center), d, sky);
            if layout.far_jump(p, d, None) < exit - 1e-6 {
                continue; // meets a near ball
            }
            // Where the exact ray leaves the sky sphere, and its direction.
            let settings = TraceSettings { tolerance: 1e-11, ..TraceSettings::new(Method::Adaptive) };
            let tracer = gravlensx_core::trace::Tracer::to_sphere(&scene.spacetime, DVec3::ZERO, sky, &[], settings);
            let end = tracer.trace(p, d, &mut |_| {});
            if end.status != RayStatus::Sky {
                continue;
            }
            let taus = [end.path_length - cfg.fd_step, end.path_length];
            let exact = end.direction;
            rays += 1;
            for (form, errs) in [(PriorKind::FirstOrder, &mut first), (PriorKind::Integrated, &mut integrated)] {
                let x = prior_positions(form, &scene, p, d, &taus);
                errs.push((x[1] - x[0]).normalize().angle_between(exact).to_degrees());
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (a, b) = (median(&mut first), median(&mut integrated));
    eprintln!("{rays} far-only rays: median exit error first order {a:.4}°, integrated {b:.4}°");
    assert!(rays >= 50, "only {rays} far-only rays");
    assert!(a > 0.05 && b < 0.25 * a, "first order {a}°, integrated {b}°");
}

//! Neural fields against the classical tracer: training with the `test`
//! preset, rendering quality, trust and fallback, hashing, the file format.
//! Every test asserts a number.

use std::sync::OnceLock;

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{render_map_with, render_with, ClassicalShader, Image, Pass, Progress};
use gravlensx_core::sampler::MapSettings;
use gravlensx_core::scene::{parse_scene, Scene};
use gravlensx_core::shader::{LensShader, RayRecord, RayShader};
use gravlensx_core::trace::RayStatus;
use gravlensx_core::trace::{Method, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::{spacetime_hash, Fields, FieldsError};
use gravlensx_neural::prior::PriorKind;
use gravlensx_neural::shader::{Flag, NeuralOptions, NeuralShader, NEAR_WINDOWS};
use gravlensx_neural::train::Monitor;
use gravlensx_neural::trust::TrustSettings;
use tch::Device;

fn two_holes() -> Scene {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/two_black_holes.json")).unwrap();
    parse_scene(&text, None).unwrap()
}

fn camera(scene: &Scene, w: usize, h: usize) -> Camera {
    let c = scene.camera.clone().unwrap();
    let rot = c.rotation;
    Camera::pinhole_vfov(c.position, rot, 60f64.to_radians(), w, h, (0.0, 0.0))
}

/// The test preset with `rays` training rays and `epochs` epochs for every network.
fn test_preset_shrunk(rays: usize, epochs: usize) -> FieldConfig {
    let mut cfg = FieldConfig::preset(Preset::Test);
    for n in [&mut cfg.near, &mut cfg.far] {
        n.rays = rays;
        n.epochs = epochs;
    }
    cfg
}

fn fields() -> &'static Fields {
    static F: OnceLock<Fields> = OnceLock::new();
    F.get_or_init(|| {
        let t = std::time::Instant::now();
        let f = Fields::train(&two_holes(), FieldConfig::preset(Preset::Test), Device::Cpu, &Monitor::default()).unwrap();
        eprintln!(
            "test preset trained in {:.1} s: {:?}",
            t.elapsed().as_secs_f64(),
            f.record.regions.iter().map(|r| (r.position_rms, r.velocity_rms)).collect::<Vec<_>>()
        );
        f
    })
}

/// Spot tolerance of the tests (px): the test preset is a few pixels off
/// nearly everywhere at their sizes, and at the default (1 px) the spot
/// checks flag every ray, which leaves nothing neural to test.
const TEST_SPOT_TOLERANCE: f64 = 3.0;

fn options(fallback: bool) -> NeuralOptions {
    let trust = TrustSettings { spot_tolerance: TEST_SPOT_TOLERANCE, ..TrustSettings::default() };
    NeuralOptions { fallback, trust, classical: TraceSettings::new(Method::Adaptive), batch_rays: 4096, segment_samples: None }
}

fn classical(scene: &Scene, cam: &Camera) -> Image {
    let sh = ClassicalShader::new(scene, cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    render_with(&sh, cam, &[Pass::Combined], 1, &Progress::default()).unwrap().0.remove(0).1
}

fn neural(f: &Fields, scene: &Scene, cam: &Camera, fallback: bool) -> (Image, f64) {
    let sh = NeuralShader::new(f, scene, cam, &[Pass::Combined], options(fallback));
    let img = render_with(&sh, cam, &[Pass::Combined], 1, &Progress::default()).unwrap().0.remove(0).1;
    let c = &sh.counts;
    let frac = c.flagged.load(std::sync::atomic::Ordering::Relaxed) as f64 / c.rays.load(std::sync::atomic::Ordering::Relaxed) as f64;
    eprintln!("flagged {frac:.3}: {:?}", c);
    (img, frac)
}

/// PSNR over RGB, peak 1 (values clipped to [0, 1] as displayed).
fn psnr(a: &Image, b: &Image) -> f64 {
    let mut se = 0.0;
    let mut n = 0.0;
    for (pa, pb) in a.data.chunks(4).zip(b.data.chunks(4)) {
        for c in 0..3 {
            let d = pa[c].clamp(0.0, 1.0) as f64 - pb[c].clamp(0.0, 1.0) as f64;
            se += d * d;
            n += 1.0;
        }
    }
    10.0 * (1.0 / (se / n).max(1e-20)).log10()
}

#[test]
fn test_preset_renders_close_to_the_classical_image_and_fallback_only_helps() {
    let scene = two_holes();
    let cam = camera(&scene, 96, 54);
    let reference = classical(&scene, &cam);
    let f = fields();
    assert!(f.record.complete);
    let (plain, _) = neural(f, &scene, &cam, false);
    let (fixed, flagged) = neural(f, &scene, &cam, true);
    let (p_plain, p_fixed) = (psnr(&plain, &reference), psnr(&fixed, &reference));
    eprintln!("PSNR neural {p_plain:.2} dB, with fallback {p_fixed:.2} dB, flagged {:.1} %", 100.0 * flagged);
    assert!(p_plain > 14.0, "neural alone: {p_plain:.2} dB");
    assert!(p_fixed >= p_plain, "fallback made it worse: {p_fixed:.2} < {p_plain:.2}");
    // The test preset's fields are several pixels off almost everywhere at
    // this size, so the spot checks flag most of what the others trust.
    assert!(flagged > 0.0 && flagged < 0.99, "flagged share {flagged}");
    // Per pixel: with fallback a pixel is the classical one, or the neural
    // one its spots vouched for (and corrected), as the full sampler's
    // batches of rows (4096 rays: 43 rows of 96) make them.
    let sh = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(true));
    let ch = ClassicalShader::new(&scene, &cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let dirs = pixel_dirs(&cam);
    let (mut mixed, mut neural_pixels) = (0, 0);
    for (k, d) in dirs.chunks(43 * 96).enumerate() {
        let mut traced = sh.trace(d);
        sh.spot_check(d, &mut traced);
        for (j, (t, &dir)) in traced.iter().zip(d).enumerate() {
            let expect = match t.1 {
                Some(_) => ch.shade(dir).rgb,
                None => {
                    neural_pixels += 1;
                    ch.shading.shade_record(&t.0, None).rgb
                }
            };
            let got = &fixed.data[4 * (k * 43 * 96 + j)..][..3];
            if got.iter().zip(expect).any(|(a, b)| (a - b).abs() > 1e-6) {
                mixed += 1;
            }
        }
    }
    assert!(neural_pixels > 0);
    assert_eq!(mixed, 0);
}

#[test]
fn the_hash_changes_exactly_when_the_spacetime_does() {
    let base = two_holes();
    let cfg = FieldConfig::preset(Preset::Test);
    let h0 = spacetime_hash(&base, &cfg).unwrap();
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/two_black_holes.json")).unwrap();
    let variant = |from: &str, to: &str| {
        assert!(text.contains(from), "{from}");
        spacetime_hash(&parse_scene(&text.replacen(from, to, 1), None).unwrap(), &cfg).unwrap()
    };
    // Not the spacetime: camera, disks, resolution.
    assert_eq!(variant("\"position\": [0, 60, 5]", "\"position\": [3, 50, 9]"), h0);
    assert_eq!(variant("\"inner_radius\": 6", "\"inner_radius\": 7"), h0);
    assert_eq!(variant("\"width\": 1920", "\"width\": 640"), h0);
    // The spacetime: a hole's position, mass, spin, capture radius; the sky; the preset.
    assert_ne!(variant("[-30, 0, 0]", "[-30, 0, 0.5]"), h0);
    assert_ne!(variant("\"mass\": 0.5", "\"mass\": 0.6"), h0);
    assert_ne!(variant("\"spin\": [0, 0, -0.5]", "\"spin\": [0, 0, -0.4]"), h0);
    assert_ne!(variant("\"capture_radius\": 1.6", "\"capture_radius\": 1.7"), h0);
    assert_ne!(variant("\"radius\": 100", "\"radius\": 110"), h0);
    assert_ne!(spacetime_hash(&base, &FieldConfig::preset(Preset::Fast)).unwrap(), h0);
    assert_eq!(spacetime_hash(&base, &cfg).unwrap(), h0, "deterministic");
    // Not what only the renderer reads: fields with other sample counts are the same networks.
    let render_only = FieldConfig { coarse_samples: 30, fine_samples: 3, max_segments: 20, ..cfg.clone() };
    assert_eq!(spacetime_hash(&base, &render_only).unwrap(), h0);
    // What training reads is covered.
    assert_ne!(spacetime_hash(&base, &FieldConfig { near_tau_max: 2.5, ..cfg.clone() }).unwrap(), h0);
}

#[test]
fn save_and_load_round_trip_bit_for_bit_and_damage_is_refused() {
    let f = fields();
    let bytes = f.to_bytes();
    let g = Fields::from_bytes(&bytes, Device::Cpu).unwrap();
    assert_eq!(g.to_bytes(), bytes, "a reloaded file writes the same bytes");
    assert_eq!(g.hash, f.hash);
    let scene = two_holes();
    let cam = camera(&scene, 32, 18);
    let (a, _) = neural(f, &scene, &cam, false);
    let (b, _) = neural(&g, &scene, &cam, false);
    assert_eq!(a.data, b.data, "identical renders");
    g.check_scene(&scene).unwrap();

    let err = |b: &[u8]| match Fields::from_bytes(b, Device::Cpu) {
        Err(e @ FieldsError::Corrupt(_)) => e.to_string(),
        Err(e) => panic!("wrong error kind: {e}"),
        Ok(_) => panic!("damaged bytes accepted"),
    };
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x10;
    assert!(err(&flipped).contains("checksum"), "{}", err(&flipped));
    assert!(err(&bytes[..bytes.len() - 100]).contains("checksum"));
    assert!(err(b"not a fields file at all, just some text here to be long enough.").contains("magic"));
    // Another spacetime is refused by name.
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/two_black_holes.json")).unwrap();
    let other = parse_scene(&text.replacen("\"mass\": 0.5", "\"mass\": 0.6", 1), None).unwrap();
    match g.check_scene(&other) {
        Err(e @ FieldsError::Mismatch(_)) => assert!(e.to_string().contains("another spacetime")),
        other => panic!("expected a mismatch, got {:?}", other.err()),
    }
}

/// `bytes` with the header's hash replaced and the checksum recomputed: a
/// file that passes the checksum but carries a malformed hash.
fn with_hash(bytes: &[u8], hash: &str) -> Vec<u8> {
    use sha2::{Digest, Sha256};
    let hlen = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[24..24 + hlen]).unwrap();
    header["hash"] = serde_json::Value::String(hash.into());
    let text = header.to_string();
    let mut out = bytes[..16].to_vec();
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[24 + hlen..bytes.len() - 32]);
    let digest = Sha256::digest(&out);
    out.extend_from_slice(&digest);
    out
}

#[test]
fn a_valid_checksum_with_a_malformed_hash_is_refused_not_a_panic() {
    let f = fields();
    let bytes = f.to_bytes();
    // The rewrite itself is faithful: the real hash loads.
    assert_eq!(Fields::from_bytes(&with_hash(&bytes, &f.hash), Device::Cpu).unwrap().hash, f.hash);
    for bad in ["", "abc", "ééééééééééééé", &"g".repeat(64), &f.hash[..63]] {
        match Fields::from_bytes(&with_hash(&bytes, bad), Device::Cpu) {
            Err(FieldsError::Corrupt(m)) => assert!(m.contains("hash"), "{m}"),
            Err(e) => panic!("{bad:?}: wrong error {e}"),
            Ok(_) => panic!("{bad:?}: a malformed hash was accepted"),
        }
    }
    // A mismatch message shortens both hashes safely.
    let mut other = two_holes();
    other.spacetime.holes[0].mass *= 1.01;
    match f.check_scene(&other) {
        Err(FieldsError::Mismatch(m)) => assert!(m.contains(&f.hash[..12]), "{m}"),
        _ => panic!("a changed hole must not match"),
    }
}

#[test]
fn one_cycle_schedule_peaks_at_the_learning_rate() {
    use gravlensx_neural::train::one_cycle;
    assert!((one_cycle(0, 100, 1e-3) - 4e-5).abs() < 1e-12);
    assert!((one_cycle(30, 100, 1e-3) - 1e-3).abs() < 1e-12);
    assert!(one_cycle(100, 100, 1e-3) < 1e-6);
    let _ = DVec3::ZERO;
}

/// The far field's weak-field prior alone (the network's output layer
/// zeroed), for a ray passing b = 60 M from a lone Schwarzschild hole, against
/// the exact geodesic: no bending while the traced ray approaches (Kerr–Schild
/// coordinates put it all after closest approach), at most a tenth of the
/// bending left afterwards, and a deflection within the exact one's
/// second-order (15π/4)(M/b)² of it.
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
/// 0.2 % of its bending (or 0.005 M) and 0.1 % of its deflection.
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
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/three_black_holes.json")).unwrap();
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

/// A near field in its hole's frame has the lone hole's symmetry built in:
/// rotating a ray's start about the spin axis rotates the predicted path by
/// the same angle, for any weights (here random ones), to float round-off.
/// The same network in world axes does not (the symmetry is then left to
/// the data), which shows the check can fail.
#[test]
fn hole_frame_near_field_turns_with_the_ray_about_the_spin_axis() {
    use glam::DQuat;
    use gravlensx_neural::layout::{Layout, Region};
    use gravlensx_neural::network::FieldNet;

    let scene =
        parse_scene(r#"{"black_holes": [{"position": [3, -2, 1], "mass": 1.0, "spin": [0.3, 0.2, 0.9]}], "sky": {"radius": 500}}"#, None)
            .unwrap();
    let cfg = FieldConfig::preset(Preset::Test);
    let layout = Layout::new(&scene, &cfg).unwrap();
    let (spin, pull) = layout.hole_frame(0);
    assert_eq!(pull, [0.0; 3], "a lone hole has no external pull");
    let axis = DVec3::from_array(spin).normalize();
    let norm = layout.normalisation(Region::Near(0), cfg.far_run_in);
    let c = layout.center(0);
    let rng = gravlensx_neural::train::torch_rng();
    tch::manual_seed(7);
    let framed = FieldNet::new(&cfg.near, cfg.frequencies, 0.0, norm, None, Some((spin, pull)), Device::Cpu, true);
    let world = FieldNet::new(&cfg.near, cfg.frequencies, 0.0, norm, None, None, Device::Cpu, true);
    drop(rng);
    let taus = [3.0f32, 11.0, 27.0];
    let path = |net: &FieldNet, p: DVec3, d: DVec3| -> Vec<DVec3> {
        let s = [p.x, p.y, p.z, d.x, d.y, d.z].map(|v| v as f32);
        net.positions(&[s], &taus, taus.len()).chunks(3).map(|v| DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)).collect()
    };
    let (p, d) = (c + DVec3::new(12.0, -5.0, 4.0), DVec3::new(-0.8, 0.5, -0.1).normalize());
    let (mut worst_framed, mut worst_world, mut bent) = (0.0f64, 0.0f64, 0.0f64);
    for angle in [0.7, 2.0, -2.9] {
        let q = DQuat::from_axis_angle(axis, angle);
        let (p2, d2) = (c + q * (p - c), q * d);
        for (net, worst) in [(&framed, &mut worst_framed), (&world, &mut worst_world)] {
            for ((x, x2), tau) in path(net, p, d).into_iter().zip(path(net, p2, d2)).zip(taus) {
                *worst = worst.max((c + q * (x - c) - x2).length());
                bent = bent.max((x - (p + d * tau as f64)).length());
            }
        }
    }
    eprintln!("rotation about the spin: framed {worst_framed:.2e} M, world axes {worst_world:.2e} M, bending {bent:.2e} M");
    assert!(bent > 0.1, "random weights bend the ray ({bent})");
    assert!(worst_framed < 1e-4 * bent.max(1.0), "hole frame breaks the symmetry by {worst_framed} M");
    assert!(worst_world > 1e-2 * bent, "world axes keep the symmetry by chance ({worst_world} M)");
}

/// A learning rate far too high makes epochs diverge: each is undone (best
/// weights back, rate halved), the run still finishes, and the fields keep
/// the best validated weights, not the last ones.
#[test]
fn diverging_epochs_are_rolled_back() {
    let mut cfg = test_preset_shrunk(300, 6);
    cfg.near.learning_rate = 3.0;
    cfg.far.learning_rate = 3.0;
    let f = Fields::train(&two_holes(), cfg, Device::Cpu, &Monitor::default()).unwrap();
    let rollbacks: usize = f.record.regions.iter().map(|r| r.rollbacks).sum();
    eprintln!("rollbacks per region: {:?}", f.record.regions.iter().map(|r| r.rollbacks).collect::<Vec<_>>());
    assert!(f.record.complete && rollbacks >= 1, "rollbacks {rollbacks}");
    for r in &f.record.regions {
        let best = r.curve.iter().map(|c| c.2).fold(f64::INFINITY, f64::min);
        let kept = r.position_rms.powi(2) + 100.0 * r.velocity_rms.powi(2);
        assert!(best.is_finite() && (kept - best).abs() <= 1e-6 * best.max(1.0), "{}: kept {kept}, best {best}", r.region);
    }
}

#[test]
fn trust_thresholds_are_set_by_name_and_bad_ones_are_refused_naming_the_key() {
    let d = TrustSettings::default();
    assert_eq!(TrustSettings::KEYS.len(), d.values().len());
    let t = d.with(&[("speed_tolerance".into(), 0.5), ("critical_band".into(), 0.0)]).unwrap();
    assert_eq!(t.values(), [d.invariant_tolerance, 0.5, 0.0, d.flow_tolerance, d.spot_tolerance, d.spot_spacing]);
    assert_eq!(d.with(&[("spot_spacing".into(), 2.5)]).unwrap().spot_spacing, 2.5);
    assert_eq!(TrustSettings::preset("strict").unwrap().values(), d.values());
    let lean = TrustSettings::preset("lean").unwrap();
    assert!(lean.invariant_tolerance.is_infinite() && lean.spot_tolerance > d.spot_tolerance, "{lean:?}");
    assert_eq!(TrustSettings::preset("loose").unwrap_err().field, "trust.preset");
    for (name, v, field) in [
        ("speed", 0.1, "trust.speed"),
        ("critical_band", -1.0, "trust.critical_band"),
        ("invariant_tolerance", f64::NAN, "trust.invariant_tolerance"),
        ("spot_spacing", 0.5, "trust.spot_spacing"),
        ("spot_spacing", f64::INFINITY, "trust.spot_spacing"),
    ] {
        let e = d.with(&[(name.to_string(), v)]).unwrap_err();
        assert_eq!(e.field, field, "{e}");
    }
}

#[test]
fn shared_fields_give_every_thread_the_serial_answer() {
    // Fields is Sync through its own lock: concurrent network calls from the
    // film's threads must each get what one thread alone gets.
    use gravlensx_neural::layout::Region;
    let f = fields();
    let starts: Vec<[f32; 6]> = (0..64).map(|i| [-10.0 + 0.1 * i as f32, 5.0, 1.0, 1.0, 0.0, 0.0]).collect();
    let taus: Vec<f32> = (0..64 * 4).map(|i| (i % 4) as f32 + 0.5).collect();
    let serial = f.positions(Region::Far, &starts, &taus, 4);
    assert_eq!(serial.len(), taus.len() * 3);
    assert!(serial.iter().all(|v| v.is_finite()));
    let runs: Vec<Vec<f32>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..4).map(|_| s.spawn(|| f.positions(Region::Far, &starts, &taus, 4))).collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for run in runs {
        let worst = run.iter().zip(&serial).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-5, "a concurrent call differs by {worst}");
    }
}

/// The directions of every pixel centre of the view, row by row.
fn pixel_dirs(cam: &Camera) -> Vec<DVec3> {
    (0..cam.height).flat_map(|r| (0..cam.width).map(move |c| (c, r))).map(|(c, r)| cam.pixel_direction(c, r)).collect()
}

/// The rays marched by the fields and put through every check, spot checks included.
fn checked(sh: &NeuralShader, dirs: &[DVec3]) -> Vec<(RayRecord, Option<Flag>, f64)> {
    let mut traced = sh.trace(dirs);
    sh.spot_check(dirs, &mut traced);
    traced
}

fn samples(sh: &NeuralShader) -> u64 {
    sh.counts.network_samples.load(std::sync::atomic::Ordering::Relaxed)
}

#[test]
fn map_neural_render_matches_the_full_one_with_far_fewer_network_samples() {
    let scene = two_holes();
    let cam = camera(&scene, 192, 108);
    let f = fields();
    for fallback in [false, true] {
        let full = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(fallback));
        let a = render_with(&full, &cam, &[Pass::Combined], 1, &Progress::default()).unwrap().0.remove(0).1;
        let map = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(fallback));
        let b = render_map_with(&map, &cam, &[Pass::Combined], 1, MapSettings::default(), &Progress::default()).unwrap().0.remove(0).1;
        let (na, nb) = (samples(&full), samples(&map));
        let p = psnr(&a, &b);
        eprintln!("fallback {fallback}: map vs full {p:.2} dB, network samples {nb} vs {na} ({:.3})", nb as f64 / na as f64);
        assert!(p > 25.0, "map against full neural, fallback {fallback}: {p:.2} dB");
        // The fields' small non-smooth errors make the map refine more than on classical rays.
        assert!((nb as f64) < 0.75 * na as f64, "map used {nb} network samples, full {na}");
    }
}

#[test]
fn under_the_map_rays_between_flagged_corners_skip_the_network() {
    // Every ray flagged (no speed is within a negative tolerance): the map's
    // shared edge rows are marched and replaced by their classical records,
    // every ray that refines a cell is traced classically at once, and the
    // picture is the classical map's exactly.
    let scene = two_holes();
    let cam = camera(&scene, 96, 54);
    let f = fields();
    let mut opts = options(true);
    opts.trust.speed_tolerance = -1.0;
    let passes = [Pass::Combined];
    let settings = MapSettings::default();
    let sh = NeuralShader::new(f, &scene, &cam, &passes, opts);
    let (mut neural, ns) = render_map_with(&sh, &cam, &passes, 1, settings, &Progress::default()).unwrap();
    let cl = ClassicalShader::new(&scene, &cam, &passes, opts.classical);
    let (mut classical, cs) = render_map_with(&cl, &cam, &passes, 1, settings, &Progress::default()).unwrap();
    let (a, b) = (neural.remove(0).1, classical.remove(0).1);
    assert!(a.data == b.data, "map + fallback, all flagged, differs from the classical map");
    let load = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
    let (marched, direct) = (load(&sh.counts.rays), load(&sh.counts.direct));
    eprintln!("marched {marched}, direct {direct}, classical map {}", cs.traced);
    assert_eq!(load(&sh.counts.flagged), marched, "every marched ray is flagged");
    assert_eq!(marched + direct, cs.traced, "the classical map's rays, each traced once");
    assert_eq!(ns.traced, cs.traced);
    // The edge rows: every 16 px, their lattice and midpoints (every 8 px).
    let edge_rays = (54u64.div_ceil(16) + 1) * (96 / 8 + 1);
    assert!(marched <= edge_rays, "{marched} rays marched by the network, {edge_rays} on the edge rows");
    assert!(direct as f64 > 0.8 * cs.traced as f64, "{direct} of {} rays traced at once", cs.traced);
}

fn same_record(a: &RayRecord, b: &RayRecord) -> bool {
    a.status == b.status && a.exit_point == b.exit_point && a.direction == b.direction && a.hits.len() == b.hits.len()
}

#[test]
fn with_fallback_a_flagged_ray_is_the_classical_one_and_a_trusted_one_the_neural_one() {
    // What the map compares and interpolates (records) and what full sampling
    // shades (samples): with fallback, each ray is the classical one exactly
    // when a check flags it. The fallback traces the flagged rays of a batch
    // together (in lockstep); each must be what tracing that ray alone gives.
    let scene = two_holes();
    let cam = camera(&scene, 48, 27);
    let f = fields();
    let sh = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(true));
    let classical = ClassicalShader::new(&scene, &cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let dirs = pixel_dirs(&cam);
    let traced = checked(&sh, &dirs);
    let flagged = traced.iter().filter(|t| t.1.is_some()).count();
    assert!(flagged > 0 && flagged < dirs.len(), "{flagged} of {} flagged", dirs.len());
    let recs = sh.lens_records(&dirs);
    for ((t, r), &d) in traced.iter().zip(&recs).zip(&dirs) {
        let expect = if t.1.is_some() { classical.record(d) } else { t.0.clone() };
        assert!(same_record(r, &expect), "flag {:?}: {:?} vs {:?}", t.1, r.exit_point, expect.exit_point);
    }
    assert_eq!(sh.counts.flagged.load(std::sync::atomic::Ordering::Relaxed) as usize, flagged);
    let samples = sh.shade_rays(&dirs);
    for ((t, s), &d) in traced.iter().zip(&samples).zip(&dirs) {
        let expect = if t.1.is_some() { classical.shade(d) } else { classical.shading.shade_record(&t.0, None) };
        assert_eq!((s.rgb, s.status, s.position), (expect.rgb, expect.status, expect.position), "flag {:?}", t.1);
    }
}

#[test]
fn host_inference_matches_tch_on_every_region() {
    // The plain-Rust CPU path computes the network's function: every region
    // (near fields in world axes and in the hole frame, the far field with
    // its weak-field prior), against tch, to f32 rounding of the positions.
    use gravlensx_neural::fields::Backend;
    let scene = two_holes();
    let mut cfg = test_preset_shrunk(64, 1);
    let mut checked = 0;
    for frame in [false, true] {
        cfg.hole_frame = frame;
        let f = Fields::train(&scene, cfg.clone(), Device::Cpu, &Monitor::default()).unwrap();
        for region in f.layout.regions() {
            let c = match region {
                gravlensx_neural::layout::Region::Near(k) => f.layout.center(k),
                gravlensx_neural::layout::Region::Far => DVec3::ZERO,
            };
            let starts: Vec<[f32; 6]> = (0..300)
                .map(|i| {
                    let a = i as f64 * 0.37;
                    let p = c + DVec3::new(12.0 * a.cos(), 9.0 * (1.3 * a).sin(), 4.0 * (0.7 * a).cos());
                    let d = DVec3::new((0.5 * a).sin(), -(0.9 * a).cos(), 0.3).normalize();
                    // Every tenth ray along the radial, where the frame takes its fixed axis.
                    let d = if i % 10 == 0 { (c - p).normalize() } else { d };
                    [p.x as f32, p.y as f32, p.z as f32, d.x as f32, d.y as f32, d.z as f32]
                })
                .collect();
            let taus: Vec<f32> = (0..300 * 7).map(|i| 0.5 + (i % 7) as f32 * 4.1).collect();
            f.set_backend(Backend::Torch);
            let torch = f.positions(region, &starts, &taus, 7);
            f.set_backend(Backend::Host);
            let host = f.positions(region, &starts, &taus, 7);
            assert_eq!(torch.len(), host.len());
            // Relative to the ray's scale |p| + τ: x = p + τ (d + bend) is f32
            // rounding of terms that size, whatever the sum is.
            let worst = (0..torch.len())
                .map(|i| {
                    let (s, t) = (&starts[i / 3 / 7], taus[i / 3]);
                    let size = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt() + t;
                    ((torch[i] - host[i]).abs() / size.max(1.0)) as f64
                })
                .fold(0.0, f64::max);
            eprintln!("frame {frame}, {region:?}: largest difference {worst:.2e} of |p| + τ");
            assert!(worst < 1e-5, "frame {frame}, {region:?}: host differs from tch by {worst:e} of |p| + τ");
            checked += 1;
        }
    }
    assert_eq!(checked, 6);
}

/// Angle between two rays' exits on the sky (where the sky is looked up);
/// π when their status differs, 0 when both are captured.
fn exit_error(scene: &Scene, a: &RayRecord, b: &RayRecord) -> f64 {
    match (a.status, b.status) {
        (RayStatus::Sky, RayStatus::Sky) => {
            let c = scene.sky.center;
            (a.exit_point - c).angle_between(b.exit_point - c)
        }
        (RayStatus::Captured, RayStatus::Captured) => 0.0,
        _ => std::f64::consts::PI,
    }
}

/// The spot checks before image tiles, as the baseline: every 16th trusted
/// ray of a batch, off by more than `tol` radians on the sky (or of another
/// status), flags its 16 nearest trusted rays by camera direction.
fn spot_check_by_direction(
    scene: &Scene,
    dirs: &[DVec3],
    traced: &mut [(RayRecord, Option<Flag>, f64)],
    classical: &[RayRecord],
    tol: f64,
) {
    let ids: Vec<usize> = (0..traced.len()).filter(|&i| traced[i].1.is_none()).collect();
    for &s in ids.iter().step_by(16) {
        if exit_error(scene, &traced[s].0, &classical[s]) <= tol {
            continue;
        }
        let mut near: Vec<(f64, usize)> = ids.iter().map(|&i| (dirs[i].angle_between(dirs[s]), i)).collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        for &(_, i) in near.iter().take(16) {
            traced[i].1 = Some(Flag::Spot);
        }
        traced[s].1 = Some(Flag::Spot);
    }
}

#[test]
fn image_tile_spot_checks_leave_fewer_unflagged_rays_a_pixel_off_than_the_old_checks() {
    // The conservation check keeps ξ and η and cannot see an error of the
    // deflection within the ray's plane, nor any far-field error; the spot
    // checks must. Measured on a 96×54 view of the two-hole scene against
    // the classical exits, in the full sampler's batches (4096 rays), both
    // kinds of spot check at the same tolerance (3 px: the test preset is a
    // few pixels off nearly everywhere; the fast preset's numbers at 1 px
    // are in the README).
    let scene = two_holes();
    let (w, h) = (96, 54);
    let cam = camera(&scene, w, h);
    let pixel = 60f64.to_radians() / h as f64;
    let f = fields();
    let classical = ClassicalShader::new(&scene, &cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let dirs = pixel_dirs(&cam);
    let records: Vec<RayRecord> = dirs.iter().map(|&d| classical.record(d)).collect();
    // Old: flow 0.02 rad, one spot in 16 by direction.
    let mut old_opts = options(true);
    old_opts.trust.flow_tolerance = 0.02;
    let mut old = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], old_opts).trace(&dirs);
    for (k, (chunk, d)) in old.chunks_mut(4096).zip(dirs.chunks(4096)).enumerate() {
        spot_check_by_direction(&scene, d, chunk, &records[k * 4096..k * 4096 + d.len()], TEST_SPOT_TOLERANCE * pixel);
    }
    // New: image tiles, the other defaults.
    let sh = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(true));
    let mut new = sh.trace(&dirs);
    let unchecked = new.clone();
    let mut spots = 0;
    for (chunk, d) in new.chunks_mut(4096).zip(dirs.chunks(4096)) {
        spots += sh.spot_check(d, chunk);
    }
    // Errors of the exits delivered (spot-corrected ones for the new checks).
    let share = |t: &[(RayRecord, Option<Flag>, f64)], px: f64| {
        let kept: Vec<f64> = t.iter().zip(&records).filter(|(t, _)| t.1.is_none()).map(|(t, r)| exit_error(&scene, &t.0, r)).collect();
        let bad = kept.iter().filter(|&&e| e > px * pixel).count();
        (bad as f64 / kept.len().max(1) as f64, 1.0 - kept.len() as f64 / t.len() as f64)
    };
    for px in [1.0, 3.0] {
        let (u, fu) = share(&unchecked, px);
        let (o, fo) = share(&old, px);
        let (n, fnew) = share(&new, px);
        eprintln!(
            "unflagged rays off by > {px} px: {:.1} % ({:.1} % flagged) without spot checks, {:.1} % ({:.1} %) with the old checks, {:.1} % ({:.1} %) with image tiles ({spots} spots)",
            100.0 * u,
            100.0 * fu,
            100.0 * o,
            100.0 * fo,
            100.0 * n,
            100.0 * fnew
        );
    }
    let ((u, _), (o, _), (n, fnew)) = (share(&unchecked, 3.0), share(&old, 3.0), share(&new, 3.0));
    assert!(n < 0.5 * o && n < u, "> 3 px unflagged: {u:.3} without spots, {o:.3} old, {n:.3} new");
    assert!(fnew < 0.97, "flagged {fnew:.3}");
}

#[test]
fn image_points_invert_the_camera_and_pixel_angles_are_the_views() {
    use gravlensx_neural::trust::{bracketing_tiles, image_point, pixel_angle, tile_of};
    let scene = two_holes();
    let cam = camera(&scene, 320, 180);
    let mut worst: f64 = 0.0;
    for (c, r) in [(0, 0), (319, 179), (160, 90), (17, 123)] {
        let (x, y) = image_point(&cam, cam.pixel_direction(c, r)).unwrap();
        worst = worst.max((x - (c as f64 + 0.5)).abs()).max((y - (r as f64 + 0.5)).abs());
        // The ray's own tile is one of the four that vouch for it.
        assert!(bracketing_tiles(x, y, 4.0).contains(&tile_of(x, y, 4.0)));
    }
    assert!(worst < 1e-9, "image point off by {worst} px");
    assert!(image_point(&cam, -cam.pixel_direction(160, 90)).is_none());
    // At the centre a pixel subtends 2·tan(30°)/180 rad; in a corner cos²
    // of the corner's angle of that.
    let centre = pixel_angle(&cam, 160.0, 90.0);
    assert!((centre / (2.0 * 30f64.to_radians().tan() / 180.0) - 1.0).abs() < 1e-3, "{centre}");
    assert!(pixel_angle(&cam, 0.0, 0.0) < 0.8 * centre);
}

fn three_holes() -> Scene {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/three_black_holes.json")).unwrap();
    parse_scene(&text, None).unwrap()
}

#[test]
fn holes_alike_in_their_own_frames_share_a_near_network_and_no_others_do() {
    use gravlensx_neural::layout::Layout;
    let cfg = FieldConfig::preset(Preset::Fast);
    let leaders = |json: &str| Layout::new(&parse_scene(json, None).unwrap(), &cfg).unwrap().near_leaders(true);
    // The paper's triangle (spins 1, −1, 1; sides 60 to four digits): one network.
    assert_eq!(Layout::new(&three_holes(), &cfg).unwrap().near_leaders(true), [0, 0, 0]);
    assert_eq!(Layout::new(&three_holes(), &cfg).unwrap().near_leaders(false), [0, 1, 2]);
    // The paper's pair (masses 1 and 0.5): two.
    assert_eq!(Layout::new(&two_holes(), &cfg).unwrap().near_leaders(true), [0, 1]);
    let hole = |x: f64, y: f64, a: f64| format!(r#"{{"position": [{x}, {y}, 0], "mass": 1.0, "spin": [0, 0, {a}]}}"#);
    let scene = |holes: &[String]| format!(r#"{{"black_holes": [{}], "sky": {{"radius": 200}}}}"#, holes.join(","));
    // Equal holes, spins opposite or equal: congruent neighbourhoods.
    assert_eq!(leaders(&scene(&[hole(-30.0, 0.0, 0.9), hole(30.0, 0.0, -0.9)])), [0, 0]);
    // Another spin magnitude, or a spin tilted towards the other hole: not alike.
    assert_eq!(leaders(&scene(&[hole(-30.0, 0.0, 0.9), hole(30.0, 0.0, 0.5)])), [0, 1]);
    let tilted = r#"{"position": [30, 0, 0], "mass": 1.0, "spin": [0.54, 0, 0.72]}"#.to_string();
    assert_eq!(leaders(&scene(&[hole(-30.0, 0.0, 0.9), tilted])), [0, 1]);
    // A right triangle: the corner holes see other neighbourhoods than the
    // right-angle one, and each other's mirrored, which turns the spin.
    assert_eq!(leaders(&scene(&[hole(0.0, 0.0, 0.5), hole(60.0, 0.0, 0.5), hole(0.0, 60.0, 0.5)])), [0, 1, 2]);
    // Spin 0, no handedness: the mirrored corners are alike.
    assert_eq!(leaders(&scene(&[hole(0.0, 0.0, 0.0), hole(60.0, 0.0, 0.0), hole(0.0, 60.0, 0.0)])), [0, 1, 1]);
}

/// Hole A's and hole B's exits from their near balls for the same rays,
/// the second set turned by `turn` about B: the largest distance between
/// them (M), the largest bending (M) and the captured count.
fn congruent_exits(scene: &Scene, turn: impl Fn(DVec3) -> DVec3) -> (f64, f64, usize) {
    use gravlensx_core::trace::Tracer;
    use gravlensx_neural::layout::Layout;
    let cfg = FieldConfig::preset(Preset::Fast);
    let layout = Layout::new(scene, &cfg).unwrap();
    let (ca, cb) = (layout.center(0), layout.center(1));
    let settings = TraceSettings { tolerance: 1e-10, ..TraceSettings::new(Method::Adaptive) };
    let radius = layout.near[0].radius + cfg.near_run_out;
    let at_a = Tracer::to_sphere(&scene.spacetime, ca, radius, &[], settings);
    let at_b = Tracer::to_sphere(&scene.spacetime, cb, radius, &[], settings);
    let (mut worst, mut bent, mut captured) = (0.0f64, 0.0f64, 0);
    for i in 0..24 {
        let f = i as f64;
        let n = DVec3::new((0.7 * f).cos() * (0.3 * f).sin(), (0.7 * f).sin() * (0.3 * f).sin(), (0.3 * f).cos()).normalize();
        let r0 = layout.near[0].radius - layout.margin;
        let b = 2.0 + 0.5 * f;
        let d = (-n * (r0 * r0 - b * b).sqrt() + n.any_orthonormal_pair().0 * b).normalize();
        let (ea, eb) = (at_a.trace(ca + n * r0, d, &mut |_| {}), at_b.trace(cb + turn(n * r0), turn(d), &mut |_| {}));
        assert_eq!(ea.status, eb.status, "ray {i}");
        if ea.status == RayStatus::Captured {
            captured += 1;
            continue;
        }
        worst = worst.max((cb + turn(ea.position - ca) - eb.position).length());
        bent = bent.max((ea.position - (ca + n * r0 + d * ea.path_length)).length());
    }
    (worst, bent, captured)
}

/// What sharing rests on: in the paper's triangle the rotation that takes
/// hole A's spin and pull to hole B's (half a turn about y) takes A's
/// neighbourhood onto B's, spins of opposite sign and all, but for the third
/// hole's spin, which it turns over. With the third hole not spinning, the
/// rotation takes A's geodesics onto B's to the tracer's accuracy; in the
/// paper's scene the third hole's spin moves the exits from the ball by up
/// to 0.075 M (2.5 mrad), a sixth of the near network's own error (0.46 M
/// RMS in benchmarks/neural.md).
#[test]
fn congruent_holes_bend_congruent_rays_alike() {
    use gravlensx_neural::layout::Layout;
    let turn = |v: DVec3| DVec3::new(-v.x, v.y, -v.z);
    let paper = three_holes();
    let layout = Layout::new(&paper, &FieldConfig::preset(Preset::Fast)).unwrap();
    let ((sa, pa), (sb, pb)) = (layout.hole_frame(0), layout.hole_frame(1));
    assert!((turn(DVec3::from_array(sa)) - DVec3::from_array(sb)).length() < 1e-12);
    assert!((turn(DVec3::from_array(pa)) - DVec3::from_array(pb)).length() < 1e-12);
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/three_black_holes.json")).unwrap();
    let c_spin = r#""position": [0, -34.64, 0], "mass": 1.0, "spin": [0, 0, 1.0]"#;
    assert!(text.contains(c_spin));
    let exact = parse_scene(&text.replace(c_spin, &c_spin.replace("[0, 0, 1.0]", "[0, 0, 0.0]")), None).unwrap();
    let (worst_exact, bent, captured) = congruent_exits(&exact, turn);
    let (worst_paper, _, _) = congruent_exits(&paper, turn);
    eprintln!("congruent exits differ by {worst_exact:.2e} M (exact), {worst_paper:.2e} M (paper's spins); bending up to {bent:.1} M; {captured} of 24 captured");
    assert!(captured > 0 && bent > 5.0, "the rays probe the strong field: {captured} captured, bending {bent}");
    assert!(worst_exact < 1e-6, "congruent neighbourhoods bend a ray {worst_exact} M apart");
    assert!(worst_paper < 0.1, "the third hole's spin moves the exits by {worst_paper} M");
}

#[test]
fn shared_near_networks_are_trained_once_and_saved_for_every_hole() {
    use gravlensx_neural::layout::Region;
    let scene = three_holes();
    let cfg = FieldConfig::preset(Preset::Test);
    assert!(cfg.share_near);
    let unshared = FieldConfig { share_near: false, ..cfg.clone() };
    assert_ne!(spacetime_hash(&scene, &cfg).unwrap(), spacetime_hash(&scene, &unshared).unwrap());
    // Where no holes are alike the key changes nothing, and earlier fields keep their hash.
    let two = two_holes();
    assert_eq!(spacetime_hash(&two, &cfg).unwrap(), spacetime_hash(&two, &FieldConfig { share_near: false, ..cfg.clone() }).unwrap());
    let f = Fields::train(&scene, cfg.clone(), Device::Cpu, &Monitor::default()).unwrap();
    assert!(f.record.complete);
    let regions: Vec<&str> = f.record.regions.iter().map(|r| r.region.as_str()).collect();
    assert_eq!(regions, ["near0", "near1", "near2", "far"]);
    let near0 = &f.record.regions[0];
    assert_eq!(near0.shared_with, None);
    // One network's optimiser steps: each hole's rays for a third of the epochs.
    assert_eq!(near0.curve.len(), cfg.near.epochs.div_ceil(3));
    for r in &f.record.regions[1..3] {
        assert_eq!(r.shared_with.as_deref(), Some("near0"));
        assert!(r.train_seconds == 0.0 && r.rays > 0 && r.position_rms.is_finite() && r.position_rms > 0.0, "{r:?}");
    }
    // Every hole's region answers with the one network, each in its own frame:
    // the same start seen from B's and C's frames moves as A's, turned.
    let starts: Vec<[f32; 6]> = (0..8).map(|i| [30.0 + i as f32, 17.32 - 9.0, 2.0, -0.6, 0.8, 0.0]).collect();
    let taus: Vec<f32> = (0..8 * 3).map(|i| 2.0 + (i % 3) as f32 * 7.0).collect();
    let xa = f.positions(Region::Near(0), &starts, &taus, 3);
    let turn = |v: [f32; 3]| [-v[0], v[1], -v[2]];
    let (ca, cb) = ([30.0f32, 17.32, 0.0], [-30.0f32, 17.32, 0.0]);
    let moved: Vec<[f32; 6]> = starts
        .iter()
        .map(|s| {
            let p = turn([s[0] - ca[0], s[1] - ca[1], s[2] - ca[2]]);
            let d = turn([s[3], s[4], s[5]]);
            [p[0] + cb[0], p[1] + cb[1], p[2] + cb[2], d[0], d[1], d[2]]
        })
        .collect();
    let xb = f.positions(Region::Near(1), &moved, &taus, 3);
    let mut worst = 0.0f32;
    for (a, b) in xa.chunks(3).zip(xb.chunks(3)) {
        let t = turn([a[0] - ca[0], a[1] - ca[1], a[2] - ca[2]]);
        worst = worst.max((0..3).map(|i| (t[i] + cb[i] - b[i]).abs()).fold(0.0, f32::max));
    }
    assert!(worst < 2e-3, "hole B's network is not hole A's, turned: {worst} M");
    // Saved and loaded, every region keeps the shared weights.
    let g = Fields::from_bytes(&f.to_bytes(), Device::Cpu).unwrap();
    g.check_scene(&scene).unwrap();
    assert_eq!(g.positions(Region::Near(1), &moved, &taus, 3), xb);
}

#[test]
fn aimed_far_rays_pass_the_holes_and_are_long() {
    use gravlensx_neural::data::start_of;
    use gravlensx_neural::layout::{Layout, Region};
    use gravlensx_neural::rng::Rng;
    let scene = three_holes();
    let aimed = FieldConfig { far_aimed_share: 1.0, ..FieldConfig::preset(Preset::Fast) };
    let plain = FieldConfig { far_aimed_share: 0.0, ..aimed.clone() };
    let layout = Layout::new(&scene, &aimed).unwrap();
    let capture: Vec<f64> = scene.spacetime.holes.iter().map(|h| h.exclusion_radius()).collect();
    // Per start: does the straight half-line pass within 2.5 near radii of a
    // hole, and how far does it run to the first region boundary?
    let stats = |cfg: &FieldConfig| {
        let (mut passing, mut length) = (0usize, 0.0f64);
        for i in 0..2000u64 {
            let (p, d) = start_of(&layout, cfg, Region::Far, &mut Rng::new(1, 99, i), &capture);
            assert!(layout.region_of(p) == Region::Far || layout.past_boundary(Region::Far, p, None) > -1.0, "start {p}");
            assert!((d.length() - 1.0).abs() < 1e-12);
            let near = (0..layout.near.len()).any(|k| {
                let c = layout.center(k) - p;
                let s = c.dot(d);
                (c - d * s.max(0.0)).length() <= 2.5 * layout.near[k].radius + 1e-9
            });
            passing += near as usize;
            length += layout.far_jump(p, d, None);
        }
        (passing as f64 / 2000.0, length / 2000.0)
    };
    let ((share_aimed, len_aimed), (share_plain, len_plain)) = (stats(&aimed), stats(&plain));
    eprintln!("aimed: {share_aimed:.3} pass a hole, {len_aimed:.1} M to the first boundary; plain: {share_plain:.3}, {len_plain:.1} M");
    assert!(share_aimed > 0.999 && share_plain < 0.9, "aimed {share_aimed}, plain {share_plain}");
    // The key at 0 is the fields of before it existed: the same hash.
    let mut value = serde_json::to_value(&plain).unwrap();
    value.as_object_mut().unwrap().remove("far_aimed_share");
    let old: FieldConfig = serde_json::from_value(value).unwrap();
    assert_eq!(spacetime_hash(&scene, &old).unwrap(), spacetime_hash(&scene, &plain).unwrap());
    assert_ne!(spacetime_hash(&scene, &aimed).unwrap(), spacetime_hash(&scene, &plain).unwrap());
}

/// Of the view's pixel rays: the share whose status the fields give as the
/// classical tracer does, and how many each calls captured (fields, classical).
fn status_agreement(f: &Fields, scene: &Scene, cam: &Camera) -> (f64, usize, usize) {
    let dirs = pixel_dirs(cam);
    let classical = ClassicalShader::new(scene, cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let truth: Vec<RayStatus> = dirs.iter().map(|&d| classical.record(d).status).collect();
    let sh = NeuralShader::new(f, scene, cam, &[Pass::Combined], options(false));
    let traced = sh.trace(&dirs);
    let agree = traced.iter().zip(&truth).filter(|(t, &s)| t.0.status == s).count();
    let count = |it: &mut dyn Iterator<Item = RayStatus>| it.filter(|&s| s == RayStatus::Captured).count();
    (agree as f64 / dirs.len() as f64, count(&mut traced.iter().map(|t| t.0.status)), count(&mut truth.iter().copied()))
}

/// Training is reproducible: two trainings of one seed run at once (torch's
/// random generator is one per process, and the tests train side by side)
/// give the same networks, bit for bit.
#[test]
fn trainings_at_once_give_their_seeds_networks_bit_for_bit() {
    let scene = two_holes();
    let cfg = test_preset_shrunk(400, 4);
    let train = || Fields::train(&scene, cfg.clone(), Device::Cpu, &Monitor::default()).unwrap();
    let (a, b) = std::thread::scope(|s| {
        let other = s.spawn(train);
        let one = train();
        (one, other.join().unwrap())
    });
    let starts: Vec<[f32; 6]> = (0..16).map(|i| [10.0 + i as f32, -20.0, 3.0, -0.6, 0.8, 0.0]).collect();
    let taus: Vec<f32> = (0..16 * 4).map(|i| (i % 4) as f32 * 5.0).collect();
    for region in a.layout.regions() {
        let (pa, pb) = (a.positions(region, &starts, &taus, 4), b.positions(region, &starts, &taus, 4));
        assert!(!pa.is_empty() && pa == pb, "{region:?} differs");
    }
}

/// Loading fields draws nothing from torch's generator: it does not wait
/// for a training that holds it, and leaves the training's draws as they were.
#[test]
fn loading_fields_neither_waits_for_nor_disturbs_a_training() {
    let f = fields();
    let bytes = f.to_bytes();
    let training = gravlensx_neural::train::torch_rng();
    tch::manual_seed(5);
    let expected = tch::Tensor::randn([8], (tch::Kind::Float, Device::Cpu));
    tch::manual_seed(5);
    let (send, receive) = std::sync::mpsc::channel();
    std::thread::spawn(move || send.send(Fields::from_bytes(&bytes, Device::Cpu).map(|g| g.hash)));
    let loaded = receive.recv_timeout(std::time::Duration::from_secs(60)).expect("the load waited for the training");
    assert_eq!(loaded.unwrap(), f.hash);
    let drawn = tch::Tensor::randn([8], (tch::Kind::Float, Device::Cpu));
    drop(training);
    assert!(drawn.equal(&expected), "the load drew from the generator");
}

#[test]
fn near_rays_still_inside_after_a_window_are_followed_not_called_captured() {
    // Windows a third as long reach, all together, as far as one full window:
    // the rays that wind about a hole longer than that are then called
    // captured (trapped for the network), and the shadow grows. Followed
    // through further full windows, they leave, and the shadow is the
    // classical one's size.
    let scene = two_holes();
    let cam = camera(&scene, 64, 36);
    let f = fields();
    let (agree, captured, truth) = status_agreement(f, &scene, &cam);
    let mut short = Fields::from_bytes(&f.to_bytes(), Device::Cpu).unwrap();
    short.config.near_tau_max /= NEAR_WINDOWS as f64;
    let (agree_short, captured_short, _) = status_agreement(&short, &scene, &cam);
    eprintln!("classical: {truth} captured; fields: status agreement {agree:.3}, {captured} captured; one window's reach {agree_short:.3}, {captured_short}");
    assert!(agree > 0.97 && agree > agree_short + 0.005, "{agree} vs {agree_short}");
    // Within a half (32 classically; one window's reach gives some 85).
    assert!(captured.abs_diff(truth) * 2 <= truth, "{captured} captured, classically {truth}");
    assert!(captured_short > captured + truth / 2, "{captured_short} vs {captured}");
}

/// The conservation check's physics. Around one Kerr hole (ξ, η) are
/// constants of the motion: `constants_rate` is zero there to round-off.
/// Around three holes they are not: exact camera rays of the three-hole
/// scene change them by a median of about 2 M across a near ball (more
/// than the check's 0.25 M tolerance for most rays, so a check against the
/// entry's constants flags correct rays); `pull_along`, the rate integrated
/// over the shader's coarse samples of the exact path, accounts for all but
/// about 0.005 M of that (median; 0.02 M at the 90th percentile).
#[test]
fn drift_tracks_the_other_holes_pull() {
    use gravlensx_neural::trust::{constants_drift, constants_rate, photon_constants, pull_along};
    let lone =
        parse_scene(r#"{"black_holes": [{"position": [1, 2, 3], "mass": 1.5, "spin": [0.3, 0.2, 0.8]}], "sky": {"radius": 500}}"#, None)
            .unwrap();
    let hole = &lone.spacetime.holes[0];
    for (x, d) in [(DVec3::new(9.0, -4.0, 7.0), DVec3::new(-1.0, 0.2, -0.3)), (DVec3::new(-6.0, 5.0, 1.0), DVec3::new(0.3, -1.0, 0.5))] {
        let (c, r) = (
            photon_constants(&lone.spacetime, hole, x, d.normalize()).unwrap(),
            constants_rate(&lone.spacetime, hole, x, d.normalize()).unwrap(),
        );
        assert!(r.0.abs() < 1e-7 * (1.0 + c.0.abs()) && r.1.abs() < 1e-7 * (1.0 + c.1.abs()), "lone hole: rate {r:?} of {c:?}");
    }

    let scene = three_holes();
    let cfg = FieldConfig::preset(Preset::Fast);
    let layout = gravlensx_neural::layout::Layout::new(&scene, &cfg).unwrap();
    let cam = camera(&scene, 32, 18);
    let settings = TraceSettings { tolerance: 1e-11, ..TraceSettings::new(Method::Adaptive) };
    let tracer =
        gravlensx_core::trace::Tracer::to_sphere(&scene.spacetime, DVec3::from_array(layout.sky_center), layout.sky_radius, &[], settings);
    let st = &scene.spacetime;
    let dt = 0.25;
    let taus: Vec<f64> = (0..4000).map(|i| i as f64 * dt).collect();
    let (mut raw, mut left) = (Vec::new(), Vec::new());
    for row in 0..cam.height {
        for col in 0..cam.width {
            let path = tracer.sample_path(cam.position, cam.pixel_direction(col, row), &taus).1;
            for (k, near) in layout.near.iter().enumerate() {
                let hole = &st.holes[near.hole];
                let inside = |i: usize| path[i].is_some_and(|(x, _)| (x - layout.center(k)).length() < near.radius);
                // Each pass through the ball, entry to exit, on the shader's coarse grid.
                let mut i = 0;
                while i < path.len() {
                    if !inside(i) {
                        i += 1;
                        continue;
                    }
                    let a = i;
                    while i < path.len() && inside(i) {
                        i += 1;
                    }
                    let Some(Some((xe, de))) = path.get(i).copied() else { break };
                    let (x0, d0) = path[a].unwrap();
                    let te = (i - a) as f64 * dt;
                    let length = cfg.near_tau_max * near.radius;
                    let mut grid: Vec<(f64, DVec3)> = vec![(0.0, x0)];
                    grid.extend(
                        (1..=cfg.coarse_samples)
                            .map(|s| length * s as f64 / cfg.coarse_samples as f64)
                            .take_while(|&t| t < te)
                            .map(|t| (t, path[a + (t / dt).round() as usize].unwrap().0)),
                    );
                    grid.push((te, xe));
                    let (ca, ce) = (photon_constants(st, hole, x0, d0).unwrap(), photon_constants(st, hole, xe, de).unwrap());
                    let w = pull_along(st, hole, &grid, d0, de).unwrap();
                    raw.push(constants_drift(hole, ca, ce));
                    left.push(constants_drift(hole, (ca.0 + w.0, ca.1 + w.1), ce));
                }
            }
        }
    }
    let quantile = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[((v.len() - 1) as f64 * q) as usize]
    };
    let n = raw.len();
    let (raw_median, median, p90) = (quantile(&mut raw, 0.5), quantile(&mut left, 0.5), quantile(&mut left, 0.9));
    eprintln!("{n} passes: drift median {raw_median:.3} M; left by the pull: median {median:.4} M, 90th percentile {p90:.4} M");
    assert!(n > 100, "{n} passes through near balls");
    assert!(raw_median > 1.0, "the holes' pull changes the constants: median {raw_median}");
    assert!(median < 0.01 && p90 < 0.04, "left by the pull: median {median}, p90 {p90}");
}

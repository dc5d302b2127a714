//! Neural renders against classical ones: the image, the lensing map, the
//! fallback's rays, status agreement, and inference (host against tch,
//! threads sharing the fields).

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::observer::Motion;
use gravlensx_core::quality::image_psnr;
use gravlensx_core::render::{ClassicalShader, Pass};
use gravlensx_core::sampler::{MapSettings, Sampling};
use gravlensx_core::scene::Scene;
use gravlensx_core::shader::{LensShader, RayRecord, RayShader};
use gravlensx_core::trace::{Method, RayStatus, TraceSettings};
use gravlensx_neural::fields::Fields;
use gravlensx_neural::shader::{NeuralShader, NEAR_WINDOWS};
use gravlensx_neural::train::Monitor;
use tch::Device;

use crate::common::{camera, checked, classical, combined, fields, neural, options, pixel_dirs, test_preset_shrunk, two_holes};

#[test]
fn test_preset_renders_close_to_the_classical_image_and_fallback_only_helps() {
    let scene = two_holes();
    let cam = camera(&scene, 96, 54);
    let reference = classical(&scene, &cam);
    let f = fields();
    assert!(f.record.complete);
    let (plain, _) = neural(f, &scene, &cam, false);
    let (fixed, flagged) = neural(f, &scene, &cam, true);
    let (p_plain, p_fixed) = (image_psnr(&plain, &reference), image_psnr(&fixed, &reference));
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
                    ch.shading.shade_record(&t.0, None, &[], 1.0).rgb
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
        let a = combined(&full, &cam, Sampling::Full).0;
        let map = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(fallback));
        // Point sampled, as the full render is: the map's interpolation alone.
        let b = combined(&map, &cam, Sampling::Map(MapSettings::point_sampled())).0;
        let (na, nb) = (samples(&full), samples(&map));
        let p = image_psnr(&a, &b);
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
    let classical_map = |settings: MapSettings| {
        let sh = NeuralShader::new(f, &scene, &cam, &passes, opts);
        let (a, ns) = combined(&sh, &cam, Sampling::Map(settings));
        let cl = ClassicalShader::new(&scene, &cam, &passes, opts.classical);
        let (b, cs) = combined(&cl, &cam, Sampling::Map(settings));
        assert!(a.data == b.data, "map + fallback, all flagged, differs from the classical map ({settings:?})");
        assert_eq!((ns.traced, ns.retraced), (cs.traced, cs.retraced));
        let load = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
        let (marched, direct) = (load(&sh.counts.rays), load(&sh.counts.direct));
        assert_eq!(load(&sh.counts.flagged), marched, "every marched ray is flagged");
        eprintln!("{settings:?}: marched {marched}, direct {direct}, classical map {} traced, {} retraced", cs.traced, cs.retraced);
        // A node amid far corners traced loosely, then again at the tolerance
        // where it came near a hole (`MapSettings::far_slack`), is one sample
        // and two traces: `retraced` counts the second.
        assert_eq!(marched + direct, cs.traced + cs.retraced, "the classical map's traces, each run once");
        (marched, direct, cs)
    };
    classical_map(MapSettings::default());
    let settings = MapSettings { far_slack: 1.0, ..MapSettings::default() };
    let (marched, direct, tight) = classical_map(settings);
    assert_eq!(tight.retraced, 0, "every node at the tolerance is traced once");
    let traced = tight.traced;
    // The edge rows: every cell, their lattice and midpoints (every half cell).
    let cell = settings.cell as u64;
    let edge_rays = (54u64.div_ceil(cell) + 1) * (96 / (cell / 2) + 1);
    assert!(marched <= edge_rays, "{marched} rays marched by the network, {edge_rays} on the edge rows");
    assert!(direct as f64 > 0.8 * traced as f64, "{direct} of {traced} rays traced at once");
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
        let expect = if t.1.is_some() { classical.shade(d) } else { classical.shading.shade_record(&t.0, None, &[], 1.0) };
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

#[test]
fn a_moving_camera_aberrates_and_shifts_neural_rays_as_it_does_classical_ones() {
    // The camera aberrates its pixels' directions and the shading applies
    // its Doppler factor, so the fields only ever see aberrated directions:
    // with fallback, each ray's sample is the classical shading, shifted by
    // the camera's factor, of its neural record or of the classical ray.
    let scene = two_holes();
    let still = camera(&scene, 48, 27);
    let mut cam = still.clone();
    cam.motion = Motion::Velocity(0.5 * still.rotation.x_axis);
    cam.shift_light = true;
    scene.check_camera(&mut cam, "camera").unwrap();
    let dirs = pixel_dirs(&cam);
    let turned = dirs.iter().zip(pixel_dirs(&still)).map(|(a, b)| a.angle_between(b)).fold(0.0, f64::max);
    assert!(turned > 0.3, "aberration turned the pixels by at most {turned} rad");
    let f = fields();
    let sh = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(true));
    let tracer = ClassicalShader::new(&scene, &cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let (lo, hi) = dirs.iter().map(|&d| tracer.shading.doppler(d)).fold((f64::MAX, 0.0f64), |(lo, hi), g| (lo.min(g), hi.max(g)));
    assert!(lo < 0.8 && hi > 1.2, "Doppler factors {lo}..{hi} across the frame at 0.5 c");
    let traced = checked(&sh, &dirs);
    let flagged = traced.iter().filter(|t| t.1.is_some()).count();
    eprintln!("moving camera: {flagged} of {} rays flagged, Doppler {lo:.3}..{hi:.3}", dirs.len());
    assert!(flagged > 0 && flagged < dirs.len(), "{flagged} of {} flagged", dirs.len());
    let samples = sh.shade_rays(&dirs);
    for ((t, s), &d) in traced.iter().zip(&samples).zip(&dirs) {
        let expect = match t.1 {
            Some(_) => tracer.shade(d),
            None => tracer.shading.shade_record(&t.0, None, &[], tracer.shading.doppler(d)),
        };
        assert_eq!((s.rgb, s.status, s.position), (expect.rgb, expect.status, expect.position), "flag {:?}", t.1);
    }
    let p = image_psnr(&neural(f, &scene, &cam, true).0, &classical(&scene, &cam));
    assert!(p > 14.0, "moving camera, neural with fallback against classical: {p:.2} dB");
}

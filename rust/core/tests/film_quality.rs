//! Pictures around the photon rings: the default render (the lensing map
//! with its footprint filters and refined samples) against a 64-spp
//! reference traced ray by ray, its flicker under a half-pixel pan, and
//! the passes' consistency where samples were refined. The paper's
//! two-hole scene at 480×270, as the issue measured it.

use gravlensx_core::camera::Camera;
use gravlensx_core::quality::{combined_rgb, half_pixel_pan, masked_pixels, psnr, reference_pixels, ring_annulus, rms_change};
use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::{
    parse_camera, parse_scene, render, Image, MapSettings, Method, Pass, Progress, RenderOptions, RenderStats, Sampling, Scene,
    TraceSettings,
};

fn two_holes() -> (Scene, Camera) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/two_black_holes.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    json["camera"]["width"] = 480.into();
    json["camera"]["height"] = 270.into();
    let scene = parse_scene(&json.to_string(), None).unwrap();
    let mut camera = parse_camera(&json["camera"].to_string()).unwrap();
    scene.check_camera(&mut camera, "camera").unwrap();
    (scene, camera)
}

fn render_map(scene: &Scene, camera: &Camera, settings: MapSettings, passes: &[Pass]) -> (Vec<(Pass, Image)>, RenderStats) {
    let opts = RenderOptions { passes: passes.to_vec(), samples: 1, sampling: Sampling::Map(settings) };
    let shader = ClassicalShader::new(scene, camera, passes, opts.trace_settings(camera, TraceSettings::new(Method::Adaptive)));
    let mut images = Images::new(camera.width, camera.height, passes);
    let stats = render(&shader, camera, &opts, &Progress::default(), &mut |band| images.add(band)).unwrap();
    (images.passes, stats)
}

fn pass(images: &[(Pass, Image)], p: Pass) -> &Image {
    &images.iter().find(|(q, _)| *q == p).unwrap().1
}

#[test]
fn the_photon_ring_annulus_matches_a_64_spp_reference_and_holds_still_under_a_pan() {
    let (scene, camera) = two_holes();
    let panned = half_pixel_pan(&camera);
    let passes = [Pass::Combined, Pass::Status];
    let (default, stats) = render_map(&scene, &camera, MapSettings::default(), &passes);
    let (default_panned, _) = render_map(&scene, &panned, MapSettings::default(), &passes);
    // Point sampled, as every map render was before it filtered and refined.
    let (plain, plain_stats) = render_map(&scene, &camera, MapSettings::point_sampled(), &passes);
    // The refinement's rays at the tolerance of every other ray.
    let (tight, tight_stats) = render_map(&scene, &camera, MapSettings { refine_slack: 1.0, ..Default::default() }, &passes);

    let mask = ring_annulus(pass(&default, Pass::Status), 12.0);
    let pixels = masked_pixels(&mask, camera.width);
    assert!(pixels.len() > 2000, "the annulus around both shadows: {} px", pixels.len());
    let reference_of = |camera: &Camera| {
        let shader = ClassicalShader::new(&scene, camera, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
        reference_pixels(&shader, camera, 8, &pixels, &Progress::default()).unwrap()
    };
    let (reference, reference_panned) = (reference_of(&camera), reference_of(&panned));
    let shown = |images: &[(Pass, Image)]| pixels.iter().map(|&p| combined_rgb(pass(images, Pass::Combined), p)).collect::<Vec<_>>();

    let ours = psnr(&shown(&default), &reference);
    let before = psnr(&shown(&plain), &reference);
    println!("annulus PSNR: {ours:.2} dB (point sampled: {before:.2} dB), rays traced {} vs {}", stats.traced, plain_stats.traced);
    assert!(ours >= 32.0, "annulus PSNR {ours:.2} dB");
    // The measure sees the moiré it is meant to: point sampling fails it.
    assert!(before < 28.0, "point-sampled annulus PSNR {before:.2} dB");
    // What it costs, in traced rays (time is benchmarks/film_quality.md's).
    assert!(stats.traced as f64 <= 2.0 * plain_stats.traced as f64, "{} rays traced vs {}", stats.traced, plain_stats.traced);
    // Their loose tolerance saves evaluations and costs the picture nothing.
    let tight_psnr = psnr(&shown(&tight), &reference);
    let extra = |s: &RenderStats| (s.evaluations - plain_stats.evaluations) as f64;
    println!("tight refinement: {tight_psnr:.2} dB, extra evaluations {} vs {}", extra(&tight_stats), extra(&stats));
    assert!(ours >= tight_psnr - 0.3, "loose refinement {ours:.2} dB vs tight {tight_psnr:.2} dB");
    assert!(extra(&stats) < 0.7 * extra(&tight_stats), "extra evaluations {} vs tight {}", extra(&stats), extra(&tight_stats));

    let change = rms_change(&shown(&default), &shown(&default_panned));
    let reference_change = rms_change(&reference, &reference_panned);
    println!("half-pixel pan: RMS change {change:.4}, reference {reference_change:.4}");
    assert!(change <= 1.3 * reference_change, "flicker {change:.4} vs the reference's {reference_change:.4}");
}

#[test]
fn refined_samples_keep_the_passes_consistent_and_their_own_geometry() {
    let (scene, camera) = two_holes();
    let passes = [Pass::Combined, Pass::Sky, Pass::Disk, Pass::Alpha, Pass::Status, Pass::Direction];
    let (refined, _) = render_map(&scene, &camera, MapSettings::default(), &passes);
    let (plain, _) = render_map(&scene, &camera, MapSettings { refine: 1, ..Default::default() }, &passes);
    let (combined, sky, disk, alpha) =
        (pass(&refined, Pass::Combined), pass(&refined, Pass::Sky), pass(&refined, Pass::Disk), pass(&refined, Pass::Alpha));
    let mut worst = 0.0f32;
    let mut changed = 0;
    for k in 0..camera.width * camera.height {
        for c in 0..3 {
            let composed = disk.data[3 * k + c] + sky.data[3 * k + c] * (1.0 - alpha.data[k]);
            worst = worst.max((composed - combined.data[4 * k + c]).abs());
        }
        changed += (combined.data[4 * k] != pass(&plain, Pass::Combined).data[4 * k]) as usize;
    }
    assert!(worst < 1e-5, "disk + sky·(1 − alpha) is off combined by {worst}");
    // Refining changed some pixels' colour, and no pixel's geometry.
    assert!(changed > 1000, "{changed} pixels refined");
    assert_eq!(pass(&refined, Pass::Status).data, pass(&plain, Pass::Status).data);
    assert_eq!(pass(&refined, Pass::Direction).data, pass(&plain, Pass::Direction).data);
}

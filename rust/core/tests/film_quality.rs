//! Pictures around the photon rings: the default render (the lensing map
//! with its footprint filters and refined samples) against a 64-spp
//! reference traced ray by ray, its flicker under a half-pixel pan, and
//! the passes' consistency where samples were refined. The paper's
//! two-hole scene at 480×270, as the issue measured it.

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::quality::{combined_rgb, half_pixel_pan, masked_pixels, psnr, reference_pixels, ring_annulus, rms_change};
use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::shader::{LensShader, RayRecord, RayShader};
use gravlensx_core::shading::{RaySample, Shading};
use gravlensx_core::{
    parse_camera, parse_scene, render, Image, MapSettings, Method, Pass, Progress, RayStatus, RenderOptions, RenderStats, Sampling, Scene,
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

/// A disk texture far finer than the pixels that see it: a checker of
/// squares 0.12 M across on the two disks (1024² texels over their 30 M
/// square). Point sampled, the map aliases it into moiré; filtered on its
/// mip pyramid over each crossing's footprint, it matches the 64-spp
/// reference as closely as the sky does. The procedural disk's streaks are
/// measured the same way.
#[test]
fn disks_are_filtered_over_their_footprints() {
    let (mut scene, camera) = two_holes();
    let passes = [Pass::Combined, Pass::Alpha];
    // The default render and the unfiltered one of a scene.
    let renders = |scene: &Scene| {
        let (default, _) = render_map(scene, &camera, MapSettings::default(), &passes);
        let (plain, _) = render_map(scene, &camera, MapSettings { filter: false, ..Default::default() }, &passes);
        (default, plain)
    };
    let (default_procedural, plain_procedural) = renders(&scene);
    let side = 1024;
    let checker = (0..side * side).map(|k| if ((k % side) / 4 + (k / side) / 4) % 2 == 0 { [0.6f32, 0.45, 0.3] } else { [0.05; 3] });
    for disk in &mut scene.disks {
        disk.look.texture = Some(gravlensx_core::texture::Texture::new(side, side, checker.clone().collect()));
    }
    let (default, plain) = renders(&scene);

    // The pixels where the disks are more than half opaque.
    let alpha = pass(&default, Pass::Alpha);
    let mask: Vec<bool> = alpha.data.iter().map(|&a| a > 0.5).collect();
    let pixels = masked_pixels(&mask, camera.width);
    assert!(pixels.len() > 1000, "disk pixels measured: {}", pixels.len());
    let measure = |scene: &Scene, images: [&[(Pass, Image)]; 2]| {
        let shader = ClassicalShader::new(scene, &camera, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
        let reference = reference_pixels(&shader, &camera, 8, &pixels, &Progress::default()).unwrap();
        images.map(|im| psnr(&pixels.iter().map(|&p| combined_rgb(pass(im, Pass::Combined), p)).collect::<Vec<_>>(), &reference))
    };
    let [textured, textured_plain] = measure(&scene, [&default, &plain]);
    println!("textured disks: {textured:.2} dB filtered, {textured_plain:.2} dB point sampled ({} px)", pixels.len());
    assert!(textured >= 28.0, "filtered texture {textured:.2} dB");
    assert!(textured >= textured_plain + 6.0, "filtered {textured:.2} dB vs point sampled {textured_plain:.2} dB");
    scene.disks.iter_mut().for_each(|d| d.look.texture = None);
    let [streaks, streaks_plain] = measure(&scene, [&default_procedural, &plain_procedural]);
    println!("procedural disks: {streaks:.2} dB filtered, {streaks_plain:.2} dB point sampled");
    assert!(streaks >= streaks_plain, "filtered streaks {streaks:.2} dB vs point sampled {streaks_plain:.2} dB");
}

/// The classical shader, with every ray traced inside a sample failing (as a
/// ray out of budget does).
struct FailingWithin<'a>(ClassicalShader<'a>);

impl RayShader for FailingWithin<'_> {
    fn shade_rays(&self, dirs: &[DVec3]) -> Vec<RaySample> {
        self.0.shade_rays(dirs)
    }
}

impl LensShader for FailingWithin<'_> {
    fn lens_records(&self, dirs: &[DVec3]) -> Vec<RayRecord> {
        self.0.lens_records(dirs)
    }
    fn lens_records_within(&self, dirs: &[DVec3], fallback_around: &[bool], slack: f64) -> Vec<RayRecord> {
        let mut records = self.0.lens_records_within(dirs, fallback_around, slack);
        records.iter_mut().for_each(|r| r.status = RayStatus::Failed);
        records
    }
    fn shading(&self) -> &Shading<'_> {
        self.0.shading()
    }
}

/// A ray that fails inside a refined sample is left out of its mean, not
/// averaged in as black: where all of them fail, the sample keeps its own
/// ray's colour, so no pixel is darker than without refinement.
#[test]
fn failed_rays_inside_a_sample_do_not_darken_it() {
    let (scene, camera) = two_holes();
    let passes = [Pass::Combined];
    let opts = RenderOptions { passes: passes.to_vec(), samples: 1, sampling: Sampling::Map(MapSettings::default()) };
    let shader =
        FailingWithin(ClassicalShader::new(&scene, &camera, &passes, opts.trace_settings(&camera, TraceSettings::new(Method::Adaptive))));
    let mut images = Images::new(camera.width, camera.height, &passes);
    render(&shader, &camera, &opts, &Progress::default(), &mut |band| images.add(band)).unwrap();
    // Each sample shows its own ray's colour or a refined one, as one of
    // these two renders does.
    let (plain, _) = render_map(&scene, &camera, MapSettings { refine: 1, ..Default::default() }, &passes);
    let (refined, _) = render_map(&scene, &camera, MapSettings::default(), &passes);
    let failing = pass(&images.passes, Pass::Combined);
    let (plain, refined) = (pass(&plain, Pass::Combined), pass(&refined, Pass::Combined));
    let brightness = |im: &Image, k: usize| im.data[4 * k] + im.data[4 * k + 1] + im.data[4 * k + 2];
    // Averaged in as black, 8 of 9 failed rays leave a ninth of the colour:
    // 513 pixels fall below 0.3 of it.
    let darkened = (0..camera.width * camera.height)
        .filter(|&k| {
            let expected = brightness(plain, k).min(brightness(refined, k));
            expected > 0.05 && brightness(failing, k) < 0.3 * expected
        })
        .count();
    assert_eq!(darkened, 0, "pixels darkened by failed rays");
}

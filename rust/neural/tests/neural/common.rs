//! What the modules share: the scenes, the view, the `test` preset's trained
//! fields (once per binary), the neural and classical renders and their PSNR.

use std::sync::OnceLock;

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{render, ClassicalShader, Image, Images, LensShader, Pass, Progress, RenderOptions, RenderStats, Sampling};
use gravlensx_core::scene::{parse_scene, Scene};
use gravlensx_core::shader::RayRecord;
use gravlensx_core::trace::{Method, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::Fields;
use gravlensx_neural::shader::{Flag, NeuralOptions, NeuralShader};
use gravlensx_neural::train::Monitor;
use gravlensx_neural::trust::TrustSettings;
use tch::Device;

/// The text of a scene file of the repository's examples/.
pub fn example_text(name: &str) -> String {
    std::fs::read_to_string(format!("{}/../../examples/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

pub fn two_holes() -> Scene {
    parse_scene(&example_text("two_black_holes.json"), None).unwrap()
}

pub fn three_holes() -> Scene {
    parse_scene(&example_text("three_black_holes.json"), None).unwrap()
}

pub fn camera(scene: &Scene, w: usize, h: usize) -> Camera {
    let c = scene.camera.clone().unwrap();
    let rot = c.rotation;
    Camera::pinhole_vfov(c.position, rot, 60f64.to_radians(), w, h, (0.0, 0.0))
}

/// The test preset with `rays` training rays and `epochs` epochs for every network.
pub fn test_preset_shrunk(rays: usize, epochs: usize) -> FieldConfig {
    let mut cfg = FieldConfig::preset(Preset::Test);
    for n in [&mut cfg.near, &mut cfg.far] {
        n.rays = rays;
        n.epochs = epochs;
    }
    cfg
}

/// The two-hole scene's fields of the `test` preset, trained on first use.
/// Every test that needs them is in this one binary, so they are trained
/// once per run of the suite.
pub fn fields() -> &'static Fields {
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
pub const TEST_SPOT_TOLERANCE: f64 = 3.0;

pub fn options(fallback: bool) -> NeuralOptions {
    let trust = TrustSettings { spot_tolerance: TEST_SPOT_TOLERANCE, ..TrustSettings::default() };
    NeuralOptions { fallback, trust, classical: TraceSettings::new(Method::Adaptive), batch_rays: 4096, segment_samples: None }
}

/// The combined pass of `shader`'s render through `cam`, one sample per pixel.
pub fn combined(shader: &dyn LensShader, cam: &Camera, sampling: Sampling) -> (Image, RenderStats) {
    let opts = RenderOptions { passes: vec![Pass::Combined], samples: 1, sampling };
    let mut images = Images::new(cam.width, cam.height, &opts.passes);
    let stats = render(shader, cam, &opts, &Progress::default(), &mut |band| images.add(band)).unwrap();
    (images.passes.remove(0).1, stats)
}

pub fn classical(scene: &Scene, cam: &Camera) -> Image {
    let sh = ClassicalShader::new(scene, cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    combined(&sh, cam, Sampling::Full).0
}

/// The fields' render of the view and the share of its rays flagged.
pub fn neural(f: &Fields, scene: &Scene, cam: &Camera, fallback: bool) -> (Image, f64) {
    let sh = NeuralShader::new(f, scene, cam, &[Pass::Combined], options(fallback));
    let img = combined(&sh, cam, Sampling::Full).0;
    let c = &sh.counts;
    let frac = c.flagged.load(std::sync::atomic::Ordering::Relaxed) as f64 / c.rays.load(std::sync::atomic::Ordering::Relaxed) as f64;
    eprintln!("flagged {frac:.3}: {:?}", c);
    (img, frac)
}

/// The directions of every pixel centre of the view, row by row.
pub fn pixel_dirs(cam: &Camera) -> Vec<DVec3> {
    (0..cam.height).flat_map(|r| (0..cam.width).map(move |c| (c, r))).map(|(c, r)| cam.pixel_direction(c, r)).collect()
}

/// The rays marched by the fields and put through every check, spot checks included.
pub fn checked(sh: &NeuralShader, dirs: &[DVec3]) -> Vec<(RayRecord, Option<Flag>, f64)> {
    let mut traced = sh.trace(dirs);
    sh.spot_check(dirs, &mut traced);
    traced
}

//! Why the fields' shadows differ from the classical ones: every pixel ray of a 320×180 view
//! marched with the fields alone, its status against a converged classical trace, split by
//! how the neural ray ended (captured by the capture sphere at once, or flagged `Budget`:
//! it needed more than one window of `near_tau_max` radii, then fell in or stayed inside).
//! NEAR_TAU_MAX (environment) overrides the fields' window length.
//!
//!   cargo run --release -p gravlensx-neural --example shadow_status -- SCENE.json FIELDS.glxfields
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{ClassicalShader, Pass};
use gravlensx_core::shader::LensShader;
use gravlensx_core::trace::{Method, RayStatus, TraceSettings};
use gravlensx_neural::shader::{Flag, NeuralOptions, NeuralShader};
use gravlensx_neural::trust::TrustSettings;
use gravlensx_neural::Fields;
use rayon::prelude::*;

mod common;

fn main() {
    let (args, scene) = common::args_and_scene("shadow_status SCENE.json FIELDS.glxfields");
    let mut fields = Fields::load(std::path::Path::new(&args[2]), tch::Device::Cpu).unwrap();
    if let Some(v) = std::env::var("NEAR_TAU_MAX").ok().and_then(|s| s.parse().ok()) {
        fields.config.near_tau_max = v;
    }
    let c = scene.camera.clone().unwrap();
    let cam = Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), 320, 180, (0.0, 0.0));
    let dirs: Vec<_> = (0..180).flat_map(|r| (0..320).map(move |c| (c, r))).map(|(c, r)| cam.pixel_direction(c, r)).collect();
    let adaptive = TraceSettings::new(Method::Adaptive);
    let opts =
        NeuralOptions { fallback: false, trust: TrustSettings::default(), classical: adaptive, batch_rays: 16384, segment_samples: None };
    let sh = NeuralShader::new(&fields, &scene, &cam, &[Pass::Combined], opts);
    let traced: Vec<_> = dirs.par_chunks(1024).flat_map_iter(|d| sh.trace(d)).collect();
    let converged = ClassicalShader::new(&scene, &cam, &[Pass::Combined], TraceSettings { tolerance: 1e-10, ..adaptive });
    let truth: Vec<_> = dirs.par_chunks(256).flat_map_iter(|d| converged.lens_records(d)).collect();
    let mut counts = std::collections::BTreeMap::new();
    for ((rec, flag, _), t) in traced.iter().zip(&truth) {
        let how = match (rec.status, flag) {
            (RayStatus::Captured, Some(Flag::Budget)) => "captured (wound)",
            (RayStatus::Captured, _) => "captured (at once)",
            (RayStatus::Sky, _) => "sky",
            _ => "failed",
        };
        *counts.entry((how, format!("{:?}", t.status))).or_insert(0usize) += 1;
    }
    for ((how, truth), n) in counts {
        println!("neural {how:20} classical {truth:9} {n}");
    }
}

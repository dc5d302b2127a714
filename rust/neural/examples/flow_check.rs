//! How well the trust checks see wrong rays: every pixel ray of a view is
//! marched with the fields alone and traced classically, and the share of
//! unflagged rays whose exit on the sky is more than a pixel off is printed
//! without the flow-consistency check and with it at scaled tolerances.
//! Trains the fields first when given a preset instead of a file (and
//! saves them to OUT when given).
//!
//!   cargo run --release -p gravlensx-neural --example flow_check -- SCENE.json (FIELDS.glxfields | PRESET [OUT]) [W H]

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{ClassicalShader, Pass};
use gravlensx_core::scene::parse_scene;
use gravlensx_core::trace::{Method, RayStatus, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::shader::{Flag, NeuralOptions, NeuralShader};
use gravlensx_neural::train::Monitor;
use gravlensx_neural::trust::TrustSettings;
use gravlensx_neural::Fields;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: flow_check SCENE.json (FIELDS.glxfields | PRESET [OUT]) [W H]");
        std::process::exit(2);
    }
    let scene_path = std::path::Path::new(&args[1]);
    let scene = parse_scene(&std::fs::read_to_string(scene_path).expect("scene file"), scene_path.parent()).expect("scene");
    let mut rest = &args[3..];
    let fields = match Preset::parse(&args[2]) {
        Some(p) => {
            let t = std::time::Instant::now();
            let f = Fields::train(&scene, FieldConfig::preset(p), tch::Device::Cpu, &Monitor::default()).expect("training");
            eprintln!("trained {} in {:.1} s", args[2], t.elapsed().as_secs_f64());
            if let Some(out) = rest.first().filter(|s| s.parse::<usize>().is_err()) {
                f.save(std::path::Path::new(out)).expect("save");
                rest = &rest[1..];
            }
            f
        }
        None => Fields::load(std::path::Path::new(&args[2]), tch::Device::Cpu).expect("fields"),
    };
    let w: usize = rest.first().and_then(|s| s.parse().ok()).unwrap_or(160);
    let h: usize = rest.get(1).and_then(|s| s.parse().ok()).unwrap_or(90);
    let c = scene.camera.clone().expect("the scene's camera");
    let vfov = 60f64.to_radians();
    let cam = Camera::pinhole_vfov(c.position, c.rotation, vfov, w, h, (0.0, 0.0));
    let pixel = vfov / h as f64;
    let opts = NeuralOptions {
        fallback: false,
        trust: TrustSettings::default(),
        classical: TraceSettings::new(Method::Adaptive),
        batch_rays: 16384,
    };
    let sh = NeuralShader::new(&fields, &scene, &cam, &[Pass::Combined], opts);
    let classical = ClassicalShader::new(&scene, &cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let dirs: Vec<DVec3> = (0..h).flat_map(|r| (0..w).map(move |c| (c, r))).map(|(c, r)| cam.pixel_direction(c, r)).collect();
    let t = std::time::Instant::now();
    let traced = sh.trace(&dirs);
    eprintln!("marched {} rays in {:.2} s", dirs.len(), t.elapsed().as_secs_f64());
    let errors = errors_of(&scene, &classical, &traced, &dirs);
    // The spot checks as a render with fallback runs them (in batches of the map's size and of full rows).
    for batch in [256usize, 16384] {
        let mut spotted = traced.clone();
        let mut spots = 0;
        for (chunk, d) in spotted.chunks_mut(batch).zip(dirs.chunks(batch)) {
            spots += sh.spot_check(d, chunk);
        }
        spot_table(&spotted, &errors, pixel, spots, batch);
    }
    let other = |f: Option<Flag>| f.is_some_and(|f| f != Flag::Flow);
    let tol = TrustSettings::default().flow_tolerance;
    println!("{w}×{h}, pixel {:.4} rad; flow tolerance default {tol}", pixel);
    println!("| flow tolerance | flagged | unflagged off by > 1 px | > 3 px | > 10 px |");
    println!("|---|---|---|---|---|");
    for scale in [f64::INFINITY, 16.0, 8.0, 4.0, 2.0, 1.0, 0.5, 0.25] {
        let kept: Vec<f64> = traced.iter().zip(&errors).filter(|(t, _)| !(other(t.1) || t.2 > scale * tol)).map(|(_, &e)| e).collect();
        let share = |k: f64| kept.iter().filter(|&&e| e > k * pixel).count() as f64 / kept.len().max(1) as f64;
        let label = if scale.is_finite() { format!("×{scale}") } else { "off".into() };
        println!(
            "| {label} | {:.1} % | {:.1} % | {:.1} % | {:.1} % |",
            100.0 * (1.0 - kept.len() as f64 / traced.len() as f64),
            100.0 * share(1.0),
            100.0 * share(3.0),
            100.0 * share(10.0)
        );
    }
    // Does the drift track the error? Quantiles of the error by drift bin.
    let mut pairs: Vec<(f64, f64)> = traced.iter().zip(&errors).filter(|(t, _)| !other(t.1)).map(|(t, &e)| (t.2, e)).collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    println!("\n| drift quantile bin | drift range (rad) | median error (px) | share > 1 px |");
    println!("|---|---|---|---|");
    let n = pairs.len();
    for q in 0..5 {
        let bin = &pairs[q * n / 5..((q + 1) * n / 5).max(q * n / 5 + 1).min(n)];
        let mut e: Vec<f64> = bin.iter().map(|p| p.1).collect();
        e.sort_by(f64::total_cmp);
        println!(
            "| {q} | {:.4}–{:.4} | {:.2} | {:.1} % |",
            bin[0].0,
            bin[bin.len() - 1].0,
            e[e.len() / 2] / pixel,
            100.0 * e.iter().filter(|&&x| x > pixel).count() as f64 / e.len() as f64
        );
    }
}

type Traced = (gravlensx_core::shader::RayRecord, Option<Flag>, f64);

/// Each neural exit's angle from the classical one on the sky (π: another status).
fn errors_of(scene: &gravlensx_core::scene::Scene, classical: &ClassicalShader, traced: &[Traced], dirs: &[DVec3]) -> Vec<f64> {
    traced
        .iter()
        .zip(dirs)
        .map(|(t, &d)| {
            let r = classical.record(d);
            match (t.0.status, r.status) {
                (RayStatus::Sky, RayStatus::Sky) => (t.0.exit_point - scene.sky.center).angle_between(r.exit_point - scene.sky.center),
                (RayStatus::Captured, RayStatus::Captured) => 0.0,
                _ => std::f64::consts::PI,
            }
        })
        .collect()
}

fn spot_table(spotted: &[Traced], errors: &[f64], pixel: f64, spots: usize, batch: usize) {
    let kept: Vec<f64> = spotted.iter().zip(errors).filter(|(t, _)| t.1.is_none()).map(|(_, &e)| e).collect();
    let share = |k: f64| kept.iter().filter(|&&e| e > k * pixel).count() as f64 / kept.len().max(1) as f64;
    println!(
        "spot checks (batches of {batch}, {spots} spots): {:.1} % flagged, unflagged off by > 1 px {:.1} %, > 3 px {:.1} %",
        100.0 * (1.0 - kept.len() as f64 / spotted.len() as f64),
        100.0 * share(1.0),
        100.0 * share(3.0)
    );
}

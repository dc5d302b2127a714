//! How well the trust checks see wrong rays, and what fallback then gives:
//! every pixel ray of a view (one sample per pixel) is marched with the
//! fields alone and traced classically. Printed: what each check flags and
//! how many of the rays more than a pixel off it catches; then, for the
//! checks without spots and the image-tile spot checks at several settings,
//! the flagged share, the share of UNFLAGGED rays whose exit is more than
//! 1 / 3 / 10 px off, and the PSNR of the image with fallback (flagged rays
//! classical) against a converged classical reference (adaptive, tolerance
//! 1e-10) in the columns of `bench-neural` (disk + sky, sky only, disk
//! only). The spot checks run in the full sampler's batches. The spot checks
//! by camera direction that the tiles replaced are benchmarked in
//! benchmarks/neural_trust.md (their row, and the commit that ran it).
//! Trains the fields first when given a preset instead of a file (and saves
//! them to OUT when given); the environment's FIELD_OVERRIDES (a JSON object
//! of FieldConfig keys) then changes the preset.
//!
//!   cargo run --release -p gravlensx-neural --example flow_check -- SCENE.json (FIELDS.glxfields | PRESET [OUT]) [W H]

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{ClassicalShader, Pass, RaySample, RayShader};
use gravlensx_core::scene::Scene;
use gravlensx_core::shader::{LensShader, RayRecord};
use gravlensx_core::trace::{Method, RayStatus, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::shader::{Flag, NeuralOptions, NeuralShader, SPOT_CORRECT};
use gravlensx_neural::train::Monitor;
use gravlensx_neural::trust::TrustSettings;
use gravlensx_neural::Fields;
use rayon::prelude::*;

mod common;

type Traced = (RayRecord, Option<Flag>, f64);

const BATCH: usize = 16384;

fn main() {
    let (args, scene) = common::args_and_scene("flow_check SCENE.json (FIELDS.glxfields | PRESET [OUT]) [W H]");
    let mut rest = &args[3..];
    let fields = match Preset::parse(&args[2]) {
        Some(p) => {
            let t = std::time::Instant::now();
            let mut cfg = serde_json::to_value(FieldConfig::preset(p)).expect("config");
            if let Ok(o) = std::env::var("FIELD_OVERRIDES") {
                let o: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&o).expect("FIELD_OVERRIDES: a JSON object");
                cfg.as_object_mut().expect("config").extend(o);
            }
            let cfg: FieldConfig = serde_json::from_value(cfg).expect("FIELD_OVERRIDES: FieldConfig keys");
            let f = Fields::train(&scene, cfg, tch::Device::Cpu, &Monitor::default()).expect("training");
            eprintln!("trained {} in {:.1} s", args[2], t.elapsed().as_secs_f64());
            if let Some(out) = rest.first().filter(|s| s.parse::<usize>().is_err()) {
                f.save(std::path::Path::new(out)).expect("save");
                rest = &rest[1..];
            }
            f
        }
        None => Fields::load(std::path::Path::new(&args[2]), tch::Device::Cpu).expect("fields"),
    };
    let w: usize = rest.first().and_then(|s| s.parse().ok()).unwrap_or(320);
    let h: usize = rest.get(1).and_then(|s| s.parse().ok()).unwrap_or(180);
    let c = scene.camera.clone().expect("the scene's camera");
    let vfov = 60f64.to_radians();
    let cam = Camera::pinhole_vfov(c.position, c.rotation, vfov, w, h, (0.0, 0.0));
    let pixel = vfov / h as f64;
    let passes = [Pass::Combined, Pass::Sky, Pass::Disk];
    let adaptive = TraceSettings::new(Method::Adaptive);
    let opts =
        |trust: TrustSettings| NeuralOptions { fallback: true, trust, classical: adaptive, batch_rays: BATCH, segment_samples: None };
    let dirs: Vec<DVec3> = (0..h).flat_map(|r| (0..w).map(move |c| (c, r))).map(|(c, r)| cam.pixel_direction(c, r)).collect();

    let t = std::time::Instant::now();
    let sh = NeuralShader::new(&fields, &scene, &cam, &passes, opts(TrustSettings { flow_tolerance: f64::INFINITY, ..Default::default() }));
    let traced: Vec<Traced> = dirs.par_chunks(1024).flat_map_iter(|d| sh.trace(d)).collect();
    eprintln!("marched {} rays in {:.2} s (both threads)", dirs.len(), t.elapsed().as_secs_f64());
    let t = std::time::Instant::now();
    let classical = ClassicalShader::new(&scene, &cam, &passes, adaptive);
    let records: Vec<RayRecord> = dirs.par_chunks(256).flat_map_iter(|d| classical.lens_records(d)).collect();
    let fallback: Vec<RaySample> = dirs.par_chunks(256).flat_map_iter(|d| classical.shade_rays(d)).collect();
    let converged = ClassicalShader::new(&scene, &cam, &passes, TraceSettings { tolerance: 1e-10, ..adaptive });
    let reference: Vec<RaySample> = dirs.par_chunks(256).flat_map_iter(|d| converged.shade_rays(d)).collect();
    let neural: Vec<RaySample> = traced.iter().map(|t| classical.shading.shade_record(&t.0, None, &[], 1.0)).collect();
    eprintln!("classical records, fallback and reference in {:.2} s", t.elapsed().as_secs_f64());
    let errors: Vec<f64> = traced.iter().zip(&records).map(|(t, r)| exit_error(&scene, &t.0, r)).collect();
    let m = Measure { errors: &errors, pixel, neural: &neural, fallback: &fallback, reference: &reference };

    println!("{w}×{h}, pixel {pixel:.5} rad, {} rays, sampler batches of {} rows", dirs.len(), BATCH.div_ceil(w));
    let all: Vec<Option<Flag>> = vec![None; dirs.len()];
    println!("fields alone: {}; classical (adaptive, default tolerance) alone: {}", m.row(&all, 0).1, m.psnr_of(&vec![true; dirs.len()]));

    // What each check flags (first failed; the flow check at the default).
    let d = TrustSettings::default();
    let base: Vec<Option<Flag>> = traced.iter().map(|t| t.1.or((t.2 > d.flow_tolerance).then_some(Flag::Flow))).collect();
    let (delivered, _) = spot(&fields, &scene, &cam, &passes, d, &dirs, &traced, &base, &records, w, SPOT_CORRECT);
    let spotted: Vec<Option<Flag>> = delivered.iter().map(|t| t.1).collect();
    println!(
        "\nper check, defaults (spot tolerance {} px, spacing {} px, flow {} rad):",
        d.spot_tolerance, d.spot_spacing, d.flow_tolerance
    );
    println!("| check | flagged | of them > 1 px off |");
    println!("|---|---|---|");
    let wrong = errors.iter().filter(|&&e| e > pixel).count();
    for f in [Flag::Conservation, Flag::Speed, Flag::Critical, Flag::Budget, Flag::Flow, Flag::Spot] {
        let hit: Vec<usize> = (0..dirs.len()).filter(|&i| spotted[i] == Some(f)).collect();
        let caught = hit.iter().filter(|&&i| errors[i] > pixel).count();
        println!("| {f:?} | {:.1} % | {caught} of {wrong} |", 100.0 * hit.len() as f64 / dirs.len() as f64);
    }
    let left = (0..dirs.len()).filter(|&i| spotted[i].is_none() && exit_error(&scene, &delivered[i].0, &records[i]) > pixel).count();
    println!(
        "| none (kept; delivered exits) | {:.1} % | {left} of {wrong} |",
        100.0 * spotted.iter().filter(|f| f.is_none()).count() as f64 / dirs.len() as f64
    );

    println!("\n| checks | spots | flagged | unflagged > 1 px | > 3 px | > 10 px | PSNR disk + sky / sky / disk (dB) |");
    println!("|---|---|---|---|---|---|---|");
    let flows = |tol: f64| -> Vec<Option<Flag>> { traced.iter().map(|t| t.1.or((t.2 > tol).then_some(Flag::Flow))).collect() };
    m.print("no flow, no spots", &flows(f64::INFINITY), 0);
    let row = |label: &str, s: TrustSettings, traced: &[Traced], correct: bool| {
        let flags: Vec<Option<Flag>> = traced.iter().map(|t| t.1.or((t.2 > s.flow_tolerance).then_some(Flag::Flow))).collect();
        let (t, n) = spot(&fields, &scene, &cam, &passes, s, &dirs, traced, &flags, &records, w, correct);
        let flags: Vec<Option<Flag>> = t.iter().map(|t| t.1).collect();
        // The delivered exits (corrected ones too): errors and colours again.
        let errors: Vec<f64> = t.iter().zip(&records).map(|(t, r)| exit_error(&scene, &t.0, r)).collect();
        let neural: Vec<RaySample> = t.iter().map(|t| classical.shading.shade_record(&t.0, None, &[], 1.0)).collect();
        Measure { errors: &errors, neural: &neural, ..m }.print(label, &flags, n);
    };
    row("defaults, uncorrected", d, &traced, false);
    row("defaults", d, &traced, true);
    for inv in [d.invariant_tolerance, f64::INFINITY] {
        let retraced: Vec<Traced>;
        let tr = if inv == d.invariant_tolerance {
            &traced
        } else {
            let s = TrustSettings { invariant_tolerance: inv, flow_tolerance: f64::INFINITY, ..d };
            let sh = NeuralShader::new(&fields, &scene, &cam, &passes, opts(s));
            retraced = dirs.par_chunks(1024).flat_map_iter(|d| sh.trace(d)).collect();
            &retraced
        };
        for flow in [f64::INFINITY, d.flow_tolerance, 0.05] {
            for spacing in [4.0, 3.0] {
                for tol in [0.5, 1.0, 2.0] {
                    let s =
                        TrustSettings { invariant_tolerance: inv, flow_tolerance: flow, spot_spacing: spacing, spot_tolerance: tol, ..d };
                    row(&format!("invariant {inv}, flow {flow} rad, tiles {spacing} px, spot tol {tol} px"), s, tr, true);
                }
            }
        }
    }
}

/// The image-tile spot checks as the full sampler runs them: in batches of
/// whole rows, on the rays `flags` trusts, with the classical records known.
#[allow(clippy::too_many_arguments)]
fn spot(
    fields: &Fields,
    scene: &Scene,
    cam: &Camera,
    passes: &[Pass],
    trust: TrustSettings,
    dirs: &[DVec3],
    traced: &[Traced],
    flags: &[Option<Flag>],
    records: &[RayRecord],
    w: usize,
    correct: bool,
) -> (Vec<Traced>, usize) {
    let sh = NeuralShader::new(
        fields,
        scene,
        cam,
        passes,
        NeuralOptions { fallback: true, trust, classical: TraceSettings::new(Method::Adaptive), batch_rays: BATCH, segment_samples: None },
    );
    let mut t: Vec<Traced> = traced.iter().zip(flags).map(|(t, &f)| (t.0.clone(), f, t.2)).collect();
    let rows = BATCH.div_ceil(w) * w;
    let mut n = 0;
    for (k, chunk) in t.chunks_mut(rows).enumerate() {
        let off = k * rows;
        n += sh.spot_check_with(
            &dirs[off..off + chunk.len()],
            chunk,
            |ids| ids.iter().map(|&i| records[off + i].clone()).collect(),
            correct,
        );
    }
    (t, n)
}

/// Each neural exit's angle from the classical one on the sky (π: another status).
fn exit_error(scene: &Scene, a: &RayRecord, b: &RayRecord) -> f64 {
    match (a.status, b.status) {
        (RayStatus::Sky, RayStatus::Sky) => (a.exit_point - scene.sky.center).angle_between(b.exit_point - scene.sky.center),
        (RayStatus::Captured, RayStatus::Captured) => 0.0,
        _ => std::f64::consts::PI,
    }
}

#[derive(Clone, Copy)]
struct Measure<'a> {
    errors: &'a [f64],
    pixel: f64,
    neural: &'a [RaySample],
    fallback: &'a [RaySample],
    reference: &'a [RaySample],
}

impl Measure<'_> {
    /// PSNR (peak 1, clipped) of the image whose pixel i is the classical
    /// fallback where `classical[i]`, the neural one elsewhere, per column.
    fn psnr_of(&self, classical: &[bool]) -> String {
        let cols: [fn(&RaySample) -> [f32; 3]; 3] = [|s| s.rgb, |s| s.sky, |s| s.disk];
        let db: Vec<String> = cols
            .iter()
            .map(|col| {
                let mut se = 0.0;
                for (i, &fb) in classical.iter().enumerate() {
                    let (a, b) = (col(if fb { &self.fallback[i] } else { &self.neural[i] }), col(&self.reference[i]));
                    for (x, y) in a.iter().zip(b) {
                        let d = x.clamp(0.0, 1.0) as f64 - y.clamp(0.0, 1.0) as f64;
                        se += d * d;
                    }
                }
                let mse = se / (3 * classical.len()) as f64;
                format!("{:.2}", if mse > 0.0 { -10.0 * mse.log10() } else { f64::INFINITY })
            })
            .collect();
        db.join(" / ")
    }

    /// (flagged share, "PSNR" cells) and the table's row for `flags`.
    fn row(&self, flags: &[Option<Flag>], spots: usize) -> (String, String) {
        let kept: Vec<f64> = flags.iter().zip(self.errors).filter(|(f, _)| f.is_none()).map(|(_, &e)| e).collect();
        let share = |k: f64| 100.0 * kept.iter().filter(|&&e| e > k * self.pixel).count() as f64 / kept.len().max(1) as f64;
        let flagged = 100.0 * (1.0 - kept.len() as f64 / flags.len() as f64);
        let psnr = self.psnr_of(&flags.iter().map(|f| f.is_some()).collect::<Vec<_>>());
        (
            format!(
                "{:.1} % | {flagged:.1} % | {:.2} % | {:.2} % | {:.2} % | {psnr}",
                100.0 * spots as f64 / flags.len() as f64,
                share(1.0),
                share(3.0),
                share(10.0)
            ),
            psnr,
        )
    }

    fn print(&self, label: &str, flags: &[Option<Flag>], spots: usize) {
        println!("| {label} | {} |", self.row(flags, spots).0);
    }
}

//! Wall-clock speed of a full render (all passes, one sample per pixel) of a
//! scene file, as the CLI renders it:
//!
//!   cargo run --release -p gravlensx-core --example render_speed -- \
//!       examples/two_black_holes.json 320 180 [adaptive|euler|rk4] \
//!       [--tolerance T] [--scalar] [--map [--point-sampled] [--cell C]] [--save FILE]
//!       [--reference FILE] [--repeat N]
//!
//! Prints rays/s and evaluations per ray (`--map`: the default lensing map
//! instead of every ray; `--point-sampled`: its `MapSettings::point_sampled`,
//! `--cell C`: its coarse lattice's spacing), and a checksum of the combined
//! image so two builds can be compared. `--scalar` traces one ray at a time
//! instead of four in lockstep; `--save` writes the combined pass's RGB as raw
//! little-endian f32, and `--reference` reads such a file (a converged
//! render) and prints the PSNR against it (RGB clipped to [0, 1], peak 1, as
//! `gravlensx bench` computes it). `--repeat N` renders N times and reports
//! the fastest. It also prints the thread-seconds of each stage
//! (`RenderStats::stages`).

use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::{render, MapSettings, Method, Pass, Progress, RenderOptions, Sampling, Stage, TraceSettings};

mod common;
use common::Args;

fn main() {
    let args = Args::from_env(&["--tolerance", "--save", "--reference", "--repeat", "--cell"]);
    let (path, scene, camera) = args.scene((320, 180));
    let (width, height) = (camera.width, camera.height);
    let method = Method::parse(args.positional().get(3).copied().unwrap_or("adaptive")).expect("method");
    let mut trace = TraceSettings::new(method);
    trace.tolerance = args.parsed("--tolerance", trace.tolerance);
    trace.lockstep = !args.has("--scalar");
    let mut opts = RenderOptions::full(Pass::ALL.to_vec(), 1);
    if args.has("--map") {
        let map = if args.has("--point-sampled") { MapSettings::point_sampled() } else { MapSettings::default() };
        opts.sampling = Sampling::Map(MapSettings { cell: args.parsed("--cell", map.cell), ..map });
    }
    let repeat: usize = args.parsed("--repeat", 1);
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeat {
        let t0 = std::time::Instant::now();
        let shader = ClassicalShader::new(&scene, &camera, &opts.passes, trace);
        let mut images = Images::new(camera.width, camera.height, &opts.passes);
        let stats = render(&shader, &camera, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
        best = best.min(t0.elapsed().as_secs_f64());
        out = Some((images.passes, stats));
    }
    let (images, stats) = out.expect("one render");
    let combined = &images.iter().find(|(p, _)| *p == Pass::Combined).expect("combined pass").1;
    let checksum: f64 = combined.data.iter().map(|&v| v as f64).sum();
    let rgb: Vec<f32> = combined.data.chunks(combined.channels).flat_map(|px| px[..3].to_vec()).collect();
    if let Some(file) = args.flag("--save") {
        std::fs::write(file, rgb.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).expect("save");
    }
    let psnr = args.flag("--reference").map(|file| {
        let bytes = std::fs::read(file).expect("reference file");
        let reference: Vec<f32> = bytes.chunks(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        assert_eq!(reference.len(), rgb.len(), "reference size");
        let mse = rgb.iter().zip(&reference).map(|(&a, &b)| ((a.clamp(0.0, 1.0) - b.clamp(0.0, 1.0)) as f64).powi(2)).sum::<f64>()
            / rgb.len() as f64;
        if mse == 0.0 {
            f64::INFINITY
        } else {
            -10.0 * mse.log10()
        }
    });
    println!(
        "{} {}x{} {} tol {:e}{}{}: {:.3} s, {:.0} rays/s, {:.1} evaluations/ray, combined sum {:.6}{}",
        path,
        width,
        height,
        method.name(),
        trace.tolerance,
        if trace.lockstep { "" } else { " scalar" },
        if matches!(opts.sampling, Sampling::Map(_)) { " map" } else { "" },
        best,
        stats.rays as f64 / best,
        stats.evaluations as f64 / stats.rays as f64,
        checksum,
        psnr.map_or(String::new(), |p| format!(", PSNR {p:.2} dB"))
    );
    let stages: Vec<String> = Stage::ALL.iter().map(|st| format!("{} {:.3}", st.name(), stats.stages[*st as usize])).collect();
    println!("thread-seconds by stage: {}", stages.join(", "));
}

//! Wall-clock speed of a full render (all passes, one sample per pixel) of a
//! scene file, as the CLI renders it:
//!
//!   cargo run --release -p gravlensx-core --example render_speed -- \
//!       examples/two_black_holes.json 320 180 [adaptive|euler|rk4]
//!
//! Prints rays/s and evaluations per ray, and a checksum of the combined
//! image so two builds can be compared.

use gravlensx_core::render::Progress;
use gravlensx_core::{parse_camera, parse_scene, render, Method, Pass, RenderOptions, TraceSettings};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).map_or("examples/two_black_holes.json", |s| s.as_str());
    let width: u64 = args.get(2).map_or(320, |s| s.parse().expect("width"));
    let height: u64 = args.get(3).map_or(180, |s| s.parse().expect("height"));
    let method = Method::parse(args.get(4).map_or("adaptive", |s| s.as_str())).expect("method");
    let text = std::fs::read_to_string(path).expect("scene file");
    let mut json: serde_json::Value = serde_json::from_str(&text).expect("scene JSON");
    json["camera"]["width"] = width.into();
    json["camera"]["height"] = height.into();
    let base = std::path::Path::new(path).parent();
    let scene = parse_scene(&json.to_string(), base).expect("scene");
    let camera = parse_camera(&json["camera"].to_string()).expect("camera");
    let opts = RenderOptions::full(TraceSettings::new(method), Pass::ALL.to_vec(), 1);
    let t0 = std::time::Instant::now();
    let (images, stats) = render(&scene, &camera, &opts, &Progress::default()).expect("render");
    let secs = t0.elapsed().as_secs_f64();
    let combined = &images.iter().find(|(p, _)| *p == Pass::Combined).expect("combined pass").1;
    let checksum: f64 = combined.data.iter().map(|&v| v as f64).sum();
    println!(
        "{} {}x{} {}: {:.3} s, {:.0} rays/s, {:.1} evaluations/ray, combined sum {:.6}",
        path,
        width,
        height,
        method.name(),
        secs,
        stats.rays as f64 / secs,
        stats.evaluations as f64 / stats.rays as f64,
        checksum
    );
}

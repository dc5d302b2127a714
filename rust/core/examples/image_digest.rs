//! A digest of renders, to show that a refactor changes no bit of an image:
//!
//!   cargo run --release -p gravlensx-core --example image_digest -- [examples/two_black_holes.json] [--quick]
//!
//! Renders the scene with every pass, one sample per pixel, as `gravlensx
//! render` does by default (adaptive at the default tolerance, the default
//! lensing map) at 1920×1080, then smaller renders that cover the other
//! paths (every ray traced, four rays in lockstep and one by one; RK4;
//! Euler; the map with 2×2 samples). Prints one line per render: an FNV-1a
//! hash of every pass's f32 bits (in pass order, with its name) and of the
//! counters of `RenderStats` (all but the seconds and the surface hits).
//! The `object` pass is not hashed: the scene has no geometry, so it is −1
//! everywhere (checked), and the digests stay comparable with those from
//! before there was geometry. `--quick` skips the 1920×1080 render.

use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::{parse_camera, parse_scene, render, MapSettings, Method, Pass, Progress, RenderOptions, Sampling, TraceSettings};

/// FNV-1a, 64 bits.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args.iter().find(|a| !a.starts_with("--")).map_or("examples/two_black_holes.json", |s| s.as_str());
    let quick = args.iter().any(|a| a == "--quick");
    let text = std::fs::read_to_string(path).expect("scene file");
    let json: serde_json::Value = serde_json::from_str(&text).expect("scene JSON");
    let base = std::path::Path::new(path).parent();
    let scene = parse_scene(&text, base).expect("scene");

    let adaptive = TraceSettings::new(Method::Adaptive);
    let scalar = TraceSettings { lockstep: false, ..adaptive };
    let map = Sampling::Map(MapSettings::default());
    let runs: [(&str, usize, usize, TraceSettings, Sampling, u32); 6] = [
        ("map 1920x1080 (default)", 1920, 1080, adaptive, map, 1),
        ("full 240x135 adaptive", 240, 135, adaptive, Sampling::Full, 1),
        ("full 240x135 adaptive scalar", 240, 135, scalar, Sampling::Full, 1),
        ("full 96x54 rk4", 96, 54, TraceSettings::new(Method::Rk4), Sampling::Full, 1),
        ("full 48x27 euler", 48, 27, TraceSettings::new(Method::Euler), Sampling::Full, 1),
        ("map 320x180 samples 2", 320, 180, adaptive, map, 2),
    ];
    let mut all = Fnv::new();
    for (name, width, height, trace, sampling, samples) in runs {
        if quick && width == 1920 {
            continue;
        }
        let mut cam = json["camera"].clone();
        cam["width"] = width.into();
        cam["height"] = height.into();
        let camera = parse_camera(&cam.to_string()).expect("camera");
        let opts = RenderOptions { passes: Pass::ALL.to_vec(), samples, sampling };
        let t0 = std::time::Instant::now();
        let shader = ClassicalShader::new(&scene, &camera, &opts.passes, trace);
        let mut images = Images::new(camera.width, camera.height, &opts.passes);
        let stats = render(&shader, &camera, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
        let seconds = t0.elapsed().as_secs_f64();
        let mut h = Fnv::new();
        for (pass, image) in &images.passes {
            if *pass == Pass::Object {
                assert!(image.data.iter().all(|&v| v == -1.0), "no geometry, no object");
                assert_eq!(stats.hits, 0);
                continue;
            }
            h.bytes(pass.name().as_bytes());
            for v in &image.data {
                h.bytes(&v.to_bits().to_le_bytes());
            }
        }
        let counters = [
            stats.rays,
            stats.traced,
            stats.shadow_filled,
            stats.escaped,
            stats.captured,
            stats.failed,
            stats.steps,
            stats.evaluations,
            stats.max_steps,
        ];
        for c in counters {
            h.bytes(&c.to_le_bytes());
        }
        all.bytes(&h.0.to_le_bytes());
        println!("{name}: {:016x} (counters {counters:?}, {seconds:.2} s)", h.0);
    }
    println!("all: {:016x}", all.0);
}

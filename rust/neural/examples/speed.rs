//! Where a neural render's time goes, beside the classical tracer, in one
//! process: adaptive full and map, then neural full and map with and without
//! fallback; per render the wall time, its ratio to the adaptive full render,
//! the network's share (tch, lock wait apart), the marching around it, the
//! fallback and the spot checks, network samples and FLOP per ray, and the
//! network's achieved rate against a measured f32 matmul rate of this machine
//! (the FLOP bound of the render). Trains the fields first when given a
//! preset instead of a file. Markdown on stdout. With SPEED_DUMP=DIR set,
//! each render's combined pass is written there as raw little-endian f32
//! (to compare two builds' images bit for bit).
//!
//!   cargo run --release -p gravlensx-neural --example speed -- SCENE.json (FIELDS.glxfields | PRESET[:sized]) [W H] [REPS]

use std::sync::atomic::Ordering;
use std::time::Instant;

use gravlensx_core::camera::Camera;
use gravlensx_core::render::{render, ClassicalShader, Image, Images, LensShader, Pass, Progress, RenderOptions};
use gravlensx_core::sampler::{MapSettings, Sampling};
use gravlensx_core::trace::{Method, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::Backend;
use gravlensx_neural::kernels::{softplus_all, Dense, Epilogue, Kernels};
use gravlensx_neural::layout::Region;
use gravlensx_neural::shader::{NeuralCounts, NeuralOptions, NeuralShader};
use gravlensx_neural::train::Monitor;
use gravlensx_neural::trust::TrustSettings;
use gravlensx_neural::Fields;
use tch::{Device, Kind, Tensor};

mod common;

const PASSES: [Pass; 4] = [Pass::Combined, Pass::Sky, Pass::Disk, Pass::Status];

/// f32 matmul rate (GFLOP/s) of (m × k)·(k × n) on the CPU with tch's current threads.
fn matmul_rate(m: i64, k: i64, n: i64) -> f64 {
    let a = Tensor::randn([m, k], (Kind::Float, Device::Cpu));
    let b = Tensor::randn([k, n], (Kind::Float, Device::Cpu));
    let _ = a.matmul(&b);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        let c = a.matmul(&b);
        let _ = c.sum(Kind::Float).double_value(&[]);
        best = best.min(t.elapsed().as_secs_f64());
    }
    2.0 * (m * k * n) as f64 / best * 1e-9
}

struct Row {
    label: String,
    wall: f64,
    traced: u64,
    image: Image,
    neural: Option<Counts>,
}

/// The counters of a neural render (seconds summed over threads).
struct Counts {
    rays: u64,
    flagged: u64,
    spots: u64,
    direct: u64,
    samples: u64,
    calls: u64,
    rows: u64,
    flop: f64,
    network: f64,
    wait: f64,
    march: f64,
    fallback: f64,
    spot: f64,
}

fn counts(c: &NeuralCounts) -> Counts {
    let g = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    let s = |a: &std::sync::atomic::AtomicU64| g(a) as f64 * 1e-9;
    Counts {
        rays: g(&c.rays),
        flagged: g(&c.flagged),
        spots: g(&c.spot_checks),
        direct: g(&c.direct),
        samples: g(&c.network_samples),
        calls: g(&c.network_calls),
        rows: g(&c.network_rows),
        flop: g(&c.network_flop) as f64,
        network: s(&c.network_ns),
        wait: s(&c.network_wait_ns),
        march: s(&c.march_ns),
        fallback: s(&c.fallback_ns),
        spot: s(&c.spot_ns),
    }
}

/// Render `PASSES` with one sample per pixel: the first pass, and the rays traced.
fn first_pass(shader: &dyn LensShader, cam: &Camera, sampling: Sampling) -> (Image, u64) {
    let opts = RenderOptions { passes: PASSES.to_vec(), samples: 1, sampling };
    let mut images = Images::new(cam.width, cam.height, &opts.passes);
    let stats = render(shader, cam, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
    (images.passes.remove(0).1, stats.traced)
}

fn max_abs_diff(a: &Image, b: &Image) -> f64 {
    a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs() as f64).fold(0.0, f64::max)
}

fn main() {
    let (args, scene) = common::args_and_scene("speed SCENE.json (FIELDS.glxfields | PRESET) [W H] [REPS]");
    // PRESET:sized trains a preset's networks on 64 rays for one epoch: their
    // sizes, for timing the network alone, not their accuracy.
    let (preset, sized) = args[2].split_once(':').map_or((args[2].as_str(), false), |(p, s)| (p, s == "sized"));
    let fields = match Preset::parse(preset) {
        Some(p) => {
            let t = Instant::now();
            let mut cfg = FieldConfig::preset(p);
            if sized {
                for n in [&mut cfg.near, &mut cfg.far] {
                    n.rays = 64;
                    n.epochs = 1;
                }
            }
            let f = Fields::train(&scene, cfg, Device::Cpu, &Monitor::default()).expect("training");
            eprintln!("trained {} in {:.1} s", args[2], t.elapsed().as_secs_f64());
            f
        }
        None => Fields::load(std::path::Path::new(&args[2]), Device::Cpu).expect("fields"),
    };
    let w: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(320);
    let h: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(180);
    let reps: usize = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(1).max(1);
    // Which network code to time: SPEED_BACKENDS=tch,tch1,host (default
    // tch,host; tch1 is tch with one intra-op thread).
    let tch_threads = tch::get_num_threads();
    let backends: Vec<(Backend, i32, &str)> = std::env::var("SPEED_BACKENDS")
        .unwrap_or_else(|_| "tch,host".into())
        .split(',')
        .filter_map(|s| match s.trim() {
            "tch" => Some((Backend::Torch, tch_threads, "tch")),
            "tch1" => Some((Backend::Torch, 1, "tch, 1 thread")),
            "host" => Some((Backend::Host, tch_threads, "host")),
            _ => None,
        })
        .collect();
    let c = scene.camera.clone().expect("the scene's camera");
    let cam = Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), w, h, (0.0, 0.0));
    let adaptive = TraceSettings::new(Method::Adaptive);
    let full = Sampling::Full;
    let map = Sampling::Map(MapSettings::default());

    let threads = (rayon::current_num_threads(), tch::get_num_threads());
    let big = matmul_rate(2048, 2048, 2048);
    let cfg = &fields.config;
    let shaped = matmul_rate(65536, cfg.near.width as i64, cfg.near.width as i64);
    tch::set_num_threads(1);
    let shaped1 = matmul_rate(65536, cfg.near.width as i64, cfg.near.width as i64);
    tch::set_num_threads(threads.1);

    // The host path's kernels on one thread, per kernel set: a block's
    // hidden layer alone, with its softplus fused, and softplus alone.
    let (bm, bw) = (256usize, cfg.near.width);
    let layer = Dense::new(vec![0.01f32; bw * bw], vec![0.0; bw], bw, bw);
    let xa: Vec<f32> = (0..bm * layer.stride()).map(|i| (i % 97) as f32 * 0.1 - 5.0).collect();
    let mut ya = vec![0f32; bm * layer.stride()];
    let per_call = |f: &mut dyn FnMut()| {
        let t = Instant::now();
        let mut reps = 0;
        while t.elapsed().as_secs_f64() < 0.3 {
            f();
            reps += 1;
        }
        t.elapsed().as_secs_f64() / reps as f64
    };
    let layer_flop = 2.0 * (bm * bw * bw) as f64;
    let kernel_rates: Vec<(Kernels, f64, f64, f64)> = Kernels::available()
        .into_iter()
        .map(|k| {
            let linear = per_call(&mut || layer.apply(k, &xa, layer.stride(), &mut ya, bm, Epilogue::Linear));
            let fused = per_call(&mut || layer.apply(k, &xa, layer.stride(), &mut ya, bm, Epilogue::Softplus));
            let soft = per_call(&mut || {
                ya.copy_from_slice(&xa);
                softplus_all(k, &mut ya);
            });
            (k, layer_flop / linear * 1e-9, layer_flop / fused * 1e-9, soft / ya.len() as f64 * 1e9)
        })
        .collect();

    // One network call of a coarse pass's shape alone, per backend and region.
    let mut calls = Vec::new();
    for region in fields.layout.regions() {
        let c = match region {
            Region::Near(k) => fields.layout.center(k),
            Region::Far => glam::DVec3::ZERO,
        };
        let n = 4096;
        let k = cfg.coarse_samples;
        let starts: Vec<[f32; 6]> = (0..n)
            .map(|i| {
                let a = i as f64 * 0.37;
                let p = c + glam::DVec3::new(12.0 * a.cos(), 9.0 * (1.3 * a).sin(), 4.0 * (0.7 * a).cos());
                let d = glam::DVec3::new((0.5 * a).sin(), -(0.9 * a).cos(), 0.3).normalize();
                [p.x as f32, p.y as f32, p.z as f32, d.x as f32, d.y as f32, d.z as f32]
            })
            .collect();
        let taus: Vec<f32> = (0..n * k).map(|i| 0.5 + (i % k) as f32 * 2.0).collect();
        for &(b, threads, name) in &backends {
            fields.set_backend(b);
            tch::set_num_threads(threads);
            let _ = fields.positions(region, &starts, &taus, k);
            let t = Instant::now();
            for _ in 0..3 {
                let _ = fields.positions(region, &starts, &taus, k);
            }
            let secs = t.elapsed().as_secs_f64() / 3.0;
            calls.push((region, name, n, k, secs, fields.flop(region, n, n * k) / secs * 1e-9));
        }
    }

    let mut rows: Vec<Row> = Vec::new();
    for rep in 0..reps {
        let mut run = |label: &str, f: &dyn Fn() -> (Image, u64, Option<Counts>)| {
            let t = Instant::now();
            let (image, traced, neural) = f();
            let wall = t.elapsed().as_secs_f64();
            eprintln!("{label}: {wall:.2} s");
            match rows.iter_mut().find(|r| r.label == label) {
                Some(r) if r.wall <= wall => {}
                Some(r) => *r = Row { label: label.into(), wall, traced, image, neural },
                None => rows.push(Row { label: label.into(), wall, traced, image, neural }),
            }
        };
        let classical = ClassicalShader::new(&scene, &cam, &PASSES, adaptive);
        run("adaptive full", &|| {
            let (im, traced) = first_pass(&classical, &cam, full);
            (im, traced, None)
        });
        run("adaptive map", &|| {
            let (im, traced) = first_pass(&classical, &cam, map);
            (im, traced, None)
        });
        for (backend, fallback, sampling) in
            backends.iter().flat_map(|&b| [(b, false, "full"), (b, true, "full"), (b, false, "map"), (b, true, "map")])
        {
            let (backend, threads, name) = backend;
            let label = format!("neural {sampling}{} ({name})", if fallback { " + fallback" } else { "" });
            fields.set_backend(backend);
            tch::set_num_threads(threads);
            run(&label, &|| {
                let opts = NeuralOptions {
                    fallback,
                    trust: TrustSettings::default(),
                    classical: adaptive,
                    batch_rays: 16384,
                    segment_samples: None,
                };
                let sh = NeuralShader::new(&fields, &scene, &cam, &PASSES, opts);
                let (im, traced) = first_pass(&sh, &cam, if sampling == "full" { full } else { map });
                (im, traced, Some(counts(&sh.counts)))
            });
        }
        eprintln!("rep {} done", rep + 1);
    }

    let full = rows[0].wall;
    println!(
        "{w}×{h}, {} passes, fields preset `{}` (near {}×{} blocks, far {}×{}, {} frequencies), best of {reps}",
        PASSES.len(),
        cfg.preset,
        cfg.near.width,
        cfg.near.blocks,
        cfg.far.width,
        cfg.far.blocks,
        cfg.frequencies
    );
    println!("threads: rayon {}, tch {}", threads.0, threads.1);
    println!(
        "f32 matmul (tch, {} threads): 2048³ {big:.1} GFLOP/s; 65536×{w0}·{w0}×{w0} (a hidden layer's shape) {shaped:.1} GFLOP/s, {shaped1:.1} on 1 thread\n",
        threads.1,
        w0 = cfg.near.width
    );
    println!("Host kernels, 1 thread, a {bm}×{bw}·{bw}×{bw} layer (this process uses {:?}):\n", Kernels::detect());
    println!("| kernels | layer GFLOP/s | layer + softplus GFLOP/s | softplus ns / element |");
    println!("|---|---|---|---|");
    for (k, linear, fused, soft) in &kernel_rates {
        println!("| {k:?} | {linear:.1} | {fused:.1} | {soft:.2} |");
    }
    println!();
    println!(
        "One network call alone ({} rays × {} samples, the coarse pass's shape; one caller):\n",
        calls.first().map_or(0, |c| c.2),
        cfg.coarse_samples
    );
    println!("| region | backend | ms / call | µs / sample | GFLOP/s |");
    println!("|---|---|---|---|---|");
    for (region, b, n, k, secs, rate) in &calls {
        println!("| {region:?} | {b} | {:.1} | {:.3} | {rate:.1} |", secs * 1e3, secs / (n * k) as f64 * 1e6);
    }
    println!();
    println!("| render | wall s | × adaptive full | rays marched | flagged | spots | direct | network samples / ray | rows / call | network s | lock wait s | march − network s | fallback s | spot s | MFLOP / ray | network GFLOP/s | FLOP bound s |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        match &r.neural {
            None => println!("| {} | {:.2} | {:.2} | {} | | | | | | | | | | | | | |", r.label, r.wall, r.wall / full, r.traced),
            Some(n) => println!(
                "| {} | {:.2} | {:.2} | {} | {:.1} % | {} | {} | {:.1} | {:.0} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {:.2} |",
                r.label,
                r.wall,
                r.wall / full,
                n.rays,
                100.0 * n.flagged as f64 / n.rays.max(1) as f64,
                n.spots,
                n.direct,
                n.samples as f64 / n.rays.max(1) as f64,
                n.rows as f64 / n.calls.max(1) as f64,
                n.network,
                n.wait,
                n.march - n.network - n.wait,
                n.fallback,
                n.spot,
                n.flop / n.rays.max(1) as f64 * 1e-6,
                n.flop / n.network.max(1e-9) * 1e-9,
                n.flop / (big * 1e9),
            ),
        }
    }
    println!("\nSeconds other than wall are summed over threads. FLOP bound: the network FLOP at the 2048³ matmul rate.");
    if let Ok(dir) = std::env::var("SPEED_DUMP") {
        for r in &rows {
            let bytes: Vec<u8> = r.image.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            std::fs::write(std::path::Path::new(&dir).join(format!("{}.f32", r.label.replace(' ', "_"))), bytes).expect("dump");
        }
    }
    let image = |s: &str| rows.iter().find(|r| r.label == s).map(|r| &r.image);
    for (a, b) in [
        ("neural full (tch)", "neural full (host)"),
        ("neural full + fallback (tch)", "neural full + fallback (host)"),
        ("neural map + fallback (tch)", "neural map + fallback (host)"),
    ] {
        if let (Some(x), Some(y)) = (image(a), image(b)) {
            println!("Largest |Δ| of the combined pass, {a} vs {b}: {:.3e}", max_abs_diff(x, y));
        }
    }
}

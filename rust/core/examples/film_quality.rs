//! Picture quality around the photon rings, and what it costs, for the
//! lensing map point sampled (as before filtering), with its footprint
//! filters only, and with filters and refined samples (the default):
//!
//!   cargo run --release -p gravlensx-core --example film_quality -- \
//!       [scene.json] [width height] [--reference N] [--rounds R] [--whole]
//!
//! Each setting renders the scene (one sample per pixel) and again panned by
//! half a pixel; the rounds alternate between the settings, and each
//! reports its fastest. An N × N reference (default 8; 0: none, timings
//! only) is traced ray by ray in the annulus 12 px around each shadow
//! (`quality::ring_annulus`), and with `--whole` over the whole frame.
//! Prints time, traced rays, PSNR in the annulus (and the frame), and the
//! RMS change the pan makes in the annulus beside the reference's own.

use gravlensx_core::camera::Camera;
use gravlensx_core::quality::{combined_rgb, half_pixel_pan, masked_pixels, psnr, reference_pixels, ring_annulus, rms_change};
use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::{
    render, Image, MapSettings, Method, Pass, Progress, RenderOptions, RenderStats, Sampling, Scene, Stage, TraceSettings,
};

mod common;
use common::Args;

struct Frame {
    images: Vec<(Pass, Image)>,
    stats: RenderStats,
    seconds: f64,
}

fn render_frame(scene: &Scene, camera: &Camera, map: MapSettings) -> Frame {
    let opts = RenderOptions { passes: vec![Pass::Combined, Pass::Status], samples: 1, sampling: Sampling::Map(map) };
    let t0 = std::time::Instant::now();
    let shader = ClassicalShader::new(scene, camera, &opts.passes, opts.trace_settings(camera, TraceSettings::new(Method::Adaptive)));
    let mut images = Images::new(camera.width, camera.height, &opts.passes);
    let stats = render(&shader, camera, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
    Frame { images: images.passes, stats, seconds: t0.elapsed().as_secs_f64() }
}

fn pass(images: &[(Pass, Image)], p: Pass) -> &Image {
    &images.iter().find(|(q, _)| *q == p).expect("pass").1
}

fn main() {
    let args = Args::from_env(&["--reference", "--rounds"]);
    let (path, scene, camera) = args.scene((480, 270));
    let (width, height) = (camera.width, camera.height);
    let n: usize = args.parsed("--reference", 8);
    let rounds: usize = args.parsed("--rounds", 3);
    let panned = half_pixel_pan(&camera);

    let settings = [
        ("point sampled", MapSettings { filter: false, refine: 1, ..Default::default() }),
        ("filtered", MapSettings { refine: 1, ..Default::default() }),
        ("filtered + refined, tight", MapSettings { refine_slack: 1.0, ..Default::default() }),
        ("filtered + refined (default)", MapSettings::default()),
    ];
    let mut best: Vec<Option<(Frame, Frame)>> = settings.iter().map(|_| None).collect();
    for _ in 0..rounds.max(1) {
        for (k, (_, map)) in settings.iter().enumerate() {
            let frames = (render_frame(&scene, &camera, *map), render_frame(&scene, &panned, *map));
            if best[k].as_ref().is_none_or(|b| frames.0.seconds < b.0.seconds) {
                best[k] = Some(frames);
            }
        }
    }
    let best: Vec<(Frame, Frame)> = best.into_iter().map(|b| b.expect("one round")).collect();
    println!("{path} at {width}x{height}, 2 threads unless RAYON_NUM_THREADS says otherwise, fastest of {rounds} rounds");
    let base = best[0].0.seconds;
    if n == 0 {
        for ((name, _), (frame, _)) in settings.iter().zip(&best) {
            let st = &frame.stats;
            let stages: Vec<String> = Stage::ALL.iter().map(|s| format!("{} {:.2}", s.name(), st.stages[*s as usize])).collect();
            println!(
                "| {name} | {:.3} s | {:.2}x | {} rays traced | {} evaluations | {} |",
                frame.seconds,
                frame.seconds / base,
                st.traced,
                st.evaluations,
                stages.join(", ")
            );
        }
        return;
    }
    let mask = ring_annulus(pass(&best[3].0.images, Pass::Status), 12.0);
    let pixels = masked_pixels(&mask, camera.width);
    let all: Vec<(usize, usize)> = (0..camera.height).flat_map(|r| (0..camera.width).map(move |c| (c, r))).collect();
    let reference_of = |camera: &Camera, px: &[(usize, usize)]| {
        let shader = ClassicalShader::new(&scene, camera, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
        reference_pixels(&shader, camera, n, px, &Progress::default()).expect("reference")
    };
    let whole = args.has("--whole");
    let reference = reference_of(&camera, if whole { &all } else { &pixels });
    let annulus_reference: Vec<[f32; 3]> =
        if whole { pixels.iter().map(|&(c, r)| reference[r * camera.width + c]).collect() } else { reference.clone() };
    let reference_panned = reference_of(&panned, &pixels);
    let reference_change = rms_change(&annulus_reference, &reference_panned);
    let rgb = |img: &Image, px: &[(usize, usize)]| px.iter().map(|&p| combined_rgb(img, p)).collect::<Vec<_>>();
    println!("reference: {n}x{n} rays per pixel, every one traced; annulus {} px", pixels.len());
    println!("| setting | time | vs point sampled | rays traced | PSNR annulus | PSNR frame | pan change (annulus) | vs reference |");
    println!("|---|---|---|---|---|---|---|---|");
    for ((name, _), (frame, panned_frame)) in settings.iter().zip(&best) {
        let shown = rgb(pass(&frame.images, Pass::Combined), &pixels);
        let change = rms_change(&shown, &rgb(pass(&panned_frame.images, Pass::Combined), &pixels));
        let frame_psnr =
            if whole { format!("{:.2} dB", psnr(&rgb(pass(&frame.images, Pass::Combined), &all), &reference)) } else { "-".into() };
        println!(
            "| {name} | {:.3} s | {:.2}x | {} | {:.2} dB | {frame_psnr} | {change:.4} | {:.2}x |",
            frame.seconds,
            frame.seconds / base,
            frame.stats.traced,
            psnr(&shown, &annulus_reference),
            change / reference_change
        );
    }
    println!("reference's own pan change in the annulus: {reference_change:.4}");
}

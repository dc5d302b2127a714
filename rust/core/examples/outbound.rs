//! The outbound leg's looser tolerance (`TraceSettings::outbound_slack`),
//! measured on one scene in one process: the lensing-map frame (point
//! sampled) with the slack off (1) and on (the default), rendered
//! alternately, beside a full trace of each at the default tolerance (every
//! pixel's status) and a converged full trace (tolerance 1e-10, slack off)
//! for the PSNR:
//!
//!   cargo run --release -p gravlensx-core --example outbound -- \
//!       [SCENE] [W H] [--rounds N] [--slack S]
//!
//! Prints, per setting, the fastest map frame, evaluations per pixel, the
//! PSNR of `combined` against the converged trace (RGB clipped to [0, 1],
//! peak 1), and how many pixels' status differs from the full trace at the
//! default tolerance with the slack off. benchmarks/outbound.md has a run.

use gravlensx_core::quality::image_psnr;
use gravlensx_core::trace::DEFAULT_OUTBOUND_SLACK;
use gravlensx_core::{MapSettings, Method, Sampling, TraceSettings};

mod common;
use common::{render_frame, status_diffs, Args, Frame};

fn main() {
    let args = Args::from_env(&["--rounds", "--slack"]);
    let (path, scene, camera) = args.scene((1920, 1080));
    let (width, height) = (camera.width as u64, camera.height as u64);
    let rounds: usize = args.parsed("--rounds", 2);
    let slack: f64 = args.parsed("--slack", DEFAULT_OUTBOUND_SLACK);
    let settings = |s: f64| TraceSettings { outbound_slack: s, ..TraceSettings::new(Method::Adaptive) };
    // The map point sampled, as the traces it is compared with are: the
    // PSNR then measures the slack, not the map's antialiasing.
    let map = Sampling::Map(MapSettings::point_sampled());

    let converged = render_frame(&scene, &camera, TraceSettings { tolerance: 1e-10, ..settings(1.0) }, Sampling::Full);
    let full_off = render_frame(&scene, &camera, settings(1.0), Sampling::Full);
    let full_on = render_frame(&scene, &camera, settings(slack), Sampling::Full);
    let mut best: [Option<Frame>; 2] = [None, None];
    for _ in 0..rounds {
        for (k, s) in [1.0, slack].into_iter().enumerate() {
            let f = render_frame(&scene, &camera, settings(s), map);
            if best[k].as_ref().is_none_or(|b| f.seconds < b.seconds) {
                best[k] = Some(f);
            }
        }
    }
    let pixels = (width * height) as f64;
    println!("{path} {width}x{height}, fastest of {rounds} alternating rounds; converged trace {:.1} s", converged.seconds);
    println!("| sampling | slack | s | evaluations/pixel | PSNR vs converged, dB | status diffs vs full trace, slack 1 |");
    println!("|---|---:|---:|---:|---:|---:|");
    let (off, on) = (best[0].as_ref().expect("off"), best[1].as_ref().expect("on"));
    for (name, f, s) in [("full", &full_off, 1.0), ("full", &full_on, slack), ("map", off, 1.0), ("map", on, slack)] {
        println!(
            "| {name} | {s} | {:.3} | {:.2} | {:.2} | {} |",
            f.seconds,
            f.stats.evaluations as f64 / pixels,
            image_psnr(&f.combined, &converged.combined),
            status_diffs(&f.status, &full_off.status)
        );
    }
    println!(
        "map frame: {:.2}x faster, {:.2}x fewer evaluations; integration {:.3} -> {:.3} thread-s",
        off.seconds / on.seconds,
        off.stats.evaluations as f64 / on.stats.evaluations as f64,
        off.stats.stages[0],
        on.stats.stages[0]
    );
}

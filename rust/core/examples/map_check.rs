//! Two settings of the lensing map, measured on one scene in one process,
//! for the point-sampled map and the default (antialiased) one, rendered
//! alternately; beside a full trace at the default tolerance (every pixel's
//! status) and a converged full trace (tolerance 1e-10, no outbound slack)
//! for the PSNR. `--compare cubic` (the default): the bilinear check alone
//! against bilinear or cubic (`MapSettings::cubic_check`: a cell also
//! passes where its fill's third-difference error bound is within
//! tolerance). `--compare far`: every node at the tolerance against nodes
//! amid far corners traced loosely (`MapSettings::far_slack`, or
//! `--far-slack S`). `--compare capture`: rays followed to the capture
//! sphere against rays ended once certainly captured
//! (`TraceSettings::certain_capture`). `--compare inbound`: every inbound
//! step at the tolerance against loose inbound legs
//! (`TraceSettings::inbound_slack`, or `--inbound-slack S`). `--compare
//! cell`: the coarse lattice at 16 pixels against `--cell C`
//! (`MapSettings::cell`). Both reference
//! traces follow every ray to the capture sphere, every inbound step tight.
//!
//!   cargo run --release -p gravlensx-core --example map_check -- \
//!       [SCENE] [W H] [--rounds N] [--worst K] [--compare cubic|far|capture|inbound|cell]
//!       [--far-slack S] [--inbound-slack S] [--cell C]
//!
//! Prints, per setting, the fastest frame, traced rays, evaluations per
//! pixel, the PSNR of `combined` against the converged trace (RGB clipped to
//! [0, 1], peak 1) and against the full trace, and how many pixels' status
//! differs from the full trace; with `--worst`, the K pixels of the
//! point-sampled map whose error against the converged trace the second
//! setting grows most.

use gravlensx_core::quality::image_psnr;
use gravlensx_core::sampler::DEFAULT_FAR_SLACK;
use gravlensx_core::trace::DEFAULT_INBOUND_SLACK;
use gravlensx_core::{MapSettings, Method, Sampling, TraceSettings};

mod common;
use common::{render_frame, status_diffs, Args, Frame};

fn main() {
    let args = Args::from_env(&["--rounds", "--worst", "--compare", "--far-slack", "--inbound-slack", "--cell"]);
    let (path, scene, camera) = args.scene((960, 540));
    let (width, height) = (camera.width as u64, camera.height as u64);
    let rounds: usize = args.parsed("--rounds", 3);
    let inbound_slack: f64 = args.parsed("--inbound-slack", DEFAULT_INBOUND_SLACK);
    let trace = TraceSettings { inbound_slack, ..TraceSettings::new(Method::Adaptive) };
    let to_sphere = TraceSettings { certain_capture: false, inbound_slack: 1.0, ..trace };

    let converged = render_frame(&scene, &camera, TraceSettings { tolerance: 1e-10, outbound_slack: 1.0, ..to_sphere }, Sampling::Full);
    let full = render_frame(&scene, &camera, to_sphere, Sampling::Full);
    let compare: String = args.parsed("--compare", "cubic".to_string());
    type Off = (fn(MapSettings) -> MapSettings, fn(TraceSettings) -> TraceSettings);
    let (first, second, (off_map, off_trace)): (&str, &str, Off) = match compare.as_str() {
        "cubic" => ("bilinear", "bilinear or cubic", (|m| MapSettings { cubic_check: false, ..m }, |t| t)),
        "far" => ("every node tight", "far nodes loose", (|m| MapSettings { far_slack: 1.0, ..m }, |t| t)),
        "capture" => ("to the capture sphere", "certain capture", (|m| m, |t| TraceSettings { certain_capture: false, ..t })),
        "inbound" => ("inbound tight", "inbound loose", (|m| m, |t| TraceSettings { inbound_slack: 1.0, ..t })),
        "cell" => ("cell 16", "cell --cell", (|m| MapSettings { cell: 16, ..m }, |t| t)),
        other => panic!("--compare takes cubic, far, capture, inbound or cell, not {other}"),
    };
    let far_slack: f64 = args.parsed("--far-slack", DEFAULT_FAR_SLACK);
    let cell: usize = args.parsed("--cell", MapSettings::default().cell);
    let on = |m: MapSettings| MapSettings { far_slack, cell, ..m };
    let settings = [
        ("point sampled", first, off_map(MapSettings::point_sampled()), off_trace(trace)),
        ("point sampled", second, on(MapSettings::point_sampled()), trace),
        ("default", first, off_map(MapSettings::default()), off_trace(trace)),
        ("default", second, on(MapSettings::default()), trace),
    ];
    let mut best: Vec<Option<Frame>> = settings.iter().map(|_| None).collect();
    for _ in 0..rounds.max(1) {
        for (k, (_, _, map, trace)) in settings.iter().enumerate() {
            let f = render_frame(&scene, &camera, *trace, Sampling::Map(*map));
            if best[k].as_ref().is_none_or(|b| f.seconds < b.seconds) {
                best[k] = Some(f);
            }
        }
    }
    let worst: usize = args.parsed("--worst", 0);
    if worst > 0 {
        let err = |f: &Frame, k: usize| {
            let (a, b) = (&f.combined, &converged.combined);
            (0..3)
                .map(|q| (a.data[k * a.channels + q].clamp(0.0, 1.0) - b.data[k * b.channels + q].clamp(0.0, 1.0)).abs())
                .fold(0.0, f32::max)
        };
        let (one, two) = (best[0].as_ref().expect("one round"), best[1].as_ref().expect("one round"));
        let mut grown: Vec<(f32, usize)> = (0..(width * height) as usize).map(|k| (err(two, k) - err(one, k), k)).collect();
        grown.sort_by(|x, y| y.0.total_cmp(&x.0));
        for (e, k) in grown.iter().take(worst) {
            println!("pixel ({}, {}): error {:.4} ({first} {:.4})", k % width as usize, k / width as usize, err(two, *k), err(two, *k) - e);
        }
    }
    let pixels = (width * height) as f64;
    println!(
        "{path} {width}x{height}, fastest of {rounds} alternating rounds; full trace {:.1} s, converged trace {:.1} s",
        full.seconds, converged.seconds
    );
    println!(
        "| map | setting | s | ratio | rays traced | evaluations/pixel | PSNR vs converged, dB | PSNR vs full, dB | status diffs vs full |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|");
    for (pair, chunk) in settings.chunks(2).zip(best.chunks(2)) {
        let base = chunk[0].as_ref().expect("one round").seconds;
        for ((map, check, _, _), f) in pair.iter().zip(chunk) {
            let f = f.as_ref().expect("one round");
            println!(
                "| {map} | {check} | {:.3} | {:.2}x | {} | {:.2} | {:.2} | {:.2} | {} |",
                f.seconds,
                base / f.seconds,
                f.stats.traced,
                f.stats.evaluations as f64 / pixels,
                image_psnr(&f.combined, &converged.combined),
                image_psnr(&f.combined, &full.combined),
                status_diffs(&f.status, &full.status)
            );
        }
    }
}

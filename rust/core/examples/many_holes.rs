//! Cost of many holes: rings of N holes rendered with every ray traced
//! (adaptive, default tolerance, every pass, one sample per pixel), once with
//! the Woodbury inverse and lockstep rays for every N and once with the 4×4 LU
//! path for four holes or more (`Spacetime::woodbury_max_holes = 3`, one ray
//! at a time), alternately in one process:
//!
//!   cargo run --release -p gravlensx-core --example many_holes -- [WIDTH HEIGHT] [--holes 1,2,3,4,8] [--rounds R] \
//!       [--variants LU,auto,Woodbury]
//!
//! Defaults: 480×270, N = 1, 2, 3, 4, 8, 2 rounds (the fastest round is
//! reported). Per N it prints the wall time of each path, the evaluations per
//! ray, ns per evaluation per core (wall time × threads / evaluations), the
//! ratio of the two, the PSNR of the combined pass (RGB clipped to [0, 1],
//! peak 1, as `gravlensx bench` computes it) of the Woodbury render against
//! the LU render, and the pixels whose status (sky, captured, failed)
//! differs. For N ≤ 3 both settings run the same code, so their ratio shows
//! the timing noise.
//!
//! The ring: N holes of mass 1 evenly spaced on a circle of radius 25 in the
//! z = 0 plane, spins 0.9 and −0.6 alternating, every second axis tilted by
//! 0.3 rad; capture spheres of 1.6 M; a thin disk of 6–8 M around each; the
//! camera at (0, −90, 30) looking at the centre, 60° field of view; sky
//! sphere of radius 120 about the centre.

use gravlensx_core::quality::image_psnr;
use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::spacetime::Inverse;
use gravlensx_core::{parse_camera, parse_scene, render, Image, Method, Pass, Progress, RenderOptions, RenderStats, TraceSettings};

mod common;
use common::Args;

/// The ring scene of `n` holes as scene-format JSON.
fn ring(n: usize, width: usize, height: usize) -> serde_json::Value {
    let holes: Vec<serde_json::Value> = (0..n)
        .map(|k| {
            let phi = k as f64 * std::f64::consts::TAU / n as f64;
            let (a, tilt) = if k % 2 == 0 { (0.9, 0.0) } else { (-0.6, 0.3f64) };
            let axis = [tilt.sin() * phi.cos(), tilt.sin() * phi.sin(), tilt.cos()];
            serde_json::json!({
                "name": format!("H{k}"),
                "position": [25.0 * phi.cos(), 25.0 * phi.sin(), 0.0],
                "mass": 1.0,
                "spin": [a * axis[0], a * axis[1], a * axis[2]],
                "capture_radius": 1.6,
                "disk": {"inner_radius": 6, "outer_radius": 8}
            })
        })
        .collect();
    serde_json::json!({
        "name": format!("ring_{n}"),
        "black_holes": holes,
        "sky": {"radius": 120, "center": [0, 0, 0]},
        "camera": {"position": [0, -90, 30], "look_at": [0, 0, 0], "up": [0, 0, 1], "vfov_deg": 60, "width": width, "height": height}
    })
}

struct Run {
    seconds: f64,
    stats: RenderStats,
    combined: Image,
    status: Vec<f32>,
}

fn render_ring(json: &serde_json::Value, inverse: Inverse) -> Run {
    let mut scene = parse_scene(&json.to_string(), None).expect("scene");
    scene.spacetime.inverse = inverse;
    let camera = parse_camera(&json["camera"].to_string()).expect("camera");
    let opts = RenderOptions::full(Pass::ALL.to_vec(), 1);
    let t0 = std::time::Instant::now();
    let shader = ClassicalShader::new(&scene, &camera, &opts.passes, TraceSettings::new(Method::Adaptive));
    let mut images = Images::new(camera.width, camera.height, &opts.passes);
    let stats = render(&shader, &camera, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
    let seconds = t0.elapsed().as_secs_f64();
    let pass = |p: Pass| &images.passes.iter().find(|(q, _)| *q == p).expect("pass").1;
    Run { seconds, stats, combined: pass(Pass::Combined).clone(), status: pass(Pass::Status).data.clone() }
}

fn main() {
    let args = Args::from_env(&["--holes", "--rounds", "--variants"]);
    let (width, height): (usize, usize) = (args.nth(0, 480), args.nth(1, 270));
    let counts: Vec<usize> =
        args.flag("--holes").map_or(vec![1, 2, 3, 4, 8], |s| s.split(',').map(|n| n.parse().expect("hole count")).collect());
    let rounds: usize = args.parsed("--rounds", 2);
    let all = [("LU", Inverse::ScalarLu), ("auto", Inverse::Auto), ("Woodbury", Inverse::Woodbury)];
    let variants: Vec<(&str, Inverse)> = args
        .flag("--variants")
        .map_or(vec!["LU".to_string(), "auto".to_string()], |s| s.split(',').map(String::from).collect())
        .iter()
        .map(|name| *all.iter().find(|v| v.0 == name).expect("variant: LU, auto or Woodbury"))
        .collect();
    let threads = rayon::current_num_threads();
    println!("rings at {width}x{height}, full trace, {threads} threads, fastest of {rounds} alternating rounds");
    let names: Vec<&str> = variants.iter().map(|v| v.0).collect();
    let mut head = String::from("| holes | evals/ray");
    for n in &names {
        head += &format!(" | {n} s");
    }
    for n in &names {
        head += &format!(" | {n} ns/eval/core");
    }
    for n in names.iter().skip(1) {
        head += &format!(" | LU/{n} | {n} PSNR dB | {n} status diffs");
    }
    println!("{head} |");
    println!("|---:{}|", "|---:".repeat(1 + 2 * names.len() + 3 * names.len().saturating_sub(1)));
    let mut per_eval = Vec::new();
    for &n in &counts {
        let json = ring(n, width, height);
        let mut best: Vec<Option<Run>> = variants.iter().map(|_| None).collect();
        for _ in 0..rounds {
            for (slot, &(_, inverse)) in best.iter_mut().zip(&variants) {
                let run = render_ring(&json, inverse);
                if slot.as_ref().is_none_or(|r| run.seconds < r.seconds) {
                    *slot = Some(run);
                }
            }
        }
        let runs: Vec<Run> = best.into_iter().map(|r| r.expect("a round")).collect();
        let ns = |r: &Run| r.seconds * threads as f64 * 1e9 / r.stats.evaluations as f64;
        let evals: Vec<String> = runs.iter().map(|r| format!("{:.1}", r.stats.evaluations as f64 / r.stats.rays as f64)).collect();
        let mut row = format!("| {n} | {}", evals.join(" / "));
        for r in &runs {
            row += &format!(" | {:.2}", r.seconds);
        }
        for r in &runs {
            row += &format!(" | {:.0}", ns(r));
        }
        for r in runs.iter().skip(1) {
            let status_diff = runs[0].status.iter().zip(&r.status).filter(|(a, b)| a != b).count();
            row += &format!(" | {:.2} | {:.1} | {status_diff}", runs[0].seconds / r.seconds, image_psnr(&r.combined, &runs[0].combined));
        }
        println!("{row} |");
        per_eval.push((n, runs.iter().map(ns).collect::<Vec<f64>>()));
    }
    if let Some((_, two)) = per_eval.iter().find(|r| r.0 == 2).cloned() {
        for (n, ns) in &per_eval {
            let ratios: Vec<String> = names.iter().zip(ns.iter().zip(&two)).map(|(name, (a, b))| format!("{name} {:.2}", a / b)).collect();
            println!("ns/eval, {n} holes / 2 holes: {}", ratios.join(", "));
        }
    }
}

//! What point stars cost on top of a render: the paper's two-hole scene
//! (lensing map, default settings) with and without a star field of 10⁵
//! stars, in one process, rounds alternating.
//!
//!   cargo run --release -p gravlensx-core --example stars_speed -- [WIDTH HEIGHT] [--rounds N]
//!
//! Prints per round the render's seconds, the stars' own seconds (finding
//! every image and splatting it, `add_to_passes` as renders call it), their
//! ratio, the images drawn (and found: the faintest are not drawn), and the stars' parts timed once more apart.

use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::stars::{add_to_passes, passes_for, StarField, SPHERE_SQUARE_DEGREES};
use gravlensx_core::{render, MapSettings, Method, Pass, Progress, RenderOptions, Sampling, TraceSettings};

mod common;
use common::{scene_at, Args, DEFAULT_SCENE};

fn main() {
    let args = Args::from_env(&["--rounds"]);
    let rounds: usize = args.parsed("--rounds", 3);
    let (width, height): (u64, u64) = (args.nth(0, 1920), args.nth(1, 1080));
    let (scene, camera) = scene_at(DEFAULT_SCENE, width, height);
    let field = StarField { density: 1e5 / SPHERE_SQUARE_DEGREES, ..Default::default() };
    let passes = passes_for(&[Pass::Combined]);
    let opts = RenderOptions { passes: passes.clone(), samples: 1, sampling: Sampling::Map(MapSettings::default()) };
    let trace = opts.trace_settings(&camera, TraceSettings::new(Method::Adaptive));
    println!("{width}x{height}, {} stars on the sky, 2-hole scene, lensing map", field.stars().len());
    println!("round  render_s  stars_s  stars/render  drawn  found  | again by part: generate  exits  find  splat (s)");
    for round in 0..rounds {
        let t0 = std::time::Instant::now();
        let shader = ClassicalShader::new(&scene, &camera, &passes, trace);
        let mut images = Images::new(camera.width, camera.height, &passes);
        render(&shader, &camera, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
        let render_s = t0.elapsed().as_secs_f64();
        let t1 = std::time::Instant::now();
        let drawn = add_to_passes(&mut images.passes, &field, &camera, scene.sky.center, scene.sky.brightness);
        let stars_s = t1.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let stars = field.stars();
        let a = t.elapsed().as_secs_f64();
        let pass = |p: Pass| &images.passes.iter().find(|(q, _)| *q == p).unwrap().1;
        let hits = gravlensx_core::stars::SkyHits::from_passes(pass(Pass::Position), pass(Pass::Status), scene.sky.center);
        let b = t.elapsed().as_secs_f64();
        let ims = gravlensx_core::stars::find_images(&stars, &camera, &hits);
        let c = t.elapsed().as_secs_f64();
        let _ = gravlensx_core::stars::splat(&stars, &ims, &camera, 1.0);
        let d = t.elapsed().as_secs_f64();
        println!(
            "{round:>5}  {render_s:>8.3}  {stars_s:>7.3}  {:>12.3}  {drawn:>5}  {:>6}  |  {a:>8.3}  {:>5.3}  {:>4.3}  {:>5.3}",
            stars_s / render_s,
            ims.len(),
            b - a,
            c - b,
            d - c
        );
    }
}

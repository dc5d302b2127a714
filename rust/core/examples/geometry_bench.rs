//! What a 100k-triangle mesh costs a frame:
//!
//!   cargo run --release -p gravlensx-core --example geometry_bench -- [--quick]
//!
//! Renders the two-hole scene (examples/two_black_holes.json) at 1920×1080
//! through the default lensing map, every pass, without geometry and with a
//! UV sphere of 100,352 triangles behind hole A (its lensed images around
//! A, on the camera's side of the sky), alternately, three times each in
//! this one process (the geometry's BVH is built inside each timed render
//! with it). Prints each time, the medians and their ratio, the rays
//! traced and the hit samples. `--quick` renders 480×270 once each.

use glam::DVec3;
use gravlensx_core::geometry::Mesh;
use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::{parse_camera, parse_scene, render, MapSettings, Method, Pass, Progress, RenderOptions, Sampling, TraceSettings};

/// A UV sphere: vertices and triangles flat, 2·rings·segments triangles.
fn sphere(center: DVec3, radius: f64, rings: usize, segments: usize) -> (Vec<f32>, Vec<u32>) {
    let mut v = Vec::new();
    for i in 0..=rings {
        let theta = std::f64::consts::PI * i as f64 / rings as f64;
        for j in 0..segments {
            let phi = std::f64::consts::TAU * j as f64 / segments as f64;
            let p = center + radius * DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            v.extend([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    let at = |i: usize, j: usize| (i * segments + j % segments) as u32;
    let mut t = Vec::new();
    for i in 0..rings {
        for j in 0..segments {
            t.extend([at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    (v, t)
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let path = "examples/two_black_holes.json";
    let text = std::fs::read_to_string(path).expect("scene file");
    let json: serde_json::Value = serde_json::from_str(&text).expect("scene JSON");
    let (width, height, repeats) = if quick { (480, 270, 1) } else { (1920, 1080, 3) };
    let mut cam = json["camera"].clone();
    cam["width"] = width.into();
    cam["height"] = height.into();
    let camera = parse_camera(&cam.to_string()).expect("camera");
    // Behind hole A as the camera sees it, 40 M beyond it.
    let a = DVec3::new(-30.0, 0.0, 0.0);
    let center = a + 40.0 * (a - camera.position).normalize();
    let (v, t) = sphere(center, 6.0, 224, 224);
    println!("mesh: {} triangles, centre {center:.1}, radius 6 M; {width}×{height}, map, every pass", t.len() / 3);
    let opts = RenderOptions { passes: Pass::ALL.to_vec(), samples: 1, sampling: Sampling::Map(MapSettings::default()) };
    let settings = opts.trace_settings(&camera, TraceSettings::new(Method::Adaptive));
    let frame = |with: bool| {
        let t0 = std::time::Instant::now();
        let mut scene = parse_scene(&text, None).expect("scene");
        if with {
            scene.set_geometry(&[Mesh { index: 1, vertices: &v, triangles: &t }], "geometry").expect("mesh");
        }
        let built = t0.elapsed().as_secs_f64();
        let shader = ClassicalShader::new(&scene, &camera, &opts.passes, settings);
        let mut images = Images::new(camera.width, camera.height, &opts.passes);
        let stats = render(&shader, &camera, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
        (t0.elapsed().as_secs_f64(), built, stats)
    };
    let (mut bare, mut meshed) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let (s, _, st) = frame(false);
        println!("without geometry: {s:.3} s ({} rays traced)", st.traced);
        bare.push(s);
        let (s, built, st) = frame(true);
        println!("with the mesh:    {s:.3} s (scene + BVH {built:.3} s; {} rays traced, {} hit samples)", st.traced, st.hits);
        meshed.push(s);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (b, m) = (median(&mut bare), median(&mut meshed));
    println!("median: {b:.3} s without, {m:.3} s with: ratio {:.3}", m / b);
}

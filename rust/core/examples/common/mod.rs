//! What the benchmark examples share: their command line (positional values
//! and `--name value` flags), the scene file they render at a given size,
//! and a timed frame of `combined` and `status` to compare with others.

// Each example compiles its own copy and uses only part of it.
#![allow(dead_code)]

use gravlensx_core::camera::Camera;
use gravlensx_core::render::{ClassicalShader, Images};
use gravlensx_core::{
    parse_camera, parse_scene, render, Image, Pass, Progress, RenderOptions, RenderStats, Sampling, Scene, TraceSettings,
};

/// The scene the examples render unless told otherwise.
pub const DEFAULT_SCENE: &str = "examples/two_black_holes.json";

/// The command line: `--name value` flags (those named in `valued`),
/// `--name` switches, and the positional values between them.
pub struct Args {
    all: Vec<String>,
    valued: &'static [&'static str],
}

impl Args {
    pub fn from_env(valued: &'static [&'static str]) -> Args {
        Args { all: std::env::args().collect(), valued }
    }

    /// The value after `--name`.
    pub fn flag(&self, name: &str) -> Option<&str> {
        let i = self.all.iter().position(|a| a == name)?;
        Some(self.all.get(i + 1).unwrap_or_else(|| panic!("{name} needs a value")))
    }

    /// The value after `--name`, parsed, or `default`.
    pub fn parsed<T: std::str::FromStr>(&self, name: &str, default: T) -> T {
        self.flag(name).map_or(default, |s| s.parse().unwrap_or_else(|_| panic!("{name}: cannot read '{s}'")))
    }

    /// Whether the switch `--name` is given.
    pub fn has(&self, name: &str) -> bool {
        self.all.iter().any(|a| a == name)
    }

    /// The arguments that are neither flags nor their values, in order.
    pub fn positional(&self) -> Vec<&str> {
        (1..self.all.len())
            .filter(|&i| !self.all[i].starts_with("--") && !self.valued.contains(&self.all[i - 1].as_str()))
            .map(|i| self.all[i].as_str())
            .collect()
    }

    /// Positional value `k` parsed, or `default`.
    pub fn nth<T: std::str::FromStr>(&self, k: usize, default: T) -> T {
        self.positional().get(k).map_or(default, |s| s.parse().unwrap_or_else(|_| panic!("argument {k}: cannot read '{s}'")))
    }

    /// The scene file (positional 0, else [`DEFAULT_SCENE`]) rendered at
    /// positional 1 × 2 (else `size`), its camera checked against it.
    pub fn scene(&self, size: (u64, u64)) -> (String, Scene, Camera) {
        let path = self.positional().first().map_or(DEFAULT_SCENE, |s| s).to_string();
        let (width, height) = (self.nth(1, size.0), self.nth(2, size.1));
        let (scene, camera) = scene_at(&path, width, height);
        (path, scene, camera)
    }
}

/// The scene in the JSON file `path`, its camera `width` × `height`.
pub fn scene_at(path: &str, width: u64, height: u64) -> (Scene, Camera) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e} (run from the repository root)"));
    let mut json: serde_json::Value = serde_json::from_str(&text).expect("scene JSON");
    json["camera"]["width"] = width.into();
    json["camera"]["height"] = height.into();
    let scene = parse_scene(&json.to_string(), std::path::Path::new(path).parent()).expect("scene");
    let mut camera = parse_camera(&json["camera"].to_string()).expect("camera");
    scene.check_camera(&mut camera, "camera").expect("camera in the scene");
    (scene, camera)
}

/// A rendered frame's `combined` and `status` passes, its statistics, and
/// the seconds it took.
pub struct Frame {
    pub seconds: f64,
    pub stats: RenderStats,
    pub combined: Image,
    pub status: Image,
}

/// Render `scene` through `camera` (one sample per pixel, classical, the
/// integrator's `trace` settings) with `sampling`, timed, as the renderer
/// draws it.
pub fn render_frame(scene: &Scene, camera: &Camera, trace: TraceSettings, sampling: Sampling) -> Frame {
    let opts = RenderOptions { sampling, ..RenderOptions::full(vec![Pass::Combined, Pass::Status], 1) };
    let t0 = std::time::Instant::now();
    let shader = ClassicalShader::new(scene, camera, &opts.passes, opts.trace_settings(camera, trace));
    let mut images = Images::new(camera.width, camera.height, &opts.passes);
    let stats = render(&shader, camera, &opts, &Progress::default(), &mut |band| images.add(band)).expect("render");
    let seconds = t0.elapsed().as_secs_f64();
    let mut take = |p: Pass| images.passes.iter().position(|(q, _)| *q == p).map(|i| images.passes.swap_remove(i).1).expect("pass");
    let (combined, status) = (take(Pass::Combined), take(Pass::Status));
    Frame { seconds, stats, combined, status }
}

/// How many pixels two status passes disagree on.
pub fn status_diffs(a: &Image, b: &Image) -> usize {
    a.data.iter().zip(&b.data).filter(|(x, y)| x != y).count()
}

//! The renderer: one ray per sample through a camera, disks composited front
//! to back, the sky behind, every requested pass written to a float image.
//! Rows are rendered in parallel; every pixel is independent of thread count
//! and scheduling, so images are bit-identical across runs.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};

use glam::DVec3;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::disk::{keplerian_redshift, Compositor};
use crate::scene::Scene;
use crate::trace::{RayStatus, TraceSettings, Tracer};

/// The image passes a render can produce.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    /// RGBA, linear: disk emission plus transmitted sky; A = 1.
    Combined,
    /// Lensed sky radiance at the exit (black where captured), RGB.
    Sky,
    /// Disk emission composited over all crossings, RGB.
    Disk,
    /// Share of the background hidden by disks or the shadow, 1 channel:
    /// combined = disk + (1 − alpha)·sky.
    Alpha,
    /// Unit exit direction (zero where captured or failed), 3 channels.
    Direction,
    /// Integrator steps per ray, 1 channel.
    Steps,
    /// Derivative evaluations per ray, 1 channel.
    Evaluations,
    /// Ray status 0 sky, 1 captured, 2 failed, 1 channel (of the first sample).
    Status,
}

impl Pass {
    pub const ALL: [Pass; 8] =
        [Pass::Combined, Pass::Sky, Pass::Disk, Pass::Alpha, Pass::Direction, Pass::Steps, Pass::Evaluations, Pass::Status];
    pub fn name(self) -> &'static str {
        match self {
            Pass::Combined => "combined",
            Pass::Sky => "sky",
            Pass::Disk => "disk",
            Pass::Alpha => "alpha",
            Pass::Direction => "direction",
            Pass::Steps => "steps",
            Pass::Evaluations => "evaluations",
            Pass::Status => "status",
        }
    }
    pub fn parse(s: &str) -> Option<Pass> {
        Pass::ALL.into_iter().find(|p| p.name() == s)
    }
    pub fn channels(self) -> usize {
        match self {
            Pass::Combined => 4,
            Pass::Sky | Pass::Disk | Pass::Direction => 3,
            _ => 1,
        }
    }
}

/// A float image, row-major (height, width, channels), row 0 at the top.
#[derive(Clone, Debug)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub trace: TraceSettings,
    pub passes: Vec<Pass>,
    /// Samples per pixel along each axis (n² rays per pixel on a regular grid).
    pub samples: u32,
}

#[derive(Clone, Debug, Default)]
pub struct RenderStats {
    pub rays: u64,
    pub escaped: u64,
    pub captured: u64,
    pub failed: u64,
    pub steps: u64,
    pub evaluations: u64,
    pub max_steps: u64,
    pub seconds: f64,
}

/// Shared with the caller while a render runs: rows done, and a cancel flag.
#[derive(Default)]
pub struct Progress {
    pub rows_done: AtomicUsize,
    pub cancel: AtomicBool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cancelled;

/// What one camera ray contributes.
#[derive(Clone, Copy, Debug, Default)]
pub struct RaySample {
    pub rgb: [f32; 3],
    pub sky: [f32; 3],
    pub disk: [f32; 3],
    pub alpha: f32,
    pub direction: [f32; 3],
    pub steps: f32,
    pub evals: f32,
    pub status: f32,
}

/// Turns camera rays into samples: the classical tracer here, neural fields in
/// their own crate. The film (pixels, supersampling, bands, passes) is shared.
pub trait RayShader: Sync {
    /// Shade the camera rays leaving the camera along the unit directions `dirs`.
    fn shade_rays(&self, dirs: &[DVec3]) -> Vec<RaySample>;
    /// Rays the shader wants per call (rows are grouped to reach it).
    fn preferred_batch(&self) -> usize {
        1
    }
}

/// How a ray's events become colour: disk crossings composited front to back,
/// then the sky behind; shared by every shader so they composite alike.
pub struct Shading<'a> {
    pub scene: &'a Scene,
    /// u^t of the receiving observer at rest at the camera (the normal
    /// observer's inside an ergoregion).
    pub observer_ut: f64,
    pub need_sky: bool,
    pub need_disk: bool,
}

impl<'a> Shading<'a> {
    pub fn new(scene: &'a Scene, camera: &Camera, passes: &[Pass]) -> Self {
        let wants = |p: Pass| passes.contains(&p);
        let g_cam = scene.spacetime.metric(camera.position);
        Shading {
            scene,
            observer_ut: if g_cam[0][0] < 0.0 { 1.0 / (-g_cam[0][0]).sqrt() } else { 1.0 },
            need_sky: wants(Pass::Combined) || wants(Pass::Sky),
            need_disk: wants(Pass::Combined) || wants(Pass::Disk) || wants(Pass::Alpha),
        }
    }

    /// Composite one disk crossing (its covariant momentum sets the redshift).
    pub fn add_crossing(&self, comp: &mut Compositor, c: &crate::trace::DiskCrossing) {
        let d = &self.scene.disks[c.disk];
        let redshift = if d.look.relativistic {
            let g = self.scene.spacetime.metric(c.position);
            keplerian_redshift(&self.scene.spacetime.holes[d.hole], &g, c.position, c.momentum, self.observer_ut)
        } else {
            1.0
        };
        let (colour, boost) = d.look.emission(&d.plane, c.position, redshift);
        if colour.iter().all(|v| v.is_finite()) && boost.is_finite() {
            comp.add_crossing(colour, boost);
        }
    }

    /// The sample of a ray that ended with `status` at `position` (the exit
    /// point for the sky) travelling along `direction`, after its crossings.
    pub fn finish(&self, comp: &Compositor, status: RayStatus, position: DVec3, direction: DVec3, steps: u32, evals: u32) -> RaySample {
        let escaped = status == RayStatus::Sky;
        let sky = if escaped && self.need_sky { self.scene.sky.radiance(position) } else { [0.0; 3] };
        let t = comp.transmittance;
        let mut s = RaySample {
            sky,
            disk: comp.emitted,
            alpha: if escaped { 1.0 - t } else { 1.0 },
            steps: steps as f32,
            evals: evals as f32,
            status: status as u8 as f32,
            ..Default::default()
        };
        for i in 0..3 {
            s.rgb[i] = comp.emitted[i] + t * sky[i];
        }
        if escaped {
            s.direction = [direction.x as f32, direction.y as f32, direction.z as f32];
        }
        s
    }
}

/// The classical shader: every ray integrated by the tracer.
pub struct ClassicalShader<'a> {
    pub shading: Shading<'a>,
    pub origin: DVec3,
    /// The disks' planes when a pass needs disks (none otherwise).
    pub planes: Vec<crate::disk::DiskPlane>,
    settings: TraceSettings,
}

impl<'a> ClassicalShader<'a> {
    pub fn new(scene: &'a Scene, camera: &Camera, passes: &[Pass], settings: TraceSettings) -> Self {
        let shading = Shading::new(scene, camera, passes);
        let planes = if shading.need_disk { scene.disks.iter().map(|d| d.plane.clone()).collect() } else { Vec::new() };
        ClassicalShader { shading, origin: camera.position, planes, settings }
    }

    /// Trace and shade one camera ray.
    pub fn shade(&self, dir: DVec3) -> RaySample {
        let scene = self.shading.scene;
        let tracer = Tracer {
            spacetime: &scene.spacetime,
            sky_center: scene.sky.center,
            sky_radius: scene.sky.radius,
            disks: &self.planes,
            settings: self.settings,
        };
        let mut comp = Compositor::default();
        let end = tracer.trace(self.origin, dir, &mut |c| self.shading.add_crossing(&mut comp, c));
        self.shading.finish(&comp, end.status, end.position, end.direction, end.steps, end.evaluations)
    }
}

impl RayShader for ClassicalShader<'_> {
    fn shade_rays(&self, dirs: &[DVec3]) -> Vec<RaySample> {
        dirs.iter().map(|&d| self.shade(d)).collect()
    }
}

/// Render band by band with the classical tracer, handing each finished band
/// to `sink` (row offset, band) in order from the top, so a caller can stream
/// huge images.
pub fn render_bands(
    scene: &Scene,
    camera: &Camera,
    opts: &RenderOptions,
    progress: &Progress,
    sink: &mut dyn FnMut(usize, &Band),
) -> Result<RenderStats, Cancelled> {
    let shader = ClassicalShader::new(scene, camera, &opts.passes, opts.trace);
    render_bands_with(&shader, camera, &opts.passes, opts.samples, progress, sink)
}

/// The film: `samples`² rays per pixel on a regular grid, shaded by `shader`
/// in groups of rows, averaged, and written as the requested passes.
pub fn render_bands_with(
    shader: &dyn RayShader,
    camera: &Camera,
    passes: &[Pass],
    samples: u32,
    progress: &Progress,
    sink: &mut dyn FnMut(usize, &Band),
) -> Result<RenderStats, Cancelled> {
    let t0 = std::time::Instant::now();
    let (w, h) = (camera.width, camera.height);
    let n = samples.max(1) as usize;
    let inv = 1.0 / (n * n) as f32;
    let stats = StatsAcc::default();
    // Rows `rows` of the image, shaded in one call and averaged per pixel.
    let shade_rows = |rows: std::ops::Range<usize>| -> Vec<RaySample> {
        let mut dirs = Vec::with_capacity(rows.len() * w * n * n);
        for row in rows.clone() {
            for col in 0..w {
                for sy in 0..n {
                    for sx in 0..n {
                        let fx = (col as f64 + (sx as f64 + 0.5) / n as f64) / w as f64;
                        let fy = (row as f64 + (sy as f64 + 0.5) / n as f64) / h as f64;
                        dirs.push(camera.direction(fx, fy));
                    }
                }
            }
        }
        let shaded = shader.shade_rays(&dirs);
        shaded
            .chunks(n * n)
            .map(|px| {
                let mut acc = RaySample { status: px[0].status, ..Default::default() };
                let mut dir_sum = [0.0f32; 3];
                for s in px {
                    stats.add(s);
                    for i in 0..3 {
                        acc.rgb[i] += s.rgb[i] * inv;
                        acc.sky[i] += s.sky[i] * inv;
                        acc.disk[i] += s.disk[i] * inv;
                        dir_sum[i] += s.direction[i];
                    }
                    acc.alpha += s.alpha * inv;
                    acc.steps += s.steps * inv;
                    acc.evals += s.evals * inv;
                }
                let norm = (dir_sum[0] * dir_sum[0] + dir_sum[1] * dir_sum[1] + dir_sum[2] * dir_sum[2]).sqrt();
                if norm > 0.0 {
                    acc.direction = [dir_sum[0] / norm, dir_sum[1] / norm, dir_sum[2] / norm];
                }
                acc
            })
            .collect()
    };
    // Bands of about 256k pixels bound the memory held for samples; inside a
    // band, rows are grouped to the shader's preferred batch.
    let band_rows = (BAND_PIXELS / w).clamp(1, h);
    let group_rows = shader.preferred_batch().div_ceil(w * n * n).clamp(1, band_rows);
    let mut row0 = 0;
    while row0 < h {
        let rows = band_rows.min(h - row0);
        let groups: Vec<std::ops::Range<usize>> =
            (row0..row0 + rows).step_by(group_rows).map(|r| r..(r + group_rows).min(row0 + rows)).collect();
        let band: Vec<Option<Vec<RaySample>>> = groups
            .into_par_iter()
            .map(|g| {
                if progress.cancel.load(Ordering::Relaxed) {
                    return None;
                }
                let len = g.len();
                let out = shade_rows(g);
                progress.rows_done.fetch_add(len, Ordering::Relaxed);
                Some(out)
            })
            .collect();
        if progress.cancel.load(Ordering::Relaxed) || band.iter().any(|r| r.is_none()) {
            return Err(Cancelled);
        }
        let samples: Vec<RaySample> = band.into_iter().flatten().flatten().collect();
        let images = passes.iter().map(|&p| (p, pass_image(p, &samples, w, rows))).collect();
        sink(row0, &Band { row0, rows, passes: images, sample_bytes: samples.len() * std::mem::size_of::<RaySample>() });
        row0 += rows;
    }
    let mut st = stats.finish();
    st.seconds = t0.elapsed().as_secs_f64();
    Ok(st)
}

/// Pixels per band when streaming a render.
pub const BAND_PIXELS: usize = 1 << 18;

/// A horizontal band of a render: rows `row0 .. row0 + rows` of every pass.
pub struct Band {
    pub row0: usize,
    pub rows: usize,
    pub passes: Vec<(Pass, Image)>,
    /// Bytes held for this band's samples while it was shaded.
    pub sample_bytes: usize,
}

/// Render into full images, one per requested pass, with the classical tracer.
pub fn render(scene: &Scene, camera: &Camera, opts: &RenderOptions, progress: &Progress) -> Result<(Vec<(Pass, Image)>, RenderStats), Cancelled> {
    let shader = ClassicalShader::new(scene, camera, &opts.passes, opts.trace);
    render_with(&shader, camera, &opts.passes, opts.samples, progress)
}

/// Render into full images with any shader.
pub fn render_with(
    shader: &dyn RayShader,
    camera: &Camera,
    passes: &[Pass],
    samples: u32,
    progress: &Progress,
) -> Result<(Vec<(Pass, Image)>, RenderStats), Cancelled> {
    let (w, h) = (camera.width, camera.height);
    let mut images: Vec<(Pass, Image)> = passes
        .iter()
        .map(|&p| (p, Image { width: w, height: h, channels: p.channels(), data: Vec::with_capacity(w * h * p.channels()) }))
        .collect();
    let stats = render_bands_with(shader, camera, passes, samples, progress, &mut |_, band| {
        for (img, (_, part)) in images.iter_mut().zip(&band.passes) {
            img.1.data.extend_from_slice(&part.data);
        }
    })?;
    Ok((images, stats))
}

fn pass_image(pass: Pass, samples: &[RaySample], w: usize, rows: usize) -> Image {
    let c = pass.channels();
    let mut data = Vec::with_capacity(samples.len() * c);
    for s in samples {
        match pass {
            Pass::Combined => data.extend_from_slice(&[s.rgb[0], s.rgb[1], s.rgb[2], 1.0]),
            Pass::Sky => data.extend_from_slice(&s.sky),
            Pass::Disk => data.extend_from_slice(&s.disk),
            Pass::Alpha => data.push(s.alpha),
            Pass::Direction => data.extend_from_slice(&s.direction),
            Pass::Steps => data.push(s.steps),
            Pass::Evaluations => data.push(s.evals),
            Pass::Status => data.push(s.status),
        }
    }
    // Never hand NaN to a compositor.
    for v in &mut data {
        if !v.is_finite() {
            *v = 0.0;
        }
    }
    Image { width: w, height: rows, channels: c, data }
}

#[derive(Default)]
struct StatsAcc {
    rays: AtomicU64,
    escaped: AtomicU64,
    captured: AtomicU64,
    failed: AtomicU64,
    steps: AtomicU64,
    evaluations: AtomicU64,
    max_steps: AtomicU64,
}

impl StatsAcc {
    fn add(&self, s: &RaySample) {
        self.rays.fetch_add(1, Ordering::Relaxed);
        let slot = match s.status as u8 {
            0 => &self.escaped,
            1 => &self.captured,
            _ => &self.failed,
        };
        slot.fetch_add(1, Ordering::Relaxed);
        self.steps.fetch_add(s.steps as u64, Ordering::Relaxed);
        self.evaluations.fetch_add(s.evals as u64, Ordering::Relaxed);
        self.max_steps.fetch_max(s.steps as u64, Ordering::Relaxed);
    }
    fn finish(&self) -> RenderStats {
        RenderStats {
            rays: self.rays.load(Ordering::Relaxed),
            escaped: self.escaped.load(Ordering::Relaxed),
            captured: self.captured.load(Ordering::Relaxed),
            failed: self.failed.load(Ordering::Relaxed),
            steps: self.steps.load(Ordering::Relaxed),
            evaluations: self.evaluations.load(Ordering::Relaxed),
            max_steps: self.max_steps.load(Ordering::Relaxed),
            seconds: 0.0,
        }
    }
}

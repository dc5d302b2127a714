//! The film: camera samples averaged into pixels and written as the
//! requested passes, a band of rows at a time, with the render's counters.
//! Samplers hand it samples in pixel order (each pixel's n² sub-samples
//! consecutive); it knows nothing of how they were made.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rayon::prelude::*;

use crate::output::{Image, Pass, RenderStats, Stage};
use crate::shading::RaySample;
use crate::trace::RayStatus;

/// Pixels per band when streaming a render.
pub const BAND_PIXELS: usize = 1 << 18;

/// A horizontal band of a render: rows `row0 .. row0 + rows` of every pass.
pub struct Band {
    pub row0: usize,
    pub rows: usize,
    pub passes: Vec<(Pass, Image)>,
    /// Bytes held at once for the samples of the bands shaded beside this
    /// one (and of this one) before they were developed.
    pub sample_bytes: usize,
}

/// Whole pass images, stitched from a render's bands in order from the top.
pub struct Images {
    pub passes: Vec<(Pass, Image)>,
}

impl Images {
    /// Empty `width` × `height` images of `passes`, ready for their bands.
    pub fn new(width: usize, height: usize, passes: &[Pass]) -> Self {
        let passes = passes
            .iter()
            .map(|&p| (p, Image { width, height, channels: p.channels(), data: Vec::with_capacity(width * height * p.channels()) }))
            .collect();
        Images { passes }
    }

    /// Append the next band (the one below the last added).
    pub fn add(&mut self, band: &Band) {
        // One pass a task: the copy is bound by first touches of the
        // images' pages, which the threads take in parallel.
        self.passes.par_iter_mut().zip(&band.passes).for_each(|((_, image), (_, part))| image.data.extend_from_slice(&part.data));
    }
}

/// Develops samples into pass images and keeps the render's counters.
pub struct Film<'a> {
    pub width: usize,
    pub passes: &'a [Pass],
    /// Samples per pixel along each axis.
    pub samples: usize,
    stats: StatsAcc,
}

impl<'a> Film<'a> {
    pub fn new(width: usize, passes: &'a [Pass], samples: u32) -> Self {
        Film { width, passes, samples: samples.max(1) as usize, stats: StatsAcc::default() }
    }

    /// Count a traced ray (samplers call this for every sample whose ray
    /// they integrate).
    pub fn count_traced(&self, steps: u64, evaluations: u64) {
        self.stats.traced.fetch_add(1, Ordering::Relaxed);
        self.count_work(steps, evaluations);
    }

    /// Count an integration whose result was dropped for a second trace of
    /// the same sample's ray (which `count_traced` counts): `traced` stays a
    /// count of samples, `retraced` counts these.
    pub fn count_retraced(&self, steps: u64, evaluations: u64) {
        self.stats.retraced.fetch_add(1, Ordering::Relaxed);
        self.count_work(steps, evaluations);
    }

    fn count_work(&self, steps: u64, evaluations: u64) {
        self.stats.steps.fetch_add(steps, Ordering::Relaxed);
        self.stats.evaluations.fetch_add(evaluations, Ordering::Relaxed);
        self.stats.max_steps.fetch_max(steps, Ordering::Relaxed);
    }

    /// Run `f`, adding its time to `stage`.
    pub fn timed<T>(&self, stage: Stage, f: impl FnOnce() -> T) -> T {
        let t0 = Instant::now();
        let out = f();
        self.add_time(stage, t0.elapsed());
        out
    }

    /// Add `spent` to `stage` (a caller timing many small pieces sums them
    /// first: the counters are shared by every thread).
    pub fn add_time(&self, stage: Stage, spent: Duration) {
        self.stats.stage_nanos[stage as usize].fetch_add(spent.as_nanos() as u64, Ordering::Relaxed);
    }

    /// Count samples filled inside a shadow without tracing.
    pub fn count_shadow_filled(&self, n: u64) {
        self.stats.shadow_filled.fetch_add(n, Ordering::Relaxed);
    }

    /// Average pixel-ordered samples of rows `row0 ..` into one band of passes.
    pub fn develop(&self, row0: usize, samples: &[RaySample]) -> Band {
        let nn = self.samples * self.samples;
        let inv = 1.0 / nn as f32;
        // Counted here and added once: the bands of a group develop on
        // every thread at once, and shared counters per sample would contend.
        let mut ended = [0u64; 4];
        let pixels: Vec<Pixel> = samples
            .chunks(nn)
            .map(|px| {
                let mut acc = Pixel::new(px[0].status, px[0].object);
                let colour = RaySample::mean_colour(px);
                (acc.rgb, acc.sky, acc.disk, acc.alpha, acc.transmittance) =
                    (colour.rgb, colour.sky, colour.disk, colour.alpha, colour.transmittance);
                let mut dir_sum = [0.0f32; 3];
                // Exit points averaged over the samples that escaped (the
                // others have none); where the first sample met a surface,
                // hit origins and tangents over the samples that met the
                // same object (a pixel's ray goes to one surface).
                let hit = px[0].status == RayStatus::Hit;
                let mut pos_sum = [0.0f32; 3];
                let mut escaped = 0u32;
                for s in px {
                    ended[s.status as usize] += 1;
                    let ray = if hit { s.status == RayStatus::Hit && s.object == px[0].object } else { s.status != RayStatus::Hit };
                    if ray {
                        for i in 0..3 {
                            dir_sum[i] += s.direction[i];
                            pos_sum[i] += s.position[i];
                        }
                    }
                    escaped += (if hit { ray } else { s.status == RayStatus::Sky }) as u32;
                    acc.steps += s.steps as f32 * inv;
                    acc.evaluations += s.evaluations as f32 * inv;
                }
                let norm = (dir_sum[0] * dir_sum[0] + dir_sum[1] * dir_sum[1] + dir_sum[2] * dir_sum[2]).sqrt();
                if norm > 0.0 {
                    acc.direction = [dir_sum[0] / norm, dir_sum[1] / norm, dir_sum[2] / norm];
                }
                if escaped > 0 {
                    acc.position = pos_sum.map(|v| v / escaped as f32);
                }
                acc
            })
            .collect();
        self.stats.count_samples(samples.len() as u64, ended);
        let rows = pixels.len() / self.width;
        let images = self.passes.iter().map(|&p| (p, pass_image(p, &pixels, self.width, rows))).collect();
        Band { row0, rows, passes: images, sample_bytes: std::mem::size_of_val(samples) }
    }

    pub fn finish(&self, seconds: f64) -> RenderStats {
        let s = &self.stats;
        RenderStats {
            rays: s.rays.load(Ordering::Relaxed),
            traced: s.traced.load(Ordering::Relaxed),
            retraced: s.retraced.load(Ordering::Relaxed),
            shadow_filled: s.shadow_filled.load(Ordering::Relaxed),
            escaped: s.escaped.load(Ordering::Relaxed),
            captured: s.captured.load(Ordering::Relaxed),
            failed: s.failed.load(Ordering::Relaxed),
            hits: s.hits.load(Ordering::Relaxed),
            steps: s.steps.load(Ordering::Relaxed),
            evaluations: s.evaluations.load(Ordering::Relaxed),
            max_steps: s.max_steps.load(Ordering::Relaxed),
            seconds,
            stages: s.stage_nanos.each_ref().map(|n| n.load(Ordering::Relaxed) as f64 * 1e-9),
        }
    }
}

/// A pixel: its samples averaged ([`RaySample::mean_colour`]; steps and
/// evaluations too, so they are fractional under supersampling), the status
/// of its first sample.
struct Pixel {
    rgb: [f32; 3],
    sky: [f32; 3],
    disk: [f32; 3],
    alpha: f32,
    transmittance: f32,
    direction: [f32; 3],
    position: [f32; 3],
    steps: f32,
    evaluations: f32,
    status: RayStatus,
    object: i32,
}

impl Pixel {
    fn new(status: RayStatus, object: i32) -> Self {
        let zero = [0.0; 3];
        Pixel {
            rgb: zero,
            sky: zero,
            disk: zero,
            alpha: 0.0,
            transmittance: 0.0,
            direction: zero,
            position: zero,
            steps: 0.0,
            evaluations: 0.0,
            status,
            object,
        }
    }
}

fn pass_image(pass: Pass, pixels: &[Pixel], w: usize, rows: usize) -> Image {
    let c = pass.channels();
    let mut data = Vec::with_capacity(pixels.len() * c);
    for s in pixels {
        match pass {
            Pass::Combined => data.extend_from_slice(&[s.rgb[0], s.rgb[1], s.rgb[2], 1.0]),
            Pass::Sky => data.extend_from_slice(&s.sky),
            Pass::Disk => data.extend_from_slice(&s.disk),
            Pass::Alpha => data.push(s.alpha),
            Pass::Transmittance => data.push(s.transmittance),
            Pass::Direction => data.extend_from_slice(&s.direction),
            Pass::Position => data.extend_from_slice(&s.position),
            Pass::Steps => data.push(s.steps),
            Pass::Evaluations => data.push(s.evaluations),
            Pass::Status => data.push(s.status as u8 as f32),
            Pass::Object => data.push(if s.status == RayStatus::Hit { s.object as f32 } else { -1.0 }),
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
    traced: AtomicU64,
    retraced: AtomicU64,
    shadow_filled: AtomicU64,
    escaped: AtomicU64,
    captured: AtomicU64,
    failed: AtomicU64,
    hits: AtomicU64,
    steps: AtomicU64,
    evaluations: AtomicU64,
    max_steps: AtomicU64,
    stage_nanos: [AtomicU64; Stage::ALL.len()],
}

impl StatsAcc {
    /// `rays` samples, of which `ended[status as usize]` ended with each status.
    fn count_samples(&self, rays: u64, ended: [u64; 4]) {
        self.rays.fetch_add(rays, Ordering::Relaxed);
        // In the order of RayStatus's values.
        for (slot, n) in [&self.escaped, &self.captured, &self.failed, &self.hits].into_iter().zip(ended) {
            slot.fetch_add(n, Ordering::Relaxed);
        }
    }
}

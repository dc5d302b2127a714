//! The film: camera samples averaged into pixels and written as the
//! requested passes, a band of rows at a time, with the render's counters.
//! Samplers hand it samples in pixel order (each pixel's n² sub-samples
//! consecutive); it knows nothing of how they were made.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};

use crate::shading::RaySample;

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
    /// Exit point on the sky sphere, in M (zero where captured or failed),
    /// 3 channels: with Direction, the ray that leaves the lensing sphere.
    Position,
    /// Integrator steps per ray, 1 channel (0 for samples the lensing map
    /// interpolated: they cost no steps).
    Steps,
    /// Derivative evaluations per ray, 1 channel (0 where interpolated).
    Evaluations,
    /// Ray status 0 sky, 1 captured, 2 failed, 1 channel (of the first sample).
    Status,
}

impl Pass {
    pub const ALL: [Pass; 9] =
        [Pass::Combined, Pass::Sky, Pass::Disk, Pass::Alpha, Pass::Direction, Pass::Position, Pass::Steps, Pass::Evaluations, Pass::Status];
    pub fn name(self) -> &'static str {
        match self {
            Pass::Combined => "combined",
            Pass::Sky => "sky",
            Pass::Disk => "disk",
            Pass::Alpha => "alpha",
            Pass::Direction => "direction",
            Pass::Position => "position",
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
            Pass::Sky | Pass::Disk | Pass::Direction | Pass::Position => 3,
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

#[derive(Clone, Debug, Default)]
pub struct RenderStats {
    /// Camera samples: pixels × samples².
    pub rays: u64,
    /// Rays actually integrated (the lensing map interpolates the others).
    pub traced: u64,
    /// Samples the map filled inside a shadow without tracing them.
    pub shadow_filled: u64,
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

impl Progress {
    pub fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cancelled;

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

    /// Count a traced ray (samplers call this for every ray they integrate).
    pub fn count_traced(&self, steps: u64, evaluations: u64) {
        self.stats.traced.fetch_add(1, Ordering::Relaxed);
        self.stats.steps.fetch_add(steps, Ordering::Relaxed);
        self.stats.evaluations.fetch_add(evaluations, Ordering::Relaxed);
        self.stats.max_steps.fetch_max(steps, Ordering::Relaxed);
    }

    /// Count samples filled inside a shadow without tracing.
    pub fn count_shadow_filled(&self, n: u64) {
        self.stats.shadow_filled.fetch_add(n, Ordering::Relaxed);
    }

    /// Average pixel-ordered samples of rows `row0 ..` into one band of passes.
    pub fn develop(&self, row0: usize, samples: &[RaySample]) -> Band {
        let nn = self.samples * self.samples;
        let inv = 1.0 / nn as f32;
        let pixels: Vec<RaySample> = samples
            .chunks(nn)
            .map(|px| {
                let mut acc = RaySample { status: px[0].status, ..Default::default() };
                let mut dir_sum = [0.0f32; 3];
                // Exit points averaged over the samples that escaped (the others have none).
                let mut pos_sum = [0.0f32; 3];
                let mut escaped = 0u32;
                for s in px {
                    self.stats.count_sample(s);
                    for i in 0..3 {
                        acc.rgb[i] += s.rgb[i] * inv;
                        acc.sky[i] += s.sky[i] * inv;
                        acc.disk[i] += s.disk[i] * inv;
                        dir_sum[i] += s.direction[i];
                        pos_sum[i] += s.position[i];
                    }
                    escaped += (s.status == 0.0) as u32;
                    acc.alpha += s.alpha * inv;
                    acc.steps += s.steps * inv;
                    acc.evals += s.evals * inv;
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
        let rows = pixels.len() / self.width;
        let images = self.passes.iter().map(|&p| (p, pass_image(p, &pixels, self.width, rows))).collect();
        Band { row0, rows, passes: images, sample_bytes: std::mem::size_of_val(samples) }
    }

    pub fn finish(&self, seconds: f64) -> RenderStats {
        let s = &self.stats;
        RenderStats {
            rays: s.rays.load(Ordering::Relaxed),
            traced: s.traced.load(Ordering::Relaxed),
            shadow_filled: s.shadow_filled.load(Ordering::Relaxed),
            escaped: s.escaped.load(Ordering::Relaxed),
            captured: s.captured.load(Ordering::Relaxed),
            failed: s.failed.load(Ordering::Relaxed),
            steps: s.steps.load(Ordering::Relaxed),
            evaluations: s.evaluations.load(Ordering::Relaxed),
            max_steps: s.max_steps.load(Ordering::Relaxed),
            seconds,
        }
    }
}

fn pass_image(pass: Pass, pixels: &[RaySample], w: usize, rows: usize) -> Image {
    let c = pass.channels();
    let mut data = Vec::with_capacity(pixels.len() * c);
    for s in pixels {
        match pass {
            Pass::Combined => data.extend_from_slice(&[s.rgb[0], s.rgb[1], s.rgb[2], 1.0]),
            Pass::Sky => data.extend_from_slice(&s.sky),
            Pass::Disk => data.extend_from_slice(&s.disk),
            Pass::Alpha => data.push(s.alpha),
            Pass::Direction => data.extend_from_slice(&s.direction),
            Pass::Position => data.extend_from_slice(&s.position),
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
    traced: AtomicU64,
    shadow_filled: AtomicU64,
    escaped: AtomicU64,
    captured: AtomicU64,
    failed: AtomicU64,
    steps: AtomicU64,
    evaluations: AtomicU64,
    max_steps: AtomicU64,
}

impl StatsAcc {
    fn count_sample(&self, s: &RaySample) {
        self.rays.fetch_add(1, Ordering::Relaxed);
        let slot = match s.status as u8 {
            0 => &self.escaped,
            1 => &self.captured,
            _ => &self.failed,
        };
        slot.fetch_add(1, Ordering::Relaxed);
    }
}

//! What a render hands back: the passes it can produce, float images, its
//! counters, and what a caller shares with it while it runs (progress, a
//! cancel flag). A leaf: every layer may use these, and they use nothing
//! else of the crate.

use std::sync::atomic::{AtomicBool, AtomicUsize};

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
    /// The disks' transmittance in front of where the ray ends, 1 channel:
    /// of the sky (1 − alpha) or of the surface met, which a renderer shades
    /// (combined there = disk + transmittance·surface); 0 where captured or
    /// failed.
    Transmittance,
    /// Unit exit direction; where the ray met a surface, the tangent there
    /// (the direction of integration, into the surface); zero where
    /// captured or failed. 3 channels.
    Direction,
    /// Exit point on the sky sphere, in M; where the ray met a surface, the
    /// origin of a ray to it (`geometry::HIT_BACKOFF` before the hit along
    /// Direction); zero where captured or failed. 3 channels: with
    /// Direction, the ray that leaves the lensing sphere or meets the surface.
    Position,
    /// Integrator steps per ray, 1 channel (0 for samples the lensing map
    /// interpolated: they cost no steps).
    Steps,
    /// Derivative evaluations per ray, 1 channel (0 where interpolated).
    Evaluations,
    /// Ray status 0 sky, 1 captured, 2 failed, 3 hit a surface, 1 channel
    /// (of the first sample).
    Status,
    /// The object index of the surface met, −1 where none was, 1 channel
    /// (of the first sample).
    Object,
}

impl Pass {
    pub const ALL: [Pass; 11] = [
        Pass::Combined,
        Pass::Sky,
        Pass::Disk,
        Pass::Alpha,
        Pass::Transmittance,
        Pass::Direction,
        Pass::Position,
        Pass::Steps,
        Pass::Evaluations,
        Pass::Status,
        Pass::Object,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Pass::Combined => "combined",
            Pass::Sky => "sky",
            Pass::Disk => "disk",
            Pass::Alpha => "alpha",
            Pass::Transmittance => "transmittance",
            Pass::Direction => "direction",
            Pass::Position => "position",
            Pass::Steps => "steps",
            Pass::Evaluations => "evaluations",
            Pass::Status => "status",
            Pass::Object => "object",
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

/// The stages of a render whose time [`RenderStats::stages`] reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Integrating geodesics (with full sampling, their shading too).
    Integration,
    /// The lensing map's checks of whether a cell may be interpolated.
    MapChecks,
    /// Interpolating the samples of cells that passed.
    Fill,
    /// Shading samples: sky, disks and textures, footprints.
    Shading,
    /// Averaging samples into pixels.
    Film,
    /// Handing developed bands to the caller (which copies them into its
    /// images).
    Output,
}

impl Stage {
    pub const ALL: [Stage; 6] = [Stage::Integration, Stage::MapChecks, Stage::Fill, Stage::Shading, Stage::Film, Stage::Output];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Integration => "integration",
            Stage::MapChecks => "map_checks",
            Stage::Fill => "fill",
            Stage::Shading => "shading",
            Stage::Film => "film",
            Stage::Output => "output",
        }
    }
}

/// A render's counters.
#[derive(Clone, Debug, Default)]
pub struct RenderStats {
    /// Camera samples: pixels × samples².
    pub rays: u64,
    /// Rays actually integrated (the lensing map interpolates the others).
    pub traced: u64,
    /// Rays integrated a second time for a sample already counted in
    /// `traced`: a lattice node amid far corners traced loosely first
    /// ([`crate::sampler::MapSettings::far_slack`]) that came near a hole.
    pub retraced: u64,
    /// Samples the map filled inside a shadow without tracing them.
    pub shadow_filled: u64,
    pub escaped: u64,
    pub captured: u64,
    pub failed: u64,
    /// Samples that met a surface of the geometry.
    pub hits: u64,
    pub steps: u64,
    pub evaluations: u64,
    pub max_steps: u64,
    /// Wall-clock seconds of the whole render.
    pub seconds: f64,
    /// Seconds spent in each stage, by `Stage as usize`, summed over the
    /// threads that ran it: every stage but output runs on every thread at
    /// once, output on one while the others wait.
    pub stages: [f64; Stage::ALL.len()],
}

/// Shared with the caller while a render runs: rows done, and a cancel flag
/// (the render checks it with `parallel::check`).
#[derive(Default)]
pub struct Progress {
    pub rows_done: AtomicUsize,
    pub cancel: AtomicBool,
}

/// The error of every cancellable operation once its cancel flag is set:
/// nothing is returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cancelled;

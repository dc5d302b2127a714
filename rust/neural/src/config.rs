//! Every knob of the method, and the three presets.
//!
//! `paper` follows the paper (GravLensX, Sun et al., ICCV 2025: network
//! sizes, sample counts, schedule) and is meant for
//! a GPU; `fast` trains the two-hole scene in minutes on two CPU cores;
//! `test` trains in seconds for the test suite. The configuration is part of
//! the spacetime hash: fields trained with other settings never match.

use gravlensx_core::scene::InputError;
use serde::{Deserialize, Serialize};

use crate::prior::PriorKind;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    Paper,
    Fast,
    Test,
}

impl Preset {
    pub fn parse(s: &str) -> Option<Preset> {
        match s.to_ascii_lowercase().as_str() {
            "paper" => Some(Preset::Paper),
            "fast" => Some(Preset::Fast),
            "test" => Some(Preset::Test),
            _ => None,
        }
    }
    pub const NAMES: [&'static str; 3] = ["paper", "fast", "test"];
}

/// How training rays are integrated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Generator {
    /// The core's adaptive Dormand–Prince integrator (accurate; default).
    Adaptive,
    /// The paper's explicit Euler, dτ = 0.01 (to reproduce the paper).
    Euler,
}

/// One network's size and schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetConfig {
    pub width: usize,
    pub blocks: usize,
    /// Training rays (each with `samples_per_ray` samples along τ).
    pub rays: usize,
    pub epochs: usize,
    /// Rays per optimiser step.
    pub batch_rays: usize,
    /// Peak learning rate of the one-cycle schedule.
    pub learning_rate: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldConfig {
    pub preset: String,
    /// Fourier frequencies L per scalar input (2⁰ … 2^{L−1}).
    pub frequencies: usize,
    pub dropout: f64,
    pub near: NetConfig,
    pub far: NetConfig,
    pub samples_per_ray: usize,
    /// Weight w of the velocity term: loss = MSE(x) + w·MSE(v).
    pub velocity_weight: f64,
    /// τ step of the finite-difference velocity (training and rendering).
    pub fd_step: f64,
    /// Near-field radius around each hole, in units of its mass scale M
    /// (capped at 0.45 of the distance to the nearest other hole).
    pub near_radius: f64,
    /// Overlap margin at region boundaries (the paper's 0.1).
    pub margin: f64,
    /// Near-field training rays run this far beyond the near boundary.
    pub near_run_out: f64,
    /// Far-field training rays stop this far inside a near boundary / beyond the sky.
    pub far_run_in: f64,
    /// Longest near-field segment sampled when rendering, in units of the near radius.
    pub near_tau_max: f64,
    pub coarse_samples: usize,
    pub fine_samples: usize,
    pub max_segments: usize,
    /// Far field: add a prior for the holes' bending of the straight line
    /// (`weak_field_form`), so the network learns only what it misses
    /// (beyond the paper; files without the key had none).
    #[serde(default)]
    pub weak_field_prior: bool,
    /// Which prior: the first-order closed form, the spinless holes' rays
    /// integrated, or the scene's own rays integrated outside the holes'
    /// cores (`prior`; files without the key had the first).
    #[serde(default)]
    pub weak_field_form: PriorKind,
    /// The near fields add the same prior (an integrated form bends a ray
    /// until it comes within a core radius of a hole, half the near radius,
    /// and sends it on straight from there), so they learn the strong field
    /// inside the cores (files without the key had none).
    #[serde(default)]
    pub near_prior: bool,
    /// Near fields see a ray in its hole's own frame (radial axis, the ray's
    /// plane about the hole, the spin and the other holes' pull expressed
    /// there) and bend it in that frame: a lone hole's rays then differ only
    /// in radius, angle to the radial and the spin's tilt, not in all six
    /// start coordinates (beyond the paper; files without the key had none).
    #[serde(default)]
    pub hole_frame: bool,
    /// Holes alike to the near field (mass, spin magnitude, near radius, and
    /// neighbourhoods alike up to a rotation: `Layout::alike`) share one near network,
    /// trained on all their rays, each in its own hole frame; needs
    /// `hole_frame` (beyond the paper; files without the key shared none).
    #[serde(default)]
    pub share_near: bool,
    pub generator: Generator,
    /// Tolerance of the adaptive generator.
    pub tolerance: f64,
    /// Share of near-field rays started on the boundary heading in (the
    /// rendering distribution); the rest start anywhere inside.
    pub boundary_share: f64,
    /// Share of those boundary rays aimed at the hole's photon orbits:
    /// impact parameters uniform in 1.5–8 M, which holds every Kerr critical
    /// curve (beyond the paper).
    #[serde(default)]
    pub critical_share: f64,
    /// Share of far-field rays started anywhere in the far region but aimed
    /// at the holes (at a point within 2.5 near radii of one), as a camera
    /// looking at them sends its rays: long rays, which the other starts
    /// (random directions, or leaving a near ball) seldom give (beyond the
    /// paper; files without the key had none).
    #[serde(default)]
    pub far_aimed_share: f64,
    /// Share of held-out validation rays.
    pub validation_share: f64,
    pub seed: u64,
}

impl FieldConfig {
    pub fn preset(p: Preset) -> FieldConfig {
        match p {
            Preset::Paper => FieldConfig {
                preset: "paper".into(),
                frequencies: 16,
                dropout: 0.1,
                near: NetConfig { width: 200, blocks: 6, rays: 14_400_000, epochs: 8, batch_rays: 900, learning_rate: 1e-3 },
                far: NetConfig { width: 128, blocks: 6, rays: 14_400_000, epochs: 25, batch_rays: 3000, learning_rate: 2e-3 },
                samples_per_ray: 200,
                velocity_weight: 800.0,
                fd_step: 0.06,
                near_radius: 20.0,
                margin: 0.1,
                near_run_out: 2.0,
                far_run_in: 2.0,
                near_tau_max: 2.25,
                coarse_samples: 10,
                fine_samples: 10,
                max_segments: 14,
                weak_field_prior: false,
                weak_field_form: PriorKind::FirstOrder,
                near_prior: false,
                hole_frame: false,
                share_near: false,
                generator: Generator::Adaptive,
                tolerance: 1e-8,
                boundary_share: 0.0,
                critical_share: 0.0,
                far_aimed_share: 0.0,
                validation_share: 0.01,
                seed: 1,
            },
            Preset::Fast => FieldConfig {
                preset: "fast".into(),
                frequencies: 6,
                dropout: 0.0,
                // Under 15 minutes for the two-hole scene on 2 CPU cores (24 epochs took 15.2; benchmarks/neural.md).
                near: NetConfig { width: 96, blocks: 3, rays: 40_000, epochs: 20, batch_rays: 64, learning_rate: 2e-3 },
                // With the prior of the scene's rays the far network learns
                // only its step error (0.001 M RMS after 20 epochs, 4.7 min
                // of 15.4 on two holes): 8 epochs.
                far: NetConfig { width: 96, blocks: 3, rays: 40_000, epochs: 8, batch_rays: 64, learning_rate: 2e-3 },
                samples_per_ray: 32,
                velocity_weight: 100.0,
                fd_step: 0.06,
                near_radius: 20.0,
                margin: 0.1,
                near_run_out: 5.0,
                far_run_in: 2.0,
                near_tau_max: 2.25,
                // Render-time only (training reads neither). 16 + 10 gain the
                // fields alone 0.08 dB (two holes) and 0.01 dB (three) for 70
                // instead of 33 network samples per ray (benchmarks/neural.md).
                coarse_samples: 6,
                fine_samples: 4,
                max_segments: 14,
                weak_field_prior: true,
                // The scene's own rays outside the cores: the three-hole
                // sky of the fields alone 24.1 dB with the spinless prior on
                // the far field, 24.5 on every field, 29.0 with spins (one
                // run each; README, "A prior of the scene's own rays").
                weak_field_form: PriorKind::IntegratedWithSpins,
                near_prior: true,
                hole_frame: true,
                share_near: true,
                generator: Generator::Adaptive,
                tolerance: 1e-7,
                boundary_share: 0.75,
                // Exit directions of near0's escaping boundary rays: 3.1° RMS
                // without, 2.2° at 0.25, 1.6° at 0.5 (two holes; benchmarks/neural_regions.md).
                critical_share: 0.5,
                far_aimed_share: 0.6,
                validation_share: 0.05,
                seed: 1,
            },
            // The fast preset, shrunk to seconds.
            Preset::Test => FieldConfig {
                preset: "test".into(),
                frequencies: 3,
                near: NetConfig { width: 32, blocks: 1, rays: 1500, epochs: 8, batch_rays: 32, learning_rate: 3e-3 },
                far: NetConfig { width: 32, blocks: 1, rays: 1500, epochs: 8, batch_rays: 32, learning_rate: 3e-3 },
                samples_per_ray: 16,
                coarse_samples: 12,
                fine_samples: 8,
                tolerance: 1e-6,
                validation_share: 0.1,
                // The hole frame, as in `fast`: its errors within the ray's
                // plane keep the Kerr constants, and the spot checks (in
                // pixels, by image tile) see them.
                hole_frame: true,
                critical_share: 0.0,
                ..FieldConfig::preset(Preset::Fast)
            },
        }
    }
}

/// The largest network width, block count and Fourier frequency count a
/// configuration may ask for: a size past these is not a network this code
/// trains (the paper's is 200 × 6 with 16 frequencies; past 2²³ a Fourier
/// frequency leaves an f32 input no fractional part).
pub const MAX_WIDTH: usize = 4096;
pub const MAX_BLOCKS: usize = 64;
pub const MAX_FREQUENCIES: usize = 24;
/// Coarse and fine samples per segment, and segments per ray, that the
/// renderer takes from a configuration (each sample is a network
/// evaluation held for the whole batch).
pub const SAMPLES_PER_SEGMENT: std::ops::RangeInclusive<usize> = 2..=1024;
pub const MAX_SEGMENTS: usize = 10_000;

impl NetConfig {
    fn validate(&self, name: &str) -> Result<(), InputError> {
        let field = |k: &str| format!("{name}.{k}");
        if !(1..=MAX_WIDTH).contains(&self.width) {
            return Err(InputError::new(field("width"), format!("{} is not a network width (1 to {MAX_WIDTH})", self.width)));
        }
        if self.blocks > MAX_BLOCKS {
            return Err(InputError::new(field("blocks"), format!("{} is not a block count (0 to {MAX_BLOCKS})", self.blocks)));
        }
        for (k, v) in [("rays", self.rays), ("epochs", self.epochs), ("batch_rays", self.batch_rays)] {
            if v == 0 {
                return Err(InputError::new(field(k), "must be at least 1, got 0"));
            }
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(InputError::new(field("learning_rate"), format!("must be a finite number > 0, got {}", self.learning_rate)));
        }
        Ok(())
    }
}

impl FieldConfig {
    /// Every value within what the networks, the training and the renderer
    /// take: sizes bounded, counts positive, floats finite, shares in [0, 1].
    /// The error names the key as `prefix.key` (`config.near.width`).
    pub fn validate(&self, prefix: &str) -> Result<(), InputError> {
        let field = |k: &str| if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
        if Preset::parse(&self.preset).is_none() {
            return Err(InputError::new(
                field("preset"),
                format!("{:?} is not a preset (known: {})", self.preset, Preset::NAMES.join(", ")),
            ));
        }
        if self.frequencies > MAX_FREQUENCIES {
            return Err(InputError::new(
                field("frequencies"),
                format!("{} is not a Fourier frequency count (0 to {MAX_FREQUENCIES})", self.frequencies),
            ));
        }
        self.near.validate(&field("near"))?;
        self.far.validate(&field("far"))?;
        if self.samples_per_ray == 0 {
            return Err(InputError::new(field("samples_per_ray"), "must be at least 1, got 0"));
        }
        for (k, v) in [("coarse_samples", self.coarse_samples), ("fine_samples", self.fine_samples)] {
            if !SAMPLES_PER_SEGMENT.contains(&v) {
                let (lo, hi) = (SAMPLES_PER_SEGMENT.start(), SAMPLES_PER_SEGMENT.end());
                return Err(InputError::new(field(k), format!("must be between {lo} and {hi}, got {v}")));
            }
        }
        if !(1..=MAX_SEGMENTS).contains(&self.max_segments) {
            return Err(InputError::new(field("max_segments"), format!("must be between 1 and {MAX_SEGMENTS}, got {}", self.max_segments)));
        }
        let positive = [
            ("fd_step", self.fd_step),
            ("near_radius", self.near_radius),
            ("near_tau_max", self.near_tau_max),
            ("tolerance", self.tolerance),
        ];
        for (k, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(InputError::new(field(k), format!("must be a finite number > 0, got {v}")));
            }
        }
        let at_least_zero = [
            ("velocity_weight", self.velocity_weight),
            ("margin", self.margin),
            ("near_run_out", self.near_run_out),
            ("far_run_in", self.far_run_in),
        ];
        for (k, v) in at_least_zero {
            if !(v.is_finite() && v >= 0.0) {
                return Err(InputError::new(field(k), format!("must be a finite number ≥ 0, got {v}")));
            }
        }
        let shares = [
            ("boundary_share", self.boundary_share),
            ("critical_share", self.critical_share),
            ("far_aimed_share", self.far_aimed_share),
            ("validation_share", self.validation_share),
        ];
        for (k, v) in shares {
            if !(0.0..=1.0).contains(&v) {
                return Err(InputError::new(field(k), format!("must be a share between 0 and 1, got {v}")));
            }
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(InputError::new(field("dropout"), format!("must be at least 0 and below 1, got {}", self.dropout)));
        }
        Ok(())
    }
}

//! Neural geodesic fields: the GravLensX method (Sun et al., ICCV 2025),
//! trained per spacetime and used in place of geodesic integration.
//!
//! A field maps a ray's start (position p, direction d) inside one region and
//! a path length τ to the ray's position at τ. Regions: one near field per
//! hole (a ball around it) and one far field (the rest of the sky sphere).
//! Rendering marches a ray region by region with the networks, finds disk
//! crossings on coarse-then-fine samples, and composites exactly as the
//! classical renderer. Beyond the paper: a near field sees each ray in its
//! hole's own frame (so a lone hole's symmetry is built in), more near-field
//! training rays are aimed at the photon orbits, the far network learns only
//! what the holes' masses alone do not (a weak-field prior: first-order
//! bending in closed form, or the spinless holes' rays integrated), every ray gets a trust verdict from physics checks, and
//! untrusted rays are traced classically.
//!
//! Pieces, one concern each:
//! - [`config`]: presets (paper, fast, test) and every knob of the method;
//! - [`layout`]: the regions of a scene and where a ray leaves them;
//! - [`data`]: training rays sampled per region, integrated by the core;
//! - [`network`]: Fourier encoding + residual softplus MLP, the hole frame;
//! - [`prior`]: the far field's weak-field prior;
//! - [`train`]: Adam with a one-cycle schedule, progress, cancel, best checkpoint;
//! - [`fields`]: the trained set, its spacetime hash, its file format;
//! - [`infer`], [`kernels`]: inference on the CPU without libtorch, and its SIMD layers;
//! - [`trust`]: the per-ray checks that decide the classical fallback;
//! - [`shader`]: the batched neural ray shader for the core's film.

pub mod config;
pub mod data;
pub mod fields;
pub mod infer;
pub mod kernels;
pub mod layout;
pub mod network;
pub mod prior;
pub mod rng;
pub mod shader;
pub mod train;
pub mod trust;

pub use config::{FieldConfig, Preset};
pub use fields::{Fields, FieldsError};

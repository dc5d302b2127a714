//! GravLensX core: null geodesics through superposed Kerr–Schild spacetimes
//! of several spinning black holes, rendered with thin disks and a sky sphere.
//!
//! One module per concern (docs/architecture.md orders them in layers):
//! - [`output`]: what a render hands back (passes, images, counters) and
//!   shares with its caller (progress, cancel);
//! - [`parallel`]: cancellable parallel loops; [`roots`]: root finding on a bracket;
//! - [`metric`]: the metric algebra at a point (assembly, raising, lowering, null vectors);
//! - [`spacetime`]: the holes, their analytic derivatives, the Hamiltonian force;
//! - [`geodesic`]: initial data from a pixel direction, the ray ODE, the
//!   paper's Euler step, invariants;
//! - [`integrator`]: generic ODE steppers: RK4, Dormand–Prince 5(4), four in lockstep;
//! - [`lanes`]: one ray or four in lockstep, for code written once for both;
//! - [`capture`]: certain capture, from a hole's Kerr constants of motion;
//! - [`trace`]: one ray from camera to sky, capture or failure, with events;
//! - [`observer`]: the camera's motion: aberration and Doppler shift;
//! - [`camera`], [`sky`], [`disk`], [`texture`]: what rays start from and hit;
//! - [`stars`]: point stars found in every lensed image and splatted there;
//! - [`geometry`]: the scene's triangles, their BVH, segment intersection;
//! - [`scene`]: the JSON scene contract and its validation;
//! - [`shader`]: camera rays to samples (classical tracer; neural fields in
//!   their own crate) and to ray records for the lensing map;
//! - [`shading`]: disk crossings and the sky composited into colour;
//! - [`sampler`]: which rays are traced: every sample, or the lensing map;
//! - [`film`]: samples averaged into pixels and passes, render counters;
//! - [`render`]: camera → sampler → shader → film; [`image_io`]: writing images;
//! - [`quality`]: picture quality around the photon rings (PSNR, flicker);
//! - [`stress`]: the numerical stress suite.

// Index loops over 3- and 4-component arrays read like the formulas they
// implement; `!(x > 0.0)` is deliberate wherever NaN must take the error path.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod camera;
pub mod capture;
pub mod disk;
pub mod film;
pub mod geodesic;
pub mod geometry;
pub mod image_io;
pub mod integrator;
pub mod lanes;
pub mod metric;
pub mod observer;
pub mod output;
pub mod parallel;
pub mod quality;
pub mod render;
pub mod roots;
pub mod sampler;
pub mod scene;
pub mod shader;
pub mod shading;
pub mod sky;
pub mod spacetime;
pub mod stars;
pub mod stress;
pub mod texture;
pub mod trace;

pub use output::{Cancelled, Image, Pass, Progress, RenderStats, Stage};
pub use render::{render, RenderOptions};
pub use sampler::{MapSettings, Sampling};
pub use scene::{absolute_texture_paths, parse_camera, parse_scene, InputError, Scene};
pub use trace::{Method, RayEnd, RayStatus, TraceSettings, Tracer};

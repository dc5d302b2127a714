//! Neural fields against the classical tracer: training with the `test`
//! preset, rendering quality, trust and fallback, hashing, the file format.
//! Every test asserts a number.
//!
//! One test binary, one module per concern (tests/neural/*.rs): the file
//! and its hash, the weak-field priors, training, the trust checks, renders
//! and inference, the near fields' layout. Most of the file, render and
//! trust tests use the one trained `test` preset (`common::fields`), which a
//! binary trains once; in one binary the suite trains it once, and the
//! tests of every module run side by side.

mod common;
mod fields_file;
mod layout;
mod prior;
mod render;
mod training;
mod trust;

//! How close each weak-field prior alone (no network) brings the far field to
//! the exact rays: for the pixels of an 80×45 view whose straight line meets
//! no near ball, the angle between the prior's direction where the exact ray
//! (tolerance 1e-11) leaves the sky sphere and the exact one, and each
//! prior's cost per ray (2000 rays to τ = 144 M, one thread).
//!
//!   cargo run --release -p gravlensx-neural --example far_prior -- SCENE.json with-spins|spinless
//!
//! `spinless` sets every spin to zero first: both integrated priors are then
//! the exact ray, so what they leave is their step error.
use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::spacetime::{KerrHole, Spacetime};
use gravlensx_core::trace::{Method, RayStatus, TraceSettings, Tracer};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::layout::{ray_sphere_exit, Layout};
use gravlensx_neural::prior::{Prior, PriorKind};

mod common;

fn main() {
    let (args, mut scene) = common::args_and_scene("far_prior SCENE.json with-spins|spinless");
    if args[2] == "spinless" {
        let holes = scene.spacetime.holes.iter().map(|h| KerrHole::new(h.position, h.mass, DVec3::ZERO, h.capture_radius)).collect();
        scene.spacetime = Spacetime::new(holes);
    }
    let layout = Layout::new(&scene, &FieldConfig::preset(Preset::Fast)).unwrap();
    let c = scene.camera.clone().unwrap();
    let cam = Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), 80, 45, (0.0, 0.0));
    let (sky_c, sky) = (DVec3::from_array(layout.sky_center), layout.sky_radius);
    let settings = TraceSettings { tolerance: 1e-11, ..TraceSettings::new(Method::Adaptive) };
    let tracer = Tracer::to_sphere(&scene.spacetime, sky_c, sky, &[], settings);
    let holes = layout.prior_holes();
    let priors = [PriorKind::FirstOrder, PriorKind::Integrated, PriorKind::IntegratedWithSpins].map(|k| Prior::new(k, &holes).unwrap());
    let start = |p: DVec3, d: DVec3| [p.x, p.y, p.z, d.x, d.y, d.z].map(|v| v as f32);
    let mut errors = vec![Vec::new(); 4];
    for row in 0..cam.height {
        for col in 0..cam.width {
            let (p, d) = (cam.position, cam.pixel_direction(col, row));
            if layout.far_jump(p, d, None) < ray_sphere_exit(p - sky_c, d, sky) - 1e-6 {
                continue;
            }
            let end = tracer.trace(p, d, &mut |_| {});
            if end.status != RayStatus::Sky {
                continue;
            }
            // The direction of the last 1 M before the exact ray's exit.
            let taus = [(end.path_length - 1.0) as f32, end.path_length as f32];
            errors[0].push(d.angle_between(end.direction).to_degrees());
            for (prior, errs) in priors.iter().zip(&mut errors[1..]) {
                let mut w = [0f32; 6];
                prior.ray_offsets(&start(p, d), &taus, &mut w);
                let at = |i: usize| p + d * taus[i] as f64 + DVec3::new(w[3 * i] as f64, w[3 * i + 1] as f64, w[3 * i + 2] as f64);
                errs.push((at(1) - at(0)).normalize().angle_between(end.direction).to_degrees());
            }
        }
    }
    for (name, e) in ["straight line", "first order", "integrated", "with spins"].iter().zip(errors.iter_mut()) {
        let (median, p90) = median_and_p90(e);
        println!("{name:>13}: {} far-only rays, exit direction off by median {median:.4}°, 90th percentile {p90:.4}°", e.len());
    }
    // Rays that meet a near ball: the position error where the exact ray
    // reaches 18 M from a hole (where the far field's training rays end).
    let mut ending = scene.spacetime.clone();
    for h in ending.holes.iter_mut() {
        h.capture_radius = 18.0;
    }
    let tracer = Tracer::to_sphere(&ending, sky_c, sky, &[], settings);
    let mut entry = vec![Vec::new(); 3];
    for row in 0..cam.height {
        for col in 0..cam.width {
            let (p, d) = (cam.position, cam.pixel_direction(col, row));
            let end = tracer.trace(p, d, &mut |_| {});
            if end.status != RayStatus::Captured {
                continue;
            }
            for (prior, errs) in priors.iter().zip(&mut entry) {
                let mut w = [0f32; 3];
                prior.ray_offsets(&start(p, d), &[end.path_length as f32], &mut w);
                let x = p + d * end.path_length + DVec3::new(w[0] as f64, w[1] as f64, w[2] as f64);
                errs.push((x - end.position).length());
            }
        }
    }
    for (name, e) in ["first order", "integrated", "with spins"].iter().zip(entry.iter_mut()) {
        let (median, p90) = median_and_p90(e);
        println!("{name:>13}: {} rays into a near ball, position off at 18 M by median {median:.4} M, 90th percentile {p90:.4} M", e.len());
    }
    let starts: Vec<[f32; 6]> = (0..2000).map(|i| start(cam.position, cam.pixel_direction(i % 80, (i / 80) % 45))).collect();
    let taus: Vec<f32> = (0..10).map(|i| 16.0 * i as f32).collect();
    for prior in &priors {
        let t = std::time::Instant::now();
        let mut w = [0f32; 30];
        let mut sum = 0.0;
        for s in &starts {
            prior.ray_offsets(s, &taus, &mut w);
            sum += w[29] as f64;
        }
        let us = t.elapsed().as_secs_f64() * 1e6 / starts.len() as f64;
        println!("{:?}: {us:.2} µs per ray (checksum {sum:.3})", prior.kind);
    }
}

/// Median and 90th percentile (NaN for no values).
fn median_and_p90(values: &mut [f64]) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    let at = |tenths: usize| values.get(values.len() * tenths / 10).copied().unwrap_or(f64::NAN);
    (at(5), at(9))
}

//! Where the far field goes wrong on camera rays: for the pixels of an 80×45
//! view whose straight line meets no near ball, the far network's position
//! and finite-difference direction against the integrated ray (tolerance
//! 1e-10) at fractions of the path to the sky. Prints medians per fraction.
//!
//!   cargo run --release -p gravlensx-neural --example far_exit -- SCENE.json FIELDS.glxfields
use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::trace::{Method, RayStatus, TraceSettings, Tracer};
use gravlensx_neural::layout::{ray_sphere_exit, Region};
use gravlensx_neural::Fields;

mod common;

fn main() {
    let (args, scene) = common::args_and_scene("far_exit SCENE.json FIELDS.glxfields");
    let fields = Fields::load(std::path::Path::new(&args[2]), tch::Device::Cpu).unwrap();
    let c = scene.camera.clone().unwrap();
    let cam = Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), 80, 45, (0.0, 0.0));
    let layout = &fields.layout;
    let settings = TraceSettings { tolerance: 1e-10, ..TraceSettings::new(Method::Adaptive) };
    let sky_c = DVec3::from_array(layout.sky_center);
    let tracer = Tracer::to_sphere(&scene.spacetime, sky_c, layout.sky_radius, &[], settings);
    let fracs = [0.1, 0.25, 0.5, 0.75, 0.9, 1.0];
    let mut pos_err = vec![Vec::new(); fracs.len()];
    let mut dir_err = vec![Vec::new(); fracs.len()];
    let eps = fields.config.fd_step;
    for row in 0..cam.height {
        for col in 0..cam.width {
            let d = cam.pixel_direction(col, row);
            let p = cam.position;
            // Far-only by the straight line (no near ball on the way).
            let jump = layout.far_jump(p, d, None);
            if jump < ray_sphere_exit(p - sky_c, d, layout.sky_radius) - 1e-6 {
                continue;
            }
            let end = tracer.trace(p, d, &mut |_| {});
            if end.status != RayStatus::Sky {
                continue;
            }
            let taus: Vec<f64> = fracs.iter().map(|f| f * end.path_length).collect();
            let mut q: Vec<f64> = taus.iter().flat_map(|&t| [t - eps, t]).collect();
            q.sort_by(f64::total_cmp);
            let (_, states) = tracer.sample_path(p, d, &q);
            let start = [p.x, p.y, p.z, d.x, d.y, d.z].map(|v| v as f32);
            let tq: Vec<f32> = q.iter().map(|&t| t as f32).collect();
            let x = fields.positions(Region::Far, &[start], &tq, tq.len());
            for i in 0..fracs.len() {
                let (a, b) = (2 * i, 2 * i + 1);
                let (Some(_), Some((xb, vb))) = (states[a], states[b]) else { continue };
                let na = DVec3::new(x[3 * a] as f64, x[3 * a + 1] as f64, x[3 * a + 2] as f64);
                let nb = DVec3::new(x[3 * b] as f64, x[3 * b + 1] as f64, x[3 * b + 2] as f64);
                pos_err[i].push((nb - xb).length());
                dir_err[i].push(((nb - na).normalize()).angle_between(vb.normalize()).to_degrees());
            }
        }
    }
    for i in 0..fracs.len() {
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        println!(
            "tau {:.2}: {} rays, median pos err {:.3} M, median dir err {:.3} deg",
            fracs[i],
            pos_err[i].len(),
            med(&mut pos_err[i]),
            med(&mut dir_err[i])
        );
    }
}

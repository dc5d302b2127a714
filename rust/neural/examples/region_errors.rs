//! Where a trained field is wrong: fresh rays per region (from the
//! rendering distribution of starts), their errors binned by the signed
//! distance of the ray's constants from the hole's critical curve (negative:
//! escapes, positive: captured; near fields) and by where the ray starts (on
//! the boundary, as the renderer starts segments, or inside). Prints Markdown.
//! The exit direction is the finite-difference direction at the ray's last
//! sample still moving, against the integrated one.
//!
//!   cargo run --release --example region_errors -- SCENE.json FIELDS.glxfields [RAYS]

use std::sync::atomic::{AtomicBool, AtomicUsize};

use glam::DVec3;
use gravlensx_core::geodesic;
use gravlensx_neural::data;
use gravlensx_neural::layout::Region;
use gravlensx_neural::trust;
use gravlensx_neural::Fields;

mod common;

fn main() {
    let (args, scene) = common::args_and_scene("region_errors SCENE.json FIELDS.glxfields [RAYS]");
    let fields = Fields::load(std::path::Path::new(&args[2]), tch::Device::Cpu).expect("fields");
    let rays: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(2000);
    // The rendering distribution of starts, whatever the fields were trained on.
    let mut eval_cfg = fields.config.clone();
    eval_cfg.critical_share = 0.0;
    let cfg = &eval_cfg;
    let bins = [-1e9, -0.3, -0.1, -0.03, -0.01, 0.0, 0.01, 0.03, 0.1, 0.3, 1e9];
    for (i, region) in fields.layout.regions().into_iter().enumerate() {
        let d = data::generate(&scene, &fields.layout, cfg, region, rays, 1000 + i as u64, &AtomicUsize::new(0), &AtomicBool::new(false))
            .expect("data");
        let s = d.samples;
        let starts: Vec<[f32; 6]> = d.starts.chunks(6).map(|c| c.try_into().unwrap()).collect();
        let eps = cfg.fd_step as f32;
        let mut taus2 = Vec::with_capacity(d.rays * 2 * s);
        for r in 0..d.rays {
            let t = &d.taus[r * s..(r + 1) * s];
            taus2.extend_from_slice(t);
            taus2.extend(t.iter().map(|x| x + eps));
        }
        let x = fields.positions(region, &starts, &taus2, 2 * s);
        // (bin, boundary start) -> (rays, sum sq pos, sum sq vel)
        let mut acc = vec![[0.0f64; 4]; 2 * (bins.len() - 1)];
        let mut total = [0.0f64; 2];
        for (r, start) in starts.iter().enumerate().take(d.rays) {
            let p = DVec3::new(start[0] as f64, start[1] as f64, start[2] as f64);
            let dir = DVec3::new(start[3] as f64, start[4] as f64, start[5] as f64);
            let (crit, boundary) = match region {
                Region::Near(k) => {
                    let hole = &scene.spacetime.holes[fields.layout.near[k].hole];
                    let c = trust::photon_constants(&scene.spacetime, hole, p, dir).unwrap_or((0.0, 0.0));
                    let on_boundary =
                        ((p - fields.layout.center(k)).length() - (fields.layout.near[k].radius - fields.layout.margin)).abs() < 1e-3;
                    (geodesic::critical_curve_distance(hole.mass, hole.a, c.0, c.1), on_boundary)
                }
                Region::Far => (-1.0, false),
            };
            let (mut ex, mut ev) = (0.0, 0.0);
            // Direction error (degrees) at the last sample still moving (the exit's state).
            let mut exit_angle = 0.0;
            for j in 0..s {
                let o = (r * 2 * s + j) * 3;
                let o2 = (r * 2 * s + s + j) * 3;
                let xp = DVec3::new(x[o] as f64, x[o + 1] as f64, x[o + 2] as f64);
                let xq = DVec3::new(x[o2] as f64, x[o2 + 1] as f64, x[o2 + 2] as f64);
                let t = (r * s + j) * 3;
                let xt = DVec3::new(d.positions[t] as f64, d.positions[t + 1] as f64, d.positions[t + 2] as f64);
                let vt = DVec3::new(d.velocities[t] as f64, d.velocities[t + 1] as f64, d.velocities[t + 2] as f64);
                ex += (xp - xt).length_squared();
                ev += ((xq - xp) / eps as f64 - vt).length_squared();
                if vt.length_squared() > 0.5 {
                    exit_angle = ((xq - xp) / eps as f64).angle_between(vt).to_degrees();
                }
            }
            let b = bins.windows(2).position(|w| crit >= w[0] && crit < w[1]).unwrap_or(0);
            let slot = &mut acc[2 * b + boundary as usize];
            slot[0] += 1.0;
            slot[1] += ex / s as f64;
            slot[2] += ev / s as f64;
            slot[3] += exit_angle * exit_angle;
            total[0] += ex / s as f64;
            total[1] += ev / s as f64;
        }
        println!(
            "\n**{region:?}**: {} rays, position RMS {:.3} M, velocity RMS {:.4} (vector norms)\n",
            d.rays,
            (total[0] / d.rays as f64).sqrt(),
            (total[1] / d.rays as f64).sqrt()
        );
        println!("| critical distance | start | rays | position RMS (M) | share of position error | velocity RMS | share of velocity error | exit direction RMS (°) |");
        println!("|---|---|---|---|---|---|---|---|");
        for b in 0..bins.len() - 1 {
            for kind in 0..2 {
                let a = acc[2 * b + kind];
                if a[0] == 0.0 {
                    continue;
                }
                let range = |v: f64| if v.abs() > 1e8 { "∞".to_string() } else { format!("{v}") };
                println!(
                    "| {} … {} | {} | {} | {:.3} | {:.1} % | {:.4} | {:.1} % | {:.2} |",
                    range(bins[b]).replace("∞", "−∞"),
                    range(bins[b + 1]),
                    if kind == 1 { "boundary" } else { "inside" },
                    a[0],
                    (a[1] / a[0]).sqrt(),
                    100.0 * a[1] / total[0],
                    (a[2] / a[0]).sqrt(),
                    100.0 * a[2] / total[1],
                    (a[3] / a[0]).sqrt()
                );
            }
        }
    }
}

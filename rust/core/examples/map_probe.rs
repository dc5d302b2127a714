//! Dev probe: time and error of the lensing map against the full trace for
//! one scene: `cargo run --release -p gravlensx-core --example map_probe -- SCENE W H [TOL]`.
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{render, ClassicalShader, Image, Images, Pass, Progress, RenderOptions, RenderStats};
use gravlensx_core::sampler::{MapSettings, Sampling};
use gravlensx_core::scene::Scene;
use gravlensx_core::trace::{Method, TraceSettings};

/// The classical render (adaptive, default tolerance) as whole images.
fn images(scene: &Scene, cam: &Camera, opts: &RenderOptions) -> (Vec<(Pass, Image)>, RenderStats) {
    let shader = ClassicalShader::new(scene, cam, &opts.passes, TraceSettings::new(Method::Adaptive));
    let mut images = Images::new(cam.width, cam.height, &opts.passes);
    let stats = render(&shader, cam, opts, &Progress::default(), &mut |band| images.add(band)).unwrap();
    (images.passes, stats)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let json = std::fs::read_to_string(&args[1]).unwrap();
    let scene = gravlensx_core::parse_scene(&json, None).unwrap();
    let (w, h): (usize, usize) = (args[2].parse().unwrap(), args[3].parse().unwrap());
    let tols: Vec<f64> = args.get(4).map_or(vec![1e-4], |s| s.split(',').map(|t| t.parse().unwrap()).collect());
    let c = scene.camera.clone().unwrap();
    let cam = Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), w, h, (0.0, 0.0));
    let passes = vec![Pass::Combined, Pass::Direction, Pass::Status, Pass::Steps];
    let full = RenderOptions::full(passes.clone(), 1);
    let (ref_img, st) = images(&scene, &cam, &full);
    println!("full: {:.2} s traced {}", st.seconds, st.traced);
    for tol in tols {
        let dt: f64 = std::env::var("DT").map_or(1e-2, |v| v.parse().unwrap());
        let opts = RenderOptions {
            sampling: Sampling::Map(MapSettings { tolerance: tol, disk_tolerance: dt, ..Default::default() }),
            ..full.clone()
        };
        let (img, sm) = images(&scene, &cam, &opts);
        let a = &ref_img[0].1.data;
        let b = &img[0].1.data;
        let mut se = 0.0f64;
        let mut peak = 0.0f32;
        for k in 0..a.len() {
            if k % 4 == 3 {
                continue;
            }
            se += ((a[k] - b[k]) as f64).powi(2);
            peak = peak.max(a[k]);
        }
        let mse = se / (a.len() as f64 * 0.75);
        let psnr = 10.0 * (peak as f64 * peak as f64 / mse).log10();
        let (da, db) = (&ref_img[1].1.data, &img[1].1.data);
        let mut errs: Vec<f64> = (0..da.len() / 3)
            .map(|p| {
                let d: f64 = (0..3).map(|k| ((da[3 * p + k] - db[3 * p + k]) as f64).powi(2)).sum();
                d.sqrt()
            })
            .collect();
        errs.sort_by(|x, y| x.total_cmp(y));
        let mask: Vec<u8> = img[3].1.data.iter().map(|&v| if v > 0.0 { 255 } else { 0 }).collect();
        let mut pgm = format!("P5 {w} {h} 255\n").into_bytes();
        pgm.extend(mask);
        std::fs::write(format!("/tmp/traced_{tol:e}.pgm"), pgm).unwrap();
        let status_diff = ref_img[2].1.data.iter().zip(&img[2].1.data).filter(|(x, y)| x != y).count();
        println!("map tol {tol:e}: {:.2} s ({:.1}x) traced {:.2}% shadow-filled {} PSNR {psnr:.1} dB dir err p99.9 {:.2e} max {:.2e} status diff {}",
            sm.seconds, st.seconds / sm.seconds, 100.0 * sm.traced as f64 / sm.rays as f64, sm.shadow_filled,
            errs[(errs.len() as f64 * 0.999) as usize], errs[errs.len()-1], status_diff);
    }
}

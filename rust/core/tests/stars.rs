//! Point stars: found in every image the render made of them, with the
//! magnification of each, against flat-space projection and the point-lens
//! equation. Every test asserts a number.

// Index loops over RGB channels read like the sums they check.
#![allow(clippy::needless_range_loop)]

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{self, ClassicalShader, Images};
use gravlensx_core::stars::{find_images, solid_angle, splat, SkyHits, Star, StarField};
use gravlensx_core::{parse_scene, Method, Pass, Progress, RenderOptions, Scene, TraceSettings};

/// The passes the star finder reads, rendered with every ray traced at the
/// default settings.
fn rendered_hits(scene: &Scene) -> SkyHits {
    let cam = scene.camera.clone().unwrap();
    let passes = vec![Pass::Position, Pass::Status];
    let shader = ClassicalShader::new(scene, &cam, &passes, TraceSettings::new(Method::Adaptive));
    let opts = RenderOptions::full(passes.clone(), 1);
    let mut images = Images::new(cam.width, cam.height, &passes);
    render::render(&shader, &cam, &opts, &Progress::default(), &mut |b| images.add(b)).unwrap();
    SkyHits::from_passes(&images.passes[0].1, &images.passes[1].1, scene.sky.center)
}

/// Pixel coordinates of the direction `d` through a pinhole `cam` without
/// lens shift (independent of `Camera::direction`): None behind it.
fn project(cam: &Camera, vfov: f64, d: DVec3) -> Option<(f64, f64)> {
    let local = cam.rotation.transpose() * d;
    if local.z >= 0.0 {
        return None;
    }
    let f = 0.5 * cam.height as f64 / (0.5 * vfov).tan();
    Some((0.5 * cam.width as f64 + f * local.x / -local.z, 0.5 * cam.height as f64 - f * local.y / -local.z))
}

#[test]
fn far_from_every_hole_each_star_lands_where_it_projects_with_its_whole_flux() {
    let (w, h, vfov) = (160usize, 120usize, 50f64.to_radians());
    let json = format!(
        r#"{{"black_holes": [], "sky": {{"center": [3, -2, 1]}}, "camera": {{"position": [3, -2, 1], "look_at": [10, 30, 7], "vfov_deg": {}, "width": {w}, "height": {h}}}}}"#,
        vfov.to_degrees()
    );
    let scene = parse_scene(&json, None).unwrap();
    let cam = scene.camera.clone().unwrap();
    let stars = StarField { density: 3.0, ..Default::default() }.stars();
    let hits = rendered_hits(&scene);
    let images = find_images(&stars, &cam, &hits);
    // Every star inside the pixel centres' rectangle, exactly once, where it projects.
    let inside: Vec<(usize, (f64, f64))> = stars
        .iter()
        .enumerate()
        .filter_map(|(k, s)| project(&cam, vfov, s.direction).map(|p| (k, p)))
        .filter(|(_, (x, y))| *x > 0.5 && *x < w as f64 - 0.5 && *y > 0.5 && *y < h as f64 - 0.5)
        .collect();
    assert!(inside.len() > 300, "{} stars in view", inside.len());
    assert_eq!(images.len(), inside.len(), "one image per star in view");
    let mut worst: f64 = 0.0;
    for (k, (x, y)) in &inside {
        let im = images.iter().find(|im| im.star as usize == *k).expect("every star in view has its image");
        worst = worst.max(((im.x - x).powi(2) + (im.y - y).powi(2)).sqrt());
        assert!((im.magnification - 1.0).abs() < 1e-3, "flat space magnifies by {}", im.magnification);
    }
    assert!(worst < 0.05, "star positions off by {worst} px");
    // Radiance × each pixel's solid angle, summed, is the stars' flux.
    let (light, _) = splat(&stars, &images, &cam, 1.0);
    let frame = |x: f64, y: f64| cam.frame_direction(x / w as f64, y / h as f64);
    let mut seen = [0.0f64; 3];
    for r in 0..h {
        for c in 0..w {
            let (x, y) = (c as f64, r as f64);
            let omega = solid_angle(frame(x, y), frame(x + 1.0, y), frame(x + 1.0, y + 1.0))
                + solid_angle(frame(x, y), frame(x + 1.0, y + 1.0), frame(x, y + 1.0));
            for ch in 0..3 {
                seen[ch] += light.data[(r * w + c) * 3 + ch] as f64 * omega;
            }
        }
    }
    for ch in 0..3 {
        let expect: f64 =
            inside.iter().map(|(k, _)| stars[*k].flux * gravlensx_core::disk::blackbody_rgb(stars[*k].temperature)[ch] as f64).sum();
        assert!((seen[ch] / expect - 1.0).abs() < 0.01, "channel {ch}: flux {} against {expect}", seen[ch]);
    }
}

#[test]
fn a_distant_point_lens_gives_two_images_with_paczynski_magnification() {
    // Lens 4·10⁶ M from the camera, stars on a sky sphere 4·10⁸ M away:
    // impact parameters of thousands of M, where the next order of the
    // deflection (15π/16 · M/b of it) is 0.1 %. θ_E² = 4M D_ls / (D_l D_s),
    // 20 pixels here.
    let (d_l, d_s): (f64, f64) = (4e6, 4e8);
    let theta_e = (4.0 * (d_s - d_l) / (d_l * d_s)).sqrt();
    let (w, vfov) = (200usize, 10.0 * theta_e);
    let json = format!(
        r#"{{"black_holes": [{{"position": [0, 0, 0], "mass": 1}}],
            "sky": {{"radius": {d_s}, "center": [0, {}, 0]}},
            "camera": {{"position": [0, {}, 0], "look_at": [0, 0, 0], "vfov_deg": {}, "width": {w}, "height": {w}}}}}"#,
        -d_l,
        -d_l,
        vfov.to_degrees()
    );
    let scene = parse_scene(&json, None).unwrap();
    let cam = scene.camera.clone().unwrap();
    let us: [f64; 6] = [0.3, 0.5, 0.8, 1.2, 2.0, 3.0];
    let stars: Vec<Star> = us
        .iter()
        .enumerate()
        .map(|(k, &u)| {
            let angle = std::f64::consts::TAU * k as f64 / us.len() as f64;
            let offset = DVec3::new(angle.cos(), 0.0, angle.sin());
            let beta = u * theta_e;
            Star { direction: DVec3::Y * beta.cos() + offset * beta.sin(), flux: 1.0, temperature: 6500.0 }
        })
        .collect();
    let images = find_images(&stars, &cam, &rendered_hits(&scene));
    let f = 0.5 * w as f64 / (0.5 * vfov).tan();
    for (k, &u) in us.iter().enumerate() {
        let mine: Vec<_> = images.iter().filter(|im| im.star as usize == k).collect();
        assert_eq!(mine.len(), 2, "u = {u}: {} images", mine.len());
        let total: f64 = mine.iter().map(|im| im.magnification).sum();
        let expect = (u * u + 2.0) / (u * (u * u + 4.0).sqrt());
        assert!((total / expect - 1.0).abs() < 0.02, "u = {u}: μ = {total}, point lens {expect}");
        // θ± = (u ± √(u² + 4))/2 θ_E, on either side of the lens.
        let root = (u * u + 4.0).sqrt();
        let mut radii: Vec<f64> = mine.iter().map(|im| (im.x - 0.5 * w as f64).hypot(im.y - 0.5 * w as f64)).collect();
        radii.sort_by(f64::total_cmp);
        for (seen, theta) in radii.iter().zip([0.5 * (root - u) * theta_e, 0.5 * (root + u) * theta_e]) {
            let want = f * theta.tan();
            assert!((seen - want).abs() < 0.5, "u = {u}: image at {seen} px, lens equation {want} px");
        }
    }
}

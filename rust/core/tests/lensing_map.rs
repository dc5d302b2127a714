//! The lensing map against the full trace: every test compares numbers.

use glam::DVec3;
use gravlensx_core::camera::Camera;
use gravlensx_core::render::{render, ClassicalShader, Image, Images, Pass, Progress, RenderOptions, RenderStats};
use gravlensx_core::sampler::{MapSettings, Sampling};
use gravlensx_core::trace::{Method, TraceSettings};
use gravlensx_core::{parse_scene, Scene};

fn scene(json: &str) -> Scene {
    parse_scene(json, None).unwrap()
}

fn paper_scene(name: &str) -> Scene {
    let path = format!("{}/../../examples/{name}.json", env!("CARGO_MANIFEST_DIR"));
    scene(&std::fs::read_to_string(path).unwrap())
}

fn resized(scene: &Scene, w: usize, h: usize) -> Camera {
    let c = scene.camera.clone().unwrap();
    Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), w, h, (0.0, 0.0))
}

/// The classical render of `scene` through `cam` (adaptive, default tolerance) as whole images.
fn images(scene: &Scene, cam: &Camera, opts: &RenderOptions) -> (Vec<(Pass, Image)>, RenderStats) {
    let shader = ClassicalShader::new(scene, cam, &opts.passes, TraceSettings::new(Method::Adaptive));
    let mut images = Images::new(cam.width, cam.height, &opts.passes);
    let stats = render(&shader, cam, opts, &Progress::default(), &mut |band| images.add(band)).unwrap();
    (images.passes, stats)
}

fn run(scene: &Scene, cam: &Camera, passes: &[Pass], sampling: Sampling) -> (Vec<(Pass, Image)>, RenderStats) {
    images(scene, cam, &RenderOptions { passes: passes.to_vec(), samples: 1, sampling })
}

/// The map point sampled, as the full trace is: these tests compare its
/// interpolation with the trace ray for ray (film_quality.rs tests its
/// filters and refined samples against a supersampled trace).
fn map(tolerance: f64) -> Sampling {
    Sampling::Map(MapSettings { tolerance, ..MapSettings::point_sampled() })
}

fn pass(images: &[(Pass, Image)], p: Pass) -> &Image {
    &images.iter().find(|(q, _)| *q == p).unwrap().1
}

/// Largest distance between the exit directions of two renders, radians
/// (chord ≈ angle), over pixels both see escape.
fn max_direction_error(a: &Image, b: &Image) -> f64 {
    a.data
        .chunks(3)
        .zip(b.data.chunks(3))
        .filter(|(x, y)| x.iter().any(|v| *v != 0.0) && y.iter().any(|v| *v != 0.0))
        .map(|(x, y)| (0..3).map(|k| ((x[k] - y[k]) as f64).powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max)
}

/// PSNR of the RGB of `combined` against a reference, peak = the reference's brightest channel.
fn psnr(reference: &Image, test: &Image) -> f64 {
    let mut se = 0.0;
    let mut peak = 0.0f32;
    let mut n = 0usize;
    for (k, (a, b)) in reference.data.iter().zip(&test.data).enumerate() {
        if k % 4 == 3 {
            continue;
        }
        se += ((a - b) as f64).powi(2);
        peak = peak.max(*a);
        n += 1;
    }
    10.0 * ((peak as f64).powi(2) / (se / n as f64)).log10()
}

#[test]
fn flat_space_map_is_straight_lines_and_traces_little() {
    // A hole of negligible mass far behind the camera: the sky sphere's rays are straight.
    let s = scene(
        r#"{"black_holes": [{"position": [0, 0, -900], "mass": 1e-9}], "sky": {"radius": 1000},
            "camera": {"position": [0, 0, 0], "look_at": [0, 1, 0], "up": [0, 0, 1], "vfov_deg": 60, "width": 256, "height": 144}}"#,
    );
    let cam = s.camera.clone().unwrap();
    let (img, st) = run(&s, &cam, &[Pass::Direction, Pass::Status], map(1e-4));
    let dirs = pass(&img, Pass::Direction);
    let mut worst = 0.0f64;
    for row in 0..cam.height {
        for col in 0..cam.width {
            let d = cam.pixel_direction(col, row);
            let got = &dirs.data[3 * (row * cam.width + col)..][..3];
            worst = worst.max((DVec3::new(got[0] as f64, got[1] as f64, got[2] as f64) - d).length());
        }
    }
    assert!(worst < 1e-5, "interpolated exit directions are off straight lines by {worst:e}");
    assert!(pass(&img, Pass::Status).data.iter().all(|&v| v == 0.0));
    let share = st.traced as f64 / st.rays as f64;
    assert!(share < 0.03, "traced share {share}");
    assert_eq!(st.rays, (cam.width * cam.height) as u64);
}

#[test]
fn schwarzschild_shadow_edge_matches_the_full_trace() {
    let s = scene(
        r#"{"black_holes": [{"position": [0, 0, 0], "mass": 1, "capture_radius": 1.5}], "sky": {"radius": 200},
            "camera": {"position": [0, -40, 0], "look_at": [0, 0, 0], "up": [0, 0, 1], "vfov_deg": 30, "width": 160, "height": 120}}"#,
    );
    let cam = s.camera.clone().unwrap();
    let (full, _) = run(&s, &cam, &[Pass::Status], Sampling::Full);
    let (m, st) = run(&s, &cam, &[Pass::Status], map(1e-3));
    let (a, b) = (&pass(&full, Pass::Status).data, &pass(&m, Pass::Status).data);
    let captured = a.iter().filter(|&&v| v == 1.0).count();
    assert!(captured > 500, "the shadow is in the picture ({captured} px)");
    let differ = a.iter().zip(b).filter(|(x, y)| x != y).count();
    assert_eq!(differ, 0, "status differs from the full trace on {differ} pixels");
    assert!(st.shadow_filled > 0, "the inside of the shadow is filled without tracing");
    assert!(st.traced * 4 < st.rays * 3, "{st:?}");
}

#[test]
fn paper_scenes_stay_within_the_error_bound() {
    for (name, min_psnr) in [("two_black_holes", 60.0), ("three_black_holes", 50.0)] {
        let s = paper_scene(name);
        let cam = resized(&s, 192, 108);
        let passes = [Pass::Combined, Pass::Direction, Pass::Status];
        let (full, _) = run(&s, &cam, &passes, Sampling::Full);
        let tol = 1e-3;
        let (m, st) = run(&s, &cam, &passes, map(tol));
        let err = max_direction_error(pass(&full, Pass::Direction), pass(&m, Pass::Direction));
        let db = psnr(pass(&full, Pass::Combined), pass(&m, Pass::Combined));
        let (a, b) = (&pass(&full, Pass::Status).data, &pass(&m, Pass::Status).data);
        let differ = a.iter().zip(b).filter(|(x, y)| x != y).count();
        eprintln!("{name}: max direction error {err:.2e} rad, {db:.1} dB, {differ} status differences, traced {}/{}", st.traced, st.rays);
        assert!(err <= tol, "{name}: exit-direction error {err:e} above the tolerance {tol:e}");
        assert!(db >= min_psnr, "{name}: {db:.1} dB against the full trace");
        assert!(differ <= 4, "{name}: status differs on {differ} pixels");
        assert!(st.traced < st.rays, "{name}: {st:?}");
    }
}

#[test]
fn a_thin_ring_disk_is_never_skipped() {
    // A ring 0.1 M wide, seen from 50 M: thinner than the coarse lattice by far.
    let s = scene(
        r#"{"black_holes": [{"position": [0, 0, 0], "mass": 1, "spin": [0, 0, 0.5], "capture_radius": 1.6,
              "disk": {"inner_radius": 10.0, "outer_radius": 10.1}}],
            "sky": {"radius": 200},
            "camera": {"position": [0, -50, 12], "look_at": [0, 0, 0], "up": [0, 0, 1], "vfov_deg": 40, "width": 200, "height": 120}}"#,
    );
    let cam = s.camera.clone().unwrap();
    let (full, _) = run(&s, &cam, &[Pass::Alpha], Sampling::Full);
    let (m, _) = run(&s, &cam, &[Pass::Alpha], map(1e-3));
    let (a, b) = (&pass(&full, Pass::Alpha).data, &pass(&m, Pass::Alpha).data);
    let ring = a.iter().filter(|&&v| v > 0.0).count();
    assert!(ring > 100, "the ring is in the picture ({ring} px)");
    let missed = a.iter().zip(b).filter(|(x, y)| **x > 0.0 && **y == 0.0).count();
    let extra = a.iter().zip(b).filter(|(x, y)| **x == 0.0 && **y > 0.0).count();
    assert!(missed <= ring / 100 && extra <= ring / 100, "ring pixels: {ring}, missed {missed}, extra {extra}");
}

/// The point-sampled map of a hole whose shadow is smaller than the
/// coarse lattice's node spacing and centred between nodes, against the
/// full trace: (shadow pixels, status differences, rays traced, rays),
/// at map `tolerance`.
fn shadow_between_nodes(tolerance: f64) -> (usize, usize, u64, u64) {
    let spacing = MapSettings::default().cell / 2;
    let (w, h) = (8 * spacing, 6 * spacing);
    let vfov: f64 = 20.0;
    let camera = |holes: &str| {
        scene(&format!(
            r#"{{"black_holes": [{holes}], "sky": {{"radius": 1000}},
                "camera": {{"position": [0, 0, 0], "look_at": [0, 1, 0], "up": [0, 0, 1], "vfov_deg": {vfov}, "width": {w}, "height": {h}}}}}"#
        ))
    };
    // Between the nodes of columns 3s and 4s and of rows 2s and 3s, the
    // shadow's radius (3√3 M / distance, far away) 0.3 of the spacing.
    let cam = camera(r#"{"position": [0, 500, 0], "mass": 1}"#).camera.clone().unwrap();
    let s = spacing as f64;
    let toward = cam.direction((3.5 * s + 0.5) / w as f64, (2.5 * s + 0.5) / h as f64);
    let distance = 100.0;
    let pixel = vfov.to_radians() / h as f64;
    let mass = 0.3 * s * pixel * distance / 27f64.sqrt();
    let p = toward * distance;
    let sc = camera(&format!(r#"{{"position": [{}, {}, {}], "mass": {mass}}}"#, p.x, p.y, p.z));
    let (full, _) = run(&sc, &cam, &[Pass::Status], Sampling::Full);
    let (m, st) = run(&sc, &cam, &[Pass::Status], Sampling::Map(MapSettings { tolerance, ..MapSettings::point_sampled() }));
    let (a, b) = (&pass(&full, Pass::Status).data, &pass(&m, Pass::Status).data);
    for row in (0..h).step_by(spacing) {
        for col in (0..w).step_by(spacing) {
            assert_eq!(a[row * w + col], 0.0, "node ({col}, {row}) lies in the shadow");
        }
    }
    let shadow = a.iter().filter(|&&v| v == 1.0).count();
    let differ = a.iter().zip(b).filter(|(x, y)| x != y).count();
    (shadow, differ, st.traced, st.rays)
}

#[test]
fn a_shadow_between_the_lattice_nodes_is_found() {
    // No node lands in the shadow: the lensing around it must make the
    // checks split the cells down to it. At a tolerance that lets any
    // bending through (the mutation check), it is lost.
    let (shadow, differ, traced, rays) = shadow_between_nodes(MapSettings::default().tolerance);
    let (_, lost, _, _) = shadow_between_nodes(1.0);
    eprintln!("shadow {shadow} px, {differ} status differences, traced {traced} of {rays}; blind to bending: {lost} lost");
    assert!(shadow >= 20, "the shadow is in the picture ({shadow} px)");
    assert_eq!(differ, 0, "status differs from the full trace on {differ} of the shadow's {shadow} pixels");
    assert!(traced * 2 < rays, "the map traced {traced} of {rays} rays");
    assert!(lost >= shadow / 2, "a map blind to bending lost only {lost} of {shadow} shadow pixels");
}

#[test]
fn full_sampling_is_the_per_pixel_trace_bit_for_bit() {
    let s = paper_scene("two_black_holes");
    let cam = resized(&s, 48, 27);
    let (img, st) = run(&s, &cam, &[Pass::Combined], Sampling::Full);
    assert_eq!(st.traced, st.rays);
    let shader = ClassicalShader::new(&s, &cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let combined = pass(&img, Pass::Combined);
    for row in 0..cam.height {
        for col in 0..cam.width {
            let px = shader.shade(cam.pixel_direction(col, row));
            let got = &combined.data[4 * (row * cam.width + col)..][..3];
            assert_eq!(got, &px.rgb[..], "pixel ({col}, {row})");
        }
    }
}

#[test]
fn supersampling_is_interpolated_inside_smooth_cells() {
    let s = paper_scene("two_black_holes");
    let cam = resized(&s, 96, 54);
    let opts = |sampling| RenderOptions { passes: vec![Pass::Combined], samples: 3, sampling };
    let (full, sf) = images(&s, &cam, &opts(Sampling::Full));
    let (m, sm) = images(&s, &cam, &opts(map(1e-3)));
    assert_eq!(sm.rays, sf.rays);
    assert!(sm.traced * 2 < sf.traced, "map traced {} of {}", sm.traced, sf.traced);
    let db = psnr(&full[0].1, &m[0].1);
    assert!(db > 50.0, "{db:.1} dB");
}

#[test]
fn twelve_disks_on_one_plane_are_all_composited() {
    // Twelve coplanar disks of twelve feather-weight holes, all covering the
    // origin, which the camera looks straight down at: the first step that
    // reaches the plane crosses all twelve annuli at once.
    let hole = |k: usize| {
        let x = 200.0 + 30.0 * k as f64;
        format!(r#"{{"position": [{x}, 0, 0], "mass": 1e-6, "disk": {{"inner_radius": 150, "outer_radius": 1000}}}}"#)
    };
    let scene_of = |holes: &[String]| {
        scene(&format!(
            r#"{{"black_holes": [{}], "sky": {{"radius": 4000}},
                "camera": {{"position": [0, 0, 50], "look_at": [0, 0, 0], "up": [0, 1, 0], "vfov_deg": 10, "width": 8, "height": 8}}}}"#,
            holes.join(",")
        ))
    };
    let transmitted = |s: &Scene| {
        let cam = s.camera.clone().unwrap();
        let (img, _) = run(s, &cam, &[Pass::Alpha], Sampling::Full);
        1.0 - pass(&img, Pass::Alpha).data[27] as f64
    };
    let all: Vec<String> = (0..12).map(hole).collect();
    let expected: f64 = (0..12).map(|k| transmitted(&scene_of(&[hole(k)]))).product();
    let t12 = transmitted(&scene_of(&all));
    assert!(expected > 1e-6 && expected < 0.9, "the twelve disks hide part of the sky ({expected})");
    assert!((t12 - expected).abs() < 1e-4, "twelve disks transmit {t12}, the product of each alone is {expected}");
}

#[test]
fn position_pass_is_the_exit_point_on_the_sky_sphere() {
    // Flat space: the exit point is where the straight pixel ray meets the
    // sphere, camera + R·d (the camera is its centre).
    let flat = scene(
        r#"{"black_holes": [{"position": [0, 0, -900], "mass": 1e-9}], "sky": {"radius": 1000, "center": [3, -2, 1]},
            "camera": {"position": [3, -2, 1], "look_at": [3, 1, 1], "up": [0, 0, 1], "vfov_deg": 60, "width": 64, "height": 36}}"#,
    );
    let cam = flat.camera.clone().unwrap();
    for sampling in [Sampling::Full, map(1e-4)] {
        let (img, _) = run(&flat, &cam, &[Pass::Position], sampling);
        let pos = pass(&img, Pass::Position);
        assert_eq!(pos.channels, 3);
        let mut worst = 0.0f64;
        for row in 0..cam.height {
            for col in 0..cam.width {
                let want = cam.position + 1000.0 * cam.pixel_direction(col, row);
                let got = &pos.data[3 * (row * cam.width + col)..][..3];
                worst = worst.max((DVec3::new(got[0] as f64, got[1] as f64, got[2] as f64) - want).length());
            }
        }
        // f32 of a 1000 M vector: ~1e-4 M resolution.
        assert!(worst < 2e-3, "exit points off the straight rays' by {worst:e} M");
    }
    // A hole: exit points lie on the sphere where rays escape, are zero in the
    // shadow, and the map's agree with the full trace.
    let s = scene(
        r#"{"black_holes": [{"position": [0, 0, 0], "mass": 1}], "sky": {"radius": 200, "center": [0, -40, 0]},
            "camera": {"position": [0, -40, 0], "look_at": [0, 0, 0], "up": [0, 0, 1], "vfov_deg": 30, "width": 96, "height": 72}}"#,
    );
    let cam = s.camera.clone().unwrap();
    let (full, _) = run(&s, &cam, &[Pass::Position, Pass::Status], Sampling::Full);
    let (m, _) = run(&s, &cam, &[Pass::Position, Pass::Status], map(1e-4));
    let centre = DVec3::new(0.0, -40.0, 0.0);
    let (status, pf, pm) = (&pass(&full, Pass::Status).data, &pass(&full, Pass::Position).data, &pass(&m, Pass::Position).data);
    let mut worst_radius = 0.0f64;
    let mut worst_map = 0.0f64;
    let mut escaped = 0;
    for (k, &st) in status.iter().enumerate() {
        let p = DVec3::new(pf[3 * k] as f64, pf[3 * k + 1] as f64, pf[3 * k + 2] as f64);
        let q = DVec3::new(pm[3 * k] as f64, pm[3 * k + 1] as f64, pm[3 * k + 2] as f64);
        if st == 0.0 {
            escaped += 1;
            worst_radius = worst_radius.max(((p - centre).length() - 200.0).abs());
            if pass(&m, Pass::Status).data[k] == 0.0 {
                worst_map = worst_map.max((p - q).length());
            }
        } else {
            assert_eq!(p, DVec3::ZERO, "a captured ray has no exit point");
        }
    }
    assert!(escaped > 1000 && escaped < status.len(), "{escaped} of {} escaped", status.len());
    assert!(worst_radius < 1e-2, "exit points off the sphere by {worst_radius:e} M");
    // tolerance 1e-4 rad of direction at 200 M: 0.02 M of exit point.
    assert!(worst_map < 0.05, "map exit points differ from the full trace by {worst_map:e} M");
}

/// Root-mean-square difference of the RGB of two `combined` images.
fn rms(a: &Image, b: &Image) -> f64 {
    let (mut se, mut n) = (0.0, 0usize);
    for (k, (x, y)) in a.data.iter().zip(&b.data).enumerate() {
        if k % 4 != 3 {
            se += ((x - y) as f64).powi(2);
            n += 1;
        }
    }
    (se / n as f64).sqrt()
}

#[test]
fn a_one_pixel_checker_sky_does_not_alias() {
    // A Schwarzschild hole before an equirectangular checker of black and
    // white texels 1/3° wide: one texel per pixel at the image's scale
    // (30° over 90 rows), far less where the hole magnifies the sky. The
    // reference is the full trace 16× supersampled (samples = 4).
    let mut s = scene(
        r#"{"black_holes": [{"position": [0, 0, 0], "mass": 1, "capture_radius": 1.5}], "sky": {"radius": 200},
            "camera": {"position": [0, -40, 0], "look_at": [0, 0, 0], "up": [0, 0, 1], "vfov_deg": 30, "width": 160, "height": 90}}"#,
    );
    let (tw, th) = (1080, 540);
    let texels = (0..tw * th).map(|k| if (k % tw + k / tw) % 2 == 0 { [1.0f32; 3] } else { [0.0; 3] }).collect();
    s.sky.texture = Some(gravlensx_core::texture::Texture::new(tw, th, texels));
    let base = s.camera.clone().unwrap();
    let frame = |shift_px: f64| {
        Camera::pinhole_vfov(base.position, base.rotation, 30f64.to_radians(), base.width, base.height, (shift_px / base.width as f64, 0.0))
    };
    let opts = |samples, sampling| RenderOptions { passes: vec![Pass::Combined], samples, sampling };
    let render_at = |shift_px: f64, samples, sampling| images(&s, &frame(shift_px), &opts(samples, sampling)).0;
    let reference = render_at(0.0, 4, Sampling::Full);
    let filtered = Sampling::Map(MapSettings { tolerance: 1e-3, ..Default::default() });
    let point = Sampling::Map(MapSettings { tolerance: 1e-3, ..MapSettings::point_sampled() });
    let (f0, p0) = (render_at(0.0, 1, filtered), render_at(0.0, 1, point));
    let (e_filtered, e_point) = (rms(&reference[0].1, &f0[0].1), rms(&reference[0].1, &p0[0].1));
    // Flicker: the same map render after the camera pans by half a pixel.
    let (f1, p1) = (render_at(0.5, 1, filtered), render_at(0.5, 1, point));
    let (flicker_filtered, flicker_point) = (rms(&f0[0].1, &f1[0].1), rms(&p0[0].1, &p1[0].1));
    eprintln!(
        "checker sky: rms error against 16× supersampled full {e_point:.4} point-sampled, {e_filtered:.4} filtered; \
         half-pixel pan flicker {flicker_point:.4} point-sampled, {flicker_filtered:.4} filtered"
    );
    // Measured: 0.145 → 0.046 against the reference, flicker 0.243 → 0.074.
    assert!(e_point > 0.1, "the point-sampled checker aliases ({e_point:.4})");
    assert!(e_filtered < 0.4 * e_point, "filtered error {e_filtered:.4} against point-sampled {e_point:.4}");
    assert!(flicker_filtered < 0.4 * flicker_point, "flicker {flicker_filtered:.4} filtered, {flicker_point:.4} point-sampled");
}

/// Two map settings on a paper scene at 480×270, point sampled, each
/// against the full trace.
struct MapPair {
    stats: [RenderStats; 2],
    /// Pixels whose status differs from the full trace's.
    status_diffs: [usize; 2],
    /// PSNR of `combined` against the full trace, dB.
    db: [f64; 2],
    /// The second setting's largest exit-direction error against the full trace.
    direction_error: f64,
}

fn map_pair(s: &Scene, settings: [MapSettings; 2]) -> MapPair {
    let cam = resized(s, 480, 270);
    let passes = [Pass::Combined, Pass::Direction, Pass::Status];
    let (full, _) = run(s, &cam, &passes, Sampling::Full);
    let [(a, a_stats), (b, b_stats)] = settings.map(|m| run(s, &cam, &passes, Sampling::Map(m)));
    let statuses = |m: &[(Pass, Image)]| {
        let (x, y) = (&pass(&full, Pass::Status).data, &pass(m, Pass::Status).data);
        x.iter().zip(y).filter(|(p, q)| p != q).count()
    };
    let db = |m: &[(Pass, Image)]| psnr(pass(&full, Pass::Combined), pass(m, Pass::Combined));
    MapPair {
        status_diffs: [statuses(&a), statuses(&b)],
        db: [db(&a), db(&b)],
        direction_error: max_direction_error(pass(&full, Pass::Direction), pass(&b, Pass::Direction)),
        stats: [a_stats, b_stats],
    }
}

#[test]
fn the_cubic_check_traces_fewer_rays_for_the_same_statuses_and_error() {
    for name in ["two_black_holes", "three_black_holes"] {
        let with = |cubic_check| MapSettings { cubic_check, ..MapSettings::point_sampled() };
        let m = map_pair(&paper_scene(name), [with(false), with(true)]);
        let (err, [bilinear, cubic]) = (m.direction_error, m.db);
        let share = m.stats[1].traced as f64 / m.stats[0].traced as f64;
        eprintln!(
            "{name}: traced {} -> {} ({share:.3}), {bilinear:.2} -> {cubic:.2} dB, direction error {err:.2e}",
            m.stats[0].traced, m.stats[1].traced
        );
        assert!(share < 0.96, "{name}: the cubic check traces {share:.3} of the bilinear check's rays");
        assert_eq!(m.status_diffs, [0, 0], "{name}: statuses differ from the full trace");
        assert!(cubic >= bilinear - 0.5, "{name}: {cubic:.2} dB against {bilinear:.2} dB");
        assert!(err <= gravlensx_core::sampler::DEFAULT_MAP_TOLERANCE, "{name}: exit-direction error {err:e}");
    }
}

#[test]
fn far_nodes_traced_loosely_keep_every_status_and_the_error() {
    for name in ["two_black_holes", "three_black_holes"] {
        let s = paper_scene(name);
        let with = |far_slack| MapSettings { far_slack, ..MapSettings::point_sampled() };
        let m = map_pair(&s, [with(1.0), with(gravlensx_core::sampler::DEFAULT_FAR_SLACK)]);
        let (err, [tight, loose]) = (m.direction_error, m.db);
        let share = m.stats[1].evaluations as f64 / m.stats[0].evaluations as f64;
        eprintln!(
            "{name}: evaluations {} -> {} ({share:.3}), rays {} -> {}, {tight:.2} -> {loose:.2} dB, direction error {err:.2e}",
            m.stats[0].evaluations, m.stats[1].evaluations, m.stats[0].traced, m.stats[1].traced
        );
        // Most of a far node's steps are on its inbound leg, which every ray
        // takes loose (`TraceSettings::inbound_slack`); the far slack adds
        // its near and outbound steps.
        assert!(share < 0.985, "{name}: far nodes loose take {share:.3} of the evaluations");
        assert_eq!(m.status_diffs, [0, 0], "{name}: statuses differ from the full trace");
        assert!(loose >= tight - 0.5, "{name}: {loose:.2} dB against {tight:.2} dB");
        assert!(err <= gravlensx_core::sampler::DEFAULT_MAP_TOLERANCE, "{name}: exit-direction error {err:e}");
        // A loose trace dropped for a tight one is work, not another ray:
        // at 16×9 every sample is traced, some twice.
        let passes = [Pass::Combined, Pass::Direction, Pass::Status];
        let (_, tiny) = run(&s, &resized(&s, 16, 9), &passes, Sampling::Map(with(gravlensx_core::sampler::DEFAULT_FAR_SLACK)));
        assert!(tiny.traced <= 16 * 9, "{name}: {} rays traced for 144 samples", tiny.traced);
    }
}

//! The trust checks: thresholds by name, the image-tile spot checks, the
//! image points they place rays at, and the conservation check's physics.

use glam::DVec3;
use gravlensx_core::render::{ClassicalShader, Pass};
use gravlensx_core::scene::{parse_scene, Scene};
use gravlensx_core::shader::RayRecord;
use gravlensx_core::trace::{Method, RayStatus, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::shader::{Flag, NeuralShader};
use gravlensx_neural::trust::TrustSettings;

use crate::common::{camera, fields, options, pixel_dirs, three_holes, two_holes};

#[test]
fn trust_thresholds_are_set_by_name_and_bad_ones_are_refused_naming_the_key() {
    let d = TrustSettings::default();
    assert_eq!(TrustSettings::KEYS.len(), d.values().len());
    let t = d.with(&[("speed_tolerance".into(), 0.5), ("critical_band".into(), 0.0)]).unwrap();
    assert_eq!(t.values(), [d.invariant_tolerance, 0.5, 0.0, d.flow_tolerance, d.spot_tolerance, d.spot_spacing]);
    assert_eq!(d.with(&[("spot_spacing".into(), 2.5)]).unwrap().spot_spacing, 2.5);
    assert_eq!(TrustSettings::preset("strict").unwrap().values(), d.values());
    let lean = TrustSettings::preset("lean").unwrap();
    assert!(lean.invariant_tolerance.is_infinite() && lean.spot_tolerance > d.spot_tolerance, "{lean:?}");
    assert_eq!(TrustSettings::preset("loose").unwrap_err().field, "trust.preset");
    for (name, v, field) in [
        ("speed", 0.1, "trust.speed"),
        ("critical_band", -1.0, "trust.critical_band"),
        ("invariant_tolerance", f64::NAN, "trust.invariant_tolerance"),
        ("spot_spacing", 0.5, "trust.spot_spacing"),
        ("spot_spacing", f64::INFINITY, "trust.spot_spacing"),
    ] {
        let e = d.with(&[(name.to_string(), v)]).unwrap_err();
        assert_eq!(e.field, field, "{e}");
    }
}

/// Angle between two rays' exits on the sky (where the sky is looked up);
/// π when their status differs, 0 when both are captured.
fn exit_error(scene: &Scene, a: &RayRecord, b: &RayRecord) -> f64 {
    match (a.status, b.status) {
        (RayStatus::Sky, RayStatus::Sky) => {
            let c = scene.sky.center;
            (a.exit_point - c).angle_between(b.exit_point - c)
        }
        (RayStatus::Captured, RayStatus::Captured) => 0.0,
        _ => std::f64::consts::PI,
    }
}

/// The image-tile spot checks on a 96×54 view of the two-hole scene, against
/// the classical exits, in the full sampler's batches (4096 rays), at the
/// tests' 3 px tolerance (the test preset is a few pixels off nearly
/// everywhere). The conservation check keeps ξ and η and cannot see an
/// error of the deflection within the ray's plane, nor any far-field error;
/// the spot checks must. The bars are the figures measured in
/// benchmarks/neural_trust.md ("The tests' view") with some slack: of the
/// unflagged rays, 0.0 % more than 3 px off (bar 1 %) and 8.5 % more than
/// 1 px (bar 12 %), at 83.7 % flagged (bar 90 %); without spot checks 65 %
/// and 96 % of the unflagged rays are that far off.
#[test]
fn image_tile_spot_checks_leave_under_one_percent_of_unflagged_rays_three_pixels_off() {
    let scene = two_holes();
    let (w, h) = (96, 54);
    let cam = camera(&scene, w, h);
    let pixel = 60f64.to_radians() / h as f64;
    let f = fields();
    let classical = ClassicalShader::new(&scene, &cam, &[Pass::Combined], TraceSettings::new(Method::Adaptive));
    let dirs = pixel_dirs(&cam);
    let records: Vec<RayRecord> = dirs.iter().map(|&d| classical.record(d)).collect();
    let sh = NeuralShader::new(f, &scene, &cam, &[Pass::Combined], options(true));
    let mut tiles = sh.trace(&dirs);
    let unchecked = tiles.clone();
    let mut spots = 0;
    for (chunk, d) in tiles.chunks_mut(4096).zip(dirs.chunks(4096)) {
        spots += sh.spot_check(d, chunk);
    }
    // Errors of the exits delivered (spot-corrected ones with the spot checks):
    // (share of the unflagged rays more than `px` off, share flagged).
    let share = |t: &[(RayRecord, Option<Flag>, f64)], px: f64| {
        let kept: Vec<f64> = t.iter().zip(&records).filter(|(t, _)| t.1.is_none()).map(|(t, r)| exit_error(&scene, &t.0, r)).collect();
        let bad = kept.iter().filter(|&&e| e > px * pixel).count();
        (bad as f64 / kept.len().max(1) as f64, 1.0 - kept.len() as f64 / t.len() as f64)
    };
    for px in [1.0, 3.0] {
        let (u, fu) = share(&unchecked, px);
        let (n, ft) = share(&tiles, px);
        eprintln!(
            "unflagged rays off by > {px} px: {:.1} % ({:.1} % flagged) without spot checks, {:.1} % ({:.1} %) with image tiles ({spots} spots)",
            100.0 * u,
            100.0 * fu,
            100.0 * n,
            100.0 * ft
        );
    }
    let ((u3, _), (n3, flagged)) = (share(&unchecked, 3.0), share(&tiles, 3.0));
    let ((u1, _), (n1, _)) = (share(&unchecked, 1.0), share(&tiles, 1.0));
    assert!(n3 <= 0.01 && n3 < u3, "> 3 px unflagged: {n3:.4} with image tiles, {u3:.3} without spot checks");
    assert!(n1 <= 0.12 && n1 < u1, "> 1 px unflagged: {n1:.4} with image tiles, {u1:.3} without spot checks");
    assert!(flagged <= 0.90, "flagged {flagged:.3}");
}

#[test]
fn image_points_invert_the_camera_and_pixel_angles_are_the_views() {
    use gravlensx_neural::trust::{bracketing_tiles, image_point, pixel_angle, tile_of};
    let scene = two_holes();
    let cam = camera(&scene, 320, 180);
    let mut worst: f64 = 0.0;
    for (c, r) in [(0, 0), (319, 179), (160, 90), (17, 123)] {
        let (x, y) = image_point(&cam, cam.pixel_direction(c, r)).unwrap();
        worst = worst.max((x - (c as f64 + 0.5)).abs()).max((y - (r as f64 + 0.5)).abs());
        // The ray's own tile is one of the four that vouch for it.
        assert!(bracketing_tiles(x, y, 4.0).contains(&tile_of(x, y, 4.0)));
    }
    assert!(worst < 1e-9, "image point off by {worst} px");
    assert!(image_point(&cam, -cam.pixel_direction(160, 90)).is_none());
    // At the centre a pixel subtends 2·tan(30°)/180 rad; in a corner cos²
    // of the corner's angle of that.
    let centre = pixel_angle(&cam, 160.0, 90.0);
    assert!((centre / (2.0 * 30f64.to_radians().tan() / 180.0) - 1.0).abs() < 1e-3, "{centre}");
    assert!(pixel_angle(&cam, 0.0, 0.0) < 0.8 * centre);
}

/// The conservation check's physics. Around one Kerr hole (ξ, η) are
/// constants of the motion: `constants_rate` is zero there to round-off.
/// Around three holes they are not: exact camera rays of the three-hole
/// scene change them by a median of about 2 M across a near ball (more
/// than the check's 0.25 M tolerance for most rays, so a check against the
/// entry's constants flags correct rays); `pull_along`, the rate integrated
/// over the shader's coarse samples of the exact path, accounts for all but
/// about 0.005 M of that (median; 0.02 M at the 90th percentile).
#[test]
fn drift_tracks_the_other_holes_pull() {
    use gravlensx_neural::trust::{constants_drift, constants_rate, photon_constants, pull_along};
    let lone =
        parse_scene(r#"{"black_holes": [{"position": [1, 2, 3], "mass": 1.5, "spin": [0.3, 0.2, 0.8]}], "sky": {"radius": 500}}"#, None)
            .unwrap();
    let hole = &lone.spacetime.holes[0];
    for (x, d) in [(DVec3::new(9.0, -4.0, 7.0), DVec3::new(-1.0, 0.2, -0.3)), (DVec3::new(-6.0, 5.0, 1.0), DVec3::new(0.3, -1.0, 0.5))] {
        let (c, r) = (
            photon_constants(&lone.spacetime, hole, x, d.normalize()).unwrap(),
            constants_rate(&lone.spacetime, hole, x, d.normalize()).unwrap(),
        );
        assert!(r.0.abs() < 1e-7 * (1.0 + c.0.abs()) && r.1.abs() < 1e-7 * (1.0 + c.1.abs()), "lone hole: rate {r:?} of {c:?}");
    }

    let scene = three_holes();
    let cfg = FieldConfig::preset(Preset::Fast);
    let layout = gravlensx_neural::layout::Layout::new(&scene, &cfg).unwrap();
    let cam = camera(&scene, 32, 18);
    let settings = TraceSettings { tolerance: 1e-11, ..TraceSettings::new(Method::Adaptive) };
    let tracer =
        gravlensx_core::trace::Tracer::to_sphere(&scene.spacetime, DVec3::from_array(layout.sky_center), layout.sky_radius, &[], settings);
    let st = &scene.spacetime;
    let dt = 0.25;
    let taus: Vec<f64> = (0..4000).map(|i| i as f64 * dt).collect();
    let (mut raw, mut left) = (Vec::new(), Vec::new());
    for row in 0..cam.height {
        for col in 0..cam.width {
            let path = tracer.sample_path(cam.position, cam.pixel_direction(col, row), &taus).1;
            for (k, near) in layout.near.iter().enumerate() {
                let hole = &st.holes[near.hole];
                let inside = |i: usize| path[i].is_some_and(|(x, _)| (x - layout.center(k)).length() < near.radius);
                // Each pass through the ball, entry to exit, on the shader's coarse grid.
                let mut i = 0;
                while i < path.len() {
                    if !inside(i) {
                        i += 1;
                        continue;
                    }
                    let a = i;
                    while i < path.len() && inside(i) {
                        i += 1;
                    }
                    let Some(Some((xe, de))) = path.get(i).copied() else { break };
                    let (x0, d0) = path[a].unwrap();
                    let te = (i - a) as f64 * dt;
                    let length = cfg.near_tau_max * near.radius;
                    let mut grid: Vec<(f64, DVec3)> = vec![(0.0, x0)];
                    grid.extend(
                        (1..=cfg.coarse_samples)
                            .map(|s| length * s as f64 / cfg.coarse_samples as f64)
                            .take_while(|&t| t < te)
                            .map(|t| (t, path[a + (t / dt).round() as usize].unwrap().0)),
                    );
                    grid.push((te, xe));
                    let (ca, ce) = (photon_constants(st, hole, x0, d0).unwrap(), photon_constants(st, hole, xe, de).unwrap());
                    let w = pull_along(st, hole, &grid, d0, de).unwrap();
                    raw.push(constants_drift(hole, ca, ce));
                    left.push(constants_drift(hole, (ca.0 + w.0, ca.1 + w.1), ce));
                }
            }
        }
    }
    let quantile = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[((v.len() - 1) as f64 * q) as usize]
    };
    let n = raw.len();
    let (raw_median, median, p90) = (quantile(&mut raw, 0.5), quantile(&mut left, 0.5), quantile(&mut left, 0.9));
    eprintln!("{n} passes: drift median {raw_median:.3} M; left by the pull: median {median:.4} M, 90th percentile {p90:.4} M");
    assert!(n > 100, "{n} passes through near balls");
    assert!(raw_median > 1.0, "the holes' pull changes the constants: median {raw_median}");
    assert!(median < 0.01 && p90 < 0.04, "left by the pull: median {median}, p90 {p90}");
}

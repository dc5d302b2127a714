//! The near fields' layout: the hole frame's symmetry, which holes are alike
//! in their own frames, and the near network they then share.

use glam::DVec3;
use gravlensx_core::scene::{parse_scene, Scene};
use gravlensx_core::trace::{Method, RayStatus, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::{spacetime_hash, Fields};
use gravlensx_neural::train::Monitor;
use tch::Device;

use crate::common::{example_text, three_holes, two_holes};

/// A near field in its hole's frame has the lone hole's symmetry built in:
/// rotating a ray's start about the spin axis rotates the predicted path by
/// the same angle, for any weights (here random ones), to float round-off.
/// The same network in world axes does not (the symmetry is then left to
/// the data), which shows the check can fail.
#[test]
fn hole_frame_near_field_turns_with_the_ray_about_the_spin_axis() {
    use glam::DQuat;
    use gravlensx_neural::layout::{Layout, Region};
    use gravlensx_neural::network::FieldNet;

    let scene =
        parse_scene(r#"{"black_holes": [{"position": [3, -2, 1], "mass": 1.0, "spin": [0.3, 0.2, 0.9]}], "sky": {"radius": 500}}"#, None)
            .unwrap();
    let cfg = FieldConfig::preset(Preset::Test);
    let layout = Layout::new(&scene, &cfg).unwrap();
    let (spin, pull) = layout.hole_frame(0);
    assert_eq!(pull, [0.0; 3], "a lone hole has no external pull");
    let axis = DVec3::from_array(spin).normalize();
    let norm = layout.normalisation(Region::Near(0), cfg.far_run_in);
    let c = layout.center(0);
    let rng = gravlensx_neural::train::torch_rng();
    tch::manual_seed(7);
    let framed = FieldNet::new(&cfg.near, cfg.frequencies, 0.0, norm, None, Some((spin, pull)), Device::Cpu, true);
    let world = FieldNet::new(&cfg.near, cfg.frequencies, 0.0, norm, None, None, Device::Cpu, true);
    drop(rng);
    let taus = [3.0f32, 11.0, 27.0];
    let path = |net: &FieldNet, p: DVec3, d: DVec3| -> Vec<DVec3> {
        let s = [p.x, p.y, p.z, d.x, d.y, d.z].map(|v| v as f32);
        net.positions(&[s], &taus, taus.len()).chunks(3).map(|v| DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)).collect()
    };
    let (p, d) = (c + DVec3::new(12.0, -5.0, 4.0), DVec3::new(-0.8, 0.5, -0.1).normalize());
    let (mut worst_framed, mut worst_world, mut bent) = (0.0f64, 0.0f64, 0.0f64);
    for angle in [0.7, 2.0, -2.9] {
        let q = DQuat::from_axis_angle(axis, angle);
        let (p2, d2) = (c + q * (p - c), q * d);
        for (net, worst) in [(&framed, &mut worst_framed), (&world, &mut worst_world)] {
            for ((x, x2), tau) in path(net, p, d).into_iter().zip(path(net, p2, d2)).zip(taus) {
                *worst = worst.max((c + q * (x - c) - x2).length());
                bent = bent.max((x - (p + d * tau as f64)).length());
            }
        }
    }
    eprintln!("rotation about the spin: framed {worst_framed:.2e} M, world axes {worst_world:.2e} M, bending {bent:.2e} M");
    assert!(bent > 0.1, "random weights bend the ray ({bent})");
    assert!(worst_framed < 1e-4 * bent.max(1.0), "hole frame breaks the symmetry by {worst_framed} M");
    assert!(worst_world > 1e-2 * bent, "world axes keep the symmetry by chance ({worst_world} M)");
}

#[test]
fn holes_alike_in_their_own_frames_share_a_near_network_and_no_others_do() {
    use gravlensx_neural::layout::Layout;
    let cfg = FieldConfig::preset(Preset::Fast);
    let leaders = |json: &str| Layout::new(&parse_scene(json, None).unwrap(), &cfg).unwrap().near_leaders(true);
    // The paper's triangle (spins 1, −1, 1; sides 60 to four digits): one network.
    assert_eq!(Layout::new(&three_holes(), &cfg).unwrap().near_leaders(true), [0, 0, 0]);
    assert_eq!(Layout::new(&three_holes(), &cfg).unwrap().near_leaders(false), [0, 1, 2]);
    // The paper's pair (masses 1 and 0.5): two.
    assert_eq!(Layout::new(&two_holes(), &cfg).unwrap().near_leaders(true), [0, 1]);
    let hole = |x: f64, y: f64, a: f64| format!(r#"{{"position": [{x}, {y}, 0], "mass": 1.0, "spin": [0, 0, {a}]}}"#);
    let scene = |holes: &[String]| format!(r#"{{"black_holes": [{}], "sky": {{"radius": 200}}}}"#, holes.join(","));
    // Equal holes, spins opposite or equal: congruent neighbourhoods.
    assert_eq!(leaders(&scene(&[hole(-30.0, 0.0, 0.9), hole(30.0, 0.0, -0.9)])), [0, 0]);
    // Another spin magnitude, or a spin tilted towards the other hole: not alike.
    assert_eq!(leaders(&scene(&[hole(-30.0, 0.0, 0.9), hole(30.0, 0.0, 0.5)])), [0, 1]);
    let tilted = r#"{"position": [30, 0, 0], "mass": 1.0, "spin": [0.54, 0, 0.72]}"#.to_string();
    assert_eq!(leaders(&scene(&[hole(-30.0, 0.0, 0.9), tilted])), [0, 1]);
    // A right triangle: the corner holes see other neighbourhoods than the
    // right-angle one, and each other's mirrored, which turns the spin.
    assert_eq!(leaders(&scene(&[hole(0.0, 0.0, 0.5), hole(60.0, 0.0, 0.5), hole(0.0, 60.0, 0.5)])), [0, 1, 2]);
    // Spin 0, no handedness: the mirrored corners are alike.
    assert_eq!(leaders(&scene(&[hole(0.0, 0.0, 0.0), hole(60.0, 0.0, 0.0), hole(0.0, 60.0, 0.0)])), [0, 1, 1]);
}

/// Hole A's and hole B's exits from their near balls for the same rays,
/// the second set turned by `turn` about B: the largest distance between
/// them (M), the largest bending (M) and the captured count.
fn congruent_exits(scene: &Scene, turn: impl Fn(DVec3) -> DVec3) -> (f64, f64, usize) {
    use gravlensx_core::trace::Tracer;
    use gravlensx_neural::layout::Layout;
    let cfg = FieldConfig::preset(Preset::Fast);
    let layout = Layout::new(scene, &cfg).unwrap();
    let (ca, cb) = (layout.center(0), layout.center(1));
    let settings = TraceSettings { tolerance: 1e-10, ..TraceSettings::new(Method::Adaptive) };
    let radius = layout.near[0].radius + cfg.near_run_out;
    let at_a = Tracer::to_sphere(&scene.spacetime, ca, radius, &[], settings);
    let at_b = Tracer::to_sphere(&scene.spacetime, cb, radius, &[], settings);
    let (mut worst, mut bent, mut captured) = (0.0f64, 0.0f64, 0);
    for i in 0..24 {
        let f = i as f64;
        let n = DVec3::new((0.7 * f).cos() * (0.3 * f).sin(), (0.7 * f).sin() * (0.3 * f).sin(), (0.3 * f).cos()).normalize();
        let r0 = layout.near[0].radius - layout.margin;
        let b = 2.0 + 0.5 * f;
        let d = (-n * (r0 * r0 - b * b).sqrt() + n.any_orthonormal_pair().0 * b).normalize();
        let (ea, eb) = (at_a.trace(ca + n * r0, d, &mut |_| {}), at_b.trace(cb + turn(n * r0), turn(d), &mut |_| {}));
        assert_eq!(ea.status, eb.status, "ray {i}");
        if ea.status == RayStatus::Captured {
            captured += 1;
            continue;
        }
        worst = worst.max((cb + turn(ea.position - ca) - eb.position).length());
        bent = bent.max((ea.position - (ca + n * r0 + d * ea.path_length)).length());
    }
    (worst, bent, captured)
}

/// What sharing rests on: in the paper's triangle the rotation that takes
/// hole A's spin and pull to hole B's (half a turn about y) takes A's
/// neighbourhood onto B's, spins of opposite sign and all, but for the third
/// hole's spin, which it turns over. With the third hole not spinning, the
/// rotation takes A's geodesics onto B's to the tracer's accuracy; in the
/// paper's scene the third hole's spin moves the exits from the ball by up
/// to 0.075 M (2.5 mrad), a sixth of the near network's own error (0.46 M
/// RMS in benchmarks/neural.md).
#[test]
fn congruent_holes_bend_congruent_rays_alike() {
    use gravlensx_neural::layout::Layout;
    let turn = |v: DVec3| DVec3::new(-v.x, v.y, -v.z);
    let paper = three_holes();
    let layout = Layout::new(&paper, &FieldConfig::preset(Preset::Fast)).unwrap();
    let ((sa, pa), (sb, pb)) = (layout.hole_frame(0), layout.hole_frame(1));
    assert!((turn(DVec3::from_array(sa)) - DVec3::from_array(sb)).length() < 1e-12);
    assert!((turn(DVec3::from_array(pa)) - DVec3::from_array(pb)).length() < 1e-12);
    let text = example_text("three_black_holes.json");
    let c_spin = r#""position": [0, -34.64, 0], "mass": 1.0, "spin": [0, 0, 1.0]"#;
    assert!(text.contains(c_spin));
    let exact = parse_scene(&text.replace(c_spin, &c_spin.replace("[0, 0, 1.0]", "[0, 0, 0.0]")), None).unwrap();
    let (worst_exact, bent, captured) = congruent_exits(&exact, turn);
    let (worst_paper, _, _) = congruent_exits(&paper, turn);
    eprintln!("congruent exits differ by {worst_exact:.2e} M (exact), {worst_paper:.2e} M (paper's spins); bending up to {bent:.1} M; {captured} of 24 captured");
    assert!(captured > 0 && bent > 5.0, "the rays probe the strong field: {captured} captured, bending {bent}");
    assert!(worst_exact < 1e-6, "congruent neighbourhoods bend a ray {worst_exact} M apart");
    assert!(worst_paper < 0.1, "the third hole's spin moves the exits by {worst_paper} M");
}

#[test]
fn shared_near_networks_are_trained_once_and_saved_for_every_hole() {
    use gravlensx_neural::layout::Region;
    let scene = three_holes();
    let cfg = FieldConfig::preset(Preset::Test);
    assert!(cfg.share_near);
    let unshared = FieldConfig { share_near: false, ..cfg.clone() };
    assert_ne!(spacetime_hash(&scene, &cfg).unwrap(), spacetime_hash(&scene, &unshared).unwrap());
    // Where no holes are alike the key changes nothing, and earlier fields keep their hash.
    let two = two_holes();
    assert_eq!(spacetime_hash(&two, &cfg).unwrap(), spacetime_hash(&two, &FieldConfig { share_near: false, ..cfg.clone() }).unwrap());
    let f = Fields::train(&scene, cfg.clone(), Device::Cpu, &Monitor::default()).unwrap();
    assert!(f.record.complete);
    let regions: Vec<&str> = f.record.regions.iter().map(|r| r.region.as_str()).collect();
    assert_eq!(regions, ["near0", "near1", "near2", "far"]);
    let near0 = &f.record.regions[0];
    assert_eq!(near0.shared_with, None);
    // One network's optimiser steps: each hole's rays for a third of the epochs.
    assert_eq!(near0.curve.len(), cfg.near.epochs.div_ceil(3));
    for r in &f.record.regions[1..3] {
        assert_eq!(r.shared_with.as_deref(), Some("near0"));
        assert!(r.train_seconds == 0.0 && r.rays > 0 && r.position_rms.is_finite() && r.position_rms > 0.0, "{r:?}");
    }
    // Every hole's region answers with the one network, each in its own frame:
    // the same start seen from B's and C's frames moves as A's, turned.
    let starts: Vec<[f32; 6]> = (0..8).map(|i| [30.0 + i as f32, 17.32 - 9.0, 2.0, -0.6, 0.8, 0.0]).collect();
    let taus: Vec<f32> = (0..8 * 3).map(|i| 2.0 + (i % 3) as f32 * 7.0).collect();
    let xa = f.positions(Region::Near(0), &starts, &taus, 3);
    let turn = |v: [f32; 3]| [-v[0], v[1], -v[2]];
    let (ca, cb) = ([30.0f32, 17.32, 0.0], [-30.0f32, 17.32, 0.0]);
    let moved: Vec<[f32; 6]> = starts
        .iter()
        .map(|s| {
            let p = turn([s[0] - ca[0], s[1] - ca[1], s[2] - ca[2]]);
            let d = turn([s[3], s[4], s[5]]);
            [p[0] + cb[0], p[1] + cb[1], p[2] + cb[2], d[0], d[1], d[2]]
        })
        .collect();
    let xb = f.positions(Region::Near(1), &moved, &taus, 3);
    let mut worst = 0.0f32;
    for (a, b) in xa.chunks(3).zip(xb.chunks(3)) {
        let t = turn([a[0] - ca[0], a[1] - ca[1], a[2] - ca[2]]);
        worst = worst.max((0..3).map(|i| (t[i] + cb[i] - b[i]).abs()).fold(0.0, f32::max));
    }
    assert!(worst < 2e-3, "hole B's network is not hole A's, turned: {worst} M");
    // Saved and loaded, every region keeps the shared weights.
    let g = Fields::from_bytes(&f.to_bytes(), Device::Cpu).unwrap();
    g.check_scene(&scene).unwrap();
    assert_eq!(g.positions(Region::Near(1), &moved, &taus, 3), xb);
}

//! Training: the learning-rate schedule, rollback of diverging epochs,
//! reproducible trainings side by side, and where far training rays start.

use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::{spacetime_hash, Fields};
use gravlensx_neural::train::Monitor;
use tch::Device;

use crate::common::{test_preset_shrunk, three_holes, two_holes};

#[test]
fn one_cycle_schedule_peaks_at_the_learning_rate() {
    use gravlensx_neural::train::one_cycle;
    assert!((one_cycle(0, 100, 1e-3) - 4e-5).abs() < 1e-12);
    assert!((one_cycle(30, 100, 1e-3) - 1e-3).abs() < 1e-12);
    assert!(one_cycle(100, 100, 1e-3) < 1e-6);
}

/// A learning rate far too high makes epochs diverge: each is undone (best
/// weights back, rate halved), the run still finishes, and the fields keep
/// the best validated weights, not the last ones.
#[test]
fn diverging_epochs_are_rolled_back() {
    let mut cfg = test_preset_shrunk(300, 6);
    cfg.near.learning_rate = 3.0;
    cfg.far.learning_rate = 3.0;
    let f = Fields::train(&two_holes(), cfg, Device::Cpu, &Monitor::default()).unwrap();
    let rollbacks: usize = f.record.regions.iter().map(|r| r.rollbacks).sum();
    eprintln!("rollbacks per region: {:?}", f.record.regions.iter().map(|r| r.rollbacks).collect::<Vec<_>>());
    assert!(f.record.complete && rollbacks >= 1, "rollbacks {rollbacks}");
    for r in &f.record.regions {
        let best = r.curve.iter().map(|c| c.2).fold(f64::INFINITY, f64::min);
        let kept = r.position_rms.powi(2) + 100.0 * r.velocity_rms.powi(2);
        assert!(best.is_finite() && (kept - best).abs() <= 1e-6 * best.max(1.0), "{}: kept {kept}, best {best}", r.region);
    }
}

/// Training is reproducible: two trainings of one seed run at once (torch's
/// random generator is one per process, and the tests train side by side)
/// give the same networks, bit for bit.
#[test]
fn trainings_at_once_give_their_seeds_networks_bit_for_bit() {
    let scene = two_holes();
    let cfg = test_preset_shrunk(400, 4);
    let train = || Fields::train(&scene, cfg.clone(), Device::Cpu, &Monitor::default()).unwrap();
    let (a, b) = std::thread::scope(|s| {
        let other = s.spawn(train);
        let one = train();
        (one, other.join().unwrap())
    });
    let starts: Vec<[f32; 6]> = (0..16).map(|i| [10.0 + i as f32, -20.0, 3.0, -0.6, 0.8, 0.0]).collect();
    let taus: Vec<f32> = (0..16 * 4).map(|i| (i % 4) as f32 * 5.0).collect();
    for region in a.layout.regions() {
        let (pa, pb) = (a.positions(region, &starts, &taus, 4), b.positions(region, &starts, &taus, 4));
        assert!(!pa.is_empty() && pa == pb, "{region:?} differs");
    }
}

#[test]
fn aimed_far_rays_pass_the_holes_and_are_long() {
    use gravlensx_neural::data::start_of;
    use gravlensx_neural::layout::{Layout, Region};
    use gravlensx_neural::rng::Rng;
    let scene = three_holes();
    let aimed = FieldConfig { far_aimed_share: 1.0, ..FieldConfig::preset(Preset::Fast) };
    let plain = FieldConfig { far_aimed_share: 0.0, ..aimed.clone() };
    let layout = Layout::new(&scene, &aimed).unwrap();
    let capture: Vec<f64> = scene.spacetime.holes.iter().map(|h| h.exclusion_radius()).collect();
    // Per start: does the straight half-line pass within 2.5 near radii of a
    // hole, and how far does it run to the first region boundary?
    let stats = |cfg: &FieldConfig| {
        let (mut passing, mut length) = (0usize, 0.0f64);
        for i in 0..2000u64 {
            let (p, d) = start_of(&layout, cfg, Region::Far, &mut Rng::new(1, 99, i), &capture);
            assert!(layout.region_of(p) == Region::Far || layout.past_boundary(Region::Far, p, None) > -1.0, "start {p}");
            assert!((d.length() - 1.0).abs() < 1e-12);
            let near = (0..layout.near.len()).any(|k| {
                let c = layout.center(k) - p;
                let s = c.dot(d);
                (c - d * s.max(0.0)).length() <= 2.5 * layout.near[k].radius + 1e-9
            });
            passing += near as usize;
            length += layout.far_jump(p, d, None);
        }
        (passing as f64 / 2000.0, length / 2000.0)
    };
    let ((share_aimed, len_aimed), (share_plain, len_plain)) = (stats(&aimed), stats(&plain));
    eprintln!("aimed: {share_aimed:.3} pass a hole, {len_aimed:.1} M to the first boundary; plain: {share_plain:.3}, {len_plain:.1} M");
    assert!(share_aimed > 0.999 && share_plain < 0.9, "aimed {share_aimed}, plain {share_plain}");
    // The key at 0 is the fields of before it existed: the same hash.
    let mut value = serde_json::to_value(&plain).unwrap();
    value.as_object_mut().unwrap().remove("far_aimed_share");
    let old: FieldConfig = serde_json::from_value(value).unwrap();
    assert_eq!(spacetime_hash(&scene, &old).unwrap(), spacetime_hash(&scene, &plain).unwrap());
    assert_ne!(spacetime_hash(&scene, &aimed).unwrap(), spacetime_hash(&scene, &plain).unwrap());
}

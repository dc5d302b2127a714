//! The fields file: the spacetime hash that keys it, the round trip, damage
//! and malformed headers refused, and loading beside a training.

use gravlensx_core::scene::parse_scene;
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::{spacetime_hash, Fields, FieldsError};
use tch::Device;

use crate::common::{camera, example_text, fields, neural, two_holes};

#[test]
fn the_hash_changes_exactly_when_the_spacetime_does() {
    let base = two_holes();
    let cfg = FieldConfig::preset(Preset::Test);
    let h0 = spacetime_hash(&base, &cfg).unwrap();
    let text = example_text("two_black_holes.json");
    let variant = |from: &str, to: &str| {
        assert!(text.contains(from), "{from}");
        spacetime_hash(&parse_scene(&text.replacen(from, to, 1), None).unwrap(), &cfg).unwrap()
    };
    // Not the spacetime: camera, disks, resolution.
    assert_eq!(variant("\"position\": [0, 60, 5]", "\"position\": [3, 50, 9]"), h0);
    assert_eq!(variant("\"inner_radius\": 6", "\"inner_radius\": 7"), h0);
    assert_eq!(variant("\"width\": 1920", "\"width\": 640"), h0);
    // The spacetime: a hole's position, mass, spin, capture radius; the sky; the preset.
    assert_ne!(variant("[-30, 0, 0]", "[-30, 0, 0.5]"), h0);
    assert_ne!(variant("\"mass\": 0.5", "\"mass\": 0.6"), h0);
    assert_ne!(variant("\"spin\": [0, 0, -0.5]", "\"spin\": [0, 0, -0.4]"), h0);
    assert_ne!(variant("\"capture_radius\": 1.6", "\"capture_radius\": 1.7"), h0);
    assert_ne!(variant("\"radius\": 100", "\"radius\": 110"), h0);
    assert_ne!(spacetime_hash(&base, &FieldConfig::preset(Preset::Fast)).unwrap(), h0);
    assert_eq!(spacetime_hash(&base, &cfg).unwrap(), h0, "deterministic");
    // Not what only the renderer reads: fields with other sample counts are the same networks.
    let render_only = FieldConfig { coarse_samples: 30, fine_samples: 3, max_segments: 20, ..cfg.clone() };
    assert_eq!(spacetime_hash(&base, &render_only).unwrap(), h0);
    // What training reads is covered.
    assert_ne!(spacetime_hash(&base, &FieldConfig { near_tau_max: 2.5, ..cfg.clone() }).unwrap(), h0);
}

#[test]
fn save_and_load_round_trip_bit_for_bit_and_damage_is_refused() {
    let f = fields();
    let bytes = f.to_bytes();
    let g = Fields::from_bytes(&bytes, Device::Cpu).unwrap();
    assert_eq!(g.to_bytes(), bytes, "a reloaded file writes the same bytes");
    assert_eq!(g.hash, f.hash);
    let scene = two_holes();
    let cam = camera(&scene, 32, 18);
    let (a, _) = neural(f, &scene, &cam, false);
    let (b, _) = neural(&g, &scene, &cam, false);
    assert_eq!(a.data, b.data, "identical renders");
    g.check_scene(&scene).unwrap();

    let err = |b: &[u8]| match Fields::from_bytes(b, Device::Cpu) {
        Err(e @ FieldsError::Corrupt(_)) => e.to_string(),
        Err(e) => panic!("wrong error kind: {e}"),
        Ok(_) => panic!("damaged bytes accepted"),
    };
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x10;
    assert!(err(&flipped).contains("checksum"), "{}", err(&flipped));
    assert!(err(&bytes[..bytes.len() - 100]).contains("checksum"));
    assert!(err(b"not a fields file at all, just some text here to be long enough.").contains("magic"));
    // Another spacetime is refused by name.
    let text = example_text("two_black_holes.json");
    let other = parse_scene(&text.replacen("\"mass\": 0.5", "\"mass\": 0.6", 1), None).unwrap();
    match g.check_scene(&other) {
        Err(e @ FieldsError::Mismatch(_)) => assert!(e.to_string().contains("another spacetime")),
        other => panic!("expected a mismatch, got {:?}", other.err()),
    }
}

/// `bytes` with the header's hash replaced and the checksum recomputed: a
/// file that passes the checksum but carries a malformed hash.
fn with_hash(bytes: &[u8], hash: &str) -> Vec<u8> {
    use sha2::{Digest, Sha256};
    let hlen = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[24..24 + hlen]).unwrap();
    header["hash"] = serde_json::Value::String(hash.into());
    let text = header.to_string();
    let mut out = bytes[..16].to_vec();
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[24 + hlen..bytes.len() - 32]);
    let digest = Sha256::digest(&out);
    out.extend_from_slice(&digest);
    out
}

#[test]
fn a_valid_checksum_with_a_malformed_hash_is_refused_not_a_panic() {
    let f = fields();
    let bytes = f.to_bytes();
    // The rewrite itself is faithful: the real hash loads.
    assert_eq!(Fields::from_bytes(&with_hash(&bytes, &f.hash), Device::Cpu).unwrap().hash, f.hash);
    for bad in ["", "abc", "ééééééééééééé", &"g".repeat(64), &f.hash[..63]] {
        match Fields::from_bytes(&with_hash(&bytes, bad), Device::Cpu) {
            Err(FieldsError::Corrupt(m)) => assert!(m.contains("hash"), "{m}"),
            Err(e) => panic!("{bad:?}: wrong error {e}"),
            Ok(_) => panic!("{bad:?}: a malformed hash was accepted"),
        }
    }
    // A mismatch message shortens both hashes safely.
    let mut other = two_holes();
    other.spacetime.holes[0].mass *= 1.01;
    match f.check_scene(&other) {
        Err(FieldsError::Mismatch(m)) => assert!(m.contains(&f.hash[..12]), "{m}"),
        _ => panic!("a changed hole must not match"),
    }
}

/// Loading fields draws nothing from torch's generator: it does not wait
/// for a training that holds it, and leaves the training's draws as they were.
#[test]
fn loading_fields_neither_waits_for_nor_disturbs_a_training() {
    let f = fields();
    let bytes = f.to_bytes();
    let training = gravlensx_neural::train::torch_rng();
    tch::manual_seed(5);
    let expected = tch::Tensor::randn([8], (tch::Kind::Float, Device::Cpu));
    tch::manual_seed(5);
    let (send, receive) = std::sync::mpsc::channel();
    std::thread::spawn(move || send.send(Fields::from_bytes(&bytes, Device::Cpu).map(|g| g.hash)));
    let loaded = receive.recv_timeout(std::time::Duration::from_secs(60)).expect("the load waited for the training");
    assert_eq!(loaded.unwrap(), f.hash);
    let drawn = tch::Tensor::randn([8], (tch::Kind::Float, Device::Cpu));
    drop(training);
    assert!(drawn.equal(&expected), "the load drew from the generator");
}

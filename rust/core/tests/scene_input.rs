//! Camera keys that would do nothing, or that blame the wrong key, are
//! refused with an `InputError` naming the key at fault; what the Blender
//! add-on writes (addon/export.py) stays accepted.

use gravlensx_core::parse_camera;
use serde_json::{json, Value};

/// The camera JSON `base` with `extra`'s keys added or replaced.
fn camera(base: Value, extra: Value) -> String {
    let mut c = base;
    for (k, v) in extra.as_object().unwrap() {
        c[k] = v.clone();
    }
    c.to_string()
}

fn pinhole_rotation() -> Value {
    json!({"position": [0.0, 60.0, 5.0], "rotation": [[1, 0, 0], [0, 0, -1], [0, 1, 0]], "width": 16, "height": 9})
}

fn panorama() -> Value {
    json!({"type": "equirectangular", "position": [0.0, 0.0, 0.0], "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "width": 16, "height": 8})
}

/// The error's field and message, or a panic naming what was accepted.
fn refused(json: &str) -> (String, String) {
    match parse_camera(json) {
        Ok(_) => panic!("accepted {json}"),
        Err(e) => (e.field, e.message),
    }
}

#[test]
fn up_with_rotation_is_refused_naming_up() {
    let (field, message) = refused(&camera(pinhole_rotation(), json!({"up": [0, 0, 1]})));
    assert_eq!(field, "camera.up");
    assert!(message.contains("camera.rotation"), "{message}");
    // The same on a panorama, and on a panorama that has no look_at for up to orient.
    assert_eq!(refused(&camera(panorama(), json!({"up": [0, 0, 1]}))).0, "camera.up");
    let bare = json!({"type": "equirectangular", "position": [0, 0, 0], "up": [0, 1, 0], "width": 16, "height": 8});
    assert_eq!(refused(&bare.to_string()).0, "camera.up");
    // With look_at, up orients the camera and is accepted, pinhole or panorama.
    let look = json!({"position": [0, 60, 5], "look_at": [0, 0, 0], "up": [0, 0, 1], "width": 16, "height": 9});
    assert!(parse_camera(&look.to_string()).is_ok());
    assert!(parse_camera(&camera(look, json!({"type": "equirectangular"}))).is_ok());
}

#[test]
fn pinhole_keys_on_a_panorama_are_refused_naming_the_key() {
    for (key, value) in [("vfov_deg", json!(60)), ("hfov_deg", json!(90)), ("shift", json!([0.1, 0.0])), ("pixel_aspect", json!(1.0))] {
        let (field, message) = refused(&camera(panorama(), json!({ key: value })));
        assert_eq!(field, format!("camera.{key}"), "{message}");
        assert!(message.contains("no effect"), "{key}: {message}");
    }
    // What the add-on sends for a panorama: type, position, rotation, size.
    assert!(parse_camera(&panorama().to_string()).is_ok());
}

#[test]
fn a_look_at_at_the_camera_is_blamed_on_look_at() {
    // 1e-310 apart: nonzero, yet too small to normalise (its reciprocal
    // overflows); the fault is the look_at's, not the up vector's.
    let tiny = json!({"position": [1e-310, 60, 5], "look_at": [0, 60, 5], "up": [0, 0, 1], "width": 16, "height": 9});
    let (field, message) = refused(&tiny.to_string());
    assert_eq!(field, "camera.look_at", "{message}");
    assert!(message.contains("coincides with camera.position"), "{message}");
    // Nearer than round-off of the positions themselves: the direction is noise.
    let near = camera(tiny, json!({"position": [0, 60, 5], "look_at": [0, 60.00000000000001, 5]}));
    assert_eq!(refused(&near).0, "camera.look_at");
    // Exactly at the camera, as before.
    let same = json!({"position": [0, 60, 5], "look_at": [0, 60, 5], "width": 16, "height": 9});
    assert_eq!(refused(&same.to_string()).0, "camera.look_at");
    // A parallel up is still up's fault.
    let parallel = json!({"position": [0, 60, 5], "look_at": [0, 0, 5], "up": [0, 1, 0], "width": 16, "height": 9});
    assert_eq!(refused(&parallel.to_string()).0, "camera.up");
}

#[test]
fn shift_is_bounded_by_blenders_limit() {
    // Blender's shift_x/shift_y reach ±10 of the fitted side; export.py scales
    // them by fitted/larger side ≤ 1, so ±10 is the most it can send.
    for ok in [[10.0, -10.0], [-10.0, 0.5], [0.0, 0.0]] {
        let cam = camera(pinhole_rotation(), json!({"shift": ok, "hfov_deg": 40.0, "pixel_aspect": 1.0}));
        assert!(parse_camera(&cam).is_ok(), "{ok:?} refused");
    }
    for bad in [[10.5, 0.0], [0.0, -11.0], [1e6, 1e6]] {
        let (field, message) = refused(&camera(pinhole_rotation(), json!({ "shift": bad })));
        assert_eq!(field, "camera.shift", "{message}");
        assert!(message.contains("±10"), "{message}");
    }
}

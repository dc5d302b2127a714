//! Property-based fuzzing of the scene parser and the renderer behind it:
//! arbitrary JSON, and valid scenes with any leaf replaced by an arbitrary
//! value, must give a clear error or a finite image: never a panic, a hang or
//! a NaN pixel. An error for a changed leaf must name that leaf (or, for a
//! constraint between two objects, the changed object in its message).
//! PROPTEST_CASES raises the case count (CI runs the default).

use gravlensx_core::render::{render, ClassicalShader, Pass, RenderOptions};
use gravlensx_core::trace::{Method, TraceSettings};
use proptest::prelude::*;
use serde_json::{json, Value};

fn base_scene() -> Value {
    json!({
        "black_holes": [
            {"position": [-8.0, 0.0, 0.0], "mass": 1.0, "spin": [0.0, 0.0, 0.9], "capture_radius": 1.6,
             "disk": {"inner_radius": 3.0, "outer_radius": 6.0, "brightness": 1.0, "relativistic": true}},
            {"position": [8.0, 0.0, 0.0], "mass": 0.5, "spin": [0.1, 0.2, -0.3]}
        ],
        "sky": {"radius": 60.0, "center": [0.0, 0.0, 0.0], "brightness": 1.0},
        "camera": {"position": [0.0, 30.0, 2.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 0.0, 1.0],
                   "vfov_deg": 50.0, "width": 3, "height": 2}
    })
}

/// Paths to every leaf of a JSON value.
fn leaves(v: &Value, path: Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        Value::Object(m) => m.iter().for_each(|(k, c)| {
            let mut p = path.clone();
            p.push(k.clone());
            leaves(c, p, out)
        }),
        Value::Array(a) => a.iter().enumerate().for_each(|(i, c)| {
            let mut p = path.clone();
            p.push(i.to_string());
            leaves(c, p, out)
        }),
        _ => out.push(path),
    }
}

fn set(v: &mut Value, path: &[String], new: Value) {
    let mut node = v;
    for k in path {
        node = match node {
            Value::Object(m) => m.get_mut(k).unwrap(),
            Value::Array(a) => &mut a[k.parse::<usize>().unwrap()],
            _ => unreachable!(),
        };
    }
    *node = new;
}

fn any_leaf() -> impl Strategy<Value = Value> {
    prop_oneof![
        any::<f64>().prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        prop_oneof![Just(0.0), Just(-1.0), Just(1e-300), Just(1e300), Just(-1e300), Just(1e-9), Just(179.9), Just(2.0)]
            .prop_map(|f| json!(f)),
        any::<i64>().prop_map(|i| json!(i)),
        prop_oneof![Just("NaN"), Just("Infinity"), Just("-Infinity"), Just("x"), Just("")].prop_map(|s| json!(s)),
        Just(Value::Null),
        Just(json!([])),
        Just(json!({})),
        any::<bool>().prop_map(Value::Bool),
    ]
}

fn arbitrary_json() -> impl Strategy<Value = Value> {
    let leaf = any_leaf();
    leaf.prop_recursive(4, 32, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::hash_map(
                prop_oneof![
                    Just("black_holes"),
                    Just("sky"),
                    Just("camera"),
                    Just("mass"),
                    Just("position"),
                    Just("spin"),
                    Just("disk"),
                    Just("radius"),
                    Just("width"),
                    Just("height"),
                    Just("zzz")
                ]
                .prop_map(String::from),
                inner,
                0..6
            )
            .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Parse, and when the scene is valid render it: the image must be finite.
static RENDERED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
static REJECTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// A leaf path as the core names fields: black_holes[0].disk.inner_radius.
fn field_name(path: &[String]) -> String {
    let mut out = String::new();
    for k in path {
        if k.parse::<usize>().is_ok() {
            out += &format!("[{k}]");
        } else if out.is_empty() {
            out += k;
        } else {
            out += &format!(".{k}");
        }
    }
    out
}

/// Whether `e` is about the leaf at `path` (a value changed in a valid
/// scene): it names the leaf, an enclosing field, or a field beside it in the
/// same object; or, for a constraint between two objects (overlapping holes, a
/// sky that does not enclose a hole, a camera inside a hole), it names the
/// other object's field and the changed object in its message.
fn names_leaf(e: &gravlensx_core::InputError, path: &[String]) -> bool {
    let name = field_name(path);
    let parent = match name.rsplit_once('.') {
        Some((head, _)) => head.to_string(),
        None => name.split('[').next().unwrap().to_string(),
    };
    let owner = if path[0] == "black_holes" { field_name(&path[..2]) } else { path[0].clone() };
    let names_it = !e.field.is_empty() && (e.field == name || name.starts_with(&e.field) || e.field.starts_with(&parent));
    names_it || e.message.contains(&owner)
}

fn check(scene: &Value, replaced: &[&[String]]) {
    use std::sync::atomic::Ordering::Relaxed;
    let text = scene.to_string();
    match gravlensx_core::parse_scene(&text, None) {
        Err(e) => {
            assert!(!e.message.is_empty());
            if !replaced.is_empty() {
                assert!(replaced.iter().any(|p| names_leaf(&e, p)), "{e} does not name any of {replaced:?} in {text}");
            }
            if REJECTED.fetch_add(1, Relaxed).is_multiple_of(5000) {
                eprintln!("rejected so far: {} (e.g. {e})", REJECTED.load(Relaxed));
            }
        }
        Ok(s) => {
            if RENDERED.fetch_add(1, Relaxed).is_multiple_of(500) {
                eprintln!("valid scenes rendered so far: {}", RENDERED.load(Relaxed));
            }
            if let Some(cam) = &s.camera {
                if cam.width * cam.height > 64 {
                    return; // valid but large: rendering it is not the parser's fuzz target
                }
                let mut trace = TraceSettings::new(Method::Adaptive);
                trace.max_steps = 3000;
                let opts = RenderOptions::full(Pass::ALL.to_vec(), 1);
                let shader = ClassicalShader::new(&s, cam, &opts.passes, trace);
                render(&shader, cam, &opts, &Default::default(), &mut |band| {
                    for (p, img) in &band.passes {
                        assert!(img.data.iter().all(|v| v.is_finite()), "NaN in pass {p:?} for {text}");
                    }
                })
                .unwrap();
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(400)
    ))]

    #[test]
    fn arbitrary_json_never_panics(v in arbitrary_json()) {
        check(&v, &[]);
    }

    #[test]
    fn valid_scene_with_one_leaf_replaced(index in any::<prop::sample::Index>(), value in any_leaf()) {
        let mut scene = base_scene();
        let mut paths = vec![];
        leaves(&scene, vec![], &mut paths);
        let path = index.get(&paths).clone();
        set(&mut scene, &path, value);
        check(&scene, &[&path]);
    }

    #[test]
    fn valid_scene_with_two_leaves_replaced(i in any::<prop::sample::Index>(), j in any::<prop::sample::Index>(), a in any_leaf(), b in any_leaf()) {
        let mut scene = base_scene();
        let mut paths = vec![];
        leaves(&scene, vec![], &mut paths);
        let (pi, pj) = (i.get(&paths).clone(), j.get(&paths).clone());
        set(&mut scene, &pi, a);
        set(&mut scene, &pj, b);
        check(&scene, &[&pi, &pj]);
    }
}

#[test]
fn truncated_and_garbled_text_is_an_error() {
    let text = base_scene().to_string();
    for cut in (0..text.len()).step_by(7) {
        let r = gravlensx_core::parse_scene(&text[..cut], None);
        assert!(r.is_err());
    }
    assert!(gravlensx_core::parse_scene("\u{0}\u{1}garbage", None).is_err());
}

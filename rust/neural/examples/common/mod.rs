//! What the examples share: their command line, which names a scene file first.

use gravlensx_core::scene::{parse_scene, Scene};

/// The command line and the scene its first argument names; with fewer than
/// two arguments, `usage` (the example's name and arguments) and exit 2.
pub fn args_and_scene(usage: &str) -> (Vec<String>, Scene) {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: {usage}");
        std::process::exit(2);
    }
    let path = std::path::Path::new(&args[1]);
    let scene = parse_scene(&std::fs::read_to_string(path).expect("scene file"), path.parent()).expect("scene");
    (args, scene)
}

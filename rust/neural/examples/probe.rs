//! Train fields for a scene and compare a neural render with the classical
//! one (development probe; the benchmark proper is `gravlensx bench-neural`).
//! Usage: probe <scene.json> <preset> [out.fields] [width height]

use gravlensx_core::render::{render_with, ClassicalShader, Pass, Progress};
use gravlensx_core::scene::parse_scene;
use gravlensx_core::trace::{Method, TraceSettings};
use gravlensx_neural::config::{FieldConfig, Preset};
use gravlensx_neural::fields::Fields;
use gravlensx_neural::render::{NeuralOptions, NeuralShader};
use gravlensx_neural::train::Monitor;
use gravlensx_neural::trust::TrustSettings;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let text = std::fs::read_to_string(&a[1]).unwrap();
    let scene = parse_scene(&text, None).unwrap();
    let cfg = FieldConfig::preset(Preset::parse(&a[2]).unwrap());
    let (w, h) = if a.len() > 5 { (a[4].parse().unwrap(), a[5].parse().unwrap()) } else { (320, 180) };
    let monitor = Monitor::default();
    let fields = std::thread::scope(|s| {
        let job = s.spawn(|| Fields::train(&scene, cfg, tch::Device::Cpu, &monitor).unwrap());
        while !job.is_finished() {
            std::thread::sleep(std::time::Duration::from_secs(10));
            let st = monitor.snapshot();
            eprintln!("{} {:.1}% loss {:.4} {:.0} samples/s eta {:.0}s", st.phase, 100.0 * st.fraction, st.loss, st.samples_per_second, st.eta_seconds);
        }
        job.join().unwrap()
    });
    for r in &fields.record.regions {
        eprintln!("{}: pos rms {:.4} vel rms {:.4} data {:.1}s train {:.1}s flops {:.2e} curve {:?}", r.region, r.position_rms, r.velocity_rms, r.data_seconds, r.train_seconds, r.train_flops, r.curve.iter().map(|c| (c.1 * 1e3).round() / 1e3).collect::<Vec<_>>());
    }
    if a.len() > 3 {
        fields.save(std::path::Path::new(&a[3])).unwrap();
    }
    let c = scene.camera.clone().unwrap();
    let cam = gravlensx_core::camera::Camera::pinhole_vfov(c.position, c.rotation, 60f64.to_radians(), w, h, (0.0, 0.0));
    let passes = [Pass::Combined];
    let t = std::time::Instant::now();
    let cl = ClassicalShader::new(&scene, &cam, &passes, TraceSettings::new(Method::Adaptive));
    let reference = render_with(&cl, &cam, &passes, 1, &Progress::default()).unwrap().0.remove(0).1;
    eprintln!("classical {:.2}s", t.elapsed().as_secs_f64());
    for fallback in [false, true] {
        let t = std::time::Instant::now();
        let opts = NeuralOptions { fallback, trust: TrustSettings::default(), classical: TraceSettings::new(Method::Adaptive), batch_rays: 8192 };
        let sh = NeuralShader::new(&fields, &scene, &cam, &passes, opts);
        let img = render_with(&sh, &cam, &passes, 1, &Progress::default()).unwrap().0.remove(0).1;
        let (mut se, mut n) = (0.0, 0.0);
        for (p, q) in img.data.chunks(4).zip(reference.data.chunks(4)) {
            for i in 0..3 {
                let d = p[i].clamp(0.0, 1.0) as f64 - q[i].clamp(0.0, 1.0) as f64;
                se += d * d;
                n += 1.0;
            }
        }
        eprintln!("fallback {fallback}: {:.2}s PSNR {:.2} dB counts {:?}", t.elapsed().as_secs_f64(), 10.0 * (n / se).log10(), sh.counts);
        gravlensx_core::image_io::save(std::path::Path::new(&format!("/tmp/probe_{fallback}.png")), w, h, 4, &img.data).ok();
    }
    gravlensx_core::image_io::save(std::path::Path::new("/tmp/probe_ref.png"), w, h, 4, &reference.data).ok();
}

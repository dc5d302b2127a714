//! The renderer: camera → sampler → shader → film. A camera gives each
//! sample its direction, a sampler (full or the lensing map) decides which
//! rays the shader traces, and the film averages samples into the requested
//! passes, band by band. Every pixel is independent of thread count and
//! scheduling, so images are bit-identical across runs.
//!
//! [`render`] is the one entry point: any shader (the classical tracer,
//! [`ClassicalShader`], or the neural fields), either sampling, the bands
//! handed to a sink ([`Images`] stitches them into whole images).

use std::sync::atomic::Ordering;

use crate::camera::Camera;
use crate::film::{Film, BAND_PIXELS};
use crate::parallel;
use crate::sampler::{full_rows, MapBand, SampleGrid};
use crate::trace::TraceSettings;

// What a caller of `render` needs, in one place.
pub use crate::film::{Band, Images};
pub use crate::output::{Cancelled, Image, Pass, Progress, RenderStats, Stage};
pub use crate::sampler::{MapSettings, Sampling};
pub use crate::shader::{ClassicalShader, LensShader, RayShader};
pub use crate::shading::{RaySample, Shading};

/// What a render produces and how it samples.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub passes: Vec<Pass>,
    /// Samples per pixel along each axis (n² rays per pixel on a regular grid).
    pub samples: u32,
    pub sampling: Sampling,
}

impl RenderOptions {
    /// Every sample traced (the reference).
    pub fn full(passes: Vec<Pass>, samples: u32) -> Self {
        RenderOptions { passes, samples, sampling: Sampling::Full }
    }

    /// `trace` with the clearances from the scene's objects that this
    /// sampling asks about through `camera` (none for full sampling; see
    /// [`crate::sampler::clearance_range`]): what a shader for this render
    /// should trace with.
    pub fn trace_settings(&self, camera: &Camera, mut trace: TraceSettings) -> TraceSettings {
        (trace.clearance_floor, trace.clearance_cap) = crate::sampler::clearance_range(&self.sampling, camera, self.samples);
        trace
    }
}

/// Render what `shader` sees through `camera`, band by band, handing each
/// finished band to `sink` in order from the top (so a caller can stream
/// huge images; [`Images::add`] collects them). `opts.passes` are the passes
/// developed; the shader is built for the same passes.
pub fn render(
    shader: &dyn LensShader,
    camera: &Camera,
    opts: &RenderOptions,
    progress: &Progress,
    sink: &mut dyn FnMut(&Band),
) -> Result<RenderStats, Cancelled> {
    let film = Film::new(camera.width, &opts.passes, opts.samples);
    let grid = SampleGrid { camera, n: film.samples };
    match opts.sampling {
        Sampling::Full => full(shader, &film, &grid, progress, sink),
        Sampling::Map(settings) => map(MapBand { shader, grid: &grid, settings, film: &film }, progress, sink),
    }
}

/// Full sampling: every sample traced, in groups of rows sized to the
/// shader's preferred batch.
fn full(
    shader: &dyn RayShader,
    film: &Film,
    grid: &SampleGrid,
    progress: &Progress,
    sink: &mut dyn FnMut(&Band),
) -> Result<RenderStats, Cancelled> {
    let (w, h) = (grid.camera.width, grid.camera.height);
    let nn = film.samples * film.samples;
    // Bands of about 256k pixels bound the memory held for samples; inside a
    // band, rows are grouped to the shader's preferred batch.
    let band_rows = (BAND_PIXELS / w).clamp(1, h);
    let group_rows = shader.preferred_batch().div_ceil(w * nn).clamp(1, band_rows);
    let bands: Vec<Vec<Rows>> = (0..h)
        .step_by(band_rows)
        .map(|b| (b..(b + band_rows).min(h)).step_by(group_rows).map(|r| r..(r + group_rows).min(b + band_rows).min(h)).collect())
        .collect();
    stream(
        film,
        &bands,
        progress,
        sink,
        |_| Ok(()),
        |rows, _| {
            let len = rows.len();
            let out = full_rows(shader, grid, rows, film);
            progress.rows_done.fetch_add(len, Ordering::Relaxed);
            Ok(out)
        },
    )
}

/// Lensing-map sampling: bands one coarse cell high, traced in parallel,
/// developed and handed to `sink` in order.
fn map(band: MapBand, progress: &Progress, sink: &mut dyn FnMut(&Band)) -> Result<RenderStats, Cancelled> {
    let (w, h) = (band.grid.camera.width, band.grid.camera.height);
    let cell = band.settings.cell.max(2);
    // Enough cell bands at once that every thread stays busy until the
    // group's last (bands near a shadow cost several times the others:
    // eight a thread leave the threads waiting on each other for ~4 % of a
    // 1080p frame, four for ~8 %), few enough to bound memory.
    let threads = rayon::current_num_threads();
    let most = (GROUP_PIXELS / (w * cell)).max(threads);
    let per_group = (BAND_PIXELS / (w * cell)).max(8 * threads).min(most).max(1);
    let cells: Vec<Rows> = (0..h).step_by(cell).map(|r| r..(r + cell).min(h)).collect();
    let groups: Vec<Vec<Rows>> = cells.chunks(per_group).map(|g| g.to_vec()).collect();
    stream(band.film, &groups, progress, sink, |bands| band.trace_edges(bands, progress), |rows, edges| band.run(rows, edges, progress))
}

type Rows = std::ops::Range<usize>;

/// The most pixels a group of the map's bands holds in flight (but at least
/// a band a thread): a few hundred MB of samples.
const GROUP_PIXELS: usize = 1 << 22;

/// Shade and develop each group's row ranges in parallel (`prepare` runs
/// first, once per group, for what its ranges share; `work` gives a range's
/// samples in pixel order), then hand its bands to `sink`, in order from
/// the top.
fn stream<S: Sync>(
    film: &Film,
    groups: &[Vec<Rows>],
    progress: &Progress,
    sink: &mut dyn FnMut(&Band),
    prepare: impl Fn(&[Rows]) -> Result<S, Cancelled>,
    work: impl Fn(Rows, &S) -> Result<Vec<RaySample>, Cancelled> + Sync,
) -> Result<RenderStats, Cancelled> {
    let t0 = std::time::Instant::now();
    for group in groups {
        let shared = prepare(group)?;
        // Each range is developed where it was shaded, so its samples are
        // let go at once and no thread waits for the film.
        let mut parts = parallel::try_map(group, &progress.cancel, |rows| {
            let samples = work(rows.clone(), &shared)?;
            Ok(film.timed(Stage::Film, || film.develop(rows.start, &samples)))
        })?;
        let held = parts.iter().map(|b| b.sample_bytes).sum();
        film.timed(Stage::Output, || {
            for part in &mut parts {
                part.sample_bytes = held;
                sink(part);
            }
        });
    }
    Ok(film.finish(t0.elapsed().as_secs_f64()))
}

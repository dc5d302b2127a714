//! A trained set of fields for one spacetime: networks per region, the
//! configuration, the spacetime hash that keys them, the training record,
//! and a self-checking file format.
//!
//! File: magic `GRAVLENSXFIELDS1`, u64 header length, JSON header (hash,
//! config, layout, record, tensor table), raw little-endian f32 tensors, and
//! a SHA-256 of everything before it. Weights round-trip bit for bit; a
//! damaged, truncated or foreign file is refused with a message saying which.

use std::path::Path;
use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Instant;

use gravlensx_core::scene::{InputError, Scene};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{Device, Kind, Tensor};

use crate::config::{FieldConfig, NetConfig};
use crate::data;
use crate::infer::HostNet;
use crate::layout::{Layout, Region};
use crate::network::FieldNet;
use crate::prior::{Prior, PriorKind};
use crate::train::{torch_rng, train_region, Monitor, RegionReport, TrainingSet};

const MAGIC: &[u8; 16] = b"GRAVLENSXFIELDS1";
/// The file name suffix of saved fields (Python, the CLI and the add-on use this one).
pub const FILE_SUFFIX: &str = ".glxfields";
pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug)]
pub enum FieldsError {
    /// Bad input, naming the field.
    Invalid(InputError),
    Io(String),
    /// The file is damaged or not a fields file.
    Corrupt(String),
    /// The fields belong to another spacetime or configuration.
    Mismatch(String),
    Torch(String),
}

impl std::fmt::Display for FieldsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FieldsError::Invalid(e) => write!(f, "{e}"),
            FieldsError::Io(m) | FieldsError::Torch(m) => write!(f, "{m}"),
            FieldsError::Corrupt(m) => write!(f, "corrupt fields file: {m}; retrain the fields"),
            FieldsError::Mismatch(m) => write!(f, "{m}; retrain the fields for this scene"),
        }
    }
}

impl From<tch::TchError> for FieldsError {
    fn from(e: tch::TchError) -> Self {
        FieldsError::Torch(format!("torch: {e}"))
    }
}

/// Nanoseconds of one network call: waiting for the lock, and in the network.
#[derive(Clone, Copy, Debug, Default)]
pub struct NetworkTime {
    pub wait_ns: u64,
    pub busy_ns: u64,
}

/// Training record kept with the weights.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Record {
    pub regions: Vec<RegionReport>,
    pub seconds: f64,
    pub device: String,
    /// False when training was cancelled (the best weights so far are kept).
    pub complete: bool,
}

pub struct Fields {
    pub config: FieldConfig,
    pub layout: Layout,
    pub hash: String,
    pub record: Record,
    /// One network per region, in `layout.regions()` order. Read through
    /// `positions` (which holds `network`) once the fields are shared.
    nets: Vec<(Region, FieldNet)>,
    /// One network call at a time: libtorch parallelises inside a call, and
    /// this lock is what makes sharing a `&Fields` across threads sound.
    network: Mutex<()>,
    /// The networks for plain-Rust inference (`infer`), made from the
    /// weights on first use; calls through them take no lock.
    host: OnceLock<Vec<(Region, HostNet)>>,
    backend: AtomicU8,
}

/// Which code evaluates the networks when rendering.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// tch (libtorch), on the fields' device, one call at a time.
    Torch,
    /// Plain Rust on the CPU (`infer`); the default for fields on the CPU.
    Host,
}

// Safety: tensors are not Sync because libtorch gives no guarantee for
// concurrent use of one tensor. Through a shared `&Fields` the networks are
// only reached by `positions` and `tensors`, both under `network` (the host
// networks are plain data, made from the tensors under it); training
// and loading need `&mut self` or own the value. So no two threads ever touch
// a tensor at once.
unsafe impl Sync for Fields {}

/// A hole as hashed: position, mass, spin a, spin axis, capture radius.
type HashedHole = ([f64; 3], f64, f64, [f64; 3], f64);

/// What the spacetime hash covers: everything that changes the geodesics or
/// the networks, nothing that does not (camera, disks, textures, frame, and
/// the configuration's render-time keys, `RENDER_ONLY`).
#[derive(Serialize)]
struct HashedSpacetime<'a> {
    format: u32,
    holes: Vec<HashedHole>,
    layout: &'a Layout,
    config: serde_json::Value,
}

/// Configuration keys that only the renderer reads (how densely a segment is
/// sampled, how many segments a ray may take): fields trained with other
/// values are the same networks, so the hash leaves them out.
pub const RENDER_ONLY: [&str; 3] = ["coarse_samples", "fine_samples", "max_segments"];

/// The configuration as the hash sees it: without `RENDER_ONLY`.
fn trained_config(cfg: &FieldConfig, layout: &Layout) -> serde_json::Value {
    let mut v = config_value(cfg, layout);
    if let Some(o) = v.as_object_mut() {
        for k in RENDER_ONLY {
            o.remove(k);
        }
    }
    v
}

/// The whole configuration, but for keys that change nothing here: no
/// `share_near` where no two holes of the layout share a network, no
/// `far_aimed_share` of 0, no `weak_field_form` of first order (or without
/// a prior). Fields saved before those keys existed keep their hash.
fn config_value(cfg: &FieldConfig, layout: &Layout) -> serde_json::Value {
    let mut v = serde_json::to_value(cfg).unwrap_or_default();
    let shares = layout.near_leaders(cfg.share_near && cfg.hole_frame).iter().enumerate().any(|(k, &j)| j != k);
    if let Some(o) = v.as_object_mut() {
        if !shares {
            o.remove("share_near");
        }
        if cfg.far_aimed_share == 0.0 {
            o.remove("far_aimed_share");
        }
        if !cfg.weak_field_prior || cfg.weak_field_form == PriorKind::FirstOrder {
            o.remove("weak_field_form");
        }
        if !cfg.near_prior {
            o.remove("near_prior");
        }
    }
    v
}

/// The key of the fields for `scene` trained with `cfg`: SHA-256 (hex) of the
/// holes (position, mass, spin, axis, capture radius), the sky sphere, the
/// region layout and the configuration.
pub fn spacetime_hash(scene: &Scene, cfg: &FieldConfig) -> Result<String, FieldsError> {
    let layout = Layout::new(scene, cfg).map_err(FieldsError::Invalid)?;
    Ok(hash_of(scene, &layout, cfg))
}

fn hash_of(scene: &Scene, layout: &Layout, cfg: &FieldConfig) -> String {
    hash_with(scene, layout, trained_config(cfg, layout))
}

/// The key of fields saved before the hash left out `RENDER_ONLY`: the
/// whole configuration. Such fields are the same networks, so they are
/// still accepted.
fn legacy_hash_of(scene: &Scene, layout: &Layout, cfg: &FieldConfig) -> String {
    hash_with(scene, layout, config_value(cfg, layout))
}

fn hash_with(scene: &Scene, layout: &Layout, config: serde_json::Value) -> String {
    let holes =
        scene.spacetime.holes.iter().map(|h| (h.position.to_array(), h.mass, h.a, h.frame.z_axis.to_array(), h.capture_radius)).collect();
    let key = HashedSpacetime { format: FORMAT_VERSION, holes, layout, config };
    let text = serde_json::to_string(&key).unwrap_or_default();
    hex(&Sha256::digest(text.as_bytes()))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn is_sha256_hex(s: &str) -> bool {
    s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit())
}

/// The first digits of a hash, for messages (never panics, whatever the text).
fn short(hash: &str) -> &str {
    hash.char_indices().nth(12).map_or(hash, |(i, _)| &hash[..i])
}

fn region_name(r: Region) -> String {
    match r {
        Region::Near(k) => format!("near{k}"),
        Region::Far => "far".into(),
    }
}

fn region_from_name(s: &str) -> Option<Region> {
    if s == "far" {
        Some(Region::Far)
    } else {
        s.strip_prefix("near")?.parse().ok().map(Region::Near)
    }
}

fn invalid(field: &str, message: impl Into<String>) -> FieldsError {
    FieldsError::Invalid(InputError::new(field, message))
}

/// "auto" → CUDA when available, else CPU; "cpu"; "cuda" / "cuda:N".
pub fn parse_device(s: &str) -> Result<Device, FieldsError> {
    match s.to_ascii_lowercase().as_str() {
        "auto" => Ok(Device::cuda_if_available()),
        "cpu" => Ok(Device::Cpu),
        d if d == "cuda" || d.starts_with("cuda:") => {
            if !tch::Cuda::is_available() {
                return Err(invalid("device", "CUDA was requested but no CUDA device is available"));
            }
            let n = d.strip_prefix("cuda:").map_or(Ok(0), |n| n.parse::<usize>());
            n.map(Device::Cuda).map_err(|_| invalid("device", format!("bad CUDA index in {s:?}")))
        }
        _ => Err(invalid("device", format!("must be 'auto', 'cpu' or 'cuda[:N]', got {s:?}"))),
    }
}

pub fn device_name(d: Device) -> String {
    match d {
        Device::Cpu => "cpu".into(),
        Device::Cuda(i) => format!("cuda:{i}"),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// The torch seed of region `i`'s initialisation (`stage` 0) or training
/// (1): each region's network depends on the seed alone, not on the sizes
/// or the training of the regions before it.
fn region_seed(seed: u64, i: usize, stage: u64) -> i64 {
    (seed.wrapping_mul(1_000_003).wrapping_add(2 * i as u64 + stage) & (i64::MAX as u64)) as i64
}

/// The header's keys; any other is a file this code does not understand.
const HEADER_KEYS: [&str; 6] = ["format", "hash", "config", "layout", "record", "tensors"];

/// The most near regions (holes) a file may hold.
pub const MAX_NEAR_REGIONS: usize = 256;

/// One row of the file's tensor table: values `offset .. offset + len` of
/// the payload (f32), `shape` the tensor's.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TensorEntry {
    name: String,
    shape: Vec<i64>,
    offset: u64,
    len: u64,
}

/// Every tensor the networks of `config` and `layout` hold, as `to_bytes`
/// stores them: (region, name, shape), regions in layout order, names
/// sorted within one. Worked out from the sizes alone (as `FieldNet::new`
/// makes them), so a file's table is checked before any network is made.
fn expected_tensors(config: &FieldConfig, layout: &Layout) -> Vec<(Region, String, Vec<i64>)> {
    let mut out = Vec::new();
    for r in layout.regions() {
        let n = if matches!(r, Region::Far) { &config.far } else { &config.near };
        let scalars = if config.hole_frame && matches!(r, Region::Near(_)) { 9 } else { 6 };
        let enc = (scalars * (2 * config.frequencies + 1)) as i64;
        let w = n.width as i64;
        let mut t: Vec<(String, Vec<i64>)> = vec![
            ("first.weight".into(), vec![w, enc]),
            ("first.bias".into(), vec![w]),
            ("tau_weight".into(), vec![1, w]),
            ("out.weight".into(), vec![3, w]),
            ("out.bias".into(), vec![3]),
        ];
        for i in 0..n.blocks {
            for l in ["a", "b"] {
                t.push((format!("block{i}.{l}.weight"), vec![w, w]));
                t.push((format!("block{i}.{l}.bias"), vec![w]));
            }
        }
        t.sort_by(|a, b| a.0.cmp(&b.0));
        out.extend(t.into_iter().map(|(k, shape)| (r, k, shape)));
    }
    out
}

/// One tensor of a file, checked: region, name, shape, values.
type CheckedTensor = (Region, String, Vec<i64>, Vec<f32>);

/// The table against the tensors the configuration implies (names, order,
/// shapes, lengths, back-to-back offsets) and the payload's length, then
/// the values, which must be finite: each tensor's region, name, shape and
/// values.
fn check_tensors(
    table: &[TensorEntry],
    expected: &[(Region, String, Vec<i64>)],
    payload: &[u8],
) -> Result<Vec<CheckedTensor>, FieldsError> {
    let corrupt = |m: String| FieldsError::Corrupt(m);
    if table.len() != expected.len() {
        return Err(corrupt(format!("tensors: {} stored, the configured networks have {}", table.len(), expected.len())));
    }
    // Checked one by one against sizes the validated configuration bounds,
    // so the running total cannot overflow; checked anyway.
    let mut at = 0u64;
    for (i, (entry, (r, var, shape))) in table.iter().zip(expected).enumerate() {
        let name = format!("{}/{var}", region_name(*r));
        if entry.name != name {
            return Err(corrupt(format!("tensors[{i}]: {:?} where the networks have {name}", entry.name)));
        }
        if entry.shape != *shape {
            return Err(corrupt(format!("tensor {name}: shape {:?}, the configuration implies {shape:?}", entry.shape)));
        }
        let numel = shape.iter().product::<i64>() as u64;
        if entry.len != numel {
            return Err(corrupt(format!("tensor {name}: {} values for shape {shape:?} ({numel})", entry.len)));
        }
        if entry.offset != at {
            return Err(corrupt(format!("tensor {name}: offset {}, expected {at} (tensors are stored back to back)", entry.offset)));
        }
        at = at.checked_add(numel).ok_or_else(|| corrupt(format!("tensor {name}: the table's sizes overflow")))?;
    }
    let needed = at.checked_mul(4).filter(|&n| n == payload.len() as u64);
    if needed.is_none() {
        return Err(corrupt(format!(
            "tensor data: {} bytes, the table declares {at} values ({} bytes)",
            payload.len(),
            at.saturating_mul(4)
        )));
    }
    let mut out = Vec::with_capacity(table.len());
    for (entry, (r, var, shape)) in table.iter().zip(expected) {
        let byte = |v: u64| v.checked_mul(4).and_then(|b| usize::try_from(b).ok());
        let bytes = byte(entry.offset)
            .zip(entry.offset.checked_add(entry.len).and_then(byte))
            .and_then(|(from, to)| payload.get(from..to))
            .ok_or_else(|| corrupt(format!("tensor {}: lies outside the file", entry.name)))?;
        let values: Vec<f32> = bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0xff; 4]))).collect();
        if let Some((j, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(corrupt(format!("tensor {}: value {j} is {v}, not a finite number", entry.name)));
        }
        out.push((*r, var.clone(), shape.clone(), values));
    }
    Ok(out)
}

/// The layout against what `Layout::new` makes for `config`: near regions
/// numbered by their hole, inside the sky, radii positive and at most the
/// configured one, masses ≥ 0, spins at most 1, every number finite.
fn check_layout(layout: &Layout, config: &FieldConfig) -> Result<(), FieldsError> {
    let bad = |field: String, m: String| Err(FieldsError::Corrupt(format!("{field}: {m}")));
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if layout.near.len() > MAX_NEAR_REGIONS {
        return bad("layout.near".into(), format!("{} regions, at most {MAX_NEAR_REGIONS}", layout.near.len()));
    }
    if !finite(&layout.sky_center) {
        return bad("layout.sky_center".into(), format!("{:?} is not a finite point", layout.sky_center));
    }
    if !(layout.sky_radius.is_finite() && layout.sky_radius > 0.0) {
        return bad("layout.sky_radius".into(), format!("{} is not a radius", layout.sky_radius));
    }
    if layout.margin != config.margin {
        return bad("layout.margin".into(), format!("{}, the configuration's is {}", layout.margin, config.margin));
    }
    for (k, n) in layout.near.iter().enumerate() {
        let field = |key: &str| format!("layout.near[{k}].{key}");
        if n.hole != k {
            return bad(field("hole"), format!("{}, the region of hole {k}", n.hole));
        }
        if !finite(&n.center) {
            return bad(field("center"), format!("{:?} is not a finite point", n.center));
        }
        if !(n.radius.is_finite() && n.radius > 0.0 && n.radius <= config.near_radius) {
            return bad(field("radius"), format!("{} is not a radius in (0, {}]", n.radius, config.near_radius));
        }
        if !(n.mass.is_finite() && n.mass >= 0.0) {
            return bad(field("mass"), format!("{} is not a mass", n.mass));
        }
        let spin = n.spin.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(finite(&n.spin) && spin <= 1.0 + 1e-9) {
            return bad(field("spin"), format!("{:?} is not a spin over mass (length at most 1)", n.spin));
        }
    }
    Ok(())
}

/// The training record against the layout: one report at most per region,
/// named after one, shared only with a near region; times and errors ≥ 0;
/// `complete` only with every region's training completed.
fn check_record(record: &Record, layout: &Layout) -> Result<(), FieldsError> {
    let bad = |field: String, m: String| Err(FieldsError::Corrupt(format!("{field}: {m}")));
    let regions = layout.regions();
    let known = |name: &str| region_from_name(name).filter(|r| regions.contains(r) && region_name(*r) == name);
    if !(record.seconds.is_finite() && record.seconds >= 0.0) {
        return bad("record.seconds".into(), format!("{} is not a duration", record.seconds));
    }
    let mut seen = Vec::new();
    for (i, rep) in record.regions.iter().enumerate() {
        let field = |key: &str| format!("record.regions[{i}].{key}");
        let Some(r) = known(&rep.region) else {
            return bad(field("region"), format!("{:?} is not a region of the layout", rep.region));
        };
        if seen.contains(&r) {
            return bad(field("region"), format!("a second report for {}", rep.region));
        }
        seen.push(r);
        if let Some(leader) = &rep.shared_with {
            if !matches!(known(leader), Some(Region::Near(_))) || *leader == rep.region {
                return bad(field("shared_with"), format!("{leader:?} is not another near region"));
            }
        }
        let amounts = [
            ("position_rms", rep.position_rms),
            ("velocity_rms", rep.velocity_rms),
            ("data_seconds", rep.data_seconds),
            ("train_seconds", rep.train_seconds),
            ("samples_seen", rep.samples_seen),
            ("train_flops", rep.train_flops),
        ];
        for (key, v) in amounts {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field(key), format!("{v} is not a finite number ≥ 0"));
            }
        }
        if let Some((j, _)) = rep.curve.iter().enumerate().find(|(_, c)| !(c.1.is_finite() && c.2.is_finite())) {
            return bad(field(&format!("curve[{j}]")), "a loss is not a finite number".into());
        }
    }
    if record.complete {
        if let Some(r) = regions.iter().find(|r| !record.regions.iter().any(|rep| known(&rep.region) == Some(**r) && rep.completed)) {
            return bad("record.complete".into(), format!("true, but {} has no completed training", region_name(*r)));
        }
    }
    Ok(())
}

/// `bytes` at `path`, flushed to the disk before the rename makes them the file.
fn write_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let mut f = std::fs::File::create(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

impl Fields {
    /// Networks for `layout`: seeded random weights for training (`random`;
    /// the caller holds `torch_rng`), or zeros for weights about to be loaded.
    fn fresh(config: FieldConfig, layout: Layout, hash: String, device: Device, random: bool) -> Fields {
        let nets = layout
            .regions()
            .into_iter()
            .enumerate()
            .map(|(i, r)| {
                let ncfg = if matches!(r, Region::Far) { &config.far } else { &config.near };
                let norm = layout.normalisation(r, config.far_run_in);
                let prior = if config.weak_field_prior && (r == Region::Far || config.near_prior) {
                    Prior::new(config.weak_field_form, &layout.prior_holes())
                } else {
                    None
                };
                let frame = match r {
                    Region::Near(k) if config.hole_frame => Some(layout.hole_frame(k)),
                    _ => None,
                };
                if random {
                    tch::manual_seed(region_seed(config.seed, i, 0));
                }
                (r, FieldNet::new(ncfg, config.frequencies, config.dropout, norm, prior, frame, device, random))
            })
            .collect();
        let backend = AtomicU8::new(if device == Device::Cpu { Backend::Host as u8 } else { Backend::Torch as u8 });
        Fields { config, layout, hash, record: Record::default(), nets, network: Mutex::new(()), host: OnceLock::new(), backend }
    }

    /// Train fields for `scene`: data per region from the core, then each
    /// network in turn. Progress and cancel go through `monitor`; a cancel
    /// keeps every network's best weights so far and marks the record incomplete.
    pub fn train(scene: &Scene, config: FieldConfig, device: Device, monitor: &Monitor) -> Result<Fields, FieldsError> {
        // What a file may hold is what may be trained: every saved file loads.
        config.validate("config").map_err(FieldsError::Invalid)?;
        let layout = Layout::new(scene, &config).map_err(FieldsError::Invalid)?;
        let hash = hash_of(scene, &layout, &config);
        let mut fields = {
            let _rng = torch_rng();
            Fields::fresh(config, layout, hash, device, true)
        };
        fields.record.device = device_name(device);
        let t0 = Instant::now();
        let cfg = fields.config.clone();
        let regions: Vec<Region> = fields.nets.iter().map(|(r, _)| *r).collect();
        let leaders = fields.layout.near_leaders(cfg.share_near && cfg.hole_frame);
        // The regions a network is trained for: a near field's own hole and
        // the holes sharing its network; none for those others.
        let members = |r: Region| -> Vec<Region> {
            match r {
                Region::Near(k) if leaders[k] == k => (0..leaders.len()).filter(|&j| leaders[j] == k).map(Region::Near).collect(),
                Region::Near(_) => Vec::new(),
                Region::Far => vec![Region::Far],
            }
        };
        // A shared network takes the optimiser steps of one: each of its m
        // regions' rays for 1/m of the epochs (rounded up).
        let schedule = |r: Region| {
            let n = if matches!(r, Region::Far) { &cfg.far } else { &cfg.near };
            let m = members(r).len().max(1);
            NetConfig { epochs: n.epochs.div_ceil(m), ..n.clone() }
        };
        // Progress weights: data generation and training, by ray count × epochs.
        let work = |r: Region| {
            let n = schedule(r);
            let m = members(r).len() as f64;
            (m * n.rays as f64, m * n.rays as f64 * n.epochs as f64 * 0.05)
        };
        let total: f64 = regions.iter().map(|&r| work(r).0 + work(r).1).sum();
        let mut at = 0.0;
        // Reports of regions whose network an earlier one trained.
        let mut shared_reports: Vec<(Region, RegionReport)> = Vec::new();
        for (i, &region) in regions.iter().enumerate() {
            if let Region::Near(k) = region {
                if leaders[k] != k {
                    let (first, rest) = fields.nets.split_at_mut(k);
                    rest[0].1.vs.copy(&first[leaders[k]].1.vs)?;
                    if let Some(p) = shared_reports.iter().position(|(r, _)| *r == region) {
                        fields.record.regions.push(shared_reports.swap_remove(p).1);
                    }
                    continue;
                }
            }
            let ncfg = schedule(region);
            let (gen_w, train_w) = work(region);
            let mut report = RegionReport { region: region_name(region), ..Default::default() };
            // Data per region (its own streams of the seed, as if unshared).
            let mut sets = Vec::new();
            for member in members(region) {
                let j = regions.iter().position(|&r| r == member).unwrap_or(i);
                monitor.set(|s| s.phase = format!("sampling rays for {}", region_name(member)));
                let td = Instant::now();
                let done = AtomicUsize::new(0);
                let n_val = ((ncfg.rays as f64 * cfg.validation_share).ceil() as usize).max(16);
                let train = data::generate(scene, &fields.layout, &cfg, member, ncfg.rays, 2 * j as u64, &done, &monitor.cancel);
                let val = data::generate(scene, &fields.layout, &cfg, member, n_val, 2 * j as u64 + 1, &done, &monitor.cancel);
                let seconds = td.elapsed().as_secs_f64();
                match (train, val) {
                    (Some(train), Some(val)) => sets.push((member, j, train, val, seconds)),
                    _ => break,
                }
            }
            report.data_seconds = sets.first().map_or(0.0, |s| s.4);
            at += gen_w;
            if sets.len() < members(region).len() {
                fields.record.regions.push(report);
                break;
            }
            monitor.set(|s| {
                s.phase = format!("training {}", region_name(region));
                s.fraction = at / total;
            });
            let training: Vec<TrainingSet> =
                sets.iter().map(|(_, j, train, val, _)| TrainingSet { train, val, place: fields.nets[*j].1.placement() }).collect();
            let net = &mut fields.nets[i].1;
            let validation = {
                let _rng = torch_rng();
                tch::manual_seed(region_seed(cfg.seed, i, 1));
                train_region(net, &training, &ncfg, &cfg, monitor, (at / total, train_w / total), &mut report)?
            };
            at += train_w;
            // Each region's report gives the network's error on its own rays.
            for ((member, _, train, val, seconds), (vx, vv)) in sets.iter().zip(validation) {
                if *member == region {
                    if sets.len() > 1 {
                        (report.position_rms, report.velocity_rms) = (vx.sqrt(), vv.sqrt());
                        report.rays = train.rays;
                        report.validation_rays = val.rays;
                    }
                    continue;
                }
                let shared = RegionReport {
                    region: region_name(*member),
                    rays: train.rays,
                    validation_rays: val.rays,
                    position_rms: vx.sqrt(),
                    velocity_rms: vv.sqrt(),
                    data_seconds: *seconds,
                    completed: report.completed,
                    shared_with: Some(region_name(region)),
                    ..Default::default()
                };
                shared_reports.push((*member, shared));
            }
            fields.record.regions.push(report);
            if monitor.cancelled() {
                break;
            }
        }
        // Host networks are made from the trained weights, never the initial ones.
        fields.host = OnceLock::new();
        fields.record.seconds = t0.elapsed().as_secs_f64();
        fields.record.complete = !monitor.cancelled() && fields.record.regions.iter().all(|r| r.completed);
        monitor.set(|s| {
            s.phase = if fields.record.complete { "done".into() } else { "cancelled".into() };
            s.fraction = if fields.record.complete { 1.0 } else { s.fraction };
        });
        Ok(fields)
    }

    /// Refuse fields that were not trained for this scene's spacetime.
    pub fn check_scene(&self, scene: &Scene) -> Result<(), FieldsError> {
        let layout = Layout::new(scene, &self.config).map_err(FieldsError::Invalid)?;
        let h = hash_of(scene, &layout, &self.config);
        if h != self.hash && legacy_hash_of(scene, &layout, &self.config) != self.hash {
            return Err(FieldsError::Mismatch(format!(
                "fields: trained for another spacetime (fields {}…, scene {}…): the holes, the sky or the region setup differ",
                short(&self.hash),
                short(&h)
            )));
        }
        // The hash covers the layout the scene gives; the one stored beside
        // it, which rendering reads, must be that one.
        if layout != self.layout {
            return Err(FieldsError::Mismatch(
                "fields: their stored regions are not the ones this scene gives (the file was altered)".into(),
            ));
        }
        if !self.record.complete {
            return Err(FieldsError::Mismatch("fields: training was cancelled before every region was trained".into()));
        }
        Ok(())
    }

    /// The header JSON (without the tensor table): hash, config, layout, record.
    pub fn metadata_json(&self) -> String {
        serde_json::json!({
            "format": FORMAT_VERSION,
            "hash": self.hash,
            "config": self.config,
            "layout": self.layout,
            "record": self.record,
        })
        .to_string()
    }

    /// Every tensor as (region/name, shape, f32 data), names sorted.
    fn tensors(&self) -> Vec<(String, Vec<i64>, Vec<f32>)> {
        let _one_at_a_time = self.lock();
        let mut out = Vec::new();
        for (r, net) in &self.nets {
            let mut vars: Vec<_> = net.vs.variables().into_iter().collect();
            vars.sort_by(|a, b| a.0.cmp(&b.0));
            for (name, t) in vars {
                let t = t.detach().to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
                let data = Vec::<f32>::try_from(t.view([-1])).unwrap_or_default();
                out.push((format!("{}/{}", region_name(*r), name), t.size(), data));
            }
        }
        out
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let tensors = self.tensors();
        let mut table = Vec::new();
        let mut offset = 0usize;
        for (name, shape, data) in &tensors {
            table.push(serde_json::json!({"name": name, "shape": shape, "offset": offset, "len": data.len()}));
            offset += data.len();
        }
        let mut header: serde_json::Value = serde_json::from_str(&self.metadata_json()).unwrap_or_default();
        header["tensors"] = serde_json::Value::Array(table);
        let header = header.to_string();
        let mut bytes = Vec::with_capacity(32 + header.len() + offset * 4 + 32);
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        for (_, _, data) in &tensors {
            for v in data {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        let digest = Sha256::digest(&bytes);
        bytes.extend_from_slice(&digest);
        bytes
    }

    /// Write the file at `path`: to a temporary name in the same folder,
    /// unique to this process and call (`name.PID-N.partial`), then renamed
    /// over `path`, so a crash or a second writer never leaves half a file
    /// under the name; the temporary is removed if either step fails.
    ///
    /// Two workers that need the same fields (a render farm sharing a folder)
    /// both train, and the last rename wins. No lock: fields are only trained
    /// on an explicit request (the add-on's Train Fields; a farm render
    /// without them stops and asks for it), equal hashes mean equally valid
    /// fields, so either file serves, and a rename is atomic within a folder,
    /// so a reader sees one whole file or the other. A lock file would make the
    /// second worker wait for the first, and with it bring a stale lock
    /// after a crashed worker, a timeout to guess, and lock semantics that
    /// network file systems do not keep; the cost of none is a duplicated
    /// training.
    pub fn save(&self, path: &Path) -> Result<(), FieldsError> {
        static CALLS: AtomicUsize = AtomicUsize::new(0);
        let name = path.file_name().ok_or_else(|| FieldsError::Io(format!("path: {} names no file", path.display())))?.to_string_lossy();
        let n = CALLS.fetch_add(1, Ordering::Relaxed);
        let tmp = path.with_file_name(format!("{name}.{}-{n}.partial", std::process::id()));
        let written = write_synced(&tmp, &self.to_bytes())
            .map_err(|e| FieldsError::Io(format!("path: cannot write {}: {e}", tmp.display())))
            .and_then(|()| std::fs::rename(&tmp, path).map_err(|e| FieldsError::Io(format!("path: cannot write {}: {e}", path.display()))));
        if written.is_err() {
            // Best effort: the error that matters is the write's.
            let _ = std::fs::remove_file(&tmp);
        }
        written
    }

    pub fn load(path: &Path, device: Device) -> Result<Fields, FieldsError> {
        let bytes = std::fs::read(path).map_err(|e| FieldsError::Io(format!("path: cannot read {}: {e}", path.display())))?;
        Fields::from_bytes(&bytes, device)
    }

    /// Fields from the bytes of a file. The checksum only says the bytes are
    /// as written; every size, shape and value is then checked against the
    /// buffer, the configuration and what the networks hold before anything
    /// is allocated for it or handed to torch, and a failure is a
    /// `FieldsError` naming what is wrong.
    pub fn from_bytes(bytes: &[u8], device: Device) -> Result<Fields, FieldsError> {
        let corrupt = |m: String| FieldsError::Corrupt(m);
        let (magic, rest) = bytes.split_at_checked(MAGIC.len()).ok_or_else(|| corrupt("not a GravLensX fields file (too short)".into()))?;
        if magic != MAGIC {
            return Err(corrupt("not a GravLensX fields file (wrong magic bytes)".into()));
        }
        let Some((body, digest)) = bytes.split_at_checked(bytes.len().saturating_sub(32)).filter(|_| rest.len() >= 8 + 32) else {
            return Err(corrupt(format!("the file is truncated ({} bytes)", bytes.len())));
        };
        if Sha256::digest(body).as_slice() != digest {
            return Err(corrupt("checksum mismatch: the file is damaged or truncated".into()));
        }
        // Header and payload: what lies between the length and the checksum.
        let after_length = body.get(MAGIC.len() + 8..).unwrap_or_default();
        let hlen = u64::from_le_bytes(rest.get(..8).and_then(|b| b.try_into().ok()).unwrap_or([0xff; 8]));
        let (header, payload) = usize::try_from(hlen)
            .ok()
            .and_then(|h| after_length.split_at_checked(h))
            .ok_or_else(|| corrupt(format!("header: length {hlen} exceeds the file ({} bytes)", bytes.len())))?;
        let header: serde_json::Value = serde_json::from_slice(header).map_err(|e| corrupt(format!("header is not JSON: {e}")))?;
        let header = header.as_object().ok_or_else(|| corrupt("header: not a JSON object".into()))?;
        if let Some(k) = header.keys().find(|k| !HEADER_KEYS.contains(&k.as_str())) {
            return Err(corrupt(format!("header: unknown key {k:?}")));
        }
        let field = |k: &str| header.get(k).cloned().ok_or_else(|| corrupt(format!("header has no {k}")));
        let format = field("format")?;
        if format.as_u64() != Some(FORMAT_VERSION as u64) {
            return Err(corrupt(format!("format version {format} is not {FORMAT_VERSION}")));
        }
        let hash = match field("hash")? {
            serde_json::Value::String(h) if is_sha256_hex(&h) => h,
            _ => return Err(corrupt("the spacetime hash is not 64 hexadecimal digits".into())),
        };
        let config: FieldConfig = serde_json::from_value(field("config")?).map_err(|e| corrupt(format!("config: {e}")))?;
        config.validate("config").map_err(|e| corrupt(e.to_string()))?;
        let layout: Layout = serde_json::from_value(field("layout")?).map_err(|e| corrupt(format!("layout: {e}")))?;
        check_layout(&layout, &config)?;
        let record: Record = serde_json::from_value(field("record")?).map_err(|e| corrupt(format!("record: {e}")))?;
        check_record(&record, &layout)?;
        let table: Vec<TensorEntry> = serde_json::from_value(field("tensors")?).map_err(|e| corrupt(format!("tensors: {e}")))?;
        let data = check_tensors(&table, &expected_tensors(&config, &layout), payload)?;

        // Every size is now one the file's own bytes hold: the networks
        // allocate no more than the payload, and torch sees checked shapes.
        let mut fields = Fields::fresh(config, layout, hash, device, false);
        fields.record = record;
        for (region, var, shape, values) in data {
            let name = format!("{}/{var}", region_name(region));
            let net = fields.nets.iter().find(|(r, _)| *r == region).ok_or_else(|| corrupt(format!("no network for {name}")))?;
            let vars = net.1.vs.variables();
            let target = vars.get(&var).ok_or_else(|| corrupt(format!("the network has no tensor {name}")))?;
            if target.size() != shape {
                return Err(corrupt(format!("tensor {name}: the network's shape is {:?}, the file's {shape:?}", target.size())));
            }
            let src = Tensor::f_from_slice(&values)?.f_view(shape.as_slice())?.f_to_device(device)?;
            tch::no_grad(|| target.shallow_clone().f_copy_(&src))?;
        }
        Ok(fields)
    }

    fn lock(&self) -> MutexGuard<'_, ()> {
        self.network.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Region `r`'s network at `taus` (k per start) for the starts (p, d):
    /// 3 values per τ, row by row (see `FieldNet::positions`); empty if the
    /// layout has no such region.
    pub fn positions(&self, r: Region, starts: &[[f32; 6]], taus: &[f32], k: usize) -> Vec<f32> {
        self.positions_timed(r, starts, taus, k).0
    }

    /// `positions`, with the time spent waiting for the network lock and in the network.
    pub fn positions_timed(&self, r: Region, starts: &[[f32; 6]], taus: &[f32], k: usize) -> (Vec<f32>, NetworkTime) {
        let t0 = Instant::now();
        if self.backend() == Backend::Host {
            let nets = self.host.get_or_init(|| {
                let _one_at_a_time = self.lock();
                self.nets.iter().map(|(q, n)| (*q, n.host())).collect()
            });
            let t1 = Instant::now();
            let out = nets.iter().find(|(q, _)| *q == r).map_or_else(Vec::new, |(_, n)| n.positions(starts, taus, k));
            return (out, NetworkTime { wait_ns: (t1 - t0).as_nanos() as u64, busy_ns: t1.elapsed().as_nanos() as u64 });
        }
        let _one_at_a_time = self.lock();
        let t1 = Instant::now();
        let out = match self.net(r) {
            Some(net) => net.positions(starts, taus, k),
            None => Vec::new(),
        };
        let time = NetworkTime { wait_ns: (t1 - t0).as_nanos() as u64, busy_ns: t1.elapsed().as_nanos() as u64 };
        (out, time)
    }

    pub fn backend(&self) -> Backend {
        if self.backend.load(Ordering::Relaxed) == Backend::Host as u8 {
            Backend::Host
        } else {
            Backend::Torch
        }
    }

    /// Pick the code that evaluates the networks (Host only runs on the CPU:
    /// asked for fields on another device, it stays Torch).
    pub fn set_backend(&self, b: Backend) {
        let on_cpu = self.nets.first().is_none_or(|(_, n)| n.vs.device() == Device::Cpu);
        let b = if on_cpu { b } else { Backend::Torch };
        self.backend.store(b as u8, Ordering::Relaxed);
    }

    fn net(&self, r: Region) -> Option<&FieldNet> {
        self.nets.iter().find(|(q, _)| *q == r).map(|(_, n)| n)
    }

    /// Floating-point operations of region `r`'s layers for `rows` rays and
    /// `samples` samples in all (2 per multiply–add; 0 for no such region).
    pub fn flop(&self, r: Region, rows: usize, samples: usize) -> f64 {
        self.net(r).map_or(0.0, |n| 2.0 * (rows as f64 * n.macs_per_ray() + samples as f64 * n.macs_per_sample()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;
    use crate::rng::Rng;
    use serde_json::{json, Value};

    fn two_holes() -> Scene {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/two_black_holes.json");
        gravlensx_core::scene::parse_scene(&std::fs::read_to_string(path).unwrap(), None).unwrap()
    }

    #[test]
    fn fields_keyed_the_old_way_still_match_their_scene_and_no_other() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/two_black_holes.json");
        let text = std::fs::read_to_string(path).unwrap();
        let scene = gravlensx_core::scene::parse_scene(&text, None).unwrap();
        let other = gravlensx_core::scene::parse_scene(&text.replacen("\"mass\": 0.5", "\"mass\": 0.6", 1), None).unwrap();
        let cfg = FieldConfig::preset(Preset::Test);
        let layout = Layout::new(&scene, &cfg).unwrap();
        let (new, old) = (hash_of(&scene, &layout, &cfg), legacy_hash_of(&scene, &layout, &cfg));
        assert_ne!(new, old);
        for hash in [new, old] {
            let mut f = Fields::fresh(cfg.clone(), layout.clone(), hash, Device::Cpu, false);
            f.record.complete = true;
            f.check_scene(&scene).unwrap();
            assert!(matches!(f.check_scene(&other), Err(FieldsError::Mismatch(_))));
        }
    }

    /// Small, complete fields for the two-hole scene without training: the
    /// test preset shrunk to width 4 and one Fourier frequency, weights set
    /// to small seeded values, a record of every region completed. Saved
    /// through the real `to_bytes`.
    fn small_fields(scene: &Scene) -> Fields {
        let mut cfg = FieldConfig::preset(Preset::Test);
        cfg.frequencies = 1;
        for n in [&mut cfg.near, &mut cfg.far] {
            n.width = 4;
        }
        let layout = Layout::new(scene, &cfg).unwrap();
        let hash = hash_of(scene, &layout, &cfg);
        let mut f = Fields::fresh(cfg, layout, hash, Device::Cpu, false);
        let mut rng = Rng::new(7, 0, 0);
        for (_, net) in &f.nets {
            for (_, t) in net.vs.variables() {
                let v: Vec<f32> = (0..t.numel()).map(|_| (rng.uniform() - 0.5) as f32 * 0.1).collect();
                let src = Tensor::from_slice(&v).view(t.size().as_slice());
                tch::no_grad(|| t.shallow_clone().copy_(&src));
            }
        }
        let regions = f.layout.regions();
        f.record.regions =
            regions.iter().map(|&r| RegionReport { region: region_name(r), rays: 16, completed: true, ..Default::default() }).collect();
        f.record.complete = true;
        f
    }

    /// A file from its header and payload: length, then the checksum, recomputed.
    fn sealed(header: &[u8], payload: &[u8]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&(header.len() as u64).to_le_bytes());
        out.extend_from_slice(header);
        out.extend_from_slice(payload);
        let digest = Sha256::digest(&out);
        out.extend_from_slice(&digest);
        out
    }

    /// `bytes`' body with the checksum recomputed.
    fn resealed(mut body: Vec<u8>) -> Vec<u8> {
        let digest = Sha256::digest(&body);
        body.extend_from_slice(&digest);
        body
    }

    /// A valid file's header (as JSON) and payload.
    fn split(bytes: &[u8]) -> (Value, Vec<u8>) {
        let hlen = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
        (serde_json::from_slice(&bytes[24..24 + hlen]).unwrap(), bytes[24 + hlen..bytes.len() - 32].to_vec())
    }

    /// JSON pointers of every leaf of `v` (numbers, strings, bools, nulls)
    /// and, with `inner`, of every array and object too.
    fn pointers(v: &Value, at: String, inner: bool, out: &mut Vec<String>) {
        match v {
            Value::Object(o) => {
                if inner {
                    out.push(at.clone());
                }
                for (k, x) in o {
                    pointers(x, format!("{at}/{k}"), inner, out);
                }
            }
            Value::Array(a) => {
                if inner {
                    out.push(at.clone());
                }
                for (i, x) in a.iter().enumerate() {
                    pointers(x, format!("{at}/{i}"), inner, out);
                }
            }
            _ => out.push(at),
        }
    }

    /// The numbers a crafted header puts in a field: huge, u64::MAX, −1 (and
    /// its two's complement), 0, just past the bounds, fractions.
    fn crafted_number(rng: &mut Rng) -> Value {
        let choices = [
            json!(0),
            json!(-1),
            json!(1),
            json!(u64::MAX),
            json!(u64::MAX - 1),
            json!(i64::MIN),
            json!(i64::MAX),
            json!(1u64 << 63),
            json!(1u64 << 32),
            json!(1e300),
            json!(-1e300),
            json!(1e-300),
            json!(-0.0),
            json!(0.5),
            json!(2),
            json!(3),
            json!(25),
            json!(65),
            json!(4097),
            json!(1_000_000),
            json!(rng.next_u64()),
            json!(rng.uniform() * 100.0 - 50.0),
        ];
        choices[(rng.next_u64() % choices.len() as u64) as usize].clone()
    }

    fn crafted_value(rng: &mut Rng) -> Value {
        let choices = [json!(null), json!(true), json!("near0"), json!("x"), json!([]), json!({}), json!([1, 2]), json!("NaN")];
        choices[(rng.next_u64() % choices.len() as u64) as usize].clone()
    }

    /// One mutation of a valid file; most recompute the checksum, so that
    /// what lies past it is exercised.
    fn mutate(bytes: &[u8], rng: &mut Rng) -> (&'static str, Vec<u8>) {
        let pick = |rng: &mut Rng, n: usize| (rng.next_u64() % n.max(1) as u64) as usize;
        let body = &bytes[..bytes.len() - 32];
        let (header, payload) = split(bytes);
        match rng.next_u64() % 12 {
            0 => {
                let mut m = bytes.to_vec();
                for _ in 0..1 + pick(rng, 4) {
                    let i = pick(rng, m.len());
                    m[i] ^= 1 << pick(rng, 8);
                }
                ("byte flips", m)
            }
            1 => {
                let mut m = body.to_vec();
                for _ in 0..1 + pick(rng, 4) {
                    let i = pick(rng, m.len());
                    m[i] ^= 1 << pick(rng, 8);
                }
                ("byte flips, resealed", resealed(m))
            }
            2 => {
                let n = pick(rng, bytes.len());
                if rng.next_u64().is_multiple_of(2) {
                    ("truncation", bytes[..n].to_vec())
                } else {
                    ("truncation, resealed", resealed(bytes[..n.min(body.len())].to_vec()))
                }
            }
            3 => {
                let extra: Vec<u8> = (0..1 + pick(rng, 64)).map(|_| rng.next_u64() as u8).collect();
                if rng.next_u64().is_multiple_of(2) {
                    ("extension", [bytes, &extra].concat())
                } else {
                    ("extension, resealed", resealed([body, &extra].concat()))
                }
            }
            4 => {
                let hlen = (bytes.len() - 24 - 32 - payload.len()) as u64;
                let values = [u64::MAX, u64::MAX - 23, 1 << 63, 0, 1, hlen - 1, hlen + 1, hlen + 4, body.len() as u64, u32::MAX as u64];
                let mut m = body.to_vec();
                m[16..24].copy_from_slice(&values[pick(rng, values.len())].to_le_bytes());
                ("header length, resealed", resealed(m))
            }
            5 => {
                let mut out = Vec::new();
                pointers(&header["tensors"], "/tensors".into(), false, &mut out);
                let mut h = header.clone();
                *h.pointer_mut(&out[pick(rng, out.len())]).unwrap() = crafted_number(rng);
                ("tensor table number, resealed", sealed(h.to_string().as_bytes(), &payload))
            }
            6 => {
                let mut h = header.clone();
                let mut out = Vec::new();
                pointers(&h, String::new(), true, &mut out);
                let at = &out[1 + pick(rng, out.len() - 1)];
                if rng.next_u64().is_multiple_of(2) {
                    *h.pointer_mut(at).unwrap() = crafted_value(rng);
                    ("header value replaced, resealed", sealed(h.to_string().as_bytes(), &payload))
                } else {
                    let (parent, key) = at.rsplit_once('/').unwrap();
                    match h.pointer_mut(if parent.is_empty() { "" } else { parent }).unwrap() {
                        Value::Object(o) => {
                            o.remove(key);
                        }
                        Value::Array(a) => {
                            let i: usize = key.parse().unwrap();
                            if rng.next_u64().is_multiple_of(2) {
                                a.remove(i);
                            } else {
                                let x = a[i].clone();
                                a.push(x);
                            }
                        }
                        _ => unreachable!(),
                    }
                    ("header entry removed or repeated, resealed", sealed(h.to_string().as_bytes(), &payload))
                }
            }
            7 => {
                let mut m = payload.clone();
                let specials = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, 1e30, -0.0, 0.0];
                for _ in 0..1 + pick(rng, 3) {
                    let i = 4 * pick(rng, m.len() / 4);
                    m[i..i + 4].copy_from_slice(&specials[pick(rng, specials.len())].to_le_bytes());
                }
                ("tensor values, resealed", sealed(header.to_string().as_bytes(), &m))
            }
            _ => {
                // Header numbers: configuration, layout, record, format.
                let mut out = Vec::new();
                pointers(&header, String::new(), false, &mut out);
                out.retain(|p| !p.starts_with("/tensors") && header.pointer(p).is_some_and(Value::is_number));
                let mut h = header.clone();
                for _ in 0..1 + pick(rng, 2) {
                    *h.pointer_mut(&out[pick(rng, out.len())]).unwrap() = crafted_number(rng);
                }
                ("header numbers, resealed", sealed(h.to_string().as_bytes(), &payload))
            }
        }
    }

    /// Mutated fields files, many with recomputed checksums, never panic
    /// the loader: each is refused with an error or loads as valid fields,
    /// and fields that then pass `check_scene` are the original ones but for
    /// what the hash leaves out.
    #[test]
    fn fuzzed_fields_files_are_refused_or_valid_never_a_panic() {
        const N: usize = 10_000;
        let scene = two_holes();
        let original = small_fields(&scene);
        let bytes = original.to_bytes();
        let back = Fields::from_bytes(&bytes, Device::Cpu).unwrap();
        back.check_scene(&scene).unwrap();
        assert_eq!(back.to_bytes(), bytes, "the unmutated file round-trips");
        let trained = trained_config(&original.config, &original.layout);
        let starts = [[30.0f32, 5.0, 2.0, -1.0, 0.0, 0.0], [-28.0, 1.0, 0.0, 0.0, 1.0, 0.0]];
        let (mut refused, mut loaded, mut panics) = (0usize, 0usize, Vec::new());
        let mut by_kind: std::collections::BTreeMap<&str, (usize, usize)> = Default::default();
        let t0 = Instant::now();
        for i in 0..N {
            let mut rng = Rng::new(2026, 1, i as u64);
            let (kind, m) = mutate(&bytes, &mut rng);
            let outcome = std::panic::catch_unwind(|| {
                let f = Fields::from_bytes(&m, Device::Cpu)?;
                // Valid fields write a file that loads again, the same.
                let again = f.to_bytes();
                assert_eq!(Fields::from_bytes(&again, Device::Cpu).map(|g| g.to_bytes()).ok().as_ref(), Some(&again));
                if f.check_scene(&scene).is_ok() {
                    assert_eq!(f.layout, original.layout, "{kind}: an altered layout passed check_scene");
                    assert_eq!(trained_config(&f.config, &f.layout), trained, "{kind}: an altered configuration passed check_scene");
                    for r in f.layout.regions() {
                        assert_eq!(f.positions(r, &starts, &[1.0, 2.0, 1.0, 3.0], 2).len(), 12);
                    }
                }
                Ok::<_, FieldsError>(())
            });
            match outcome {
                Ok(Ok(())) => {
                    loaded += 1;
                    by_kind.entry(kind).or_default().1 += 1;
                }
                Ok(Err(e)) => {
                    assert!(!e.to_string().is_empty());
                    refused += 1;
                    by_kind.entry(kind).or_default().0 += 1;
                }
                Err(_) => panics.push((i, kind)),
            }
        }
        println!("fields fuzz: {N} mutated files, {refused} refused, {loaded} loaded, {} panics", panics.len());
        println!("fields fuzz: {:.1} s; (refused, loaded) by mutation: {by_kind:?}", t0.elapsed().as_secs_f64());
        assert!(panics.is_empty(), "panics (mutation index, kind): {panics:?}");
        assert!(refused > N / 2 && loaded > 0, "{refused} refused, {loaded} loaded");
    }

    fn refusal(bytes: &[u8]) -> String {
        match Fields::from_bytes(bytes, Device::Cpu) {
            Err(e @ FieldsError::Corrupt(_)) => e.to_string(),
            Err(e) => panic!("wrong error kind: {e}"),
            Ok(_) => panic!("a crafted file loaded"),
        }
    }

    /// The crafted files of the issue, each refused by what is wrong.
    #[test]
    fn crafted_sizes_with_a_valid_checksum_are_refused_by_name() {
        let scene = two_holes();
        let bytes = small_fields(&scene).to_bytes();
        let (header, payload) = split(&bytes);
        let with = |at: &str, v: Value| {
            let mut h = header.clone();
            *h.pointer_mut(at).unwrap() = v;
            sealed(h.to_string().as_bytes(), &payload)
        };
        // A header length that would wrap 24 + length.
        let mut m = bytes[..bytes.len() - 32].to_vec();
        m[16..24].copy_from_slice(&u64::MAX.to_le_bytes());
        let e = refusal(&resealed(m));
        assert!(e.contains(&format!("header: length 18446744073709551615 exceeds the file ({} bytes)", bytes.len())), "{e}");
        let e = refusal(&with("/config/near/width", json!(0)));
        assert!(e.contains("config.near.width: 0 is not a network width"), "{e}");
        // A size the tensors no longer fit.
        let e = refusal(&with("/config/near/width", json!(8)));
        assert!(e.contains("tensor near0/") && e.contains("the configuration implies"), "{e}");
        let e = refusal(&with("/config/far/blocks", json!(u64::MAX)));
        assert!(e.contains("config.far.blocks"), "{e}");
        let e = refusal(&with("/config/frequencies", json!(1u64 << 62)));
        assert!(e.contains("config.frequencies"), "{e}");
        let e = refusal(&with("/config/coarse_samples", json!(1u64 << 40)));
        assert!(e.contains("config.coarse_samples"), "{e}");
        let e = refusal(&with("/config/dropout", json!(-1)));
        assert!(e.contains("config.dropout"), "{e}");
        let e = refusal(&with("/layout/near/1/hole", json!(7)));
        assert!(e.contains("layout.near[1].hole"), "{e}");
        let e = refusal(&with("/tensors/0/len", json!(u64::MAX)));
        assert!(e.contains("values for shape"), "{e}");
        let e = refusal(&with("/tensors/1/offset", json!(u64::MAX / 4)));
        assert!(e.contains("offset"), "{e}");
        let e = refusal(&with("/record/regions/0/region", json!("near9")));
        assert!(e.contains("record.regions[0].region"), "{e}");
        let e = refusal(&with("/record/regions/2/completed", json!(false)));
        assert!(e.contains("record.complete"), "{e}");
        let mut h = header.clone();
        let first = h["tensors"][0].clone();
        h["tensors"].as_array_mut().unwrap().push(first);
        assert!(refusal(&sealed(h.to_string().as_bytes(), &payload)).contains("tensors: "));
        let mut nan = payload.clone();
        nan[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(refusal(&sealed(header.to_string().as_bytes(), &nan)).contains("value 2 is NaN"));
        // A changed training count loads, and is a change the hash sees.
        let f = Fields::from_bytes(&with("/config/near/epochs", json!(3)), Device::Cpu).unwrap();
        assert!(matches!(f.check_scene(&scene), Err(FieldsError::Mismatch(_))));
        // A moved region loads, and no scene takes it.
        let f = Fields::from_bytes(&with("/layout/near/0/radius", json!(3.0)), Device::Cpu).unwrap();
        match f.check_scene(&scene) {
            Err(FieldsError::Mismatch(m)) => assert!(m.contains("stored regions"), "{m}"),
            other => panic!("an altered layout was taken: {:?}", other.err()),
        }
    }

    /// Saves of the same fields from several threads at once: each writes
    /// its own temporary, the last rename wins, the file is whole, and no
    /// temporary is left.
    #[test]
    fn concurrent_saves_leave_one_whole_file_and_no_temporaries() {
        let scene = two_holes();
        let f = small_fields(&scene);
        let dir = std::env::temp_dir().join(format!("glx-fields-save-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("two{FILE_SUFFIX}"));
        std::thread::scope(|s| {
            for _ in 0..4 {
                s.spawn(|| {
                    for _ in 0..5 {
                        f.save(&path).unwrap();
                    }
                });
            }
        });
        assert_eq!(Fields::load(&path, Device::Cpu).unwrap().to_bytes(), f.to_bytes());
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
        // A folder that is not there: an error, and nothing left behind.
        let missing = dir.join("no/such/folder.glxfields");
        assert!(matches!(f.save(&missing), Err(FieldsError::Io(_))));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

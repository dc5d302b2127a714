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

    pub fn save(&self, path: &Path) -> Result<(), FieldsError> {
        // Write beside and rename, so a crash never leaves half a file under the name.
        let tmp = path.with_extension("partial");
        std::fs::write(&tmp, self.to_bytes()).map_err(|e| FieldsError::Io(format!("path: cannot write {}: {e}", tmp.display())))?;
        std::fs::rename(&tmp, path).map_err(|e| FieldsError::Io(format!("path: cannot write {}: {e}", path.display())))
    }

    pub fn load(path: &Path, device: Device) -> Result<Fields, FieldsError> {
        let bytes = std::fs::read(path).map_err(|e| FieldsError::Io(format!("path: cannot read {}: {e}", path.display())))?;
        Fields::from_bytes(&bytes, device)
    }

    pub fn from_bytes(bytes: &[u8], device: Device) -> Result<Fields, FieldsError> {
        let corrupt = |m: &str| FieldsError::Corrupt(m.to_string());
        if bytes.len() < 16 + 8 + 32 || &bytes[..16] != MAGIC {
            return Err(corrupt("not a GravLensX fields file (wrong magic bytes)"));
        }
        let (body, digest) = bytes.split_at(bytes.len() - 32);
        if Sha256::digest(body).as_slice() != digest {
            return Err(corrupt("checksum mismatch: the file is damaged or truncated"));
        }
        let hlen = u64::from_le_bytes(body[16..24].try_into().unwrap_or([0; 8])) as usize;
        if 24 + hlen > body.len() {
            return Err(corrupt("header length exceeds the file"));
        }
        let header: serde_json::Value =
            serde_json::from_slice(&body[24..24 + hlen]).map_err(|e| corrupt(&format!("header is not JSON: {e}")))?;
        if header["format"].as_u64() != Some(FORMAT_VERSION as u64) {
            return Err(corrupt(&format!("format version {} is not {FORMAT_VERSION}", header["format"])));
        }
        let field = |k: &str| header.get(k).cloned().ok_or_else(|| corrupt(&format!("header has no {k}")));
        let config: FieldConfig = serde_json::from_value(field("config")?).map_err(|e| corrupt(&format!("config: {e}")))?;
        let layout: Layout = serde_json::from_value(field("layout")?).map_err(|e| corrupt(&format!("layout: {e}")))?;
        let record: Record = serde_json::from_value(field("record")?).map_err(|e| corrupt(&format!("record: {e}")))?;
        let hash = field("hash")?.as_str().unwrap_or_default().to_string();
        if !is_sha256_hex(&hash) {
            return Err(corrupt("the spacetime hash is not 64 hexadecimal digits"));
        }
        let payload = &body[24 + hlen..];
        let mut fields = Fields::fresh(config, layout, hash, device, false);
        fields.record = record;
        let table = field("tensors")?;
        let table = table.as_array().ok_or_else(|| corrupt("tensor table is not a list"))?;
        let mut loaded = 0usize;
        for entry in table {
            let name = entry["name"].as_str().ok_or_else(|| corrupt("tensor without a name"))?;
            let (rname, vname) = name.split_once('/').ok_or_else(|| corrupt(&format!("bad tensor name {name}")))?;
            let region = region_from_name(rname).ok_or_else(|| corrupt(&format!("unknown region {rname}")))?;
            let offset = entry["offset"].as_u64().unwrap_or(u64::MAX) as usize;
            let len = entry["len"].as_u64().unwrap_or(u64::MAX) as usize;
            let end = offset.checked_add(len).and_then(|e| e.checked_mul(4)).filter(|&e| e <= payload.len());
            let end = end.ok_or_else(|| corrupt(&format!("tensor {name} lies outside the file")))?;
            let data: Vec<f32> = payload[offset * 4..end].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            let net = fields.nets.iter().find(|(r, _)| *r == region).ok_or_else(|| corrupt(&format!("no network for {rname}")))?;
            let vars = net.1.vs.variables();
            let var = vars.get(vname).ok_or_else(|| corrupt(&format!("unexpected tensor {name}")))?;
            if var.numel() != len {
                return Err(corrupt(&format!("tensor {name} has {len} values, the network needs {}", var.numel())));
            }
            let src = Tensor::from_slice(&data).view(var.size().as_slice()).to_device(device);
            tch::no_grad(|| var.shallow_clone().copy_(&src));
            loaded += 1;
        }
        let expected: usize = fields.nets.iter().map(|(_, n)| n.vs.variables().len()).sum();
        if loaded != expected {
            return Err(corrupt(&format!("{loaded} tensors stored, the networks have {expected}")));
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
}

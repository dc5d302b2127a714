//! Whether a neural prediction can be trusted, ray by ray (the paper has no
//! such estimate). Three physics checks, each cheap next to the network:
//!
//! - conservation: inside a near field the photon's constants about that
//!   hole, ξ = L_z/E and Carter's η = Q/E², are conserved up to the other
//!   holes' small pull; the predicted exit state must carry the entry's;
//! - speed: τ is Euclidean path length, so the finite-difference velocity of
//!   the predicted path must have unit length;
//! - the critical curve: rays entering a near field close to the shadow's
//!   edge wind about the photon orbits, where the exit direction changes
//!   without bound with the entry; no smooth network resolves them; and a
//!   predicted capture must be one the entry constants allow.
//!
//! - flow consistency (applied by the shader): a network restarted from its
//!   own mid-segment state must reach the exit it predicted in one go. An
//!   error in the deflection angle within the ray's plane keeps ξ and η (the
//!   exit impact parameter is unchanged), so the conservation check cannot
//!   see it, and near fields in the hole frame make most of their errors of
//!   that kind; two predictions of the same exit from different inputs
//!   disagree about it. Errors the network makes the same way from both
//!   inputs stay unseen;
//! - spot checks (with fallback, by the shader): a sample of the trusted rays
//!   traced classically; a spot whose exit is off flags its neighbours.
//!
//! A ray failing any check is traced classically (the fallback), so a
//! rendered pixel with fallback is the classical pixel or the trusted neural one.

use glam::DVec3;
use gravlensx_core::geodesic;
use gravlensx_core::scene::InputError;
use gravlensx_core::spacetime::{KerrHole, Spacetime};

#[derive(Clone, Copy, Debug)]
pub struct TrustSettings {
    /// Largest change of ξ or √η across a near field, in units of the hole's mass.
    pub invariant_tolerance: f64,
    /// Largest |speed − 1| of the predicted path.
    pub speed_tolerance: f64,
    /// Rays whose radial potential minimum is within this of zero are near-critical.
    pub critical_band: f64,
    /// Largest flow-consistency drift of a segment's exit, radians on the sky.
    pub flow_tolerance: f64,
    /// Largest exit error of a classical spot check, radians on the sky
    /// (infinite: no spot checks).
    pub spot_tolerance: f64,
}

impl Default for TrustSettings {
    fn default() -> Self {
        TrustSettings { invariant_tolerance: 0.25, speed_tolerance: 0.03, critical_band: 0.03, flow_tolerance: 0.02, spot_tolerance: 0.01 }
    }
}

impl TrustSettings {
    /// The thresholds' names, as Python and the add-on spell them, in `values()` order.
    pub const KEYS: [&'static str; 5] = ["invariant_tolerance", "speed_tolerance", "critical_band", "flow_tolerance", "spot_tolerance"];

    pub fn values(&self) -> [f64; 5] {
        [self.invariant_tolerance, self.speed_tolerance, self.critical_band, self.flow_tolerance, self.spot_tolerance]
    }

    /// These settings with some thresholds replaced by name; an unknown name
    /// or a value that is not finite and ≥ 0 is refused as `trust.<name>`.
    pub fn with(mut self, overrides: &[(String, f64)]) -> Result<TrustSettings, InputError> {
        for (name, v) in overrides {
            let field = format!("trust.{name}");
            let slot = match name.as_str() {
                "invariant_tolerance" => &mut self.invariant_tolerance,
                "speed_tolerance" => &mut self.speed_tolerance,
                "critical_band" => &mut self.critical_band,
                "flow_tolerance" => &mut self.flow_tolerance,
                "spot_tolerance" => &mut self.spot_tolerance,
                _ => return Err(InputError::new(field, format!("unknown threshold; known: {}", Self::KEYS.join(", ")))),
            };
            // Infinite turns a check off (spot checks; the others never flag then).
            if v.is_nan() || *v < 0.0 {
                return Err(InputError::new(field, format!("must be a number ≥ 0 (inf: off), got {v}")));
            }
            *slot = *v;
        }
        Ok(self)
    }
}

/// (ξ, η) of the photon moving along `dir` at `x`, about `hole`.
pub fn photon_constants(st: &Spacetime, hole: &KerrHole, x: DVec3, dir: DVec3) -> Option<(f64, f64)> {
    let g = st.metric(x);
    let p = gravlensx_core::metric::null_momentum(&g, dir)?;
    let (xi, eta) = geodesic::kerr_constants(hole, x, p);
    (xi.is_finite() && eta.is_finite()).then_some((xi, eta))
}

/// Change of the constants between two states, as an impact-parameter-like
/// length in units of the hole's mass.
pub fn constants_drift(hole: &KerrHole, a: (f64, f64), b: (f64, f64)) -> f64 {
    let root = |eta: f64| eta.signum() * eta.abs().sqrt();
    ((a.0 - b.0).abs().max((root(a.1) - root(b.1)).abs())) / hole.mass
}

/// True where a ray with constants (ξ, η) about `hole` is near its critical curve.
pub fn near_critical(hole: &KerrHole, c: (f64, f64), band: f64) -> bool {
    geodesic::critical_curve_distance(hole.mass, hole.a, c.0, c.1).abs() < band
}

/// Whether a lone hole could capture a ray with constants (ξ, η): its radial
/// potential stays positive down to the horizon (distance ≥ 0; the
/// near-critical band is flagged by `near_critical` anyway).
pub fn may_be_captured(hole: &KerrHole, c: (f64, f64)) -> bool {
    geodesic::critical_curve_distance(hole.mass, hole.a, c.0, c.1) >= 0.0
}

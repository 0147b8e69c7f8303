//! Scenario files: the scripting layer. A scene (bodies, contact models, motion settings)
//! and a sequence of stages, each saying what it switches on or off and when it ends, so a
//! file reads as the experiment's protocol. TOML, `version = 1`, unknown keys are errors.
//!
//! [`load`] reads a file (with `--set` overrides applied before validation, so both get
//! the same checks); [`build`] turns a scenario into a [`crate::Simulation`].

pub mod build;
pub mod error;
pub mod overrides;
pub mod validate;

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::systems::broadphase::NeighborCheck;

pub use error::ScenarioError;

/// The only format version this build reads.
pub const VERSION: u32 = 1;

/// A whole scenario file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Format version, must be 1.
    pub version: u32,
    /// Name; outputs go to `out/<name>` by default (the file stem if absent).
    #[serde(default)]
    pub name: Option<String>,
    /// Free text.
    #[serde(default)]
    pub description: Option<String>,
    /// Seed of every random choice (packing); same seed, same result.
    #[serde(default)]
    pub seed: u64,
    /// Bodies present at the start.
    #[serde(default)]
    pub bodies: Bodies,
    /// Contact models.
    pub contact: ContactSection,
    /// Integration and damping.
    #[serde(default)]
    pub motion: Motion,
    /// The protocol.
    #[serde(rename = "stage", default)]
    pub stages: Vec<Stage>,
    /// How the run writes its outputs (checkpoints).
    #[serde(default)]
    pub output: OutputSection,
}

/// How a run writes its outputs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSection {
    /// Write `checkpoint.csbs` in the output folder every this many steps (of the run's
    /// clock), so `csbdem run --resume DIR` can continue from it; none when absent.
    #[serde(default)]
    pub checkpoint_every: Option<u64>,
}

/// Bodies present at the start.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bodies {
    /// Ball density, kg/m^3 (the paper: 290 / (1 - 0.32)).
    #[serde(default)]
    pub density: Option<f64>,
    /// Balls listed one by one.
    #[serde(default)]
    pub balls: Vec<BallEntry>,
    /// Walls listed one by one.
    #[serde(default)]
    pub walls: Vec<WallEntry>,
    /// A sample file (relative to this scenario) to start from: its balls, walls, contacts
    /// with their history, clock and generator state.
    #[serde(default)]
    pub sample: Option<String>,
    /// A plain `x y z r` packing (relative to this scenario) to start from.
    #[serde(default)]
    pub xyzr: Option<String>,
}

/// One ball.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BallEntry {
    /// Centre, m.
    pub position: [f64; 3],
    /// Radius, m.
    pub radius: f64,
    /// Initial velocity, m/s.
    #[serde(default)]
    pub velocity: [f64; 3],
    /// `free` (default) or `prescribed` (keeps its velocity).
    #[serde(default)]
    pub motion: MotionKind,
}

/// How a ball moves.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionKind {
    /// Newton's law.
    #[default]
    Free,
    /// Prescribed velocity.
    Prescribed,
}

/// One planar wall.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallEntry {
    /// Name stages refer to.
    pub name: String,
    /// A point of the plane, m.
    pub point: [f64; 3],
    /// Normal pointing toward the balls (normalised on load).
    pub normal: [f64; 3],
    /// Velocity, m/s.
    #[serde(default)]
    pub velocity: [f64; 3],
}

/// Contact models of the two groups, and optional viscous damping.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactSection {
    /// Ball-ball contacts.
    #[serde(default)]
    pub ball_ball: Option<ContactModelEntry>,
    /// Ball-wall contacts.
    #[serde(default)]
    pub ball_wall: Option<ContactModelEntry>,
    /// Viscous contact damping.
    #[serde(default)]
    pub viscous: Option<ViscousEntry>,
}

/// Which law a group uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Linear spring, Coulomb friction.
    Linear,
    /// Linear contact bond.
    LinearContactBond,
    /// Compression-softening bond.
    Csb,
    /// LAMMPS `gran/hooke/history` (keys `kn`, `kt` or `ks`, `gamma_n`, `gamma_t`, `friction`).
    HookeHistory,
}

/// A contact model and its parameters, as written in a file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactModelEntry {
    /// The law.
    pub model: ModelKind,
    /// Effective modulus E*, Pa (deformability method, with `kratio`).
    #[serde(default)]
    pub emod: Option<f64>,
    /// kn / ks.
    #[serde(default)]
    pub kratio: Option<f64>,
    /// Normal stiffness given directly, N/m (instead of `emod`).
    #[serde(default)]
    pub kn: Option<f64>,
    /// Shear stiffness given directly, N/m (default kn).
    #[serde(default)]
    pub ks: Option<f64>,
    /// Hooke-history tangential spring, N/m (same as `ks`; default 2/7 kn, as LAMMPS).
    #[serde(default)]
    pub kt: Option<f64>,
    /// Hooke-history normal damping, 1/s (times the effective mass).
    #[serde(default)]
    pub gamma_n: Option<f64>,
    /// Hooke-history tangential damping, 1/s (default gamma_n / 2, as LAMMPS).
    #[serde(default)]
    pub gamma_t: Option<f64>,
    /// Coulomb friction coefficient.
    #[serde(default)]
    pub friction: f64,
    /// CSB yield overlap over (R1 + R2), used as is.
    #[serde(default)]
    pub eps_y: Option<f64>,
    /// CSB yield strain coefficient as in the paper's Table 2 (needs `eps_ysc_factor`).
    #[serde(default)]
    pub eps_ysc: Option<f64>,
    /// eps_y = eps_ysc x eps_ysc_factor (spec Section 8: our reading of Table 2).
    #[serde(default)]
    pub eps_ysc_factor: Option<f64>,
    /// CSB residual stress coefficient, [0, 1].
    #[serde(default)]
    pub rsc: Option<f64>,
    /// Bond tensile strength (Pa or N by `strength_unit`).
    #[serde(default)]
    pub tensile_strength: Option<f64>,
    /// Bond shear strength (Pa or N by `strength_unit`).
    #[serde(default)]
    pub shear_strength: Option<f64>,
    /// `stress` (default: times pi r^2) or `force`.
    #[serde(default)]
    pub strength_unit: Option<crate::systems::contact::model::StrengthUnit>,
}

/// Viscous damping ratios.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViscousEntry {
    /// Normal critical damping ratio, [0, 1].
    #[serde(default)]
    pub normal: f64,
    /// Shear critical damping ratio, [0, 1].
    #[serde(default)]
    pub shear: f64,
}

/// A time step: `"auto"` or seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum TimeStepEntry {
    /// Fixed seconds.
    Fixed(f64),
    /// `"auto"`.
    Keyword(String),
}

/// Integration and damping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    /// Local damping alpha, [0, 1).
    #[serde(default)]
    pub local_damping: f64,
    /// `"auto"` or a fixed step in seconds.
    #[serde(default = "default_time_step")]
    pub time_step: TimeStepEntry,
    /// Safety factor of the automatic step, [1e-6, 1]; only with `time_step = "auto"`.
    #[serde(default = "default_safety")]
    pub safety: f64,
    /// Gravity, m/s^2.
    #[serde(default)]
    pub gravity: [f64; 3],
    /// Ball rotation: `"auto"` (when any contact has shear), `"on"`, `"off"`.
    #[serde(default)]
    pub rotation: RotationEntry,
    /// Neighbour skin as a fraction of the mean ball radius ([`Motion::skin_factor`]; 0.2
    /// when not stated). A scenario started from a sample keeps the sample's skin unless it
    /// states one, so that the continuation is the run that saved it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skin: Option<f64>,
    /// When the neighbour list is rebuilt: `"half_skin"` (the default) or `"pair_bound"`.
    #[serde(default)]
    pub neighbour_check: NeighborCheck,
    /// Steps between measurements used by stage conditions.
    #[serde(default = "default_measure_every")]
    pub measure_every: u64,
    /// Density scaling for quasi-static runs: every ball's inertial mass (and moment of
    /// inertia) is multiplied by this factor, so the automatic time step grows by its square
    /// root; gravity's load stays the material's weight. 1 (the default) is off. Measure its effect before trusting it
    /// (docs/speed-vs-error.md).
    #[serde(default = "default_density_scaling")]
    pub density_scaling: f64,
}

fn default_density_scaling() -> f64 {
    1.0
}

impl Motion {
    /// The density balls are given their mass with: the material's, times the scaling.
    pub fn inertial_density(&self, density: f64) -> f64 {
        density * self.density_scaling
    }

    /// Gravity on balls whose masses carry this scaling: `g / density_scaling` on the
    /// inertial mass, so the weight is the material's.
    pub fn body_force(&self) -> crate::resources::Gravity {
        crate::resources::Gravity(glam::DVec3::from_array(self.gravity) / self.density_scaling)
    }
}

fn default_time_step() -> TimeStepEntry {
    TimeStepEntry::Keyword("auto".into())
}
fn default_safety() -> f64 {
    0.8
}
/// The skin factor when a scenario states none.
pub const DEFAULT_SKIN: f64 = 0.2;

impl Motion {
    /// The skin as a fraction of the mean ball radius: the stated one, or [`DEFAULT_SKIN`].
    pub fn skin_factor(&self) -> f64 {
        self.skin.unwrap_or(DEFAULT_SKIN)
    }
}
fn default_measure_every() -> u64 {
    50
}

impl Default for Motion {
    fn default() -> Self {
        Self {
            local_damping: 0.0,
            time_step: default_time_step(),
            safety: default_safety(),
            gravity: [0.0; 3],
            rotation: RotationEntry::Auto,
            skin: None,
            neighbour_check: NeighborCheck::default(),
            measure_every: default_measure_every(),
            density_scaling: default_density_scaling(),
        }
    }
}

/// Rotation switch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationEntry {
    /// Rotate when contacts carry shear.
    #[default]
    Auto,
    /// Always.
    On,
    /// Never.
    Off,
}

/// One stage of the protocol: actions at its start, what it records, when it ends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    /// Name (unique in the file).
    pub name: String,
    /// Set ball velocities (by ball id).
    #[serde(default)]
    pub ball_velocity: Vec<BallVelocityAction>,
    /// Set wall velocities (by wall name).
    #[serde(default)]
    pub wall_velocity: Vec<WallVelocityAction>,
    /// Remove walls (by name).
    #[serde(default)]
    pub remove_walls: Vec<String>,
    /// Switch contact models from this stage on.
    #[serde(default)]
    pub contact: Option<ContactSection>,
    /// Change local damping from this stage on.
    #[serde(default)]
    pub local_damping: Option<f64>,
    /// Pack the paper's sample by radius expansion (spec Section 6).
    #[serde(default)]
    pub pack: Option<PackEntry>,
    /// Start measuring a specimen between two platens (strain 0 from here).
    #[serde(default)]
    pub specimen: Option<SpecimenEntry>,
    /// Bond the touching ball-ball contacts (after any model switch of this stage).
    #[serde(default)]
    pub bond: Option<BondEntry>,
    /// Write the complete state to this sample file (in the output folder) when the stage ends.
    #[serde(default)]
    pub save_sample: Option<String>,
    /// Drive a platen by stress in this stage (a stage without it stops the servo).
    #[serde(default)]
    pub servo: Option<ServoEntry>,
    /// Tables to record in this stage.
    #[serde(default)]
    pub record: Vec<RecordEntry>,
    /// Microstructure snapshots (fabric, yielded layers, bulge, VTK) at chosen strains.
    #[serde(default)]
    pub snapshots: Option<SnapshotsEntry>,
    /// End condition; a stage without one only applies its actions.
    #[serde(default)]
    pub until: Option<Until>,
    /// Give up after this many steps (an error: the condition was not met).
    #[serde(default)]
    pub max_steps: Option<u64>,
}

/// The radius-expansion packing (spec Section 6); defaults are the paper's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PackEntry {
    /// Cube edge, m.
    #[serde(default = "default_box_edge")]
    pub box_edge: f64,
    /// Smallest base radius, m.
    #[serde(default = "default_radius_min")]
    pub radius_min: f64,
    /// Largest base radius, m.
    #[serde(default = "default_radius_max")]
    pub radius_max: f64,
    /// Radius multiplier (the paper: 1.5).
    #[serde(default = "default_scale")]
    pub scale: f64,
    /// Target porosity, [0.2, 0.9].
    #[serde(default = "default_porosity")]
    pub porosity: f64,
    /// Radius at insertion over the final radius, [0.05, 1].
    #[serde(default = "default_insertion")]
    pub insertion_fraction: f64,
    /// Random candidates per ball (the least overlapping is kept).
    #[serde(default = "default_candidates")]
    pub candidates: u32,
    /// Steps over which radii grow to their final value.
    #[serde(default = "default_grow_steps")]
    pub grow_steps: u64,
    /// Equal growth increments within `grow_steps`.
    #[serde(default = "default_grow_increments")]
    pub grow_increments: u32,
}

impl PackEntry {
    /// The packing this entry asks for, with balls of inertial density `density`.
    pub fn spec(&self, density: f64) -> crate::systems::packing::PackSpec {
        crate::systems::packing::PackSpec {
            box_edge: self.box_edge,
            radius_min: self.radius_min,
            radius_max: self.radius_max,
            scale: self.scale,
            porosity: self.porosity,
            insertion_fraction: self.insertion_fraction,
            candidates: self.candidates,
            grow_steps: self.grow_steps,
            grow_increments: self.grow_increments,
            density,
        }
    }
}

fn default_box_edge() -> f64 {
    0.01
}
fn default_radius_min() -> f64 {
    100e-6
}
fn default_radius_max() -> f64 {
    125e-6
}
fn default_scale() -> f64 {
    1.5
}
fn default_porosity() -> f64 {
    0.32
}
fn default_insertion() -> f64 {
    0.95
}
fn default_candidates() -> u32 {
    8
}
fn default_grow_steps() -> u64 {
    2000
}
fn default_grow_increments() -> u32 {
    20
}

/// The specimen between two platens.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpecimenEntry {
    /// Top platen wall name.
    pub top: String,
    /// Bottom platen wall name.
    pub bottom: String,
    /// Initial cross-section, m^2 (the paper: 1e-4 for the 10 mm cube).
    pub area: f64,
}

/// Bonding of touching ball-ball contacts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BondEntry {
    /// Largest gap that still gets a bond, m (>= 0).
    #[serde(default)]
    pub gap_tolerance: f64,
    /// Force-free state of a new bond: `touching` (spec: `delta_p = 0`, the packing's
    /// locked-in overlap stays loaded) or `current` (the bond is made force-free at the
    /// overlap it has now, as a freshly assigned incremental contact model is).
    #[serde(default)]
    pub reference: BondReference,
}

/// Where a new bond carries no force.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BondReference {
    /// At zero overlap (`delta_p = 0`): locked-in packing forces are kept.
    #[default]
    Touching,
    /// At the overlap of the moment of bonding (`delta_p = delta`): the bonded sample starts
    /// free of stress; yield still counts the whole overlap.
    Current,
}

/// A stress-controlled platen (PFC's servo, `systems/servo.rs`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoEntry {
    /// The wall driven (one of the specimen's platens).
    pub wall: String,
    /// Fraction of the stress error closed per step on an elastic sample, (0, 1).
    #[serde(default = "default_servo_gain")]
    pub gain: f64,
    /// Largest wall speed, m/s.
    pub max_speed: f64,
    /// `constant` (needs `stress`) or `cosine` (needs `s_max`, `period`).
    pub target: ServoTargetKind,
    /// Constant target: Pa, or `"current"` (the specimen stress at the stage start).
    #[serde(default)]
    pub stress: Option<StressEntry>,
    /// Cosine target's maximum (its value at the stage start): Pa or `"current"`.
    #[serde(default)]
    pub s_max: Option<StressEntry>,
    /// Cosine target's minimum over its maximum, [0, 1] (the paper: 0.5).
    #[serde(default)]
    pub s_min_ratio: Option<f64>,
    /// Cosine target's period, s.
    #[serde(default)]
    pub period: Option<f64>,
}

fn default_servo_gain() -> f64 {
    0.5
}

/// The shape of a servo target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ServoTargetKind {
    /// A fixed stress.
    Constant,
    /// `S(t) = (Smax + Smin)/2 + (Smax - Smin)/2 cos(2 pi t / T)` from the stage start.
    Cosine,
}

/// A stress given in a file: Pa, or `"current"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StressEntry {
    /// Pa (compression positive).
    Pa(f64),
    /// `"current"`: the specimen stress measured when the stage starts.
    Keyword(String),
}

/// Sets one ball's velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BallVelocityAction {
    /// Ball id (its index in `bodies.balls`).
    pub ball: u32,
    /// Velocity, m/s.
    pub velocity: [f64; 3],
}

/// Sets one wall's velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallVelocityAction {
    /// Wall name.
    pub wall: String,
    /// Velocity, m/s.
    pub velocity: [f64; 3],
}

/// Tables a stage can record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TableKind {
    /// `time,overlap,normal_force,...` of every ball-ball contact.
    ContactForce,
    /// `time,step,kinetic_energy,elastic_energy,total_energy`.
    Energy,
    /// `strain,stress_pa,yielded_contacts,broken_bonds,contacts,...` of the specimen.
    StressStrain,
}

impl TableKind {
    /// File stem of the CSV.
    pub fn file_stem(self) -> &'static str {
        match self {
            TableKind::ContactForce => "contact_force",
            TableKind::Energy => "energy",
            TableKind::StressStrain => "stress_strain",
        }
    }
}

/// Microstructure snapshots of a loading stage (paper Fig. 17, 18): one at the stage start
/// ("before loading") and one when the specimen strain first reaches each listed value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SnapshotsEntry {
    /// Specimen strains to snapshot at, strictly increasing.
    #[serde(default)]
    pub strains: Vec<f64>,
    /// Horizontal layers of the specimen for yielded contacts and the bulge profile.
    #[serde(default = "default_snapshot_layers")]
    pub layers: u32,
    /// Write a ParaView pair (balls, contacts) per snapshot under `vtk/`.
    #[serde(default = "yes")]
    pub vtk: bool,
    /// Also write a ParaView frame every this many steps of the stage.
    #[serde(default)]
    pub vtk_every: Option<u64>,
}

fn default_snapshot_layers() -> u32 {
    20
}
fn yes() -> bool {
    true
}

/// Records a table every `every` steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordEntry {
    /// Which table.
    pub table: TableKind,
    /// Steps between rows.
    #[serde(default = "one")]
    pub every: u64,
}

fn one() -> u64 {
    1
}

/// When a stage ends: exactly one condition.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Until {
    /// Steps taken in the stage.
    #[serde(default)]
    pub steps: Option<u64>,
    /// Simulated time spent in the stage, s.
    #[serde(default)]
    pub time: Option<f64>,
    /// The largest ball-ball overlap reaches at least this, m.
    #[serde(default)]
    pub overlap_above: Option<f64>,
    /// The largest ball-ball overlap falls to at most this, m.
    #[serde(default)]
    pub overlap_below: Option<f64>,
    /// The unbalanced-force ratio falls to at most this.
    #[serde(default)]
    pub unbalanced_force_ratio: Option<f64>,
    /// The specimen's axial strain reaches this.
    #[serde(default)]
    pub strain: Option<f64>,
    /// This many periods of the stage's cosine servo target have elapsed.
    #[serde(default)]
    pub cycles: Option<f64>,
}

/// A scenario and where it came from (relative paths in it are relative to its folder).
#[derive(Clone, Debug)]
pub struct LoadedScenario {
    /// The validated scenario.
    pub scenario: Scenario,
    /// The file it was read from.
    pub path: PathBuf,
}

impl LoadedScenario {
    /// The scenario's name (its `name`, else the file stem).
    pub fn name(&self) -> String {
        self.scenario.name.clone().unwrap_or_else(|| {
            self.path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scenario".into())
        })
    }
}

/// Reads, overrides and validates a scenario file.
pub fn load(path: &Path, overrides: &[String]) -> Result<LoadedScenario, ScenarioError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| ScenarioError::new(&file, "", format!("cannot read the file: {e}")))?;
    let scenario = parse(&text, &file, overrides)?;
    Ok(LoadedScenario {
        scenario,
        path: path.to_path_buf(),
    })
}

/// Parses and validates scenario text; `file` names it in messages.
pub fn parse(text: &str, file: &str, overrides: &[String]) -> Result<Scenario, ScenarioError> {
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        ScenarioError::new(file, "", format!("not valid TOML: {e}"))
    })?;
    // each override's path by index, as the document stood when it was applied, so that an
    // error names the override that set its key
    let mut applied = Vec::with_capacity(overrides.len());
    for o in overrides {
        let path = o.split_once('=').map_or(o.as_str(), |(path, _)| path);
        applied.push((overrides::canonical_path(&table, path), o.as_str()));
        overrides::apply(&mut table, o)
            .map_err(|(key, msg)| ScenarioError::new(file, &key, msg).set_by(Some(o)))?;
    }
    let error = |key: &str, msg: String| {
        ScenarioError::new(file, key, msg).set_by(overrides::setting(&applied, key))
    };
    let de = toml::Value::Table(table);
    let scenario: Scenario = serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let key = if key == "." { String::new() } else { key };
        error(&key, e.into_inner().to_string().trim().replace('\n', " "))
    })?;
    validate::validate(&scenario).map_err(|(key, msg)| error(&key, msg))?;
    Ok(scenario)
}

//! Microstructure snapshots during loading (paper Section 4.1, Figs. 17 and 18; spec
//! Section 7): contact-normal fabric, where contacts yield, how the specimen bulges, and the
//! ball and contact fields ParaView shows.
//!
//! A stage with `snapshots = { strains = [...] }` takes one snapshot at its start ("before
//! loading") and one when the specimen strain first reaches each listed strain (same
//! tolerance as `until.strain`, so a snapshot at the stage's final strain is taken on the
//! step that ends it). A snapshot only reads the state. Its statistics go to the
//! [`Snapshots`] resource; [`crate::systems::output::microstructure`] writes the files at
//! the end of each stage.
//!
//! Definitions (all documented in `docs/reproduction.md`):
//! - Fabric contacts: ball-ball contacts that touch (`r_a + r_b - |x_b - x_a| >= 0` from the
//!   current positions) or are bonded: the contacts that carry force, the `contacts` column of
//!   the stress-strain table. The normal is `(x_b - x_a) / |x_b - x_a|`. The six-bin
//!   histogram folds it to `|cos phi|`; the rose counts both `n` and `-n` (a contact has no
//!   preferred end), so its total is twice the contact count.
//! - Layers: `layers` equal horizontal slabs of the undeformed specimen, from the bottom
//!   platen to the bottom platen plus the initial height (spec: `Specimen`). Layers are
//!   material (Lagrangian): a yielded contact is placed by its point between the two balls'
//!   reference positions (`ReferencePosition`, set when loading began), a ball by its
//!   reference position, so a layer holds the same material at every strain and the profiles
//!   at different strains compare directly.
//! - Bulge: per layer, the mean outward radial displacement `(x - x_ref) . e_r` about the
//!   vertical axis through the mean reference `(x, y)` of the balls.

use bevy_ecs::prelude::*;
use glam::DVec3;

use crate::analysis::{fabric, layers};
use crate::components::*;
use crate::resources::SimClock;
use crate::scenario::SnapshotsEntry;
use crate::simulation::{Plugin, Simulation, StepSystems};
use crate::table::single_chunk;

/// Relative tolerance on a target strain, the runner's for `until.strain`.
const STRAIN_TOLERANCE: f64 = 1e-9;

/// Where the layers are cut: the undeformed specimen's vertical extent.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LayerGeometry {
    /// Bottom of the specimen (bottom platen), m.
    pub z_lo: f64,
    /// Top of the undeformed specimen, m.
    pub z_hi: f64,
    /// Number of equal layers.
    pub layers: usize,
}

/// What the current stage asks for, and how far it got.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SnapshotPlan {
    /// Stage name, to label the snapshots.
    pub stage: String,
    /// Target strains, increasing.
    pub targets: Vec<f64>,
    /// Index of the next target not yet reached.
    pub next: usize,
    /// Layers of the specimen.
    pub geometry: LayerGeometry,
    /// Whether snapshots carry a VTK frame.
    pub vtk: bool,
    /// Extra VTK frames every this many steps.
    pub vtk_every: Option<u64>,
}

/// The statistics of one snapshot.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Snapshot {
    /// Stage it was taken in.
    pub stage: String,
    /// The strain asked for; `None` for the stage-start snapshot.
    pub target: Option<f64>,
    /// Specimen strain when it was taken.
    pub strain: f64,
    /// Step when it was taken.
    pub step: u64,
    /// Simulated time when it was taken, s.
    pub time: f64,
    /// Fabric contacts counted (touching or bonded ball-ball contacts).
    pub contacts: usize,
    /// Six equal-area bins of `|cos phi|`, bin 0 the most vertical.
    pub six_bins: [u64; 6],
    /// 256-cell rose, `band * 16 + sector`, counting `n` and `-n`.
    pub rose: Vec<u64>,
    /// Fabric tensor (mean `n n^T`); `None` without contacts.
    pub tensor: Option<[[f64; 3]; 3]>,
    /// Yielded ball-ball contacts.
    pub yielded: usize,
    /// Six-bin histogram of the yielded contacts' normals (which directions yield).
    pub yielded_six_bins: [u64; 6],
    /// Layers the profiles use.
    pub geometry: LayerGeometry,
    /// Yielded contacts per layer, bottom first.
    pub yielded_per_layer: Vec<u64>,
    /// Bulge profile per layer, bottom first.
    pub bulge: Vec<layers::LayerMean>,
    /// The vertical axis of the bulge, `(x, y)`, m.
    pub axis_xy: [f64; 2],
    /// The VTK frame taken with it.
    pub frame: Option<usize>,
}

/// The fields of one ParaView frame: balls as points, contacts as lines between them.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, Default)]
pub struct VtkFrame {
    /// Frame number (file suffix).
    pub index: usize,
    /// Simulated time, s (the `.pvd` time).
    pub time: f64,
    /// Specimen strain.
    pub strain: f64,
    /// Step.
    pub step: u64,
    /// Ball centres, by ball row, m.
    pub positions: Vec<[f64; 3]>,
    /// Ball ids.
    pub ball_id: Vec<i32>,
    /// Radii, m.
    pub radius: Vec<f64>,
    /// Velocities, m/s.
    pub velocity: Vec<[f64; 3]>,
    /// Displacement since loading began, m.
    pub displacement: Vec<[f64; 3]>,
    /// Yielded contacts each ball takes part in.
    pub yielded_contacts: Vec<i32>,
    /// Contacts as ball-row pairs: fabric contacts and every yielded one.
    pub lines: Vec<[u32; 2]>,
    /// Normal force, N (compression positive).
    pub normal_force: Vec<f64>,
    /// Overlap from the current positions, m (negative: a gap).
    pub overlap: Vec<f64>,
    /// 1 if bonded.
    pub bonded: Vec<i32>,
    /// 1 if yielded.
    pub yielded: Vec<i32>,
    /// 1 if the bond broke.
    pub broken: Vec<i32>,
}

/// A frame's time and strain, for the `.pvd` series.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameRecord {
    /// Frame number.
    pub index: usize,
    /// Simulated time, s.
    pub time: f64,
    /// Specimen strain.
    pub strain: f64,
}

/// Snapshots taken so far, frames not yet written, and what the writer has done.
#[derive(Resource, Default, Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Snapshots {
    /// The current stage's plan; `None` in stages without snapshots.
    pub plan: Option<SnapshotPlan>,
    /// Every snapshot of the run, in order.
    pub taken: Vec<Snapshot>,
    /// VTK frames waiting to be written.
    pub pending_frames: Vec<VtkFrame>,
    /// Every frame made, written or not (the `.pvd` lists them).
    pub frames: Vec<FrameRecord>,
    /// Snapshots already written to the CSV and PNG files.
    pub written: usize,
    /// Files the writer produced, relative to the output folder.
    pub files: Vec<String>,
}

/// Schedules the snapshot trigger (set `Output`) and holds [`Snapshots`].
pub struct MicrostructurePlugin;

impl Plugin for MicrostructurePlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.init_resource::<Snapshots>();
        sim.add_systems(StepSystems::Output, take_snapshots);
    }
    fn name(&self) -> &'static str {
        "microstructure"
    }
}

/// The undeformed specimen's extent: bottom platen to bottom platen + initial height, or the
/// balls' reference extent when there is no specimen.
pub fn specimen_geometry(world: &mut World, layers: usize) -> LayerGeometry {
    let spec = world
        .get_resource::<crate::systems::loading::Specimen>()
        .cloned();
    if let Some(sp) = spec {
        let mut q = world.query_filtered::<(&WallId, &WallPlane), With<Wall>>();
        if let Some(z) = q
            .iter(world)
            .find(|(id, _)| **id == sp.bottom)
            .map(|(_, p)| p.point.z)
        {
            return LayerGeometry {
                z_lo: z,
                z_hi: z + sp.initial_height,
                layers,
            };
        }
    }
    let mut q = world.query_filtered::<(&ReferencePosition, &Radius), With<Ball>>();
    let (lo, hi) = q
        .iter(world)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (p, r)| {
            (lo.min(p.0.z - r.0), hi.max(p.0.z + r.0))
        });
    LayerGeometry {
        z_lo: lo,
        z_hi: hi,
        layers,
    }
}

/// Starts a stage's snapshots: sets the plan (or clears it) and takes the stage-start
/// snapshot. Called after the stage's other actions, so a specimen defined in the same stage
/// is in place and strain is 0.
pub fn begin_stage(world: &mut World, stage: &str, entry: Option<&SnapshotsEntry>) {
    if !world.contains_resource::<Snapshots>() {
        world.init_resource::<Snapshots>();
    }
    let Some(e) = entry else {
        world.resource_mut::<Snapshots>().plan = None;
        return;
    };
    let geometry = specimen_geometry(world, e.layers.max(1) as usize);
    let strain = current_strain(world);
    let next = e
        .strains
        .iter()
        .take_while(|t| reached(strain, **t))
        .count();
    world.resource_mut::<Snapshots>().plan = Some(SnapshotPlan {
        stage: stage.to_string(),
        targets: e.strains.clone(),
        next,
        geometry,
        vtk: e.vtk,
        vtk_every: e.vtk_every,
    });
    record(world, None);
}

fn reached(strain: f64, target: f64) -> bool {
    strain >= target - STRAIN_TOLERANCE * target.abs()
}

fn current_strain(world: &mut World) -> f64 {
    crate::systems::loading::read_specimen(world)
        .map(|r| r.strain)
        .unwrap_or(0.0)
}

/// The trigger: a snapshot when the strain first reaches the next target, a bare VTK frame
/// on the `vtk_every` steps.
pub fn take_snapshots(world: &mut World) {
    // the plan is read in place, not cloned: this runs every step
    fn plan(world: &World) -> Option<&SnapshotPlan> {
        world
            .get_resource::<Snapshots>()
            .and_then(|s| s.plan.as_ref())
    }
    let Some((mut next, vtk_every)) = plan(world).map(|p| (p.next, p.vtk_every)) else {
        return;
    };
    let strain = current_strain(world);
    let mut took = false;
    while let Some(target) = plan(world).and_then(|p| p.targets.get(next).copied())
        && reached(strain, target)
    {
        record(world, Some(target));
        next += 1;
        took = true;
    }
    if let Some(p) = world.resource_mut::<Snapshots>().plan.as_mut() {
        p.next = next;
    }
    let step = world.resource::<SimClock>().step;
    if !took && vtk_every.is_some_and(|n| step.is_multiple_of(n)) {
        let g = gather(world);
        push_frame(world, &g, strain);
    }
}

/// Takes one snapshot now (statistics, and a VTK frame if the plan wants one).
fn record(world: &mut World, target: Option<f64>) {
    let Some(plan) = world.resource::<Snapshots>().plan.clone() else {
        return;
    };
    let strain = current_strain(world);
    let g = gather(world);
    let clock = *world.resource::<SimClock>();
    let mut snap = statistics(&g, plan.geometry);
    snap.stage = plan.stage.clone();
    snap.target = target;
    snap.strain = strain;
    snap.step = clock.step;
    snap.time = clock.time;
    if plan.vtk {
        snap.frame = Some(push_frame(world, &g, strain));
    }
    world.resource_mut::<Snapshots>().taken.push(snap);
}

fn push_frame(world: &mut World, g: &Gathered, strain: f64) -> usize {
    let clock = *world.resource::<SimClock>();
    let mut s = world.resource_mut::<Snapshots>();
    let index = s.frames.len();
    let mut frame = vtk_frame(g);
    frame.index = index;
    frame.time = clock.time;
    frame.strain = strain;
    frame.step = clock.step;
    s.frames.push(FrameRecord {
        index,
        time: clock.time,
        strain,
    });
    s.pending_frames.push(frame);
    index
}

/// A copy of the columns a snapshot reads, by ball row; ball-ball contacts only.
#[derive(Clone, Debug, Default)]
pub struct Gathered {
    /// Ball centres.
    pub position: Vec<DVec3>,
    /// Positions when loading began.
    pub reference: Vec<DVec3>,
    /// Radii.
    pub radius: Vec<f64>,
    /// Velocities.
    pub velocity: Vec<DVec3>,
    /// Ball ids.
    pub id: Vec<u32>,
    /// `(row a, row b, state)` of each ball-ball contact, in table order.
    pub contacts: Vec<(u32, u32, ContactState, f64)>,
}

impl Gathered {
    /// Overlap of a pair from the current positions, m.
    pub fn overlap(&self, a: u32, b: u32) -> f64 {
        let (a, b) = (a as usize, b as usize);
        self.radius[a] + self.radius[b] - (self.position[b] - self.position[a]).length()
    }

    /// Whether a contact counts in the fabric: touching or bonded.
    pub fn in_fabric(&self, a: u32, b: u32, state: &ContactState) -> bool {
        state.has(flags::BONDED) || self.overlap(a, b) >= 0.0
    }
}

/// Reads the ball and contact columns (never writes).
pub fn gather(world: &mut World) -> Gathered {
    let mut g = Gathered::default();
    let mut balls = world
        .query_filtered::<(&Position, &ReferencePosition, &Radius, &Velocity, &BallId), With<Ball>>(
        );
    if let Some((p, r, rad, v, id)) = balls
        .contiguous_iter(world)
        .ok()
        .and_then(|c| single_chunk(c, "balls"))
    {
        g.position = p.iter().map(|x| x.0).collect();
        g.reference = r.iter().map(|x| x.0).collect();
        g.radius = rad.iter().map(|x| x.0).collect();
        g.velocity = v.iter().map(|x| x.0).collect();
        g.id = id.iter().map(|x| x.0).collect();
    }
    let n = g.position.len() as u32;
    let mut q =
        world.query_filtered::<(&ContactEnds, &ContactState, &ContactReading), With<Contact>>();
    if let Some((ends, state, reading)) = q
        .contiguous_iter(world)
        .ok()
        .and_then(|c| single_chunk(c, "contacts"))
    {
        g.contacts = ends
            .iter()
            .zip(state)
            .zip(reading)
            .filter(|((e, _), _)| !e.is_wall() && e.a < n && e.b < n)
            .map(|((e, s), r)| (e.a, e.b, *s, r.normal_force))
            .collect();
    }
    g
}

/// The statistics of a gathered state (stage, strain, step and time left blank).
pub fn statistics(g: &Gathered, geometry: LayerGeometry) -> Snapshot {
    let normals: Vec<[f64; 3]> = g
        .contacts
        .iter()
        .filter(|(a, b, s, _)| g.in_fabric(*a, *b, s))
        .map(|(a, b, _, _)| (g.position[*b as usize] - g.position[*a as usize]).to_array())
        .collect();
    let yielded_normals = g
        .contacts
        .iter()
        .filter(|(_, _, s, _)| s.has(flags::YIELDED))
        .map(|(a, b, _, _)| (g.position[*b as usize] - g.position[*a as usize]).to_array());
    let yielded_six_bins = fabric::six_bin_histogram(yielded_normals);
    let yielded_z: Vec<f64> = g
        .contacts
        .iter()
        .filter(|(_, _, s, _)| s.has(flags::YIELDED))
        .map(|(a, b, _, _)| {
            let (a, b) = (*a as usize, *b as usize);
            let w = g.radius[a] / (g.radius[a] + g.radius[b]);
            g.reference[a].z + w * (g.reference[b].z - g.reference[a].z)
        })
        .collect();
    let n = g.reference.len().max(1) as f64;
    let axis_xy = [
        g.reference.iter().map(|r| r.x).sum::<f64>() / n,
        g.reference.iter().map(|r| r.y).sum::<f64>() / n,
    ];
    let bulge = layers::radial_profile(
        g.reference
            .iter()
            .zip(&g.position)
            .map(|(r, p)| (r.to_array(), (*p - *r).to_array())),
        axis_xy,
        geometry.z_lo,
        geometry.z_hi,
        geometry.layers,
    );
    Snapshot {
        stage: String::new(),
        target: None,
        strain: 0.0,
        step: 0,
        time: 0.0,
        contacts: normals.len(),
        six_bins: fabric::six_bin_histogram(normals.iter().copied()),
        rose: fabric::rose_histogram_symmetric(normals.iter().copied()).to_vec(),
        tensor: fabric::fabric_tensor(normals.iter().copied()),
        yielded: yielded_z.len(),
        yielded_six_bins,
        geometry,
        yielded_per_layer: layers::layer_histogram(
            yielded_z,
            geometry.z_lo,
            geometry.z_hi,
            geometry.layers,
        ),
        bulge,
        axis_xy,
        frame: None,
    }
}

/// The ParaView fields of a gathered state (index, time, strain and step left blank).
pub fn vtk_frame(g: &Gathered) -> VtkFrame {
    let mut f = VtkFrame {
        positions: g.position.iter().map(|p| p.to_array()).collect(),
        ball_id: g.id.iter().map(|i| *i as i32).collect(),
        radius: g.radius.clone(),
        velocity: g.velocity.iter().map(|v| v.to_array()).collect(),
        displacement: g
            .position
            .iter()
            .zip(&g.reference)
            .map(|(p, r)| (*p - *r).to_array())
            .collect(),
        yielded_contacts: vec![0; g.position.len()],
        ..Default::default()
    };
    for (a, b, s, normal_force) in &g.contacts {
        let yielded = s.has(flags::YIELDED);
        if yielded {
            f.yielded_contacts[*a as usize] += 1;
            f.yielded_contacts[*b as usize] += 1;
        }
        if !(yielded || g.in_fabric(*a, *b, s)) {
            continue;
        }
        f.lines.push([*a, *b]);
        f.normal_force.push(*normal_force);
        f.overlap.push(g.overlap(*a, *b));
        f.bonded.push(s.has(flags::BONDED) as i32);
        f.yielded.push(yielded as i32);
        f.broken.push(s.has(flags::BROKEN) as i32);
    }
    f
}

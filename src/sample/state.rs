//! The complete state of a simulation, saved to a binary sample file and restored so that
//! a run continued from the file gives the same bits as one never interrupted.
//!
//! What is saved: every ball component in table-row order, the walls and the next wall id,
//! every contact in table-row order (its history: shear force, CSB state, bond), the scene
//! resources (clock, time step, gravity, damping, features, random generator, contact
//! models, neighbour settings), the neighbour-list bookkeeping that decides when the next
//! rebuild happens, and the latest measurements. Entity ids are not saved: restoring
//! spawns new entities in the saved row order and rebuilds the contact adjacency.
//!
//! File layout (all integers little-endian):
//!
//! | bytes | content |
//! | --- | --- |
//! | 0..8 | magic `CSBDEMS\0` |
//! | 8..12 | format version, u32 ([`FORMAT_VERSION`]) |
//! | 12..20 | payload length in bytes, u64 |
//! | 20..28 | FNV-1a 64 checksum of the payload, u64 |
//! | 28.. | payload: [`SampleState`] encoded with postcard |

use std::path::Path;

use bevy_ecs::prelude::*;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::{SampleError, SampleErrorKind};
use crate::components::*;
use crate::resources::{Gravity, LocalDamping, ModelFeatures, SimClock, TimeStep};
use crate::rng::SimRng;
use crate::simulation::{BallBundle, Simulation};
use crate::systems::broadphase::{NeighborList, NeighborSettings, build_adjacency, set_skin};
use crate::systems::contact::model::ContactModels;
use crate::systems::statistics::Measurements;
use crate::table::single_chunk;

/// First eight bytes of every sample file.
pub const MAGIC: [u8; 8] = *b"CSBDEMS\0";

/// Version of the binary layout this build writes and reads; bumped on any change to
/// [`SampleState`] so an old file is refused by name instead of misread.
pub const FORMAT_VERSION: u32 = 1;

/// Bytes before the payload: magic, version, payload length, checksum.
pub const HEADER_LEN: usize = 8 + 4 + 8 + 8;

/// Every ball component, one column per component, in ball table-row order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BallColumns {
    /// Stable ball ids.
    pub id: Vec<BallId>,
    /// Centres, m.
    pub position: Vec<Position>,
    /// Velocities at the last half step, m/s.
    pub velocity: Vec<Velocity>,
    /// Angular velocities, rad/s.
    pub angular_velocity: Vec<AngularVelocity>,
    /// Contact force sums of the last step, N.
    pub force: Vec<Force>,
    /// Contact moment sums of the last step, N m.
    pub torque: Vec<Torque>,
    /// Radii, m.
    pub radius: Vec<Radius>,
    /// Masses, kg.
    pub mass: Vec<Mass>,
    /// Moments of inertia, kg m^2.
    pub inertia: Vec<MomentOfInertia>,
    /// Free or prescribed motion.
    pub motion: Vec<BallMotion>,
    /// Positions at the start of loading, m.
    pub reference: Vec<ReferencePosition>,
}

impl BallColumns {
    fn len_check(&self) -> Result<usize, String> {
        let n = self.id.len();
        let lens = [
            ("position", self.position.len()),
            ("velocity", self.velocity.len()),
            ("angular_velocity", self.angular_velocity.len()),
            ("force", self.force.len()),
            ("torque", self.torque.len()),
            ("radius", self.radius.len()),
            ("mass", self.mass.len()),
            ("inertia", self.inertia.len()),
            ("motion", self.motion.len()),
            ("reference", self.reference.len()),
        ];
        for (name, len) in lens {
            if len != n {
                return Err(format!("{n} ball ids but {len} ball {name} values"));
            }
        }
        Ok(n)
    }
}

/// One wall with all its components.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WallRecord {
    /// Stable wall id (contacts refer to it).
    pub id: WallId,
    /// Scenario name.
    pub name: WallName,
    /// Plane.
    pub plane: WallPlane,
    /// Velocity, m/s.
    pub velocity: WallVelocity,
    /// Force from the balls in the last step, N.
    pub force: WallForce,
}

/// Every contact component, one column per component, in contact table-row order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactColumns {
    /// The two bodies (ball rows, or a wall id).
    pub ends: Vec<ContactEnds>,
    /// Stiffnesses.
    pub stiffness: Vec<ContactStiffness>,
    /// Law history (CSB plastic overlap, bond flags).
    pub state: Vec<ContactState>,
    /// Normal force and overlap of the last evaluation.
    pub reading: Vec<ContactReading>,
    /// Shear history, N.
    pub shear: Vec<ShearForce>,
    /// Force of the last step, N.
    pub force: Vec<ContactForce>,
    /// Moments of the last step, N m.
    pub moments: Vec<ContactMoments>,
}

/// The neighbour-list bookkeeping that decides when the next rebuild happens (the contact
/// entity pool is not saved: restoring recreates it).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NeighborBookkeeping {
    /// Skin distance, m ([`NeighborSettings`]).
    pub skin: f64,
    /// Ball centres at the last rebuild, by row.
    pub reference: Vec<DVec3>,
    /// Wall points at the last rebuild, by wall id.
    pub wall_reference: Vec<Option<DVec3>>,
    /// A rebuild is due at the next step.
    pub rebuild_requested: bool,
    /// Rebuilds so far.
    pub rebuilds: u64,
}

/// [`Measurements`] in a fixed-width, decodable form.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SavedMeasurements {
    /// Step of the measurement.
    pub step: u64,
    /// Unbalanced-force ratio.
    pub unbalanced_force_ratio: f64,
    /// Kinetic energy, J.
    pub kinetic_energy: f64,
    /// Mean contact force, N.
    pub mean_contact_force: f64,
    /// Contacts carrying force.
    pub active_contacts: u64,
    /// Bonded contacts.
    pub bonded_contacts: u64,
    /// Yielded contacts.
    pub yielded_contacts: u64,
    /// Broken bonds.
    pub broken_bonds: u64,
}

impl From<&Measurements> for SavedMeasurements {
    fn from(m: &Measurements) -> Self {
        Self {
            step: m.step,
            unbalanced_force_ratio: m.unbalanced_force_ratio,
            kinetic_energy: m.kinetic_energy,
            mean_contact_force: m.mean_contact_force,
            active_contacts: m.active_contacts as u64,
            bonded_contacts: m.bonded_contacts as u64,
            yielded_contacts: m.yielded_contacts as u64,
            broken_bonds: m.broken_bonds as u64,
        }
    }
}

impl From<&SavedMeasurements> for Measurements {
    fn from(m: &SavedMeasurements) -> Self {
        Self {
            step: m.step,
            unbalanced_force_ratio: m.unbalanced_force_ratio,
            kinetic_energy: m.kinetic_energy,
            mean_contact_force: m.mean_contact_force,
            active_contacts: m.active_contacts as usize,
            bonded_contacts: m.bonded_contacts as usize,
            yielded_contacts: m.yielded_contacts as usize,
            broken_bonds: m.broken_bonds as usize,
        }
    }
}

/// The scene-wide resources; those a plugin adds are `None` when it was not added.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneResources {
    /// Clock.
    pub clock: SimClock,
    /// Time step in force and its rule.
    pub time_step: TimeStep,
    /// Gravity.
    pub gravity: Gravity,
    /// Local damping.
    pub damping: LocalDamping,
    /// Which parts of the model run.
    pub features: ModelFeatures,
    /// Random generator state.
    pub rng: SimRng,
    /// Contact models of each group (contact-force plugin).
    pub contact_models: Option<ContactModels>,
    /// Neighbour list (broadphase plugin).
    pub neighbors: Option<NeighborBookkeeping>,
    /// Latest measurements (statistics plugin).
    pub measurements: Option<SavedMeasurements>,
}

/// Everything needed to continue a run: the payload of a sample file.
///
/// Also the way to read a saved sample without a [`Simulation`] (ball centres and radii
/// for packing analysis or export).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleState {
    /// Balls, in table-row order.
    pub balls: BallColumns,
    /// Walls, in table-row order.
    pub walls: Vec<WallRecord>,
    /// The id the next wall will get.
    pub next_wall_id: u32,
    /// Contacts, in table-row order.
    pub contacts: ContactColumns,
    /// Scene resources.
    pub resources: SceneResources,
}

impl SampleState {
    /// Captures the state of a simulation.
    pub fn from_simulation(sim: &mut Simulation) -> Self {
        let next = sim.next_wall_id();
        Self::from_world(&mut sim.world, next)
    }

    /// Captures the state of a world; `next_wall_id` is [`Simulation::next_wall_id`].
    ///
    /// # Panics
    /// If balls or contacts are split over several bevy tables (see [`crate::table`]).
    pub fn from_world(world: &mut World, next_wall_id: u32) -> Self {
        let mut balls = BallColumns::default();
        let mut q1 = world.query_filtered::<(
            &BallId,
            &Position,
            &Velocity,
            &AngularVelocity,
            &Force,
            &Torque,
        ), With<Ball>>();
        if let Some((id, p, v, w, f, t)) = q1
            .contiguous_iter(world)
            .ok()
            .and_then(|c| single_chunk(c, "balls"))
        {
            balls.id = id.to_vec();
            balls.position = p.to_vec();
            balls.velocity = v.to_vec();
            balls.angular_velocity = w.to_vec();
            balls.force = f.to_vec();
            balls.torque = t.to_vec();
        }
        let mut q2 = world.query_filtered::<(
            &Radius,
            &Mass,
            &MomentOfInertia,
            &BallMotion,
            &ReferencePosition,
        ), With<Ball>>();
        if let Some((r, m, i, motion, reference)) = q2
            .contiguous_iter(world)
            .ok()
            .and_then(|c| single_chunk(c, "balls"))
        {
            balls.radius = r.to_vec();
            balls.mass = m.to_vec();
            balls.inertia = i.to_vec();
            balls.motion = motion.to_vec();
            balls.reference = reference.to_vec();
        }

        let walls = world
            .query_filtered::<(&WallId, &WallName, &WallPlane, &WallVelocity, &WallForce), With<Wall>>()
            .iter(world)
            .map(|(id, name, plane, velocity, force)| WallRecord {
                id: *id,
                name: name.clone(),
                plane: *plane,
                velocity: *velocity,
                force: *force,
            })
            .collect();

        let mut contacts = ContactColumns::default();
        let mut qc = world.query_filtered::<(
            &ContactEnds,
            &ContactStiffness,
            &ContactState,
            &ContactReading,
            &ShearForce,
            &ContactForce,
            &ContactMoments,
        ), With<Contact>>();
        if let Some((e, k, s, r, sh, f, m)) = qc
            .contiguous_iter(world)
            .ok()
            .and_then(|c| single_chunk(c, "contacts"))
        {
            contacts.ends = e.to_vec();
            contacts.stiffness = k.to_vec();
            contacts.state = s.to_vec();
            contacts.reading = r.to_vec();
            contacts.shear = sh.to_vec();
            contacts.force = f.to_vec();
            contacts.moments = m.to_vec();
        }

        let neighbors = match (
            world.get_resource::<NeighborSettings>(),
            world.get_resource::<NeighborList>(),
        ) {
            (Some(settings), Some(list)) => Some(NeighborBookkeeping {
                skin: settings.skin,
                reference: list.reference.clone(),
                wall_reference: list.wall_reference.clone(),
                rebuild_requested: list.rebuild_requested,
                rebuilds: list.rebuilds,
            }),
            _ => None,
        };
        let resources = SceneResources {
            clock: *world.resource::<SimClock>(),
            time_step: *world.resource::<TimeStep>(),
            gravity: *world.resource::<Gravity>(),
            damping: *world.resource::<LocalDamping>(),
            features: *world.resource::<ModelFeatures>(),
            rng: *world.resource::<SimRng>(),
            contact_models: world.get_resource::<ContactModels>().copied(),
            neighbors,
            measurements: world
                .get_resource::<Measurements>()
                .map(SavedMeasurements::from),
        };
        Self {
            balls,
            walls,
            next_wall_id,
            contacts,
            resources,
        }
    }

    /// Number of balls.
    pub fn ball_count(&self) -> usize {
        self.balls.id.len()
    }

    /// Ball centres in row order, m.
    pub fn positions(&self) -> impl ExactSizeIterator<Item = DVec3> + '_ {
        self.balls.position.iter().map(|p| p.0)
    }

    /// Ball radii in row order, m.
    pub fn radii(&self) -> impl ExactSizeIterator<Item = f64> + '_ {
        self.balls.radius.iter().map(|r| r.0)
    }

    /// `(centre, radius)` of every ball in row order, as [`super::write_xyzr`] takes them.
    pub fn centres_and_radii(&self) -> Vec<(DVec3, f64)> {
        self.positions().zip(self.radii()).collect()
    }

    /// Checks what a checksum cannot: that the columns agree and contacts name real bodies,
    /// so restoring never indexes out of range.
    pub fn check(&self) -> Result<(), String> {
        let n = self.balls.len_check()?;
        if n > u32::MAX as usize {
            return Err(format!("{n} balls, more than rows can address"));
        }
        let b = &self.balls;
        for i in 0..n {
            let (r, m, x) = (b.radius[i].0, b.mass[i].0, b.position[i].0);
            if !(r.is_finite() && r > 0.0 && m.is_finite() && m > 0.0 && x.is_finite()) {
                return Err(format!(
                    "ball {} has radius {r:e} m, mass {m:e} kg and centre {x:?}: a radius and mass must be finite and > 0, a centre finite",
                    b.id[i].0
                ));
            }
        }
        let c = &self.contacts;
        let m = c.ends.len();
        for (name, len) in [
            ("stiffness", c.stiffness.len()),
            ("state", c.state.len()),
            ("reading", c.reading.len()),
            ("shear", c.shear.len()),
            ("force", c.force.len()),
            ("moments", c.moments.len()),
        ] {
            if len != m {
                return Err(format!("{m} contact ends but {len} contact {name} values"));
            }
        }
        let mut ids: Vec<u32> = self.walls.iter().map(|w| w.id.0).collect();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("wall id {} appears twice", w[0]));
        }
        if let Some(&last) = ids.last()
            && last >= self.next_wall_id
        {
            return Err(format!(
                "wall id {last} is not below the next wall id {}",
                self.next_wall_id
            ));
        }
        for (row, e) in c.ends.iter().enumerate() {
            let bad_b = !e.is_wall() && e.b as usize >= n;
            if e.a as usize >= n || bad_b {
                return Err(format!(
                    "contact row {row} joins ball rows {} and {}, there are {n} balls",
                    e.a, e.b
                ));
            }
        }
        Ok(())
    }

    /// The sample file bytes: header, then the postcard payload.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let payload = postcard::to_stdvec(self).map_err(|e| e.to_string())?;
        Ok(framed(&MAGIC, FORMAT_VERSION, &payload))
    }

    /// Reads sample file bytes; `path` only names the file in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, SampleError> {
        let err = |kind| SampleError::new(path, kind);
        let magic_part = &bytes[..bytes.len().min(MAGIC.len())];
        if magic_part != &MAGIC[..magic_part.len()] {
            return Err(err(SampleErrorKind::BadMagic {
                found: magic_part.to_vec(),
            }));
        }
        let (Some(version), Some(len), Some(stored)) = (
            field::<4>(bytes, 8).map(u32::from_le_bytes),
            field::<8>(bytes, 12).map(u64::from_le_bytes),
            field::<8>(bytes, 20).map(u64::from_le_bytes),
        ) else {
            return Err(err(SampleErrorKind::Truncated {
                have: bytes.len() as u64,
                want: HEADER_LEN as u64,
            }));
        };
        if version != FORMAT_VERSION {
            return Err(err(SampleErrorKind::Version { found: version }));
        }
        let have = (bytes.len() - HEADER_LEN) as u64;
        if have < len {
            return Err(err(SampleErrorKind::Truncated {
                have: bytes.len() as u64,
                want: (HEADER_LEN as u64).saturating_add(len),
            }));
        }
        if have > len {
            return Err(err(SampleErrorKind::TrailingBytes { extra: have - len }));
        }
        let payload = &bytes[HEADER_LEN..];
        let computed = fnv1a64(payload);
        if computed != stored {
            return Err(err(SampleErrorKind::Checksum { stored, computed }));
        }
        let (state, rest) = postcard::take_from_bytes::<SampleState>(payload)
            .map_err(|e| err(SampleErrorKind::Payload(e.to_string())))?;
        if !rest.is_empty() {
            return Err(err(SampleErrorKind::Payload(format!(
                "{} bytes left over after the state",
                rest.len()
            ))));
        }
        state
            .check()
            .map_err(|e| err(SampleErrorKind::Inconsistent(e)))?;
        Ok(state)
    }

    /// Writes this state to a sample file, atomically (whole or not at all).
    pub fn write(&self, path: &Path) -> Result<(), SampleError> {
        let bytes = self
            .to_bytes()
            .map_err(|e| SampleError::new(path, SampleErrorKind::Payload(e)))?;
        crate::systems::output::atomic::write(path, &bytes)
            .map_err(|e| SampleError::new(path, SampleErrorKind::Io(e)))
    }
}

/// `N` bytes at `at`, if the slice is long enough.
fn field<const N: usize>(bytes: &[u8], at: usize) -> Option<[u8; N]> {
    bytes.get(at..at + N)?.try_into().ok()
}

/// FNV-1a, 64 bits: a fast checksum that catches flipped and shifted bytes.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Saves the complete state of `sim` to a sample file, atomically.
pub fn save(sim: &mut Simulation, path: &Path) -> Result<(), SampleError> {
    SampleState::from_simulation(sim).write(path)
}

/// Reads a sample file, refusing (with the file name and the reason) a file that is
/// truncated, corrupt, of another format version, or not a sample file at all.
pub fn load(path: &Path) -> Result<SampleState, SampleError> {
    let bytes = std::fs::read(path).map_err(|e| SampleError::new(path, SampleErrorKind::Io(e)))?;
    SampleState::from_bytes(&bytes, path)
}

/// Puts a saved state into a simulation that has its plugins added (built the same way
/// as the one saved) and no balls, walls or contacts yet. Stepping it then continues the
/// saved run bit for bit.
///
/// Resources are overwritten with the saved ones; entities are spawned in the saved row
/// order; the contact adjacency is rebuilt and the contact pool lists the new contacts.
///
/// # Panics
/// If the simulation already has balls, walls or contacts (a programming error), or if
/// `state` fails [`SampleState::check`] (a state from [`load`] never does).
pub fn restore(sim: &mut Simulation, state: &SampleState) {
    if let Err(e) = state.check() {
        panic!("restore: {e}");
    }
    let walls_present = sim
        .world
        .query_filtered::<(), With<Wall>>()
        .iter(&sim.world)
        .count();
    assert!(
        sim.ball_count() == 0 && sim.contact_count() == 0 && walls_present == 0,
        "restore needs a simulation without balls, walls or contacts"
    );
    let r = &state.resources;
    let world = &mut sim.world;
    world.insert_resource(r.clock);
    world.insert_resource(r.time_step);
    world.insert_resource(r.gravity);
    world.insert_resource(r.damping);
    world.insert_resource(r.features);
    world.insert_resource(r.rng);
    if let Some(models) = r.contact_models {
        world.insert_resource(models);
    }
    if let Some(m) = &r.measurements {
        world.insert_resource(Measurements::from(m));
    }

    let b = &state.balls;
    world.spawn_batch((0..state.ball_count()).map(|i| -> BallBundle {
        (
            (Ball, b.id[i], b.position[i], b.velocity[i]),
            (b.angular_velocity[i], b.force[i], b.torque[i]),
            (
                b.radius[i],
                b.mass[i],
                b.inertia[i],
                b.motion[i],
                b.reference[i],
            ),
        )
    }));

    for w in &state.walls {
        world.spawn((Wall, w.id, w.name.clone(), w.plane, w.velocity, w.force));
    }

    let c = &state.contacts;
    let entities: Vec<Entity> = world
        .spawn_batch((0..c.ends.len()).map(|i| {
            (
                Contact,
                c.ends[i],
                c.stiffness[i],
                c.state[i],
                c.reading[i],
                c.shear[i],
                c.force[i],
                c.moments[i],
            )
        }))
        .collect();
    let rows: Vec<Entity> = world
        .query_filtered::<Entity, With<Contact>>()
        .iter(world)
        .collect();
    assert_eq!(
        rows, entities,
        "restored contacts are not in the saved row order"
    );

    let mut walls: Vec<(u32, WallPlane)> = state.walls.iter().map(|w| (w.id.0, w.plane)).collect();
    walls.sort_by_key(|w| w.0);
    world.insert_resource(build_adjacency(state.ball_count(), &c.ends, &walls));
    match &r.neighbors {
        Some(nb) => {
            set_skin(world, nb.skin);
            world.insert_resource(NeighborList {
                reference: nb.reference.clone(),
                wall_reference: nb.wall_reference.clone(),
                entities,
                rebuild_requested: nb.rebuild_requested,
                rebuilds: nb.rebuilds,
                // not saved: the first check measures it
                travel: None,
                farthest: 0.0,
                displacement_passes: 0,
                fast: Vec::new(),
            });
        }
        None => {
            // saved without a broadphase: if this one has it, it rebuilds at the first step
            if let Some(mut list) = world.get_resource_mut::<NeighborList>() {
                list.entities = entities;
                list.rebuild_requested = true;
            }
        }
    }
    sim.reserve_wall_ids(state.next_wall_id);
    crate::systems::schedule_features(sim);
}

/// A file frame shared by sample and checkpoint files: 8-byte magic, u32 format version,
/// u64 payload length, u64 FNV-1a checksum of the payload (all little-endian), the payload.
pub fn framed(magic: &[u8; 8], version: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    out.extend_from_slice(magic);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&fnv1a64(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

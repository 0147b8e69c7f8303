//! The simulation: a bevy `World`, one schedule whose step is a chain of system sets, and
//! the plugin trait through which every stage of the algorithm is added.
//!
//! Reading [`StepSystems`] tells the algorithm, like YADE's engine list. A test builds a
//! [`Simulation`], adds the plugins its scene needs, spawns bodies, steps it and reads
//! components; no CLI or files are involved.

use bevy_ecs::prelude::*;
use bevy_ecs::schedule::{ScheduleBuildSettings, ScheduleLabel};
use glam::DVec3;

use crate::components::*;
use crate::resources::*;

/// The stages of one time step, run in this order.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StepSystems {
    /// Zero ball forces and torques and wall forces.
    ResetForces,
    /// Keep the contact list current (Verlet list rebuilds, new and lost contacts).
    BroadPhase,
    /// Contact geometry and contact laws.
    ContactForces,
    /// Gather contact forces onto balls and walls.
    Accumulate,
    /// Wall motion rules and servos (they read the accumulated wall forces).
    Loading,
    /// Newton's law with damping; walls move; the clock advances.
    Integrate,
    /// Measurements of the new state.
    Statistics,
    /// Writers that record measurements.
    Output,
}

impl StepSystems {
    /// Every set, in step order.
    pub const ORDER: [StepSystems; 8] = [
        StepSystems::ResetForces,
        StepSystems::BroadPhase,
        StepSystems::ContactForces,
        StepSystems::Accumulate,
        StepSystems::Loading,
        StepSystems::Integrate,
        StepSystems::Statistics,
        StepSystems::Output,
    ];

    /// A short snake-case name, for figure keys (`contact_forces`).
    pub fn key(&self) -> &'static str {
        match self {
            StepSystems::ResetForces => "reset_forces",
            StepSystems::BroadPhase => "broad_phase",
            StepSystems::ContactForces => "contact_forces",
            StepSystems::Accumulate => "accumulate",
            StepSystems::Loading => "loading",
            StepSystems::Integrate => "integrate",
            StepSystems::Statistics => "statistics",
            StepSystems::Output => "output",
        }
    }
}

/// The point between two step sets: boundary `i` runs after set `ORDER[i - 1]` (none for
/// 0, the step's start) and before set `ORDER[i]` (none for `ORDER.len()`, its end). Probes
/// such as [`crate::systems::step_timing`] sit there, outside every set.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StepBoundary(pub usize);

/// Label of the one step schedule.
#[derive(ScheduleLabel, Debug, Clone, PartialEq, Eq, Hash)]
pub struct Step;

/// A part of the simulation added as a unit: resources plus systems in the step sets.
pub trait Plugin {
    /// Inserts resources and adds systems.
    fn build(&self, sim: &mut Simulation);
    /// A name for messages.
    fn name(&self) -> &'static str;
}

/// What a ball is made of when spawned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BallSpec {
    /// Centre, m.
    pub position: DVec3,
    /// Radius, m.
    pub radius: f64,
    /// Density, kg/m^3.
    pub density: f64,
    /// Initial velocity, m/s.
    pub velocity: DVec3,
    /// Free or prescribed motion.
    pub motion: BallMotion,
}

/// What a wall is when spawned.
#[derive(Clone, Debug, PartialEq)]
pub struct WallSpec {
    /// Name used by scenarios.
    pub name: String,
    /// Plane.
    pub plane: WallPlane,
    /// Velocity.
    pub velocity: DVec3,
}

/// The simulated world and its step schedule.
pub struct Simulation {
    /// All entities and resources.
    pub world: World,
    schedule: Schedule,
    plugins: Vec<&'static str>,
    next_wall_id: u32,
}

impl Default for Simulation {
    fn default() -> Self {
        Self::new()
    }
}

impl Simulation {
    /// An empty world with the core resources and the chained step sets, no systems yet.
    pub fn new() -> Self {
        let mut world = World::new();
        world.init_resource::<SimClock>();
        world.init_resource::<TimeStep>();
        world.init_resource::<Gravity>();
        world.init_resource::<LocalDamping>();
        world.init_resource::<ModelFeatures>();
        world.init_resource::<Health>();
        world.insert_resource(crate::rng::SimRng::seeded(0));
        let mut schedule = Schedule::new(Step);
        schedule.set_build_settings(ScheduleBuildSettings {
            auto_insert_apply_deferred: true,
            ..Default::default()
        });
        for pair in StepSystems::ORDER.windows(2) {
            schedule.configure_sets(pair[0].before(pair[1]));
        }
        Self {
            world,
            schedule,
            plugins: Vec::new(),
            next_wall_id: 0,
        }
    }

    /// Adds a plugin (once: a second add of the same plugin name is ignored, its settings
    /// too, so that a plugin set can add what it needs without doubling systems; change a
    /// plugin's settings through the resource it inserts, e.g. `EnergyWatch::tolerance`).
    pub fn add_plugin(&mut self, plugin: impl Plugin) -> &mut Self {
        if !self.plugins.contains(&plugin.name()) {
            self.plugins.push(plugin.name());
            plugin.build(self);
        }
        self
    }

    /// Names of the plugins added, in order.
    pub fn plugins(&self) -> &[&'static str] {
        &self.plugins
    }

    /// Whether a plugin of that name was added.
    pub fn has_plugin(&self, name: &str) -> bool {
        self.plugins.contains(&name)
    }

    /// Adds systems to one of the step sets.
    pub fn add_systems<M>(
        &mut self,
        set: StepSystems,
        systems: impl bevy_ecs::schedule::IntoScheduleConfigs<bevy_ecs::system::ScheduleSystem, M>,
    ) -> &mut Self {
        self.schedule.add_systems(systems.in_set(set));
        self
    }

    /// Adds systems at a [`StepBoundary`], `0..=StepSystems::ORDER.len()`; a larger
    /// boundary is a programming error and panics.
    pub fn add_boundary_systems<M>(
        &mut self,
        boundary: usize,
        systems: impl bevy_ecs::schedule::IntoScheduleConfigs<bevy_ecs::system::ScheduleSystem, M>,
    ) -> &mut Self {
        let order = StepSystems::ORDER;
        assert!(
            boundary <= order.len(),
            "step boundary {boundary} > {}",
            order.len()
        );
        let set = StepBoundary(boundary);
        if let Some(before) = boundary.checked_sub(1).map(|i| order[i]) {
            self.schedule.configure_sets(set.after(before));
        }
        if let Some(&after) = order.get(boundary) {
            self.schedule.configure_sets(set.before(after));
        }
        self.schedule.add_systems(systems.in_set(set));
        self
    }

    /// Spawns balls in the given order: the i-th gets [`BallId`] = previous count + i and
    /// the next table row. Spawn in spatial order for speed. Balls are never despawned
    /// (contacts refer to table rows): a step after a despawn stops with a diagnosis.
    pub fn spawn_balls(&mut self, balls: impl IntoIterator<Item = BallSpec>) {
        let first = self.ball_count() as u32;
        let bundles: Vec<_> = balls
            .into_iter()
            .enumerate()
            .map(|(i, b)| ball_bundle(first + i as u32, b))
            .collect();
        self.world.spawn_batch(bundles);
    }

    /// Spawns one wall and returns its id. Its normal is made a unit vector (the force law
    /// takes the distance along it); a normal with no direction is a programming error and
    /// panics.
    pub fn spawn_wall(&mut self, mut wall: WallSpec) -> WallId {
        let n = wall.plane.normal;
        // a unit normal (to rounding) keeps its bits; a scenario's are normalised when built
        if (n.length_squared() - 1.0).abs() > 1e-12 {
            wall.plane.normal = n.try_normalize().unwrap_or_else(|| {
                panic!(
                    "wall `{}` has normal {n}, which has no direction",
                    wall.name
                )
            });
        }
        let id = WallId(self.next_wall_id);
        self.next_wall_id += 1;
        self.world.spawn((
            Wall,
            id,
            WallName(wall.name),
            wall.plane,
            WallVelocity(wall.velocity),
            WallForce::default(),
        ));
        id
    }

    /// The id the next spawned wall gets (sample files save it so ids are never reused).
    pub fn next_wall_id(&self) -> u32 {
        self.next_wall_id
    }

    /// The next wall id (for restoring saved walls with their ids).
    pub fn reserve_wall_ids(&mut self, next: u32) {
        self.next_wall_id = self.next_wall_id.max(next);
    }

    /// Each ball's [`BallId`] by table row: the rows that [`ContactEnds`] holds, so
    /// `ids[ends.a as usize]` is a contact's first ball.
    pub fn ball_ids_by_row(&mut self) -> Vec<u32> {
        ball_ids_by_row(&mut self.world)
    }

    /// Number of balls.
    pub fn ball_count(&mut self) -> usize {
        self.world
            .query_filtered::<(), With<Ball>>()
            .iter(&self.world)
            .count()
    }

    /// Number of contact entities (touching or within the neighbour skin).
    pub fn contact_count(&mut self) -> usize {
        self.world
            .query_filtered::<(), With<Contact>>()
            .iter(&self.world)
            .count()
    }

    /// Finds a wall entity by name.
    pub fn wall_by_name(&mut self, name: &str) -> Option<Entity> {
        self.world
            .query_filtered::<(Entity, &WallName), With<Wall>>()
            .iter(&self.world)
            .find(|(_, n)| n.0 == name)
            .map(|(e, _)| e)
    }

    /// Runs one step; a failure reported by a system (instability, bad time step) stops it.
    pub fn step(&mut self) -> Result<(), Diagnosis> {
        // contacts hold ball rows, which a despawn reorders: refuse before they are used
        if self.world.removed::<Ball>().next().is_some() {
            let step = self.world.resource::<SimClock>().step;
            self.world.resource_mut::<Health>().fail(
                step,
                "a ball was despawned: contacts refer to balls by table row, and a despawn moves another ball into its row".into(),
                "keep every ball: to take one out of play, make it `BallMotion::Prescribed` with zero velocity far from the others".into(),
            );
            if let Some(d) = self.world.resource::<Health>().failure.clone() {
                return Err(d);
            }
        }
        let (schedule, world) = (&mut self.schedule, &mut self.world);
        crate::parallel::with_workers_awake(|| schedule.run(world));
        match self.world.resource::<Health>().failure.clone() {
            Some(d) => Err(d),
            None => Ok(()),
        }
    }

    /// Runs `n` steps.
    pub fn step_n(&mut self, n: u64) -> Result<(), Diagnosis> {
        for _ in 0..n {
            self.step()?;
        }
        Ok(())
    }

    /// Steps until `done` holds (checked after each step) or `max_steps` are taken; returns
    /// the number of steps taken.
    pub fn run_until(
        &mut self,
        max_steps: u64,
        mut done: impl FnMut(&mut World) -> bool,
    ) -> Result<u64, Diagnosis> {
        for i in 0..max_steps {
            self.step()?;
            if done(&mut self.world) {
                return Ok(i + 1);
            }
        }
        Ok(max_steps)
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.world.resource::<SimClock>().time
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.world.resource::<SimClock>().step
    }

    /// Builds the schedule now, so that errors in system ordering show before stepping.
    pub fn initialize(&mut self) -> Result<(), String> {
        self.schedule
            .initialize(&mut self.world)
            .map(|_| ())
            .map_err(|e| format!("{e:?}"))
    }
}

/// The table components every ball has.
pub type BallBundle = (
    (Ball, BallId, Position, Velocity),
    (AngularVelocity, Force, Torque),
    (Radius, Mass, MomentOfInertia, BallMotion, ReferencePosition),
);

/// Each ball's [`BallId`] by table row ([`Simulation::ball_ids_by_row`]). The ball table is
/// one table ([`crate::table`]), so a query visits its rows in order.
pub fn ball_ids_by_row(world: &mut World) -> Vec<u32> {
    let mut q = world.query_filtered::<&BallId, With<Ball>>();
    q.iter(world).map(|b| b.0).collect()
}

/// The components of one ball. A radius that is not a positive number is a programming
/// error (scenarios check theirs) and panics: a negative one would touch nothing, silently.
pub fn ball_bundle(id: u32, b: BallSpec) -> BallBundle {
    assert!(
        b.radius > 0.0 && b.radius.is_finite(),
        "ball {id} has radius {}: a radius must be a positive number",
        b.radius
    );
    let mass = b.density * 4.0 / 3.0 * std::f64::consts::PI * b.radius.powi(3);
    (
        (Ball, BallId(id), Position(b.position), Velocity(b.velocity)),
        (
            AngularVelocity::default(),
            Force::default(),
            Torque::default(),
        ),
        (
            Radius(b.radius),
            Mass(mass),
            MomentOfInertia(0.4 * mass * b.radius * b.radius),
            b.motion,
            ReferencePosition(b.position),
        ),
    )
}

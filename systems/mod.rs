//! The systems of a time step, one module per stage, each added as a plugin.
//!
//! [`DemPlugins`] adds the ones a scene needs: no rotation system in a rotation-free scene,
//! no shear work in a frictionless, bond-free one (see [`crate::resources::ModelFeatures`]).

pub mod accumulate;
pub mod broadphase;
pub mod contact;
pub mod integrate;
pub mod lanes;
pub mod loading;
pub mod microstructure;
pub mod output;
pub mod packing;
pub mod servo;
pub mod statistics;
pub mod step_timing;
pub mod watchdog;

use bevy_ecs::prelude::*;

use crate::resources::ModelFeatures;
use crate::simulation::{Plugin, Simulation, StepSystems};
use contact::model::ContactModels;

/// Contact geometry and laws, force reset and accumulation.
pub struct ContactForcePlugin {
    /// The contact models to start with.
    pub models: ContactModels,
}

impl Plugin for ContactForcePlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.insert_resource(self.models);
        sim.world.init_resource::<accumulate::ForcesScattered>();
        sim.add_systems(StepSystems::ResetForces, accumulate::reset_forces);
        sim.add_systems(
            StepSystems::ContactForces,
            contact::force::compute_contact_forces,
        );
        sim.add_systems(StepSystems::Accumulate, accumulate::accumulate_forces);
    }
    fn name(&self) -> &'static str {
        "contact_forces"
    }
}

/// Leapfrog translation, wall motion and the clock.
pub struct IntegratorPlugin;

impl Plugin for IntegratorPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.add_systems(
            StepSystems::Integrate,
            (
                integrate::integrate_translation,
                integrate::move_walls,
                integrate::advance_clock,
            )
                .chain(),
        );
    }
    fn name(&self) -> &'static str {
        "integrator"
    }
}

/// Ball rotation: only scheduled in scenes that have it, and run while a stage enables it.
pub struct RotationPlugin;

fn rotation_enabled(features: Res<ModelFeatures>) -> bool {
    features.rotation
}

impl Plugin for RotationPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.add_systems(
            StepSystems::Integrate,
            integrate::integrate_rotation
                .run_if(rotation_enabled)
                .before(integrate::advance_clock),
        );
    }
    fn name(&self) -> &'static str {
        "rotation"
    }
}

/// Schedules the systems the current [`ModelFeatures`] need but the scene did not plan for
/// (a restored rotating sample in a scene built without rotation): rotation is never
/// computed in the force kernel without being integrated.
pub fn schedule_features(sim: &mut Simulation) {
    if sim.world.resource::<ModelFeatures>().rotation && !sim.has_plugin("rotation") {
        sim.add_plugin(RotationPlugin);
    }
}

/// The standard set for a scene: broadphase, contacts, integration, statistics, and
/// rotation only if the scene can rotate. It sets [`ModelFeatures`] from `models` (shear
/// where a model has friction or bonds) and `rotation`; a scene whose first stage differs
/// (the scenario builder) inserts its own after adding it.
pub struct DemPlugins {
    /// Contact models to start with.
    pub models: ContactModels,
    /// Neighbour skin, m.
    pub skin: f64,
    /// Whether any stage of the scene rotates balls.
    pub rotation: bool,
    /// Steps between measurements.
    pub measure_every: u64,
}

impl Plugin for DemPlugins {
    fn build(&self, sim: &mut Simulation) {
        // without it the kernel computes no friction and no moments, whatever the models say
        sim.world.insert_resource(ModelFeatures {
            shear: self.models.needs_shear(),
            rotation: self.rotation,
        });
        sim.add_plugin(broadphase::BroadPhasePlugin { skin: self.skin });
        sim.add_plugin(ContactForcePlugin {
            models: self.models,
        });
        sim.add_plugin(IntegratorPlugin);
        if self.rotation {
            sim.add_plugin(RotationPlugin);
        }
        sim.add_plugin(statistics::StatisticsPlugin {
            every: self.measure_every,
        });
        sim.add_plugin(watchdog::WatchdogPlugin { tolerance: 1.0 });
    }
    fn name(&self) -> &'static str {
        "dem"
    }
}

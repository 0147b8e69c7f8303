//! Turns a validated scenario into a [`Simulation`] and applies each stage's actions.

use bevy_ecs::prelude::With;
use glam::DVec3;

use super::*;
use crate::components::*;
use crate::resources::{Gravity, LocalDamping, ModelFeatures, TimeStep, TimeStepRule};
use crate::simulation::{BallSpec, Simulation, WallSpec};
use crate::systems::DemPlugins;
use crate::systems::broadphase::{NeighborSettings, request_rebuild};
use crate::systems::contact::model::*;
use crate::systems::contact::stiffness::StiffnessRule;
use crate::systems::output::recorders::{RecorderPlugin, Recorders};

/// The law a file entry describes.
pub fn contact_model(e: &ContactModelEntry) -> ContactModel {
    let stiffness = match (e.emod, e.kn) {
        (Some(emod), _) => StiffnessRule::Deformability {
            emod,
            kratio: e.kratio.unwrap_or(1.0),
        },
        (None, Some(kn)) => StiffnessRule::Direct {
            kn,
            ks: e.ks.unwrap_or(kn),
        },
        (None, None) => StiffnessRule::Direct { kn: 0.0, ks: 0.0 },
    };
    let strength = BondStrength {
        tensile: e.tensile_strength.unwrap_or(0.0),
        shear: e.shear_strength.unwrap_or(0.0),
        unit: e.strength_unit.unwrap_or_default(),
    };
    match e.model {
        ModelKind::Linear => ContactModel::Linear(LinearParams {
            stiffness,
            friction: e.friction,
        }),
        ModelKind::LinearContactBond => ContactModel::LinearContactBond(LinearContactBondParams {
            stiffness,
            friction: e.friction,
            strength,
        }),
        ModelKind::Csb => ContactModel::CompressionSofteningBond(CsbParams {
            stiffness,
            friction: e.friction,
            strength,
            yield_strain: e
                .eps_y
                .unwrap_or_else(|| e.eps_ysc.unwrap_or(0.0) * e.eps_ysc_factor.unwrap_or(1.0)),
            rsc: e.rsc.unwrap_or(0.0),
        }),
    }
}

/// Applies a contact section onto a model table (absent groups keep their model).
pub fn apply_contact_section(section: &ContactSection, models: &mut ContactModels) {
    if let Some(m) = &section.ball_ball {
        models.ball_ball = contact_model(m);
        if section.ball_wall.is_none() && models.ball_wall == ContactModels::default().ball_wall {
            // a scene without walls still gets a consistent table
            models.ball_wall = models.ball_ball;
        }
    }
    if let Some(m) = &section.ball_wall {
        models.ball_wall = contact_model(m);
    }
    if let Some(v) = &section.viscous {
        models.viscous = if v.normal > 0.0 || v.shear > 0.0 {
            Some(ViscousDamping {
                normal_ratio: v.normal,
                shear_ratio: v.shear,
            })
        } else {
            None
        };
    }
}

/// What the scene pays for, given its current models.
pub fn features(models: &ContactModels, rotation: RotationEntry) -> ModelFeatures {
    let shear = models.needs_shear();
    ModelFeatures {
        shear,
        rotation: match rotation {
            RotationEntry::Auto => shear,
            RotationEntry::On => true,
            RotationEntry::Off => false,
        },
    }
}

/// Whether any stage of the scene will need rotation (so the rotation system is scheduled).
pub fn rotation_anywhere(s: &Scenario) -> bool {
    let mut models = ContactModels::default();
    apply_contact_section(&s.contact, &mut models);
    let mut any = features(&models, s.motion.rotation).rotation;
    for st in &s.stages {
        if let Some(c) = &st.contact {
            apply_contact_section(c, &mut models);
            any |= features(&models, s.motion.rotation).rotation;
        }
    }
    any
}

/// Builds the simulation of a scenario: resources, plugins and the initial bodies.
pub fn simulation(s: &Scenario) -> Simulation {
    let mut sim = Simulation::new();
    sim.world
        .insert_resource(crate::rng::SimRng::seeded(s.seed));
    let mut models = ContactModels::default();
    apply_contact_section(&s.contact, &mut models);
    let rule = match s.motion.time_step {
        TimeStepEntry::Fixed(dt) => TimeStepRule::Fixed(dt),
        TimeStepEntry::Keyword(_) => TimeStepRule::Auto {
            safety: s.motion.safety,
        },
    };
    let dt0 = match rule {
        TimeStepRule::Fixed(dt) => dt,
        TimeStepRule::Auto { .. } => 0.0,
    };
    sim.world.insert_resource(TimeStep {
        dt: dt0,
        rule,
        critical: f64::INFINITY,
    });
    sim.world
        .insert_resource(Gravity(DVec3::from_array(s.motion.gravity)));
    sim.world
        .insert_resource(LocalDamping(s.motion.local_damping));
    sim.world
        .insert_resource(features(&models, s.motion.rotation));
    let mean_radius = if s.bodies.balls.is_empty() {
        1.0
    } else {
        s.bodies.balls.iter().map(|b| b.radius).sum::<f64>() / s.bodies.balls.len() as f64
    };
    sim.add_plugin(DemPlugins {
        models,
        skin: s.motion.skin * mean_radius,
        rotation: rotation_anywhere(s),
        measure_every: s.motion.measure_every,
    });
    sim.add_plugin(RecorderPlugin);
    let density = s.bodies.density.unwrap_or(1.0);
    sim.spawn_balls(s.bodies.balls.iter().map(|b| BallSpec {
        position: DVec3::from_array(b.position),
        radius: b.radius,
        density,
        velocity: DVec3::from_array(b.velocity),
        motion: match b.motion {
            MotionKind::Free => BallMotion::Free,
            MotionKind::Prescribed => BallMotion::Prescribed,
        },
    }));
    for w in &s.bodies.walls {
        sim.spawn_wall(WallSpec {
            name: w.name.clone(),
            plane: WallPlane {
                point: DVec3::from_array(w.point),
                normal: DVec3::from_array(w.normal).normalize(),
            },
            velocity: DVec3::from_array(w.velocity),
        });
    }
    sim
}

/// Sets the neighbour skin from the balls present (skin factor x mean radius).
pub fn set_skin_from_balls(sim: &mut Simulation, skin_factor: f64) {
    let mut q = sim.world.query_filtered::<&Radius, With<Ball>>();
    let (sum, n) = q
        .iter(&sim.world)
        .fold((0.0, 0usize), |(s, n), r| (s + r.0, n + 1));
    if n > 0 {
        sim.world.insert_resource(NeighborSettings {
            skin: skin_factor * sum / n as f64,
        });
    }
}

/// Applies the actions at the start of a stage. The error is `(key, message)`.
pub fn apply_stage_start(
    sim: &mut Simulation,
    s: &Scenario,
    index: usize,
) -> Result<(), (String, String)> {
    let st = &s.stages[index];
    let k = format!("stage[{index}]");
    for a in &st.ball_velocity {
        let mut q = sim.world.query::<(&BallId, &mut Velocity)>();
        for (id, mut v) in q.iter_mut(&mut sim.world) {
            if id.0 == a.ball {
                v.0 = DVec3::from_array(a.velocity);
            }
        }
    }
    for (i, a) in st.wall_velocity.iter().enumerate() {
        let Some(e) = sim.wall_by_name(&a.wall) else {
            return Err((
                format!("{k}.wall_velocity[{i}].wall"),
                no_wall(sim, &a.wall),
            ));
        };
        if let Some(mut v) = sim.world.get_mut::<WallVelocity>(e) {
            v.0 = DVec3::from_array(a.velocity);
        }
    }
    for (i, name) in st.remove_walls.iter().enumerate() {
        let Some(e) = sim.wall_by_name(name) else {
            return Err((format!("{k}.remove_walls[{i}]"), no_wall(sim, name)));
        };
        sim.world.despawn(e);
        request_rebuild(&mut sim.world);
    }
    if let Some(c) = &st.contact {
        let mut models = *sim.world.resource::<ContactModels>();
        apply_contact_section(c, &mut models);
        sim.world.insert_resource(models);
        sim.world
            .insert_resource(features(&models, s.motion.rotation));
        crate::systems::contact::refresh_stiffness(&mut sim.world);
    }
    if let Some(d) = st.local_damping {
        sim.world.insert_resource(LocalDamping(d));
    }
    let mut rec = sim.world.resource_mut::<Recorders>();
    rec.active.clear();
    for r in &st.record {
        rec.active.insert(r.table, r.every);
    }
    Ok(())
}

fn no_wall(sim: &mut Simulation, name: &str) -> String {
    let mut q = sim.world.query::<&WallName>();
    let names: Vec<String> = q.iter(&sim.world).map(|n| n.0.clone()).collect();
    format!(
        "no wall named `{name}`; walls present: [{}]",
        names.join(", ")
    )
}

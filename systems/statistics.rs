//! Measurements of the state: unbalanced-force ratio, kinetic energy, contact counts.
//!
//! A scheduled system refreshes [`Measurements`] every `every` steps (set `Statistics`);
//! [`measure`] computes the same on demand. Both only read the state.

use bevy_ecs::prelude::*;

use crate::components::*;
use crate::parallel::sum_by_index;
use crate::resources::{Gravity, SimClock};
use crate::simulation::{Plugin, Simulation, StepSystems};
use crate::table::single_chunk;

/// The latest measurements.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Measurements {
    /// Step of the measurement.
    pub step: u64,
    /// Mean |unbalanced force| over free balls / mean |contact force| over touching contacts.
    pub unbalanced_force_ratio: f64,
    /// Translational plus rotational kinetic energy, J.
    pub kinetic_energy: f64,
    /// Mean magnitude of the force of touching contacts, N.
    pub mean_contact_force: f64,
    /// Contacts that carry force now.
    pub active_contacts: usize,
    /// Bonded contacts.
    pub bonded_contacts: usize,
    /// Contacts that have yielded (CSB).
    pub yielded_contacts: usize,
    /// Contacts whose bond broke.
    pub broken_bonds: usize,
}

/// How often the statistics system measures.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub struct MeasureEvery(pub u64);

/// Adds the periodic measurement.
pub struct StatisticsPlugin {
    /// Steps between measurements.
    pub every: u64,
}

impl Plugin for StatisticsPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.insert_resource(MeasureEvery(self.every.max(1)));
        sim.world.init_resource::<Measurements>();
        sim.add_systems(StepSystems::Statistics, measure_system);
    }
    fn name(&self) -> &'static str {
        "statistics"
    }
}

/// Refreshes [`Measurements`] every `MeasureEvery` steps.
pub fn measure_system(world: &mut World) {
    let step = world.resource::<SimClock>().step;
    let every = world.resource::<MeasureEvery>().0;
    if step.is_multiple_of(every) {
        let m = measure(world);
        world.insert_resource(m);
    }
}

/// Measures the current state.
pub fn measure(world: &mut World) -> Measurements {
    let step = world.resource::<SimClock>().step;
    let g = world.resource::<Gravity>().0;
    let mut m = Measurements {
        step,
        ..Default::default()
    };
    let mut balls = world.query_filtered::<(
        &Force,
        &Mass,
        &Velocity,
        &AngularVelocity,
        &MomentOfInertia,
        &BallMotion,
    ), With<Ball>>();
    let (mut sum_unbalanced, mut free) = (0.0, 0usize);
    if let Some((f, mass, v, w, inertia, motion)) = balls
        .contiguous_iter(world)
        .ok()
        .and_then(|c| single_chunk(c, "balls"))
    {
        let n = f.len();
        sum_unbalanced = sum_by_index(n, |i| {
            if motion[i] == BallMotion::Free {
                (f[i].0 + mass[i].0 * g).length()
            } else {
                0.0
            }
        });
        free = motion.iter().filter(|x| **x == BallMotion::Free).count();
        m.kinetic_energy = sum_by_index(n, |i| {
            0.5 * mass[i].0 * v[i].0.length_squared() + 0.5 * inertia[i].0 * w[i].0.length_squared()
        });
    }
    let mut contacts =
        world.query_filtered::<(&ContactState, &ContactReading, &ContactForce), With<Contact>>();
    let mut sum_contact = 0.0;
    if let Some((s, r, f)) = contacts
        .contiguous_iter(world)
        .ok()
        .and_then(|c| single_chunk(c, "contacts"))
    {
        sum_contact = sum_by_index(s.len(), |i| f[i].0.length());
        for (st, reading) in s.iter().zip(r) {
            if reading.overlap >= 0.0 || st.has(flags::BONDED) {
                m.active_contacts += 1;
            }
            m.bonded_contacts += st.has(flags::BONDED) as usize;
            m.yielded_contacts += st.has(flags::YIELDED) as usize;
            m.broken_bonds += st.has(flags::BROKEN) as usize;
        }
    }
    m.mean_contact_force = if m.active_contacts > 0 {
        sum_contact / m.active_contacts as f64
    } else {
        0.0
    };
    m.unbalanced_force_ratio = if free > 0 && m.mean_contact_force > 0.0 {
        (sum_unbalanced / free as f64) / m.mean_contact_force
    } else if free > 0 && sum_unbalanced > 0.0 {
        f64::INFINITY
    } else {
        0.0
    };
    m
}

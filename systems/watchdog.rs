//! The watchdog: a run that goes unstable stops with a diagnosis instead of writing NaNs.
//!
//! Non-finite positions are caught by the integrator as they appear. This plugin watches
//! energy: with no work input (no moving wall, no gravity, no driven ball, no growing radii),
//! kinetic plus elastic energy cannot grow. Sampled with leapfrog's staggered velocities it
//! oscillates by up to ~(omega dt)^2, so the test is against the largest energy seen since the
//! work input stopped: more than `1 + tolerance` times it is an instability (which grows
//! exponentially and passes any such bound within a few measurements). The run then stops,
//! naming the ball with the most kinetic energy and suggesting a smaller time step. A plugin
//! that does work the watchdog cannot see says so with [`ExternalWork`].

use bevy_ecs::prelude::*;

use super::packing::RadiusGrowth;
use super::statistics::{MeasureEvery, Measurements};
use crate::components::*;
use crate::resources::{Gravity, Health, SimClock, TimeStep};
use crate::simulation::{Plugin, Simulation, StepSystems};

/// What the watchdog remembers between measurements.
#[derive(
    Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize,
)]
pub struct EnergyWatch {
    /// Largest total energy measured since the work input stopped, J.
    pub last_total: Option<f64>,
    /// Relative growth that stops the run.
    pub tolerance: f64,
}

/// Work done on the balls by a user's system that the watchdog cannot see (a force added
/// to `Force`, a velocity set on a free ball, a ball spawned into an overlap): while it is
/// `true`, energy may grow and the watchdog does not stop the run. Insert it from the
/// plugin that does the work; the built-in inputs (gravity, moving walls, driven balls,
/// growing radii) are seen without it.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExternalWork(pub bool);

/// Adds the energy watchdog (after the measurements of the `Statistics` set). `DemPlugins`
/// adds it with tolerance 1; a second `WatchdogPlugin` is ignored, as any plugin added twice,
/// so change the tolerance through [`EnergyWatch`] (`f64::INFINITY` turns the check off).
pub struct WatchdogPlugin {
    /// Relative energy growth between measurements that counts as unstable.
    pub tolerance: f64,
}

impl Plugin for WatchdogPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.insert_resource(EnergyWatch {
            last_total: None,
            tolerance: self.tolerance,
        });
        sim.world.init_resource::<ExternalWork>();
        sim.add_systems(
            StepSystems::Statistics,
            watch_energy.after(super::statistics::measure_system),
        );
    }
    fn name(&self) -> &'static str {
        "watchdog"
    }
}

/// Whether anything does work on the balls now.
pub fn work_input(world: &mut World) -> bool {
    if world.resource::<Gravity>().0 != glam::DVec3::ZERO
        || world.get_resource::<ExternalWork>().is_some_and(|w| w.0)
    {
        return true;
    }
    if world
        .get_resource::<RadiusGrowth>()
        .is_some_and(|g| !g.done())
    {
        return true;
    }
    let mut walls = world.query_filtered::<&WallVelocity, With<Wall>>();
    if walls.iter(world).any(|v| v.0 != glam::DVec3::ZERO) {
        return true;
    }
    let mut balls = world.query_filtered::<(&BallMotion, &Velocity), With<Ball>>();
    balls
        .iter(world)
        .any(|(m, v)| *m == BallMotion::Prescribed && v.0 != glam::DVec3::ZERO)
}

/// Energy stored in the contact springs, J.
pub fn elastic_energy(world: &mut World) -> f64 {
    let mut q =
        world.query_filtered::<(&ContactStiffness, &ContactReading, &ShearForce), With<Contact>>();
    q.iter(world)
        .map(|(k, r, fs)| {
            let n = if k.kn > 0.0 {
                0.5 * r.normal_force * r.normal_force / k.kn
            } else {
                0.0
            };
            let s = if k.ks > 0.0 {
                0.5 * fs.0.length_squared() / k.ks
            } else {
                0.0
            };
            n + s
        })
        .sum()
}

fn watch_energy(world: &mut World) {
    let step = world.resource::<SimClock>().step;
    let every = world.resource::<MeasureEvery>().0;
    if !step.is_multiple_of(every) {
        return;
    }
    if work_input(world) {
        world.resource_mut::<EnergyWatch>().last_total = None;
        return;
    }
    let kinetic = world.resource::<Measurements>().kinetic_energy;
    let total = kinetic + elastic_energy(world);
    let watch = *world.resource::<EnergyWatch>();
    if let Some(last) = watch.last_total
        && total > last * (1.0 + watch.tolerance) + f64::MIN_POSITIVE
        && total.is_finite()
    {
        let mut q = world.query_filtered::<(&BallId, &Mass, &Velocity), With<Ball>>();
        let worst = q
            .iter(world)
            .map(|(id, m, v)| (id.0, 0.5 * m.0 * v.0.length_squared()))
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        let ts = *world.resource::<TimeStep>();
        world.resource_mut::<Health>().fail(
            step,
            format!(
                "the energy grew from at most {last:.6e} J to {total:.6e} J with no work input; ball {} carries the most kinetic energy ({:.3e} J)",
                worst.0, worst.1
            ),
            format!(
                "the time step is {:.3e} s (critical {:.3e} s); try {:.3e} s",
                ts.dt,
                ts.critical,
                0.5 * ts.dt
            ),
        );
    }
    world.resource_mut::<EnergyWatch>().last_total =
        Some(watch.last_total.map_or(total, |l| l.max(total)));
}

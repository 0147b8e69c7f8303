//! Stress-controlled platen (spec Section 7, cyclic loading): a servo sets a wall's velocity
//! every step so that the specimen's axial stress follows a target function of time.
//!
//! The measured stress is the spec's axial stress, the mean of the two platens' forces over
//! the area, when the driven wall is a platen of the specimen (as a scenario requires), and
//! the driven wall's own stress otherwise. The far platen feels a move of the driven one
//! only after the sample has carried it, so the immediate response is half the own wall's;
//! the quasi-static response, which sets the lag behind a moving target, is the same.
//!
//! The rule is PFC's servo: `v = G (sigma_target - sigma_measured)` along the wall normal
//! (the normal points into the sample, so a stress below target moves the wall toward it),
//! with `G = gain * A / (k_wall * dt)`, `k_wall` the sum of the normal stiffnesses of the
//! touching contacts on the wall and `A` the loaded area. One step at speed `v` then changes
//! the wall stress by about `gain` times the error: a gain below 1 closes the gap without
//! overshoot on an elastic sample and more slowly on a yielding one (whose tangent stiffness
//! is below `k_wall`). The speed is capped at `max_speed` (also used when no contact touches
//! the wall). The servo runs in [`StepSystems::Loading`], after the wall forces of the step
//! are accumulated and before the walls move.

use bevy_ecs::prelude::*;
use glam::DVec3;

use crate::components::*;
use crate::resources::{SimClock, TimeStep};
use crate::simulation::{Plugin, Simulation, StepSystems};
use crate::systems::broadphase::ContactAdjacency;
use crate::systems::loading;
use crate::table::single_chunk;

/// The stress a servo aims at as a function of time, Pa (compression positive).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum StressTarget {
    /// A fixed stress.
    Constant(f64),
    /// `mean + amplitude * cos(2 pi (t - t0) / period)`: starts at its maximum at `t0`.
    Cosine {
        /// Mean stress, Pa.
        mean: f64,
        /// Half the peak-to-peak range, Pa.
        amplitude: f64,
        /// Period, s.
        period: f64,
        /// Time of the first maximum, s.
        t0: f64,
    },
}

impl StressTarget {
    /// The target stress at time `t`, Pa.
    pub fn at(&self, t: f64) -> f64 {
        match *self {
            StressTarget::Constant(s) => s,
            StressTarget::Cosine {
                mean,
                amplitude,
                period,
                t0,
            } => mean + amplitude * (std::f64::consts::TAU * (t - t0) / period).cos(),
        }
    }

    /// The cosine from a maximum `s_max` and minimum `s_min`, starting at its maximum at `t0`.
    pub fn cosine(s_max: f64, s_min: f64, period: f64, t0: f64) -> Self {
        StressTarget::Cosine {
            mean: 0.5 * (s_max + s_min),
            amplitude: 0.5 * (s_max - s_min),
            period,
            t0,
        }
    }

    /// Cycles completed since `t0` at time `t` (None for a constant target).
    pub fn cycles_at(&self, t: f64) -> Option<f64> {
        match *self {
            StressTarget::Constant(_) => None,
            StressTarget::Cosine { period, t0, .. } => Some((t - t0) / period),
        }
    }
}

/// The servo's settings and its last reading; present while a stage drives a wall by stress.
#[derive(Resource, Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ServoControl {
    /// The wall driven.
    pub wall: WallId,
    /// What its stress should be.
    pub target: StressTarget,
    /// Fraction of the stress error closed per step on an elastic sample, (0, 1).
    pub gain: f64,
    /// Largest wall speed, m/s.
    pub max_speed: f64,
    /// Area the wall force is divided by, m^2.
    pub area: f64,
    /// Whether the servo drives the wall (off between servo stages).
    pub active: bool,
    /// The target used in the last step, Pa (NaN before the first).
    pub last_target: f64,
    /// The stress measured in the last step, Pa (the specimen's axial stress).
    pub last_measured: f64,
    /// The wall speed set in the last step along the normal, m/s.
    pub last_speed: f64,
    /// Summed normal stiffness of the touching contacts on the wall in the last step, N/m.
    pub last_stiffness: f64,
}

impl ServoControl {
    /// An active servo on `wall`, with nothing measured yet.
    pub fn new(wall: WallId, target: StressTarget, gain: f64, max_speed: f64, area: f64) -> Self {
        Self {
            wall,
            target,
            gain,
            max_speed,
            area,
            active: true,
            last_target: f64::NAN,
            last_measured: f64::NAN,
            last_speed: 0.0,
            last_stiffness: 0.0,
        }
    }
}

/// Adds the servo system (idle until a [`ServoControl`] is inserted and active).
pub struct ServoPlugin;

impl Plugin for ServoPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.add_systems(StepSystems::Loading, servo_walls.run_if(servo_active));
    }
    fn name(&self) -> &'static str {
        "servo"
    }
}

fn servo_active(servo: Option<Res<ServoControl>>) -> bool {
    servo.is_some_and(|s| s.active)
}

/// The servo velocity along the wall normal, m/s: `gain * A / (k dt) * (target - measured)`
/// capped at `max_speed`; the cap alone when `k dt` is zero, toward the error's sign (none
/// when the error is zero: `signum` would call that +1).
pub fn servo_speed(
    gain: f64,
    area: f64,
    stiffness: f64,
    dt: f64,
    target: f64,
    measured: f64,
    max_speed: f64,
) -> f64 {
    let error = target - measured;
    let v = if stiffness > 0.0 && dt > 0.0 {
        gain * area / (stiffness * dt) * error
    } else if error == 0.0 {
        0.0
    } else {
        max_speed * error.signum()
    };
    if v.is_finite() {
        v.clamp(-max_speed, max_speed)
    } else {
        0.0
    }
}

/// Sets the driven wall's velocity from its stress error (set `Loading`).
pub fn servo_walls(
    mut servo: ResMut<ServoControl>,
    mut walls: Query<(&WallId, &WallPlane, &WallForce, &mut WallVelocity), With<Wall>>,
    contacts: Query<(&ContactStiffness, &ContactReading), With<Contact>>,
    adjacency: Res<ContactAdjacency>,
    clock: Res<SimClock>,
    time_step: Res<TimeStep>,
    specimen: Option<Res<loading::Specimen>>,
) {
    // the specimen's other platen, whose force the axial stress averages with the driven one's
    let far = specimen.and_then(|sp| match servo.wall {
        w if w == sp.top => Some(sp.bottom),
        w if w == sp.bottom => Some(sp.top),
        _ => None,
    });
    let far_load = far.and_then(|id| {
        walls
            .iter()
            .find(|(w, ..)| **w == id)
            .map(|(_, plane, force, _)| loading::platen_load(plane, force))
    });
    let Some((_, plane, force, mut velocity)) =
        walls.iter_mut().find(|(id, ..)| **id == servo.wall)
    else {
        return;
    };
    let mut stiffness = 0.0;
    if let Some(rows) = adjacency.wall_contacts.get(servo.wall.0 as usize)
        && let Some((k, reading)) = contacts
            .contiguous_iter()
            .ok()
            .and_then(|c| single_chunk(c, "contacts"))
    {
        // row order: the same sum on any thread count
        for &r in rows {
            let r = r as usize;
            if r < k.len() && reading[r].overlap > 0.0 {
                stiffness += k[r].kn;
            }
        }
    }
    let own = loading::platen_load(plane, force);
    let measured = match far_load {
        Some(f) => loading::axial_stress(own, f, servo.area),
        None => own / servo.area,
    };
    let target = servo.target.at(clock.time);
    let speed = servo_speed(
        servo.gain,
        servo.area,
        stiffness,
        time_step.dt,
        target,
        measured,
        servo.max_speed,
    );
    velocity.0 = plane.normal * speed;
    servo.last_target = target;
    servo.last_measured = measured;
    servo.last_speed = speed;
    servo.last_stiffness = stiffness;
}

/// Starts driving `wall` (by name): inserts an active [`ServoControl`]. The error is a message.
pub fn start_servo(
    world: &mut World,
    wall: &str,
    target: StressTarget,
    gain: f64,
    max_speed: f64,
    area: f64,
) -> Result<(), String> {
    let mut q = world.query_filtered::<(&WallId, &WallName), With<Wall>>();
    let id = q
        .iter(world)
        .find(|(_, n)| n.0 == wall)
        .map(|(id, _)| *id)
        .ok_or_else(|| format!("no wall named `{wall}`"))?;
    world.insert_resource(ServoControl::new(id, target, gain, max_speed, area));
    Ok(())
}

/// Starts the servo a stage describes, its cosine starting now; `"current"` stresses are the
/// specimen stress of the last step. The error is a message.
pub fn start_from_entry(world: &mut World, e: &crate::scenario::ServoEntry) -> Result<(), String> {
    use crate::scenario::{ServoTargetKind, StressEntry};
    let Some(area) = world.get_resource::<loading::Specimen>().map(|s| s.area) else {
        return Err("no specimen is defined: add `specimen = { top, bottom, area }`".into());
    };
    let current = loading::read_specimen(world).map(|r| r.stress);
    let value = |v: &Option<StressEntry>| -> Result<f64, String> {
        match v {
            Some(StressEntry::Pa(x)) => Ok(*x),
            Some(StressEntry::Keyword(_)) => current
                .ok_or_else(|| "the specimen's platens are gone: no current stress".to_string()),
            None => Err("missing target stress".into()),
        }
    };
    let t0 = world.resource::<SimClock>().time;
    let target = match e.target {
        ServoTargetKind::Constant => StressTarget::Constant(value(&e.stress)?),
        ServoTargetKind::Cosine => {
            let s_max = value(&e.s_max)?;
            let period = e.period.ok_or("missing period")?;
            StressTarget::cosine(s_max, s_max * e.s_min_ratio.unwrap_or(0.5), period, t0)
        }
    };
    start_servo(world, &e.wall, target, e.gain, e.max_speed, area)
}

/// Stops the servo (if any) and halts the wall it drove, so a later stage starts from rest.
pub fn stop_servo(world: &mut World) {
    let Some(mut servo) = world.get_resource_mut::<ServoControl>() else {
        return;
    };
    if !servo.active {
        return;
    }
    servo.active = false;
    let wall = servo.wall;
    let mut q = world.query_filtered::<(&WallId, &mut WallVelocity), With<Wall>>();
    for (id, mut v) in q.iter_mut(world) {
        if *id == wall {
            v.0 = DVec3::ZERO;
        }
    }
}

/// The target stress of the last servo step, Pa; NaN when no servo is active.
pub fn current_target(world: &World) -> f64 {
    world
        .get_resource::<ServoControl>()
        .filter(|s| s.active)
        .map_or(f64::NAN, |s| s.last_target)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_starts_at_its_maximum_and_reaches_the_minimum_half_way() {
        let t = StressTarget::cosine(8.0e6, 4.0e6, 2.0e-3, 1.0e-3);
        assert!((t.at(1.0e-3) - 8.0e6).abs() < 1e-6);
        assert!((t.at(2.0e-3) - 4.0e6).abs() < 1e-6);
        assert!((t.at(3.0e-3) - 8.0e6).abs() < 1e-6);
        assert!((t.cycles_at(5.0e-3).unwrap() - 2.0).abs() < 1e-12);
        assert_eq!(StressTarget::Constant(1.0).cycles_at(1.0), None);
    }

    #[test]
    fn speed_closes_the_gain_fraction_and_is_capped() {
        // k v dt / A = gain * error
        let (gain, area, k, dt) = (0.5, 1e-4, 1e6, 1e-7);
        let v = servo_speed(gain, area, k, dt, 2.0e6, 1.0e6, 1e9);
        assert!((k * v * dt / area - 0.5e6).abs() < 1e-6);
        // below target: positive (along the normal, toward the sample)
        assert!(v > 0.0);
        assert_eq!(servo_speed(gain, area, k, dt, 2.0e6, 1.0e6, 0.1), 0.1);
        assert_eq!(servo_speed(gain, area, k, dt, 0.0, 1.0e6, 0.1), -0.1);
        // no contact on the wall: approach at the cap
        assert_eq!(servo_speed(gain, area, 0.0, dt, 1.0, 0.0, 0.2), 0.2);
        // no contact and no error: the wall stays
        assert_eq!(servo_speed(gain, area, 0.0, dt, 0.0, 0.0, 0.2), 0.0);
        assert_eq!(servo_speed(gain, area, k, dt, f64::NAN, 0.0, 0.2), 0.0);
    }
}

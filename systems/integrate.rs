//! Central-difference (leapfrog) integration with local non-viscous damping (spec Section 5):
//! `v(t+dt/2) = v(t-dt/2) + (F + F_d)/m dt`, `x(t+dt) = x(t) + v(t+dt/2) dt`, with
//! `F_d = -alpha |F| sign(v)` per component. Rotation is a separate system, scheduled only
//! when the scene has rotation.

use bevy_ecs::prelude::*;
use glam::DVec3;
use rayon::prelude::*;

use crate::components::*;
use crate::parallel::ROWS_PER_TASK;
use crate::resources::{BallTravel, Gravity, Health, LocalDamping, SimClock, TimeStep};
use crate::table::single_chunk;

#[inline(always)]
fn damped(f: DVec3, v: DVec3, alpha: f64) -> DVec3 {
    if alpha == 0.0 {
        return f;
    }
    let sign = |x: f64| {
        if x > 0.0 {
            1.0
        } else if x < 0.0 {
            -1.0
        } else {
            0.0
        }
    };
    DVec3::new(
        f.x - alpha * f.x.abs() * sign(v.x),
        f.y - alpha * f.y.abs() * sign(v.y),
        f.z - alpha * f.z.abs() * sign(v.z),
    )
}

/// Whether a ball's position and velocity are finite, without the six branches of
/// `DVec3::is_finite`'s short-circuits.
#[inline(always)]
fn all_finite(p: DVec3, v: DVec3) -> bool {
    p.x.is_finite()
        & p.y.is_finite()
        & p.z.is_finite()
        & v.x.is_finite()
        & v.y.is_finite()
        & v.z.is_finite()
}

/// Moves the balls (set `Integrate`); a non-finite result stops the run with a diagnosis.
#[allow(clippy::type_complexity)]
pub fn integrate_translation(
    mut balls: Query<
        (
            &BallId,
            &mut Position,
            &mut Velocity,
            &Force,
            &Mass,
            &BallMotion,
        ),
        With<Ball>,
    >,
    time_step: Res<TimeStep>,
    gravity: Res<Gravity>,
    damping: Res<LocalDamping>,
    clock: Res<SimClock>,
    mut health: ResMut<Health>,
    travel: Option<ResMut<BallTravel>>,
) {
    let Ok(chunks) = balls.contiguous_iter_mut() else {
        return;
    };
    let Some((ids, mut pos, mut vel, force, mass, motion)) = single_chunk(chunks, "balls") else {
        return;
    };
    let dt = time_step.dt;
    let g = gravity.0;
    let alpha = damping.0;
    // the first bad row, and the largest squared move (max: exact, so the grouping cannot
    // change it)
    let (bad, largest): (Option<usize>, f64) = (
        pos.bypass_change_detection().par_chunks_mut(ROWS_PER_TASK),
        vel.bypass_change_detection().par_chunks_mut(ROWS_PER_TASK),
        force.par_chunks(ROWS_PER_TASK),
        mass.par_chunks(ROWS_PER_TASK),
        motion.par_chunks(ROWS_PER_TASK),
    )
        .into_par_iter()
        .enumerate()
        .map(|(c, (p, v, f, m, motion))| {
            // no branch per ball for the check: all finite is the rule, the search the exception
            let mut finite = true;
            let mut largest = 0.0_f64;
            for k in 0..p.len() {
                if motion[k] == BallMotion::Free {
                    let total = f[k].0 + m[k].0 * g;
                    v[k].0 += damped(total, v[k].0, alpha) * (dt / m[k].0);
                }
                let step = v[k].0 * dt;
                p[k].0 += step;
                largest = largest.max(step.length_squared());
                finite &= all_finite(p[k].0, v[k].0);
            }
            if finite {
                return (None, largest);
            }
            let bad = (0..p.len())
                .find(|&k| !all_finite(p[k].0, v[k].0))
                .map(|k| c * ROWS_PER_TASK + k);
            (bad, largest)
        })
        .reduce(
            || (None, 0.0),
            |(x, lx), (y, ly)| (earliest(x, y), lx.max(ly)),
        );
    if let Some(mut travel) = travel {
        travel.since_taken += largest.sqrt();
        travel.steps += 1;
    }
    if let Some(row) = bad {
        health.fail(
            clock.step,
            format!(
                "ball {} has a non-finite position or velocity (force {:?})",
                ids[row].0, force[row].0
            ),
            format!(
                "the time step was {:.3e} s against a critical {:.3e} s; try a smaller safety factor",
                dt, time_step.critical
            ),
        );
    }
}

/// The first of two tasks' first bad rows: the same row whatever the tasks' grouping.
fn earliest(x: Option<usize>, y: Option<usize>) -> Option<usize> {
    match (x, y) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Spins the balls (set `Integrate`), with local damping on the torque; a spin that is not
/// finite stops the run naming the first such ball, as positions and velocities do.
#[allow(clippy::type_complexity)]
pub fn integrate_rotation(
    mut balls: Query<
        (
            &BallId,
            &mut AngularVelocity,
            &Torque,
            &MomentOfInertia,
            &BallMotion,
        ),
        With<Ball>,
    >,
    time_step: Res<TimeStep>,
    damping: Res<LocalDamping>,
    clock: Res<SimClock>,
    mut health: ResMut<Health>,
) {
    let Ok(chunks) = balls.contiguous_iter_mut() else {
        return;
    };
    let Some((ids, mut w, torque, inertia, motion)) = single_chunk(chunks, "balls") else {
        return;
    };
    let dt = time_step.dt;
    let alpha = damping.0;
    let bad = (
        w.bypass_change_detection().par_chunks_mut(ROWS_PER_TASK),
        torque.par_chunks(ROWS_PER_TASK),
        inertia.par_chunks(ROWS_PER_TASK),
        motion.par_chunks(ROWS_PER_TASK),
    )
        .into_par_iter()
        .enumerate()
        .map(|(c, (w, t, i, motion))| {
            // one flag a task, as in `integrate`: the search only when one spin is bad
            let mut finite = true;
            for k in 0..w.len() {
                if motion[k] == BallMotion::Free {
                    w[k].0 += damped(t[k].0, w[k].0, alpha) * (dt / i[k].0);
                }
                finite &= w[k].0.is_finite();
            }
            if finite {
                return None;
            }
            (0..w.len())
                .find(|&k| !w[k].0.is_finite())
                .map(|k| c * ROWS_PER_TASK + k)
        })
        .reduce(|| None, earliest);
    if let Some(row) = bad {
        health.fail(
            clock.step,
            format!(
                "ball {} has a non-finite spin (torque {:?}, moment of inertia {:.3e} kg m^2)",
                ids[row].0, torque[row].0, inertia[row].0
            ),
            format!(
                "the time step was {:.3e} s against a critical {:.3e} s; a ball this small or light for its stiffness needs a smaller step or a larger radius",
                dt, time_step.critical
            ),
        );
    }
}

/// Moves walls with their velocity (set `Integrate`); a wall whose position stops being
/// finite stops the run, naming it.
pub fn move_walls(
    mut walls: Query<(&mut WallPlane, &WallVelocity, Option<&WallName>), With<Wall>>,
    time_step: Res<TimeStep>,
    clock: Res<SimClock>,
    mut health: ResMut<Health>,
) {
    for (mut plane, v, name) in walls.iter_mut() {
        if v.0 != DVec3::ZERO {
            plane.point += v.0 * time_step.dt;
            if !plane.point.is_finite() {
                health.fail(
                    clock.step,
                    format!(
                        "wall `{}` has a non-finite position (velocity {:?} m/s)",
                        name.map_or("(unnamed)", |n| n.0.as_str()),
                        v.0
                    ),
                    "give the wall a finite velocity of moderate size".into(),
                );
            }
        }
    }
}

/// Advances simulated time (last in set `Integrate`).
pub fn advance_clock(mut clock: ResMut<SimClock>, time_step: Res<TimeStep>) {
    clock.step += 1;
    clock.time += time_step.dt;
}

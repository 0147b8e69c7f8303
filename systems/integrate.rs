//! Central-difference (leapfrog) integration with local non-viscous damping (spec Section 5):
//! `v(t+dt/2) = v(t-dt/2) + (F + F_d)/m dt`, `x(t+dt) = x(t) + v(t+dt/2) dt`, with
//! `F_d = -alpha |F| sign(v)` per component. Rotation is a separate system, scheduled only
//! when the scene has rotation.

use bevy_ecs::prelude::*;
use glam::DVec3;

use super::broadphase::ContactAdjacency;
#[cfg(test)]
#[cfg(target_arch = "x86_64")]
use super::lanes::avx2;
use super::lanes::{LANES, LaneMask, LaneWork, Lanes, Vec3s, each};
use crate::components::*;
use crate::parallel::map_reduce_parts;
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
/// What a step does to every ball besides its columns.
#[derive(Clone, Copy)]
struct Kick {
    /// Time step, s.
    dt: f64,
    /// Gravity (translation only).
    g: DVec3,
    /// Local damping coefficient.
    alpha: f64,
}

/// One ball's leapfrog step: its velocity from its force (if it is free), then its centre;
/// the squared move.
#[inline(always)]
fn translate(p: &mut DVec3, v: &mut DVec3, f: DVec3, m: f64, free: bool, k: Kick) -> f64 {
    if free {
        let total = f + m * k.g;
        *v += damped(total, *v, k.alpha) * (k.dt / m);
    }
    let step = *v * k.dt;
    *p += step;
    step.length_squared()
}

/// [`damped`] on lanes, operation for operation: the same bits.
///
/// No closures here: a closure is a function of its own, compiled without the AVX2 of the
/// function it is called from, and where the compiler kept it out of line each lane
/// operation in it became a call. That made the paper scene's integration, the one with
/// local damping, 5x slower than one ball at a time (docs/performance.md, "Twenty-sixth
/// session").
#[inline(always)]
fn damped_lanes<L: Lanes>(f: Vec3s<L>, v: Vec3s<L>, alpha: f64) -> Vec3s<L> {
    let alpha = L::splat(alpha);
    Vec3s {
        x: damped_lane(f.x, v.x, alpha),
        y: damped_lane(f.y, v.y, alpha),
        z: damped_lane(f.z, v.z, alpha),
    }
}

/// One component of [`damped_lanes`].
#[inline(always)]
fn damped_lane<L: Lanes>(f: L, v: L, alpha: L) -> L {
    f - alpha * f.abs() * sign_lanes(v)
}

/// `damped`'s sign of each lane: 1, -1, or 0 (for zeros and NaN).
#[inline(always)]
fn sign_lanes<L: Lanes>(x: L) -> L {
    let zero = L::splat(0.0);
    x.gt(zero)
        .select(L::splat(1.0), zero.gt(x).select(L::splat(-1.0), zero))
}

/// Where each of four balls is free.
#[inline(always)]
fn free_lanes<L: Lanes>(motion: &[BallMotion]) -> L::Mask {
    let free = |l: usize| (motion[l] == BallMotion::Free) as u8 as f64;
    L::from_fn(free).ne(L::splat(0.0))
}

/// One task's balls moved ([`integrate_translation`]), four at a time on lanes
/// ([`LaneWork`]) where the processor has AVX2, one at a time elsewhere and for the last few:
/// the same bits, each operation the IEEE operation of [`translate`]. One ball at a time it
/// took 102 instructions a ball-step in the peer scene, on lanes 37 (and the spins 48 and 18;
/// callgrind, docs/performance.md, "Twenty-fifth session"): glam's 3-vectors do not fill
/// vector registers, four balls' components do.
struct Translation<'a> {
    p: &'a mut [Position],
    v: &'a mut [Velocity],
    f: &'a [Force],
    m: &'a [Mass],
    motion: &'a [BallMotion],
    kick: Kick,
}

impl LaneWork for Translation<'_> {
    type Output = (bool, f64);
    /// One ball at a time ([`translate`]).
    fn one_at_a_time(self) -> (bool, f64) {
        let Self {
            p,
            v,
            f,
            m,
            motion,
            kick,
        } = self;
        // no branch per ball for the check: all finite is the rule, the search the exception
        let (mut finite, mut largest) = (true, 0.0_f64);
        for ((((p, v), f), m), motion) in p.iter_mut().zip(v).zip(f).zip(m).zip(motion) {
            let free = *motion == BallMotion::Free;
            largest = largest.max(translate(&mut p.0, &mut v.0, f.0, m.0, free, kick));
            finite &= all_finite(p.0, v.0);
        }
        (finite, largest)
    }
    #[inline(always)]
    fn run<L: Lanes>(self) -> (bool, f64) {
        let Self {
            p,
            v,
            f,
            m,
            motion,
            kick,
        } = self;
        let n = p.len();
        assert!(
            v.len() == n && f.len() == n && m.len() == n && motion.len() == n,
            "a task's ball columns have one length"
        );
        let g = Vec3s {
            x: L::splat(kick.g.x),
            y: L::splat(kick.g.y),
            z: L::splat(kick.g.z),
        };
        let dt = L::splat(kick.dt);
        let (mut finite, mut largest) = (true, 0.0_f64);
        let mut ps = p.chunks_exact_mut(LANES);
        let mut vs = v.chunks_exact_mut(LANES);
        let fours = ps.by_ref().zip(vs.by_ref()).zip(f.chunks_exact(LANES));
        for (((p, v), f), (m, motion)) in
            fours.zip(m.chunks_exact(LANES).zip(motion.chunks_exact(LANES)))
        {
            let ([p0, p1, p2, p3], [v0, v1, v2, v3]) = (p, v) else {
                unreachable!("chunks of four")
            };
            let pos = L::gather3([&p0.0, &p1.0, &p2.0, &p3.0]);
            let vel = L::gather3([&v0.0, &v1.0, &v2.0, &v3.0]);
            let force = L::gather3(each([&f[0], &f[1], &f[2], &f[3]], |f| &f.0));
            let mass = L::from_fn(|l| m[l].0);
            // `f + m g`, `damped(..) * (dt / m)`: a lane's scalar times each component, as
            // `f64 * DVec3` and `DVec3 * f64` take it
            let total = force + g.scaled(mass);
            let kicked = match kick.alpha == 0.0 {
                true => total,
                false => damped_lanes(total, vel, kick.alpha),
            };
            let vel = free_lanes::<L>(motion).select3(vel + kicked.scaled(dt / mass), vel);
            let step = vel.scaled(dt);
            let pos = pos + step;
            largest = step
                .length_squared()
                .to_array()
                .into_iter()
                .fold(largest, f64::max);
            // no closure over lanes ([`damped_lanes`] says why)
            let all = pos.x.is_finite().and(pos.y.is_finite());
            let all = all.and(pos.z.is_finite()).and(vel.x.is_finite());
            let all = all.and(vel.y.is_finite()).and(vel.z.is_finite());
            finite &= all.bits() == (1 << LANES) - 1;
            L::scatter3(pos, [&mut p0.0, &mut p1.0, &mut p2.0, &mut p3.0]);
            L::scatter3(vel, [&mut v0.0, &mut v1.0, &mut v2.0, &mut v3.0]);
        }
        let rest = n - n % LANES;
        let tail = Translation {
            p: ps.into_remainder(),
            v: vs.into_remainder(),
            f: &f[rest..],
            m: &m[rest..],
            motion: &motion[rest..],
            kick,
        };
        let (tail_finite, tail_largest) = tail.one_at_a_time();
        (finite & tail_finite, largest.max(tail_largest))
    }
}

/// One task's spins ([`integrate_rotation`]), four at a time on lanes where the processor
/// has AVX2, as [`Translation`]; whether every spin is finite.
struct Rotation<'a> {
    w: &'a mut [AngularVelocity],
    t: &'a [Torque],
    i: &'a [MomentOfInertia],
    motion: &'a [BallMotion],
    kick: Kick,
}

impl LaneWork for Rotation<'_> {
    type Output = bool;
    /// One ball at a time.
    fn one_at_a_time(self) -> bool {
        let Self {
            w,
            t,
            i,
            motion,
            kick,
        } = self;
        let mut finite = true;
        for (((w, t), i), motion) in w.iter_mut().zip(t).zip(i).zip(motion) {
            if *motion == BallMotion::Free {
                w.0 += damped(t.0, w.0, kick.alpha) * (kick.dt / i.0);
            }
            finite &= w.0.is_finite();
        }
        finite
    }
    #[inline(always)]
    fn run<L: Lanes>(self) -> bool {
        let Self {
            w,
            t,
            i,
            motion,
            kick,
        } = self;
        let n = w.len();
        assert!(
            t.len() == n && i.len() == n && motion.len() == n,
            "a task's ball columns have one length"
        );
        let dt = L::splat(kick.dt);
        let mut finite = true;
        let mut ws = w.chunks_exact_mut(LANES);
        let fours = ws.by_ref().zip(t.chunks_exact(LANES));
        for ((w, t), (i, motion)) in
            fours.zip(i.chunks_exact(LANES).zip(motion.chunks_exact(LANES)))
        {
            let [w0, w1, w2, w3] = w else {
                unreachable!("chunks of four")
            };
            let spin = L::gather3([&w0.0, &w1.0, &w2.0, &w3.0]);
            let torque = L::gather3(each([&t[0], &t[1], &t[2], &t[3]], |t| &t.0));
            let inertia = L::from_fn(|l| i[l].0);
            let kicked = match kick.alpha == 0.0 {
                true => torque,
                false => damped_lanes(torque, spin, kick.alpha),
            };
            let spin = free_lanes::<L>(motion).select3(spin + kicked.scaled(dt / inertia), spin);
            let all = spin.x.is_finite().and(spin.y.is_finite());
            finite &= all.and(spin.z.is_finite()).bits() == (1 << LANES) - 1;
            L::scatter3(spin, [&mut w0.0, &mut w1.0, &mut w2.0, &mut w3.0]);
        }
        let rest = n - n % LANES;
        let tail = Rotation {
            w: ws.into_remainder(),
            t: &t[rest..],
            i: &i[rest..],
            motion: &motion[rest..],
            kick,
        };
        finite & tail.one_at_a_time()
    }
}

/// Moves the balls (set `Integrate`): the leapfrog with local damping; a position or speed
/// that is not finite stops the run naming the first such ball. A system's parameters are
/// what it reads, hence their number.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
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
    adjacency: Option<Res<ContactAdjacency>>,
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
    // change it); tasks cut where the kernel's runs are, so each run's balls stay on its
    // thread
    let (parts, start) = ContactAdjacency::ball_parts(adjacency.as_deref(), ids.len());
    let rows = (
        pos.bypass_change_detection(),
        vel.bypass_change_detection(),
        force,
        mass,
        motion,
    );
    let (bad, largest): (Option<usize>, f64) = map_reduce_parts(
        parts,
        &start,
        rows,
        &|first, (p, v, f, m, motion): (&mut [Position], &mut [Velocity], _, _, _)| {
            let kick = Kick { dt, g, alpha };
            let (finite, largest) = Translation {
                p: &mut *p,
                v: &mut *v,
                f,
                m,
                motion,
                kick,
            }
            .on_best_lanes();
            if finite {
                return (None, largest);
            }
            let bad = (0..p.len())
                .find(|&k| !all_finite(p[k].0, v[k].0))
                .map(|k| first + k);
            (bad, largest)
        },
        &|(x, lx), (y, ly)| (earliest(x, y), lx.max(ly)),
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
    adjacency: Option<Res<ContactAdjacency>>,
) {
    let Ok(chunks) = balls.contiguous_iter_mut() else {
        return;
    };
    let Some((ids, mut w, torque, inertia, motion)) = single_chunk(chunks, "balls") else {
        return;
    };
    let dt = time_step.dt;
    let alpha = damping.0;
    let (parts, start) = ContactAdjacency::ball_parts(adjacency.as_deref(), ids.len());
    let rows = (w.bypass_change_detection(), torque, inertia, motion);
    let bad = map_reduce_parts(
        parts,
        &start,
        rows,
        &|first, (w, t, i, motion): (&mut [AngularVelocity], _, _, _)| {
            // one flag a task, as in `integrate`: the search only when one spin is bad
            let kick = Kick {
                dt,
                g: DVec3::ZERO,
                alpha,
            };
            if (Rotation {
                w: &mut *w,
                t,
                i,
                motion,
                kick,
            })
            .on_best_lanes()
            {
                return None;
            }
            (0..w.len())
                .find(|&k| !w[k].0.is_finite())
                .map(|k| first + k)
        },
        &earliest,
    );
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SimRng;
    use crate::systems::lanes::F64s;

    /// The columns of `n` balls: random centres, velocities, forces, masses and spins, some
    /// balls prescribed, some velocity components zero (the damping's sign), and with
    /// `bad` one force and one torque infinite.
    #[derive(Clone)]
    struct Balls {
        p: Vec<Position>,
        v: Vec<Velocity>,
        f: Vec<Force>,
        m: Vec<Mass>,
        w: Vec<AngularVelocity>,
        t: Vec<Torque>,
        i: Vec<MomentOfInertia>,
        motion: Vec<BallMotion>,
    }

    fn balls(n: usize, bad: bool, rng: &mut SimRng) -> Balls {
        let mut v3 = |scale: f64| {
            DVec3::new(
                rng.range(-scale, scale),
                rng.range(-scale, scale),
                rng.range(-scale, scale),
            )
        };
        let mut b = Balls {
            p: (0..n).map(|_| Position(v3(1e-2))).collect(),
            v: (0..n).map(|_| Velocity(v3(0.3))).collect(),
            f: (0..n).map(|_| Force(v3(5.0))).collect(),
            m: (0..n)
                .map(|k| Mass(1e-6 * (1.0 + k as f64 % 7.0)))
                .collect(),
            w: (0..n).map(|_| AngularVelocity(v3(40.0))).collect(),
            t: (0..n).map(|_| Torque(v3(1e-3))).collect(),
            i: (0..n)
                .map(|k| MomentOfInertia(1e-12 * (1.0 + k as f64 % 5.0)))
                .collect(),
            motion: (0..n)
                .map(|k| match k % 5 {
                    3 => BallMotion::Prescribed,
                    _ => BallMotion::Free,
                })
                .collect(),
        };
        for k in (0..n).step_by(3) {
            b.v[k].0.y = 0.0;
            b.w[k].0.x = -0.0;
        }
        if bad && n > 0 {
            // a free ball: a prescribed one ignores its force and torque
            let k = if n / 2 % 5 == 3 { n / 2 - 1 } else { n / 2 };
            b.f[k].0.z = f64::INFINITY;
            b.t[k].0.x = f64::NAN;
        }
        b
    }

    fn bits(v: &[DVec3]) -> Vec<[u64; 3]> {
        v.iter().map(|v| v.to_array().map(f64::to_bits)).collect()
    }

    /// Moves `b` with `how`: 0 one ball at a time, 1 on `F64s`, 2 on AVX2 registers.
    fn step(mut b: Balls, kick: Kick, how: usize) -> (Balls, (bool, f64), bool) {
        let translation = Translation {
            p: &mut b.p,
            v: &mut b.v,
            f: &b.f,
            m: &b.m,
            motion: &b.motion,
            kick,
        };
        let rotation = Rotation {
            w: &mut b.w,
            t: &b.t,
            i: &b.i,
            motion: &b.motion,
            kick,
        };
        let (moved, turned) = match how {
            0 => (translation.one_at_a_time(), rotation.one_at_a_time()),
            1 => (translation.run::<F64s>(), rotation.run::<F64s>()),
            #[cfg(target_arch = "x86_64")]
            _ => {
                let detected = avx2::detect().expect("AVX2");
                (
                    avx2::run(detected, translation),
                    avx2::run(detected, rotation),
                )
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!("AVX2 only on x86-64"),
        };
        (b, moved, turned)
    }

    /// The integrator on lanes gives every ball the bits of one ball at a time, and the same
    /// finite flags and largest move: with and without damping and gravity, prescribed balls
    /// among free ones, task lengths that are and are not a multiple of four, and an infinite
    /// force and a NaN torque.
    #[test]
    fn integration_on_lanes_gives_the_bits_of_one_ball_at_a_time() {
        let mut rng = SimRng::seeded(5);
        let avx2 = cfg!(target_arch = "x86_64") && {
            #[cfg(target_arch = "x86_64")]
            let detected = avx2::detect().is_some();
            #[cfg(not(target_arch = "x86_64"))]
            let detected = false;
            detected
        };
        let mut checked = 0;
        for n in [0, 1, 3, 4, 5, 11, 64, 67] {
            for (alpha, g) in [(0.0, DVec3::ZERO), (0.7, DVec3::new(0.0, 0.0, -9.81))] {
                for bad in [false, true] {
                    let b = balls(n, bad, &mut rng);
                    let kick = Kick { dt: 1e-6, g, alpha };
                    let (one, moved, turned) = step(b.clone(), kick, 0);
                    let hows: &[usize] = if avx2 { &[1, 2] } else { &[1] };
                    for &how in hows {
                        let (lanes, lanes_moved, lanes_turned) = step(b.clone(), kick, how);
                        let case = format!("n {n}, alpha {alpha}, bad {bad}, lanes {how}");
                        let p = |b: &Balls| bits(&b.p.iter().map(|x| x.0).collect::<Vec<_>>());
                        let v = |b: &Balls| bits(&b.v.iter().map(|x| x.0).collect::<Vec<_>>());
                        let w = |b: &Balls| bits(&b.w.iter().map(|x| x.0).collect::<Vec<_>>());
                        assert!(p(&one) == p(&lanes), "{case}: centres");
                        assert!(v(&one) == v(&lanes), "{case}: velocities");
                        assert!(w(&one) == w(&lanes), "{case}: spins");
                        assert_eq!(moved.0, lanes_moved.0, "{case}: finite");
                        assert_eq!(moved.1.to_bits(), lanes_moved.1.to_bits(), "{case}");
                        assert_eq!(turned, lanes_turned, "{case}: spins finite");
                        checked += 1;
                    }
                    assert_eq!(moved.0, !(bad && n > 0), "n {n}, bad {bad}");
                    assert_eq!(turned, !(bad && n > 0), "n {n}, bad {bad}");
                    if n > 3 && !bad {
                        assert!(moved.1 > 0.0);
                        // prescribed balls keep their velocity, free ones do not
                        assert_eq!(one.v[3].0, b.v[3].0);
                        assert_ne!(one.v[0].0, b.v[0].0);
                    }
                }
            }
        }
        assert!(checked >= 32, "{checked}");
    }
}

//! The contact force system: geometry and law for every contact, in parallel over the
//! contact table.
//!
//! Each contact reads its balls' rows directly from the ball columns and writes only its own
//! row, so the result does not depend on the thread count. The kernel is compiled for each
//! combination of shear, rotation and viscous damping, so a scene pays only for what it uses.
//! When the balls are cut into runs over the table, the kernel also does accumulation's pass
//! over each run, block by block in row order: the same sums, with the rows still in cache.

use std::time::Instant;

use bevy_ecs::prelude::*;
use glam::DVec3;
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
use super::super::lanes::avx2;
use super::super::lanes::{F64s, LANES, LaneMask, LaneWork, Lanes, each};
use super::geometry::{self, Kinematics, Separation};
use super::model::{ContactModel, ContactModels};
use super::row_bits::RowBits;
use super::stiffness::PairSize;
use super::{compression_softening_bond, hooke_history, linear, linear_contact_bond, shear};
use crate::components::*;
use crate::parallel::ROWS_PER_TASK;
use crate::resources::{ModelFeatures, TimeStep};
use crate::systems::accumulate::{ForcesScattered, RunSums, add_run_rows, add_run_rows_at};
use crate::systems::broadphase::{BallRun, ContactAdjacency};
use crate::systems::step_timing::RunTiming;
use crate::table::single_chunk;

mod csb_groups;

/// A wall as the kernel needs it, indexed by wall id.
#[derive(Clone, Copy, Debug)]
pub struct WallSnapshot {
    /// Plane.
    pub plane: WallPlane,
    /// Velocity.
    pub velocity: DVec3,
}

/// Read-only views of the ball columns.
pub struct BallColumns<'a> {
    /// Centres.
    pub position: &'a [Position],
    /// Velocities.
    pub velocity: &'a [Velocity],
    /// Spins.
    pub angular_velocity: &'a [AngularVelocity],
    /// Radii.
    pub radius: &'a [Radius],
    /// Masses.
    pub mass: &'a [Mass],
}

/// Mutable views of the contact columns.
pub struct ContactColumns<'a> {
    /// Ends (read only).
    pub ends: &'a [ContactEnds],
    /// Stiffnesses (read only).
    pub stiffness: &'a [ContactStiffness],
    /// Law history (bonds, CSB plastic overlap); untouched by linear contacts.
    pub state: &'a mut [ContactState],
    /// Normal force and overlap of this evaluation.
    pub reading: &'a mut [ContactReading],
    /// Shear history.
    pub shear: &'a mut [ShearForce],
    /// Force output.
    pub force: &'a mut [ContactForce],
    /// Moment output.
    pub moments: &'a mut [ContactMoments],
}

impl<'a> ContactColumns<'a> {
    /// The rows before `mid` and the rows from it.
    fn split_at(self, mid: usize) -> (Self, Self) {
        let (ends_low, ends_high) = self.ends.split_at(mid);
        let (stiffness_low, stiffness_high) = self.stiffness.split_at(mid);
        let (state_low, state_high) = self.state.split_at_mut(mid);
        let (reading_low, reading_high) = self.reading.split_at_mut(mid);
        let (shear_low, shear_high) = self.shear.split_at_mut(mid);
        let (force_low, force_high) = self.force.split_at_mut(mid);
        let (moments_low, moments_high) = self.moments.split_at_mut(mid);
        (
            ContactColumns {
                ends: ends_low,
                stiffness: stiffness_low,
                state: state_low,
                reading: reading_low,
                shear: shear_low,
                force: force_low,
                moments: moments_low,
            },
            ContactColumns {
                ends: ends_high,
                stiffness: stiffness_high,
                state: state_high,
                reading: reading_high,
                shear: shear_high,
                force: force_high,
                moments: moments_high,
            },
        )
    }
}

/// Ball columns the kernel reads.
pub type BallQuery<'w, 's> = Query<
    'w,
    's,
    (
        &'static Position,
        &'static Velocity,
        &'static AngularVelocity,
        &'static Radius,
        &'static Mass,
    ),
    With<Ball>,
>;

/// Contact columns the kernel writes.
pub type ContactQuery<'w, 's> = Query<
    'w,
    's,
    (
        &'static ContactEnds,
        &'static ContactStiffness,
        &'static mut ContactState,
        &'static mut ContactReading,
        &'static mut ShearForce,
        &'static mut ContactForce,
        &'static mut ContactMoments,
    ),
    With<Contact>,
>;

/// Gathers the walls into a vector indexed by wall id.
pub fn wall_snapshots(walls: &WallQuery, out: &mut Vec<Option<WallSnapshot>>) {
    out.clear();
    for (id, plane, velocity) in walls.iter() {
        let i = id.0 as usize;
        if out.len() <= i {
            out.resize(i + 1, None);
        }
        out[i] = Some(WallSnapshot {
            plane: *plane,
            velocity: velocity.0,
        });
    }
}

/// Computes every contact force of this step (set [`crate::simulation::StepSystems::ContactForces`]).
///
/// When the last rebuild cut the balls into runs that cover the table ([`ContactAdjacency::runs_cover`]), each
/// run's rows go through the kernel in one task, which adds each block's rows onto the run's
/// interior balls while they are in cache, as accumulation's pass would, and tells
/// accumulation so ([`ForcesScattered`]) (docs/performance.md, "Ninth session" and "Tenth
/// session").
#[allow(clippy::too_many_arguments)]
pub fn compute_contact_forces(
    balls: BallQuery,
    walls: WallQuery,
    mut contacts: ContactQuery,
    models: Res<ContactModels>,
    features: Res<ModelFeatures>,
    time_step: Res<TimeStep>,
    mut wall_cache: Local<Vec<Option<WallSnapshot>>>,
    mut sums: Query<(&mut Force, &mut Torque), With<Ball>>,
    adjacency: Option<Res<ContactAdjacency>>,
    mut scattered: Option<ResMut<ForcesScattered>>,
    run_timing: Option<Res<RunTiming>>,
) {
    let scene = KernelScene {
        models: &models,
        features: *features,
        dt: time_step.dt,
    };
    let mut sum_chunk = sums
        .contiguous_iter_mut()
        .ok()
        .and_then(|c| single_chunk(c, "balls"));
    let rows = contacts.iter().len();
    let run_sums = match (
        sum_chunk.as_mut(),
        adjacency.as_deref(),
        scattered.is_some(),
    ) {
        (Some((force, torque)), Some(adj), true) if adj.runs_cover(force.len(), rows) => {
            Some(RunSums {
                runs: &adj.runs,
                force: force.bypass_change_detection(),
                torque: torque.bypass_change_detection(),
                timing: run_timing.as_deref().map(|t| (t, 0)),
            })
        }
        _ => None,
    };
    let adding = run_sums.is_some();
    // the runs' clock and how many runs it waits on, from the sums that carry it
    let timed_runs = run_sums
        .as_ref()
        .and_then(|s| s.timing.map(|(t, _)| (t, s.runs.len())));
    let ran = kernel_on(
        &balls,
        &walls,
        &mut contacts,
        scene,
        None,
        run_sums,
        &mut wall_cache,
    );
    if let Some(flag) = scattered.as_deref_mut() {
        flag.0 = adding && ran;
    }
    if let Some((timing, runs)) = timed_runs {
        timing.close_step(runs);
    }
}

/// Wall columns the kernel reads.
pub type WallQuery<'w, 's> =
    Query<'w, 's, (&'static WallId, &'static WallPlane, &'static WallVelocity), With<Wall>>;

/// What the kernel needs of the scene besides the columns.
#[derive(Clone, Copy)]
pub struct KernelScene<'a> {
    /// The contact models of the two groups.
    pub models: &'a ContactModels,
    /// What the scene pays for.
    pub features: ModelFeatures,
    /// Time step, s.
    pub dt: f64,
}

/// The kernel over `rows` of the contact table (every row with `None`); the other rows keep
/// their outputs. `csbdem bench --scene paper` times windows of a large table with it, which
/// shows how much of a pair's cost comes from the table's size rather than its contacts
/// (docs/performance.md, "Ninth session").
pub fn contact_forces_on_rows(
    balls: &BallQuery,
    walls: &WallQuery,
    contacts: &mut ContactQuery,
    scene: KernelScene,
    rows: Option<std::ops::Range<usize>>,
    wall_cache: &mut Vec<Option<WallSnapshot>>,
) {
    kernel_on(balls, walls, contacts, scene, rows, None, wall_cache);
}

/// The kernel over `rows` (every row with `None`), adding onto `sums` if given; whether it
/// ran (a world without balls or contacts has nothing to run).
fn kernel_on(
    balls: &BallQuery,
    walls: &WallQuery,
    contacts: &mut ContactQuery,
    scene: KernelScene,
    rows: Option<std::ops::Range<usize>>,
    sums: Option<RunSums>,
    wall_cache: &mut Vec<Option<WallSnapshot>>,
) -> bool {
    wall_snapshots(walls, wall_cache);
    let Ok(ball_chunks) = balls.contiguous_iter() else {
        return false;
    };
    let Some((position, velocity, angular_velocity, radius, mass)) =
        single_chunk(ball_chunks, "balls")
    else {
        return false;
    };
    let Ok(contact_chunks) = contacts.contiguous_iter_mut() else {
        return false;
    };
    let Some((ends, stiffness, mut state, mut reading, mut shear, mut force, mut moments)) =
        single_chunk(contact_chunks, "contacts")
    else {
        return false;
    };
    let rows = rows.map_or(0..ends.len(), |r| {
        r.start.min(ends.len())..r.end.min(ends.len())
    });
    let balls = BallColumns {
        position,
        velocity,
        angular_velocity,
        radius,
        mass,
    };
    let columns = ContactColumns {
        ends: &ends[rows.clone()],
        stiffness: &stiffness[rows.clone()],
        state: &mut state.bypass_change_detection()[rows.clone()],
        reading: &mut reading.bypass_change_detection()[rows.clone()],
        shear: &mut shear.bypass_change_detection()[rows.clone()],
        force: &mut force.bypass_change_detection()[rows.clone()],
        moments: &mut moments.bypass_change_detection()[rows],
    };
    run_kernel(
        &balls,
        wall_cache,
        scene.models,
        scene.features,
        scene.dt,
        columns,
        sums,
    );
    true
}

/// Dispatches once per step to the kernel compiled for the scene's features.
///
/// With `sums`, each run's rows go through in one task and each block's rows are added onto
/// the run's interior balls in row order (`for_each_run_adding`).
pub fn run_kernel(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    models: &ContactModels,
    features: ModelFeatures,
    dt: f64,
    columns: ContactColumns,
    sums: Option<RunSums>,
) {
    let avx2 = avx2_groups();
    if let (ContactModel::HookeHistory(bb), ContactModel::HookeHistory(bw)) =
        (&models.ball_ball, &models.ball_wall)
    {
        match features.rotation {
            false => hooke_kernel::<false>(balls, walls, (bb, bw), (dt, avx2), columns, sums),
            true => hooke_kernel::<true>(balls, walls, (bb, bw), (dt, avx2), columns, sums),
        }
        return;
    }
    let viscous = models.viscous.is_some();
    // the Hooke-history law reads velocities and keeps a history whatever the features say
    let shear = features.shear || models.has_hooke_history();
    let linear = matches!(
        (&models.ball_ball, &models.ball_wall),
        (ContactModel::Linear(_), ContactModel::Linear(_))
    );
    if linear && !shear && !features.rotation && !viscous {
        linear_normal_kernel(balls, walls, columns, sums);
        return;
    }
    let step = (dt, avx2);
    match (shear, features.rotation, viscous) {
        (false, false, false) => {
            kernel::<false, false, false>(balls, walls, models, step, columns, sums)
        }
        (false, false, true) => {
            kernel::<false, false, true>(balls, walls, models, step, columns, sums)
        }
        (true, false, false) => {
            kernel::<true, false, false>(balls, walls, models, step, columns, sums)
        }
        (true, false, true) => {
            kernel::<true, false, true>(balls, walls, models, step, columns, sums)
        }
        (false, true, false) => {
            kernel::<false, true, false>(balls, walls, models, step, columns, sums)
        }
        (false, true, true) => {
            kernel::<false, true, true>(balls, walls, models, step, columns, sums)
        }
        (true, true, false) => {
            kernel::<true, true, false>(balls, walls, models, step, columns, sums)
        }
        (true, true, true) => kernel::<true, true, true>(balls, walls, models, step, columns, sums),
    }
}

fn kernel<const SHEAR: bool, const ROTATION: bool, const VISCOUS: bool>(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    models: &ContactModels,
    step: (f64, Avx2),
    columns: ContactColumns,
    sums: Option<RunSums>,
) {
    // a closure for each driver, each called from one place, so that each is inlined into
    // its loop: with one closure for both, the parallel kernel timed about 6% slower at 2
    // threads (docs/performance.md, "Ninth session"). The adding driver's closure is marked
    // `inline(always)`: when the adds got shorter, the compiler stopped inlining it, and the
    // peer scene's kernel ran 5% more instructions (callgrind, "Tenth session")
    match sums {
        None => for_each_block(columns, |ends, stiffness, scratch, out| {
            general_block::<SHEAR, ROTATION, VISCOUS>(
                balls, walls, models, step, ends, stiffness, scratch, out,
            )
        }),
        Some(sums) => for_each_run_adding::<ROTATION>(
            columns,
            sums,
            #[inline(always)]
            |ends, stiffness, scratch, out| {
                general_block::<SHEAR, ROTATION, VISCOUS>(
                    balls, walls, models, step, ends, stiffness, scratch, out,
                )
            },
        ),
    }
}

/// The kernel of a scene whose contacts are all linear, frictionless and without rotation or
/// dashpots (the packing): a contact's force is its normal spring alone, so a block is its
/// separations and one loop that settles whether each pair touches with selects, not the
/// general kernel's early return. Listed pairs that do not touch are a large share of a
/// packing's rows, and which ones do is not predictable.
fn linear_normal_kernel(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    columns: ContactColumns,
    sums: Option<RunSums>,
) {
    match sums {
        None => for_each_block(columns, |ends, stiffness, scratch, out| {
            linear_normal_block(balls, walls, ends, stiffness, scratch, out)
        }),
        Some(sums) => for_each_run_adding::<false>(
            columns,
            sums,
            #[inline(always)]
            |ends, stiffness, scratch, out| {
                linear_normal_block(balls, walls, ends, stiffness, scratch, out)
            },
        ),
    }
}

/// One block of [`linear_normal_kernel`], the same bits as [`contact`] gives these rows: a
/// gap (or a removed wall) reads zero force and stores a zero force; a touching pair reads
/// `linear::normal_force` and stores it along the normal.
#[inline(always)]
fn linear_normal_block(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    ends: &[ContactEnds],
    stiffness: &[ContactStiffness],
    scratch: &mut BlockScratch,
    out: BlockOutputs,
) -> Carrying {
    let (separations, ..) =
        block_separations(balls, walls, ends, &mut scratch.separations, avx2_groups());
    for (i, g) in separations.iter().enumerate() {
        let apart = g.overlap < 0.0;
        let fn_ = linear::normal_force(stiffness[i].kn, g.overlap);
        out.reading[i] = ContactReading {
            normal_force: if apart { 0.0 } else { fn_ },
            overlap: g.overlap,
        };
        // `contact` sums its force from zero: `0 + x` turns a -0 component into +0
        out.force[i].0 = if apart {
            DVec3::ZERO
        } else {
            DVec3::ZERO + fn_ * g.normal
        };
    }
    None
}

/// One block of the general kernel: the separations, then each contact's law. A row whose
/// bodies are apart and hold no bond carries nothing under every law, so it is cleared as
/// [`contact`] would clear it, without its kinematics, and left out of the adding; the
/// Hooke-history law keeps its own path, which clears its shear history whatever the scene's
/// shear. Where the balls' law is CSB, its bonds between balls, yielded or not, and its
/// unbonded contacts between balls that touch go through the law [`LANES`] at a time
/// ([`csb_groups`]), the other rows through [`contact`]: the same bits.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn general_block<const SHEAR: bool, const ROTATION: bool, const VISCOUS: bool>(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    models: &ContactModels,
    (dt, avx2): (f64, Avx2),
    ends: &[ContactEnds],
    stiffness: &[ContactStiffness],
    scratch: &mut BlockScratch,
    mut out: BlockOutputs,
) -> Carrying {
    let (separations, balls_checked, classes) =
        block_separations(balls, walls, ends, &mut scratch.separations, avx2);
    let hooke = |m: &ContactModel| matches!(m, ContactModel::HookeHistory(_));
    let own_path = [hooke(&models.ball_ball), hooke(&models.ball_wall)];
    let mut cleared = RowBits::default();
    for i in classes.apart {
        if !out.state[i].has(flags::BONDED) && !own_path[ends[i].is_wall() as usize] {
            cleared = cleared.with(i);
        }
    }
    out.clear_rows::<SHEAR, ROTATION>(cleared, separations);
    let carrying = RowBits::first(ends.len()).minus(cleared);
    // bonds and unbonded touching contacts between balls through the lanes, the other rows
    // one at a time
    let one_at_a_time = match &models.ball_ball {
        ContactModel::CompressionSofteningBond(p) => {
            let block = CheckedBlock::new(balls_checked, ends, separations, &out);
            // SAFETY: `block` was checked for this block's `out`, and its balls for `balls`;
            // the touching rows are ball-ball rows
            let groups = unsafe {
                csb_groups::CsbGroups::<SHEAR, ROTATION, VISCOUS>::new(
                    p,
                    models.viscous,
                    balls,
                    dt,
                    (carrying, classes.touching),
                    block,
                    stiffness,
                    &mut out,
                )
            };
            let grouped = groups.rows();
            let left = match avx2 {
                #[cfg(target_arch = "x86_64")]
                Some(detected) => avx2::run(detected, groups),
                _ => groups.one_at_a_time(),
            };
            carrying.minus(grouped).union(left)
        }
        _ => carrying,
    };
    for i in one_at_a_time {
        contact::<SHEAR, ROTATION, VISCOUS>(
            balls,
            walls,
            models,
            dt,
            ends[i],
            stiffness[i],
            separations[i],
            out.row(i),
        );
    }
    Some(carrying)
}

/// The Hooke-history law of both groups, bundled for the kernel.
type HookePair<'a> = (
    &'a hooke_history::HookeHistoryParams,
    &'a hooke_history::HookeHistoryParams,
);

/// The kernel of a scene whose two groups both use the Hooke-history law (the peer scene):
/// no dispatch on the model per contact, and the touching ball-ball contacts of a block go
/// through the law [`LANES`] at a time ([`hooke_ball_group`]).
///
/// With `avx2` the groups run on AVX2 registers ([`avx2_groups`] says where they can).
fn hooke_kernel<const ROTATION: bool>(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    params: HookePair,
    (dt, avx2): (f64, Avx2),
    columns: ContactColumns,
    sums: Option<RunSums>,
) {
    // a closure for each driver, the adding one always inlined, as in `kernel`
    match sums {
        None => for_each_block(columns, |ends, _, scratch, out| {
            hooke_block::<ROTATION>(balls, walls, params, dt, avx2, ends, scratch, out)
        }),
        Some(sums) => for_each_run_adding::<ROTATION>(
            columns,
            sums,
            #[inline(always)]
            |ends, _, scratch, out| {
                hooke_block::<ROTATION>(balls, walls, params, dt, avx2, ends, scratch, out)
            },
        ),
    }
}

/// One block of the Hooke kernel, its rows sorted by the block's [`RowClasses`]: the gaps
/// are cleared, the touching ball-ball rows go through the law [`LANES`] at a time
/// ([`HookeGroups`]), and walls that touch, overlaps gone NaN and the last few touching rows
/// go one at a time through [`hooke_history_contact`], the function the general kernel
/// sends its Hooke-history contacts to; the lanes give the same bits.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn hooke_block<const ROTATION: bool>(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    (ball_ball, ball_wall): HookePair,
    dt: f64,
    avx2: Avx2,
    ends: &[ContactEnds],
    scratch: &mut BlockScratch,
    mut out: BlockOutputs,
) -> Carrying {
    let (separations, balls_checked, classes) =
        block_separations(balls, walls, ends, &mut scratch.separations, avx2);
    // the gaps carry nothing; walls that touch (and overlaps gone NaN) go one at a time
    out.clear_rows::<true, ROTATION>(classes.apart, separations);
    let mut carrying = classes.touching;
    for i in RowBits::first(ends.len()).minus(classes.touching.union(classes.apart)) {
        let (e, g) = (ends[i], separations[i]);
        let p = if e.is_wall() { ball_wall } else { ball_ball };
        if hooke_history_contact::<ROTATION>(p, balls, walls, dt, e, g, out.row(i)) {
            carrying = carrying.with(i);
        }
    }
    let block = CheckedBlock::new(balls_checked, ends, separations, &out);
    // SAFETY: the block's touching rows are ball-ball rows; `block` was checked for this
    // block's `ends`, `separations` and `out`, and its balls for `balls`
    let groups = unsafe {
        HookeGroups::<ROTATION>::new(ball_ball, balls, dt, classes.touching, block, &mut out)
    };
    #[cfg(target_arch = "x86_64")]
    let touching = match avx2 {
        Some(detected) => avx2::run(detected, groups),
        None => groups.one_at_a_time(),
    };
    #[cfg(not(target_arch = "x86_64"))]
    let touching = groups.one_at_a_time();
    for i in touching {
        let (e, g) = (ends[i], separations[i]);
        hooke_history_contact::<ROTATION>(ball_ball, balls, walls, dt, e, g, out.row(i));
    }
    Some(carrying)
}

/// Which registers the kernel's lanes use on this processor, for reports: `avx2`, or
/// `arrays` (`F64s`, packed by the compiler). Timings from processors with and without AVX2
/// are not comparable.
pub fn lane_registers() -> &'static str {
    match avx2_groups() {
        Some(_) => "avx2",
        None => "arrays",
    }
}

/// The proof that the kernel's lanes can run on AVX2 registers ([`avx2`]), or none.
#[cfg(target_arch = "x86_64")]
type Avx2 = Option<avx2::Detected>;
/// No AVX2 registers off x86-64.
#[cfg(not(target_arch = "x86_64"))]
type Avx2 = Option<std::convert::Infallible>;

/// Whether the kernel's lanes run on AVX2 registers ([`avx2`]): on every x86-64
/// processor that has them. They give the bits of [`F64s`] and of one row at a time; in the
/// peer scene the kernel runs 31.5% fewer instructions with them (docs/performance.md,
/// "Seventeenth session").
fn avx2_groups() -> Avx2 {
    #[cfg(target_arch = "x86_64")]
    {
        avx2::detect()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

/// The separations of a block's rows, in one short loop: the square roots and divisions of
/// many contacts are in flight together. In one loop with the law, a contact's long
/// instruction chain kept the processor waiting on them one contact at a time
/// (docs/performance.md, "Fifth session"). With `avx2` ([`avx2_groups`]), four ball-ball
/// rows at a time on AVX2 registers. Also the block's [`BallsInColumns`], checked once, and
/// its [`RowClasses`] (which the linear kernel, testing each row itself, leaves unread).
#[inline(always)]
fn block_separations<'b>(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    ends: &[ContactEnds],
    buffer: &'b mut [Separation; BLOCK],
    avx2: Avx2,
) -> (&'b [Separation], BallsInColumns, RowClasses) {
    let separations = &mut buffer[..ends.len()];
    let work = BlockSeparations {
        balls,
        walls,
        ends,
        out: &mut *separations,
    };
    #[cfg(target_arch = "x86_64")]
    if let Some(detected) = avx2 {
        let (checked, classes) = avx2::run(detected, work);
        return (separations, checked, classes);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = avx2;
    let (checked, classes) = work.one_at_a_time();
    (separations, checked, classes)
}

/// A block's separations ([`block_separations`]) as [`LaneWork`], so that they run on AVX2
/// registers inside [`avx2::run`].
struct BlockSeparations<'a, 'b> {
    balls: &'a BallColumns<'b>,
    walls: &'a [Option<WallSnapshot>],
    ends: &'a [ContactEnds],
    out: &'a mut [Separation],
}

/// What both ways of [`BlockSeparations`] check before they read: a separation for each
/// row, at most a block's rows (the classes are one word), and the rows' balls in the columns.
#[inline(always)]
fn check_block(balls: &BallColumns, ends: &[ContactEnds], out: &[Separation]) -> BallsInColumns {
    assert!(
        out.len() == ends.len() && ends.len() <= RowBits::CAPACITY,
        "a separation for each row of a block"
    );
    BallsInColumns::check(balls, ends)
}

impl LaneWork for BlockSeparations<'_, '_> {
    type Output = (BallsInColumns, RowClasses);
    /// Fours of ball-ball rows on the lanes `L` ([`separations_on`]).
    #[inline(always)]
    fn run<L: Lanes>(self) -> Self::Output {
        separations_on::<L>(self.balls, self.walls, self.ends, self.out)
    }
    /// Each row on its own ([`separation`]): the same bits.
    #[inline(always)]
    fn one_at_a_time(self) -> Self::Output {
        let Self {
            balls,
            walls,
            ends,
            out,
        } = self;
        let checked = check_block(balls, ends, out);
        let mut classes = RowClasses::default();
        for (i, (g, e)) in out.iter_mut().zip(ends).enumerate() {
            *g = separation(balls, walls, *e);
            classes.add(i, *e, g.overlap);
        }
        (checked, classes)
    }
}

/// A block's rows by what the kernels do with them, sorted where the separations are found:
/// a four of ball-ball rows from its lanes' compares, other rows one at a time. Rows in
/// neither set are walls that touch and overlaps gone NaN. Every row is below the block's
/// length (the block's rows are at most [`RowBits::CAPACITY`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct RowClasses {
    /// Ball-ball rows that touch (`overlap >= 0`): the Hooke kernel's lanes take them.
    touching: RowBits,
    /// Rows whose bodies are apart (`overlap < 0`): cleared where no bond pulls across the
    /// gap, they carry nothing.
    apart: RowBits,
}

impl RowClasses {
    /// Adds row `i` on its own.
    #[inline(always)]
    fn add(&mut self, i: usize, e: ContactEnds, overlap: f64) {
        let touching = !e.is_wall() & (overlap >= 0.0);
        self.add_four(i, touching as u32, (overlap < 0.0) as u32);
    }
    /// Adds the rows from `start` on whose bits are set in `touching` and `apart` (a four of
    /// ball-ball rows: its lanes' compares).
    #[inline(always)]
    fn add_four(&mut self, start: usize, touching: u32, apart: u32) {
        self.touching = self.touching.union(RowBits::placed(touching, start));
        self.apart = self.apart.union(RowBits::placed(apart, start));
    }
}

/// The proof that every ball the rows of a block name lies in the ball columns, which have
/// one length: checked once a block ([`BallsInColumns::check`]), so that the separations'
/// fours and the law's groups read the columns unchecked. Before, each four and each group
/// checked its own balls, and the peer scene's kernel ran 3.6% more instructions
/// (callgrind, docs/performance.md, "Twenty-fifth session"). A table that names a ball past
/// the columns is a broken table: the check panics, as the indexing it replaces did.
#[derive(Clone, Copy)]
struct BallsInColumns(());

impl BallsInColumns {
    /// Checks `ends` against `balls`; the proof holds for those two only.
    #[inline(always)]
    fn check(balls: &BallColumns, ends: &[ContactEnds]) -> Self {
        let n = balls.position.len();
        assert!(
            [
                balls.velocity.len(),
                balls.angular_velocity.len(),
                balls.radius.len(),
                balls.mass.len(),
            ]
            .iter()
            .all(|&l| l == n),
            "ball columns have one length"
        );
        // the largest ball of each end, a wall's `b` counting as ball 0: two reductions
        // that the compiler runs on vectors
        let (a, b) = ends.iter().fold((0u32, 0u32), |(a, b), e| {
            let ball_b = if e.is_wall() { 0 } else { e.b };
            (a.max(e.a), b.max(ball_b))
        });
        assert!(
            ends.is_empty() || (a.max(b) as usize) < n,
            "a contact's balls are in the ball columns"
        );
        Self(())
    }
}

/// [`separation`] of every row of a block's `ends` into `out`, the rows of each four that
/// are all ball-ball on the lanes `L` ([`geometry::ball_ball_separations`]), the others one
/// at a time: the same bits. The balls are checked once for the block ([`BallsInColumns`]),
/// and the rows sorted for the kernels ([`RowClasses`]).
#[inline(always)]
fn separations_on<L: Lanes>(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    ends: &[ContactEnds],
    out: &mut [Separation],
) -> (BallsInColumns, RowClasses) {
    let checked = check_block(balls, ends, out);
    let mut classes = RowClasses::default();
    let mut fours = ends.chunks_exact(LANES);
    let mut outs = out.chunks_exact_mut(LANES);
    for (k, (four, out)) in fours.by_ref().zip(outs.by_ref()).enumerate() {
        let [e0, e1, e2, e3] = four else {
            unreachable!("chunks of four")
        };
        if (e0.b | e1.b | e2.b | e3.b) & WALL_BIT != 0 {
            for (j, (g, e)) in out.iter_mut().zip(four).enumerate() {
                *g = separation(balls, walls, *e);
                classes.add(LANES * k + j, *e, g.overlap);
            }
            continue;
        }
        let four = [*e0, *e1, *e2, *e3];
        // SAFETY: every ball of the block's rows is below the length of both columns
        // (`checked`), and these four rows are ball-ball
        let position = |i: u32| unsafe { &balls.position.get_unchecked(i as usize).0 };
        let radius = |i: u32| unsafe { balls.radius.get_unchecked(i as usize).0 };
        let (normal, overlap) = geometry::ball_ball_separations(
            L::gather3(each(four, |e| position(e.a))),
            L::gather3(each(four, |e| position(e.b))),
            L::from_fn(|l| radius(four[l].a)),
            L::from_fn(|l| radius(four[l].b)),
        );
        let [o0, o1, o2, o3] = out else {
            unreachable!("chunks of four")
        };
        L::scatter3(
            normal,
            [
                &mut o0.normal,
                &mut o1.normal,
                &mut o2.normal,
                &mut o3.normal,
            ],
        );
        let zero = L::splat(0.0);
        classes.add_four(LANES * k, overlap.ge(zero).bits(), zero.gt(overlap).bits());
        let overlap = overlap.to_array();
        for (g, v) in [o0, o1, o2, o3].into_iter().zip(overlap) {
            g.overlap = v;
        }
    }
    let done = ends.len() - fours.remainder().len();
    let rest = outs.into_remainder().iter_mut().zip(fours.remainder());
    for (j, (g, e)) in rest.enumerate() {
        *g = separation(balls, walls, *e);
        classes.add(done + j, *e, g.overlap);
    }
    (checked, classes)
}

/// A contact's normal and overlap; a wall without a snapshot (removed) is infinitely far.
#[inline(always)]
fn separation(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    ends: ContactEnds,
) -> Separation {
    let a = ends.a as usize;
    let (xa, ra) = (balls.position[a].0, balls.radius[a].0);
    if ends.is_wall() {
        match walls.get(ends.wall() as usize) {
            Some(Some(wall)) => geometry::ball_wall_separation(xa, ra, &wall.plane),
            _ => Separation {
                normal: DVec3::ZERO,
                overlap: f64::NEG_INFINITY,
            },
        }
    } else {
        let b = ends.b as usize;
        geometry::ball_ball_separation(xa, balls.position[b].0, ra, balls.radius[b].0)
    }
}

/// Rows per block of [`for_each_block`].
const BLOCK: usize = 64;
// the Hooke block sorts its rows as the bits of one word
const _: () = assert!(BLOCK <= RowBits::CAPACITY);

/// Runs `block` on every block of [`BLOCK`] rows of the table, in tasks of
/// [`ROWS_PER_TASK`] rows; each row writes only its own outputs, so neither the task size
/// nor the block size can change a result.
#[inline(always)]
fn for_each_block(
    columns: ContactColumns,
    block: impl Fn(&[ContactEnds], &[ContactStiffness], &mut BlockScratch, BlockOutputs) -> Carrying
    + Sync,
) {
    (
        (
            columns.ends.par_chunks(ROWS_PER_TASK),
            columns.stiffness.par_chunks(ROWS_PER_TASK),
        ),
        columns.state.par_chunks_mut(ROWS_PER_TASK),
        columns.reading.par_chunks_mut(ROWS_PER_TASK),
        columns.shear.par_chunks_mut(ROWS_PER_TASK),
        columns.force.par_chunks_mut(ROWS_PER_TASK),
        columns.moments.par_chunks_mut(ROWS_PER_TASK),
    )
        .into_par_iter()
        .for_each(
            |((ends, stiffness), state, reading, shear, force, moments)| {
                let columns = ContactColumns {
                    ends,
                    stiffness,
                    state,
                    reading,
                    shear,
                    force,
                    moments,
                };
                blocks_in_order(columns, &block, |_, _, _, _| {});
            },
        );
}

/// Runs `block` on each block of [`BLOCK`] rows of `columns` in row order, with one scratch
/// for all, and then `after` on the block's ends, forces and moments: the loop of a task of
/// [`for_each_block`] and of a run of [`for_each_run_adding`].
#[inline(always)]
fn blocks_in_order(
    columns: ContactColumns,
    block: &impl Fn(&[ContactEnds], &[ContactStiffness], &mut BlockScratch, BlockOutputs) -> Carrying,
    mut after: impl FnMut(&[ContactEnds], &[ContactForce], &[ContactMoments], Carrying),
) {
    let mut scratch = BlockScratch {
        separations: [Separation::default(); BLOCK],
    };
    let n = columns.ends.len();
    for start in (0..n).step_by(BLOCK) {
        let rows = start..(start + BLOCK).min(n);
        let ends = &columns.ends[rows.clone()];
        let carrying = block(
            ends,
            &columns.stiffness[rows.clone()],
            &mut scratch,
            BlockOutputs {
                state: &mut columns.state[rows.clone()],
                reading: &mut columns.reading[rows.clone()],
                shear: &mut columns.shear[rows.clone()],
                force: &mut columns.force[rows.clone()],
                moments: &mut columns.moments[rows.clone()],
            },
        );
        after(
            ends,
            &columns.force[rows.clone()],
            &columns.moments[rows],
            carrying,
        );
    }
}

/// Runs `block` on every block of [`BLOCK`] rows, one task for each run of `sums`, in row
/// order within a run; after each block, adds its rows onto the run's interior balls as
/// accumulation's pass over the run does ([`add_run_rows`]). So every interior ball gets its
/// list's sums in its list's order, the same bits, while the block's rows are still in
/// cache; accumulation gathers the runs' first balls. The moments are stored in the table
/// too: gathered lists read them, and so does accumulation run alone.
fn for_each_run_adding<const ROTATION: bool>(
    columns: ContactColumns,
    sums: RunSums,
    block: impl Fn(&[ContactEnds], &[ContactStiffness], &mut BlockScratch, BlockOutputs) -> Carrying
    + Sync,
) {
    for_runs_adding::<ROTATION>(columns, sums, &block);
}

/// [`for_each_run_adding`] over `sums.runs`, whose rows are `columns` and whose balls are
/// `sums`: halved with `rayon::join` down to one run a task, as accumulation halves them.
fn for_runs_adding<const ROTATION: bool>(
    columns: ContactColumns,
    sums: RunSums,
    block: &(
         impl Fn(&[ContactEnds], &[ContactStiffness], &mut BlockScratch, BlockOutputs) -> Carrying + Sync
     ),
) {
    match sums.runs {
        [] => {}
        [run] => match sums.timing {
            None => run_adding::<ROTATION>(columns, run, sums.force, sums.torque, block),
            Some((timing, index)) => {
                let start = Instant::now();
                run_adding::<ROTATION>(columns, run, sums.force, sums.torque, block);
                timing.record(index, start);
            }
        },
        _ => {
            let (low, high) = sums.halves();
            let rows = (high.runs[0].rows_start - low.runs[0].rows_start) as usize;
            let (c_low, c_high) = columns.split_at(rows);
            rayon::join(
                || for_runs_adding::<ROTATION>(c_low, low, block),
                || for_runs_adding::<ROTATION>(c_high, high, block),
            );
        }
    }
}

/// One run's rows (`columns`) block by block, each block added onto the run's balls
/// (`force`, `torque`) right after it.
///
/// Never inlined: so it is one function, called from one place in the recursion, and
/// `block` can be inlined into its loop. Inlined into the recursion, the paper scene's step
/// at 1 thread timed about 5% slower (docs/performance.md, "Tenth session").
#[inline(never)]
fn run_adding<const ROTATION: bool>(
    columns: ContactColumns,
    run: &BallRun,
    force: &mut [Force],
    torque: &mut [Torque],
    block: &impl Fn(&[ContactEnds], &[ContactStiffness], &mut BlockScratch, BlockOutputs) -> Carrying,
) {
    blocks_in_order(columns, block, |ends, cforce, cmoment, carrying| {
        let rows = (ends, cforce, cmoment);
        match carrying {
            None => add_run_rows::<ROTATION>(rows, run, force, torque),
            Some(carrying) => add_run_rows_at::<ROTATION>(rows, carrying, run, force, torque),
        }
    });
}

/// A task's working space for one block at a time, made once per task.
struct BlockScratch {
    /// Each row's separation.
    separations: [Separation; BLOCK],
}

/// What a block's kernel returns: the rows that may carry a force or a moment, so that the
/// adding pass leaves out the others (gaps, whose outputs are stored as +0.0), or `None`
/// where every row may carry a force (a bond pulls across a gap). A kernel that returns
/// `None` pays nothing for the set: its block is inlined into the loop, so the adding
/// pass's choice is made when compiling.
type Carrying = Option<RowBits>;

/// The output columns of one block's rows.
struct BlockOutputs<'a> {
    state: &'a mut [ContactState],
    reading: &'a mut [ContactReading],
    shear: &'a mut [ShearForce],
    force: &'a mut [ContactForce],
    moments: &'a mut [ContactMoments],
}

impl BlockOutputs<'_> {
    /// The columns' lengths.
    #[inline(always)]
    fn lengths(&self) -> [usize; 5] {
        [
            self.state.len(),
            self.reading.len(),
            self.shear.len(),
            self.force.len(),
            self.moments.len(),
        ]
    }
    /// [`ContactOutputs::clear`] on the rows `rows`, with their `separations`: the columns'
    /// lengths are checked once, not for each row.
    #[inline(always)]
    fn clear_rows<const SHEAR: bool, const ROTATION: bool>(
        &mut self,
        rows: RowBits,
        separations: &[Separation],
    ) {
        let len = separations.len();
        assert!(
            rows.below(len) && self.lengths().iter().all(|&l| l == len),
            "the rows are in the block's columns"
        );
        for i in rows {
            // SAFETY: `i` is below `len`, the length of every column (checked above)
            unsafe {
                let mut row = ContactOutputs {
                    state: self.state.get_unchecked_mut(i),
                    reading: self.reading.get_unchecked_mut(i),
                    fs: &mut self.shear.get_unchecked_mut(i).0,
                    force: &mut self.force.get_unchecked_mut(i).0,
                    moments: self.moments.get_unchecked_mut(i),
                };
                row.clear::<SHEAR, ROTATION>(separations.get_unchecked(i).overlap);
            }
        }
    }
    /// The outputs of row `i` of the block.
    #[inline(always)]
    fn row(&mut self, i: usize) -> ContactOutputs<'_> {
        ContactOutputs {
            state: &mut self.state[i],
            reading: &mut self.reading[i],
            fs: &mut self.shear[i].0,
            force: &mut self.force[i].0,
            moments: &mut self.moments[i],
        }
    }
}

/// The columns one contact writes.
struct ContactOutputs<'a> {
    state: &'a mut ContactState,
    reading: &'a mut ContactReading,
    fs: &'a mut DVec3,
    force: &'a mut DVec3,
    moments: &'a mut ContactMoments,
}

impl ContactOutputs<'_> {
    /// A separated contact carries nothing; only the columns the scene uses are touched.
    #[inline(always)]
    fn clear<const SHEAR: bool, const ROTATION: bool>(&mut self, overlap: f64) {
        *self.reading = ContactReading {
            normal_force: 0.0,
            overlap,
        };
        *self.force = DVec3::ZERO;
        if SHEAR {
            *self.fs = DVec3::ZERO;
        }
        if ROTATION {
            *self.moments = ContactMoments::default();
        }
    }
}

/// One contact from its separation: motion, normal law, shear, damping, outputs.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn contact<const SHEAR: bool, const ROTATION: bool, const VISCOUS: bool>(
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    models: &ContactModels,
    dt: f64,
    ends: ContactEnds,
    stiffness: ContactStiffness,
    separation: Separation,
    mut out: ContactOutputs,
) {
    let group_model = if ends.is_wall() {
        &models.ball_wall
    } else {
        &models.ball_ball
    };
    // this law takes its own lever arms: none of the kinematics below
    if let ContactModel::HookeHistory(p) = group_model {
        let _ = hooke_history_contact::<ROTATION>(p, balls, walls, dt, ends, separation, out);
        return;
    }
    let a = ends.a as usize;
    let ra = balls.radius[a].0;
    // velocities matter only to shear and dashpots
    let va = if SHEAR || VISCOUS {
        balls.velocity[a].0
    } else {
        DVec3::ZERO
    };
    let wa = if ROTATION {
        balls.angular_velocity[a].0
    } else {
        DVec3::ZERO
    };
    let (kin, size, b_mass): (Kinematics, PairSize, f64) = if ends.is_wall() {
        let Some(Some(wall)) = walls.get(ends.wall() as usize) else {
            out.clear::<SHEAR, ROTATION>(f64::NEG_INFINITY);
            return;
        };
        (
            geometry::ball_wall_motion::<ROTATION>(separation, ra, va, wa, wall.velocity),
            PairSize::wall(ra),
            f64::INFINITY,
        )
    } else {
        let b = ends.b as usize;
        let rb = balls.radius[b].0;
        let vb = if SHEAR || VISCOUS {
            balls.velocity[b].0
        } else {
            DVec3::ZERO
        };
        let wb = if ROTATION {
            balls.angular_velocity[b].0
        } else {
            DVec3::ZERO
        };
        (
            geometry::ball_ball_motion::<ROTATION>(separation, ra, rb, va, vb, wa, wb),
            PairSize::balls(ra, rb),
            if VISCOUS { balls.mass[b].0 } else { 0.0 },
        )
    };
    let kn = stiffness.kn;
    // linear contacts have no history: their state column is never read
    let (mut fn_, broke, friction, shear_strength) = match group_model {
        ContactModel::Linear(p) => {
            if kin.overlap < 0.0 {
                out.clear::<SHEAR, ROTATION>(kin.overlap);
                return;
            }
            (
                linear::normal_force(kn, kin.overlap),
                false,
                p.friction,
                0.0,
            )
        }
        ContactModel::LinearContactBond(p) => {
            if kin.overlap < 0.0 && !out.state.has(flags::BONDED) {
                out.clear::<SHEAR, ROTATION>(kin.overlap);
                return;
            }
            let (f, broke) = linear_contact_bond::normal_force(p, kn, out.state, kin.overlap, size);
            (f, broke, p.friction, p.strength.forces(size).1)
        }
        // sent to its own function at the top
        ContactModel::HookeHistory(_) => return,
        ContactModel::CompressionSofteningBond(p) => {
            if kin.overlap < 0.0 && !out.state.has(flags::BONDED) {
                out.clear::<SHEAR, ROTATION>(kin.overlap);
                return;
            }
            let (f, broke) =
                compression_softening_bond::normal_force(p, kn, out.state, kin.overlap, size);
            (f, broke, p.friction, p.strength.forces(size).1)
        }
    };
    let n = kin.normal;
    let mut total = DVec3::ZERO;
    if SHEAR || VISCOUS {
        let vn = kin.relative_velocity.dot(n);
        let vt = kin.relative_velocity - vn * n;
        if SHEAR {
            if broke {
                *out.fs = DVec3::ZERO;
            } else {
                shear::update(
                    out.fs,
                    &mut fn_,
                    out.state,
                    stiffness.ks,
                    n,
                    vt * dt,
                    friction,
                    shear_strength,
                );
            }
            total += *out.fs;
        }
        if VISCOUS && let Some(v) = models.viscous {
            let ma = balls.mass[a].0;
            let m_eff = if b_mass.is_finite() {
                ma * b_mass / (ma + b_mass)
            } else {
                ma
            };
            total -= 2.0 * v.normal_ratio * (m_eff * kn).sqrt() * vn * n;
            if SHEAR {
                total -= 2.0 * v.shear_ratio * (m_eff * stiffness.ks).sqrt() * vt;
            }
        }
    }
    *out.reading = ContactReading {
        normal_force: fn_,
        overlap: kin.overlap,
    };
    total += fn_ * n;
    *out.force = total;
    if ROTATION {
        let t = n.cross(total);
        out.moments.on_a = -kin.arm_a * t;
        out.moments.on_b = -kin.arm_b * t;
    }
}

/// The LAMMPS `gran/hooke/history` contact: its own dashpots, full-radius lever arms in the
/// contact velocity and the torques (see [`hooke_history`]); separated bodies carry nothing
/// and lose their history. Returns whether the row may carry a force: false where it was
/// cleared to +0.0, which the adding pass may leave out ([`Carrying`]).
#[inline(always)]
fn hooke_history_contact<const ROTATION: bool>(
    p: &hooke_history::HookeHistoryParams,
    balls: &BallColumns,
    walls: &[Option<WallSnapshot>],
    dt: f64,
    ends: ContactEnds,
    Separation { normal: n, overlap }: Separation,
    mut out: ContactOutputs,
) -> bool {
    if overlap < 0.0 {
        out.clear::<true, ROTATION>(overlap);
        return false;
    }
    let spin = |row: usize| {
        if ROTATION {
            balls.angular_velocity[row].0
        } else {
            DVec3::ZERO
        }
    };
    let a = ends.a as usize;
    let (va, wa, ra) = (balls.velocity[a].0, spin(a), balls.radius[a].0);
    let (vb, wb, rb) = if ends.is_wall() {
        // a missing wall has an overlap of minus infinity, cleared above
        let Some(Some(wall)) = walls.get(ends.wall() as usize) else {
            return true;
        };
        (wall.velocity, DVec3::ZERO, 0.0)
    } else {
        let b = ends.b as usize;
        (balls.velocity[b].0, spin(b), balls.radius[b].0)
    };
    let ma = balls.mass[ends.a as usize].0;
    let mb = if ends.is_wall() {
        f64::INFINITY
    } else {
        balls.mass[ends.b as usize].0
    };
    let mut v = vb - va;
    if ROTATION {
        v -= (ra * wa + rb * wb).cross(n);
    }
    let f = hooke_history::force(
        p,
        out.fs,
        overlap,
        n,
        v,
        hooke_history::effective_mass(ma, mb),
        dt,
    );
    out.state.set_sliding(f.sliding);
    *out.reading = ContactReading {
        normal_force: f.normal,
        overlap,
    };
    *out.force = f.normal * n + f.tangential;
    if ROTATION {
        let t = n.cross(f.tangential);
        out.moments.on_a = -ra * t;
        out.moments.on_b = -rb * t;
    }
    true
}

/// A block's columns, checked once for what its groups read unchecked: every ball its rows
/// name lies in the ball columns ([`BallsInColumns`]), and the separations and every output
/// column have the block's rows. Made only by [`CheckedBlock::new`], for one block.
#[derive(Clone, Copy)]
struct CheckedBlock<'b> {
    ends: &'b [ContactEnds],
    separations: &'b [Separation],
}

impl<'b> CheckedBlock<'b> {
    /// Checks that `separations` and `out` have the rows of `ends`.
    #[inline(always)]
    fn new(
        _balls: BallsInColumns,
        ends: &'b [ContactEnds],
        separations: &'b [Separation],
        out: &BlockOutputs,
    ) -> Self {
        let rows = ends.len();
        assert!(
            separations.len() == rows && out.lengths().iter().all(|&l| l == rows),
            "a block's columns have its rows"
        );
        Self { ends, separations }
    }
    /// The bodies `a` and `b` of a group's rows, read unchecked: what both kernels' groups
    /// gather first.
    ///
    /// # Safety
    /// `rows` increase strictly and lie below the block's length.
    #[inline(always)]
    unsafe fn group_bodies(&self, rows: [usize; LANES]) -> ([usize; LANES], [usize; LANES]) {
        debug_assert!(
            rows.windows(2).all(|w| w[0] < w[1]) && rows[LANES - 1] < self.ends.len(),
            "a group's rows increase inside its block"
        );
        // SAFETY: every row is below the block's length (the function's contract)
        let row_ends = each(rows, |i| unsafe { *self.ends.get_unchecked(i) });
        (
            each(row_ends, |e| e.a as usize),
            each(row_ends, |e| e.b as usize),
        )
    }
}

/// [`LANES`] touching ball-ball rows of a block, increasing, each below the block's length:
/// made only by [`HookeGroups`], which takes them from the block's [`RowClasses`] in that
/// order.
#[derive(Clone, Copy)]
struct TouchingGroup([usize; LANES]);

/// [`LANES`] touching ball-ball contacts of a block (`rows`) through the Hooke-history law
/// at once: [`hooke_history_contact`] operation for operation, on the lanes `L`, so each
/// contact gets its bits. The gathers from the ball columns and the scatters to the contact
/// rows are `L`'s; the arithmetic between them runs on vector instructions.
///
/// The rows and balls were checked once for the block ([`CheckedBlock`], [`TouchingGroup`]),
/// not for each group ([`BallsInColumns`] says what that saved).
///
/// # Safety
/// `rows` are ball-ball rows (the balls of a wall row's `b` are not checked), increase
/// strictly and lie below the block's length (a [`TouchingGroup`] of this block's classes,
/// whose touching rows are ball-ball); `block` was made for this block's rows and `out`, from a
/// [`BallsInColumns`] checked against `balls`. The types carry these checks; they do not tie
/// them to the columns passed beside them.
#[inline(always)]
unsafe fn hooke_ball_group<L: Lanes, const ROTATION: bool>(
    p: &hooke_history::HookeHistoryParams,
    balls: &BallColumns,
    dt: f64,
    TouchingGroup(rows): TouchingGroup,
    block: CheckedBlock,
    out: &mut BlockOutputs,
) {
    // SAFETY (this and each `get_unchecked` on a row): every row is below the block's
    // length, which every column of the block has (`CheckedBlock`, `TouchingGroup`)
    let (a, b) = unsafe { block.group_bodies(rows) };
    let separations = block.separations;
    // SAFETY (each `get_unchecked` on a ball): every ball of the block's rows is below the
    // length of every ball column (`BallsInColumns`), and these rows are ball-ball
    let velocity = |i: usize| unsafe { &balls.velocity.get_unchecked(i).0 };
    let spin = |i: usize| unsafe { &balls.angular_velocity.get_unchecked(i).0 };
    let radius = |i: usize| unsafe { balls.radius.get_unchecked(i).0 };
    let mass = |i: usize| unsafe { balls.mass.get_unchecked(i).0 };
    let separation = |i: usize| unsafe { separations.get_unchecked(i) };
    let n = L::gather3(each(rows, |i| &separation(i).normal));
    let overlap = L::from_fn(|l| separation(rows[l]).overlap);
    let ra = L::from_fn(|l| radius(a[l]));
    let rb = L::from_fn(|l| radius(b[l]));
    let mut v = L::gather3(each(b, velocity)) - L::gather3(each(a, velocity));
    if ROTATION {
        let (wa, wb) = (L::gather3(each(a, spin)), L::gather3(each(b, spin)));
        v = v - (ra * wa + rb * wb).cross(n);
    }
    let ma = L::from_fn(|l| mass(a[l]));
    let mb = L::from_fn(|l| mass(b[l]));
    // hooke_history::effective_mass, with its case of an infinite mass
    let m_eff = mb.is_finite().select(ma * mb / (ma + mb), ma);
    let mut spring = L::gather3(each(rows, |i| unsafe { &out.shear.get_unchecked(i).0 }));
    let f = hooke_history::force_lanes(p, &mut spring, overlap, n, v, m_eff, dt);
    let force = f.normal * n + f.tangential;
    let (normal, overlap) = (f.normal.to_array(), overlap.to_array());
    for (l, &i) in rows.iter().enumerate() {
        unsafe { out.state.get_unchecked_mut(i) }.set_sliding(f.sliding.get(l));
        *unsafe { out.reading.get_unchecked_mut(i) } = ContactReading {
            normal_force: normal[l],
            overlap: overlap[l],
        };
    }
    // SAFETY (each `rows_of`): the rows increase inside the block (`TouchingGroup`)
    L::scatter3(spring, unsafe { rows_of(out.shear, rows, |r| &mut r.0) });
    L::scatter3(force, unsafe { rows_of(out.force, rows, |r| &mut r.0) });
    // moments only where the scene rotates
    if ROTATION {
        let torque = n.cross(f.tangential);
        let (on_a, on_b) = ((-ra) * torque, (-rb) * torque);
        L::scatter3(on_a, unsafe { rows_of(out.moments, rows, |m| &mut m.on_a) });
        L::scatter3(on_b, unsafe { rows_of(out.moments, rows, |m| &mut m.on_b) });
    }
}

/// A block's touching rows through [`hooke_ball_group`], [`LANES`] at a time, as
/// [`LaneWork`], so that they run on AVX2 registers inside [`avx2::run`] (one call a block:
/// a call a group, with the work passed in memory, ran 1.1% more instructions in the peer
/// kernel). Gives back the last few rows, fewer than a group, for one at a time. Made only
/// by [`HookeGroups::new`].
struct HookeGroups<'a, 'b, 'o, const ROTATION: bool> {
    p: &'a hooke_history::HookeHistoryParams,
    balls: &'a BallColumns<'b>,
    dt: f64,
    touching: RowBits,
    block: CheckedBlock<'a>,
    out: &'a mut BlockOutputs<'o>,
}

impl<'a, 'b, 'o, const ROTATION: bool> HookeGroups<'a, 'b, 'o, ROTATION> {
    /// The block's groups, for the law to run on any lanes.
    ///
    /// # Safety
    /// Every row of `touching` is a ball-ball row ([`RowClasses::touching`]), and the rest
    /// is as [`hooke_ball_group`]'s contract says; that the rows lie below the block's
    /// length is checked here, once a block.
    #[inline(always)]
    unsafe fn new(
        p: &'a hooke_history::HookeHistoryParams,
        balls: &'a BallColumns<'b>,
        dt: f64,
        touching: RowBits,
        block: CheckedBlock<'a>,
        out: &'a mut BlockOutputs<'o>,
    ) -> Self {
        assert!(
            touching.below(block.ends.len()),
            "the touching rows are the block's"
        );
        Self {
            p,
            balls,
            dt,
            touching,
            block,
            out,
        }
    }
}

impl<const ROTATION: bool> LaneWork for HookeGroups<'_, '_, '_, ROTATION> {
    type Output = RowBits;
    #[inline(always)]
    fn run<L: Lanes>(self) -> RowBits {
        let Self {
            p,
            balls,
            dt,
            mut touching,
            block,
            out,
        } = self;
        while touching.count() >= LANES {
            let rows = TouchingGroup(std::array::from_fn(|_| touching.take_lowest()));
            // SAFETY: the rows come out of `touching` in increasing order, each below the
            // block's length (checked in `new`) and ball-ball (`new`'s contract, as the rest)
            unsafe { hooke_ball_group::<L, ROTATION>(p, balls, dt, rows, block, out) };
        }
        touching
    }
    /// On arrays ([`F64s`], packed by the compiler): the same bits.
    #[inline(always)]
    fn one_at_a_time(self) -> RowBits {
        self.run::<F64s>()
    }
}

/// A field of each of a group's rows of `column`.
///
/// # Safety
/// `rows` increase strictly and lie in `column`, so that the references are to distinct
/// elements.
#[inline(always)]
unsafe fn rows_of<T, F>(
    column: &mut [T],
    rows: [usize; LANES],
    field: impl Fn(&mut T) -> &mut F,
) -> [&mut F; LANES] {
    let base = column.as_mut_ptr();
    // SAFETY: see the function's contract
    each(rows, |r| field(unsafe { &mut *base.add(r) }))
}

#[cfg(test)]
mod tests {
    use super::super::model::{
        BondStrength, CsbParams, LinearParams, StrengthUnit, ViscousDamping,
    };
    use super::super::stiffness::StiffnessRule;
    use super::*;
    use crate::rng::SimRng;
    use crate::systems::broadphase::{RunCut, build_adjacency_with};

    /// Balls on a jittered line with random velocities and spins, so neighbours overlap,
    /// touch or separate; the law's parameters make some contacts slide.
    struct Scene {
        position: Vec<Position>,
        velocity: Vec<Velocity>,
        angular_velocity: Vec<AngularVelocity>,
        radius: Vec<Radius>,
        mass: Vec<Mass>,
        ends: Vec<ContactEnds>,
        stiffness: Vec<ContactStiffness>,
        shear: Vec<ShearForce>,
        /// The law state the first step starts from.
        state: Vec<ContactState>,
    }

    fn scene() -> Scene {
        scene_of(64)
    }

    /// [`scene`] with `n` balls in its row.
    fn scene_of(n: usize) -> Scene {
        let mut rng = SimRng::seeded(7);
        let v3 = |rng: &mut SimRng, s: f64| {
            DVec3::new(rng.range(-s, s), rng.range(-s, s), rng.range(-s, s))
        };
        let mut s = Scene {
            position: Vec::new(),
            velocity: Vec::new(),
            angular_velocity: Vec::new(),
            radius: Vec::new(),
            mass: Vec::new(),
            ends: Vec::new(),
            stiffness: Vec::new(),
            shear: Vec::new(),
            state: Vec::new(),
        };
        for i in 0..n {
            let jitter = v3(&mut rng, 2e-5);
            s.position.push(Position(
                DVec3::new(1.9e-4 * i as f64, 0.0, 1.1e-4) + jitter,
            ));
            s.velocity.push(Velocity(v3(&mut rng, 0.3)));
            s.angular_velocity.push(AngularVelocity(v3(&mut rng, 3e3)));
            s.radius.push(Radius(rng.range(0.9e-4, 1.1e-4)));
            s.mass.push(Mass(rng.range(1e-9, 2e-9)));
        }
        for a in 0..n as u32 {
            for b in [a + 1, a + 2] {
                if b < n as u32 {
                    s.ends.push(ContactEnds { a, b });
                }
            }
            // wall 1 is the floor at z = 0; wall 0 has no snapshot
            s.ends.push(ContactEnds { a, b: WALL_BIT | 1 });
            if a % 16 == 0 {
                s.ends.push(ContactEnds { a, b: WALL_BIT });
            }
        }
        for _ in &s.ends {
            s.stiffness.push(ContactStiffness { kn: 1e4, ks: 7e3 });
            // some rows with history, some without
            let history = if rng.uniform() < 0.7 {
                v3(&mut rng, 1e-1)
            } else {
                DVec3::ZERO
            };
            s.shear.push(ShearForce(history));
            s.state.push(ContactState::default());
        }
        s
    }

    type Outputs = (
        Vec<ContactState>,
        Vec<ContactReading>,
        Vec<ShearForce>,
        Vec<ContactForce>,
        Vec<ContactMoments>,
    );

    /// Two steps of the scene, through the Hooke kernel or the general one.
    fn run(s: &Scene, rotation: bool, general: bool, viscous: bool) -> Outputs {
        steps_adding(s, rotation, general, viscous, None).0
    }

    /// The scene's Hooke laws: ball-ball, and ball-wall with more friction.
    fn hooke_laws() -> (
        hooke_history::HookeHistoryParams,
        hooke_history::HookeHistoryParams,
    ) {
        let law = hooke_history::HookeHistoryParams {
            kn: 1e4,
            kt: 7e3,
            gamma_n: 5e4,
            gamma_t: 2.5e4,
            friction: 0.3,
        };
        (
            law,
            hooke_history::HookeHistoryParams {
                friction: 0.6,
                ..law
            },
        )
    }

    /// [`run`], whose second step adds its rows onto ball sums over `runs` if given; returns
    /// the sums too (zero if not adding). The Hooke kernel's groups run on AVX2 registers
    /// where the processor has them, as in a step.
    fn steps_adding(
        s: &Scene,
        rotation: bool,
        general: bool,
        viscous: bool,
        runs: Option<&[BallRun]>,
    ) -> (Outputs, Vec<Force>, Vec<Torque>) {
        let (law, wall_law) = hooke_laws();
        let models = ContactModels {
            ball_ball: ContactModel::HookeHistory(law),
            ball_wall: ContactModel::HookeHistory(wall_law),
            viscous: viscous.then_some(ViscousDamping {
                normal_ratio: 0.2,
                shear_ratio: 0.1,
            }),
        };
        let (balls, walls) = bodies(s);
        let dt = 1e-7;
        let hooke = (&law, &wall_law);
        let avx2 = avx2_groups();
        two_steps(s, runs, |columns, sums| {
            match (general, rotation, viscous) {
                (false, false, _) => {
                    hooke_kernel::<false>(&balls, &walls, hooke, (dt, avx2), columns, sums)
                }
                (false, true, _) => {
                    hooke_kernel::<true>(&balls, &walls, hooke, (dt, avx2), columns, sums)
                }
                (true, false, false) => {
                    kernel::<true, false, false>(&balls, &walls, &models, (dt, avx2), columns, sums)
                }
                (true, false, true) => {
                    kernel::<true, false, true>(&balls, &walls, &models, (dt, avx2), columns, sums)
                }
                (true, true, false) => {
                    kernel::<true, true, false>(&balls, &walls, &models, (dt, avx2), columns, sums)
                }
                (true, true, true) => {
                    kernel::<true, true, true>(&balls, &walls, &models, (dt, avx2), columns, sums)
                }
            }
        })
    }

    /// The scene's balls, and its walls: wall 0 has no snapshot (removed), wall 1 is a floor
    /// at z = 0 moving sideways and up.
    fn bodies(s: &Scene) -> (BallColumns<'_>, [Option<WallSnapshot>; 2]) {
        let balls = BallColumns {
            position: &s.position,
            velocity: &s.velocity,
            angular_velocity: &s.angular_velocity,
            radius: &s.radius,
            mass: &s.mass,
        };
        let floor = WallSnapshot {
            plane: WallPlane {
                point: DVec3::ZERO,
                normal: DVec3::Z,
            },
            velocity: DVec3::new(0.1, 0.0, 0.2),
        };
        (balls, [None, Some(floor)])
    }

    /// Two steps of `kernel` on the scene's table from no state and the scene's shear
    /// history, so that the second reads the history the first wrote; the second adds its
    /// rows onto ball sums over `runs` if given. Returns the outputs and the sums.
    fn two_steps(
        s: &Scene,
        runs: Option<&[BallRun]>,
        kernel: impl FnMut(ContactColumns, Option<RunSums>),
    ) -> (Outputs, Vec<Force>, Vec<Torque>) {
        steps_of(s, 2, runs, kernel)
    }

    /// [`two_steps`] with `count` steps, the last adding onto the sums over `runs`.
    fn steps_of(
        s: &Scene,
        count: usize,
        runs: Option<&[BallRun]>,
        mut kernel: impl FnMut(ContactColumns, Option<RunSums>),
    ) -> (Outputs, Vec<Force>, Vec<Torque>) {
        let (n, rows) = (s.position.len(), s.ends.len());
        let mut ball_force = vec![Force::default(); n];
        let mut ball_torque = vec![Torque::default(); n];
        let mut out: Outputs = (
            s.state.clone(),
            vec![ContactReading::default(); rows],
            s.shear.clone(),
            vec![ContactForce::default(); rows],
            vec![ContactMoments::default(); rows],
        );
        for step in 0..count {
            let sums = runs.filter(|_| step + 1 == count).map(|runs| RunSums {
                runs,
                force: &mut ball_force,
                torque: &mut ball_torque,
                timing: None,
            });
            let columns = ContactColumns {
                ends: &s.ends,
                stiffness: &s.stiffness,
                state: &mut out.0,
                reading: &mut out.1,
                shear: &mut out.2,
                force: &mut out.3,
                moments: &mut out.4,
            };
            kernel(columns, sums);
        }
        (out, ball_force, ball_torque)
    }

    /// Two steps of the scene with linear, frictionless contacts and no rotation, through
    /// [`linear_normal_kernel`] (`fast`) or the general kernel; the second step adds its rows
    /// onto ball sums over `runs` if given, and those sums are returned.
    fn linear_steps(s: &Scene, fast: bool, runs: Option<&[BallRun]>) -> (Outputs, Vec<Force>) {
        let law = LinearParams {
            stiffness: StiffnessRule::Direct { kn: 1e4, ks: 7e3 },
            friction: 0.0,
        };
        let models = ContactModels {
            ball_ball: ContactModel::Linear(law),
            ball_wall: ContactModel::Linear(law),
            viscous: None,
        };
        let (balls, walls) = bodies(s);
        let (out, ball_force, _) = two_steps(s, runs, |columns, sums| {
            if fast {
                linear_normal_kernel(&balls, &walls, columns, sums);
            } else {
                kernel::<false, false, false>(
                    &balls,
                    &walls,
                    &models,
                    (1e-7, avx2_groups()),
                    columns,
                    sums,
                );
            }
        });
        (out, ball_force)
    }

    /// The packing's kernel (linear, frictionless, no rotation) gives every output column and
    /// every ball sum the bits of the general kernel, signs of zero included, over gaps,
    /// touching pairs, a floor and a removed wall, with and without adding onto the balls.
    #[test]
    fn linear_normal_kernel_gives_the_bits_of_the_general_path() {
        let s = scene();
        let n = s.position.len();
        let adj = build_adjacency_with(n, &s.ends, &[], RunCut::Length(16));
        assert!(adj.runs_cover(n, s.ends.len()));
        for runs in [None, Some(&adj.runs[..])] {
            let (fast, fast_force) = linear_steps(&s, true, runs);
            let (general, general_force) = linear_steps(&s, false, runs);
            let touching = fast.1.iter().filter(|r| r.overlap >= 0.0).count();
            let removed = fast
                .1
                .iter()
                .filter(|r| r.overlap == f64::NEG_INFINITY)
                .count();
            assert!(touching > 20 && touching < fast.1.len() - 20, "{touching}");
            assert!(removed > 0, "rows of the removed wall");
            assert!(bits(&fast) == bits(&general), "adding {}", runs.is_some());
            let sum_bits = |f: &[Force]| -> Vec<[u64; 3]> {
                f.iter().map(|x| x.0.to_array().map(f64::to_bits)).collect()
            };
            assert_eq!(sum_bits(&fast_force), sum_bits(&general_force));
            let loaded = fast_force.iter().filter(|x| x.0 != DVec3::ZERO).count();
            assert_eq!(loaded > 0, runs.is_some(), "{loaded} balls loaded");
        }
    }

    /// `run_kernel` sends linear contacts to [`linear_normal_kernel`] only when nothing but
    /// the normal spring is asked for: with rotation, dashpots, shear work or another law in
    /// either group it gives the bits of the general kernel compiled for those features
    /// (which store moments, dashpots or shear that the linear kernel does not).
    #[test]
    fn run_kernel_sends_only_the_bare_linear_case_to_the_linear_kernel() {
        let s = scene();
        let (balls, walls) = bodies(&s);
        let linear = ContactModel::Linear(LinearParams {
            stiffness: StiffnessRule::Direct { kn: 1e4, ks: 7e3 },
            friction: 0.4,
        });
        let hooke = ContactModel::HookeHistory(hooke_history::HookeHistoryParams {
            kn: 1e4,
            kt: 7e3,
            gamma_n: 5e4,
            gamma_t: 2.5e4,
            friction: 0.3,
        });
        let dashpots = Some(ViscousDamping {
            normal_ratio: 0.2,
            shear_ratio: 0.1,
        });
        let feature = |shear, rotation| ModelFeatures { shear, rotation };
        let dt = 1e-7;
        type Direct = fn(
            &BallColumns,
            &[Option<WallSnapshot>],
            &ContactModels,
            (f64, Avx2),
            ContactColumns,
            Option<RunSums>,
        );
        let cases: [(ContactModels, ModelFeatures, Direct); 5] = [
            (
                ContactModels {
                    ball_ball: linear,
                    ball_wall: linear,
                    viscous: None,
                },
                feature(false, true),
                kernel::<false, true, false>,
            ),
            (
                ContactModels {
                    ball_ball: linear,
                    ball_wall: linear,
                    viscous: dashpots,
                },
                feature(false, false),
                kernel::<false, false, true>,
            ),
            (
                ContactModels {
                    ball_ball: linear,
                    ball_wall: linear,
                    viscous: None,
                },
                feature(true, false),
                kernel::<true, false, false>,
            ),
            (
                ContactModels {
                    ball_ball: linear,
                    ball_wall: hooke,
                    viscous: None,
                },
                feature(false, false),
                kernel::<true, false, false>,
            ),
            (
                ContactModels {
                    ball_ball: linear,
                    ball_wall: linear,
                    viscous: None,
                },
                feature(false, false),
                kernel::<false, false, false>,
            ),
        ];
        for (k, (models, features, direct)) in cases.into_iter().enumerate() {
            let (dispatched, ..) = two_steps(&s, None, |columns, sums| {
                run_kernel(&balls, &walls, &models, features, dt, columns, sums)
            });
            let (general, ..) = two_steps(&s, None, |columns, sums| {
                direct(&balls, &walls, &models, (dt, avx2_groups()), columns, sums)
            });
            assert!(bits(&dispatched) == bits(&general), "case {k}");
        }
    }

    /// The kernel that adds its rows onto the ball sums gives each contact the outputs of the
    /// kernel that does not, moments included, and each interior ball of a run the sums of
    /// accumulation's pass over the rows in row order, bit for bit; the runs' first balls,
    /// which accumulation gathers, get nothing. For the Hooke kernel with its lanes and the
    /// general one, with and without rotation, in one run and in runs of 64, 16 and 3 balls.
    #[test]
    fn adding_rows_onto_the_balls_gives_the_bits_of_the_pass_after_the_kernel() {
        let s = scene();
        let n = s.position.len();
        for run_length in [n, 64, 16, 3] {
            let adj = build_adjacency_with(n, &s.ends, &[], RunCut::Length(run_length));
            assert!(adj.runs_cover(n, s.ends.len()));
            assert_eq!(adj.runs.len(), n.div_ceil(run_length));
            let interior = |i: usize| {
                adj.runs
                    .iter()
                    .any(|r| (r.interior as usize..r.balls_end as usize).contains(&i))
            };
            for (general, rotation, viscous) in [
                (false, false, false),
                (false, true, false),
                (true, false, true),
                (true, true, false),
                (true, true, true),
            ] {
                let case = format!(
                    "runs of {run_length}, general {general}, rotation {rotation}, \
                     viscous {viscous}"
                );
                let (stored, ..) = steps_adding(&s, rotation, general, viscous, None);
                let (added, force, torque) =
                    steps_adding(&s, rotation, general, viscous, Some(&adj.runs));
                // every output column, the moments too (gathered lists read them)
                let (b, c) = (bits(&stored), bits(&added));
                assert_eq!(b, c, "{case}: contact outputs");
                // accumulation's pass over one run: rows in row order onto both balls
                let (mut f, mut t) = (vec![DVec3::ZERO; n], vec![DVec3::ZERO; n]);
                for (row, e) in s.ends.iter().enumerate() {
                    let (cf, cm) = (stored.3[row].0, stored.4[row]);
                    f[e.a as usize] -= cf;
                    t[e.a as usize] += cm.on_a;
                    if !e.is_wall() {
                        f[e.b as usize] += cf;
                        t[e.b as usize] += cm.on_b;
                    }
                }
                for i in 0..n {
                    let (f, t) = match interior(i) {
                        true => (f[i], if rotation { t[i] } else { DVec3::ZERO }),
                        false => (DVec3::ZERO, DVec3::ZERO),
                    };
                    assert_eq!(
                        force[i].0.to_array().map(f64::to_bits),
                        f.to_array().map(f64::to_bits),
                        "{case}: force on ball {i}"
                    );
                    assert_eq!(
                        torque[i].0.to_array().map(f64::to_bits),
                        t.to_array().map(f64::to_bits),
                        "{case}: torque on ball {i}"
                    );
                }
                let loaded = force.iter().filter(|x| x.0 != DVec3::ZERO).count();
                let interior_balls = adj.interior_balls();
                assert!(
                    2 * loaded > interior_balls && loaded <= interior_balls,
                    "{case}: {loaded} of {n} balls have forces added, {interior_balls} interior"
                );
            }
        }
    }

    /// The kernel adds rows only over runs that cut this table's balls and rows end to end:
    /// another table's length, another ball count, no runs, a gap or an overlap between
    /// runs, or a table not in `(a, b)` order each send it back to the plain kernel.
    #[test]
    fn runs_cover_only_the_table_they_were_cut_for() {
        let s = scene();
        let (n, rows) = (s.position.len(), s.ends.len());
        let adj = build_adjacency_with(n, &s.ends, &[], RunCut::Length(16));
        assert!(adj.runs_cover(n, rows));
        assert!(!adj.runs_cover(n, rows + 1), "a longer table");
        assert!(!adj.runs_cover(n, rows - 1), "a shorter table");
        assert!(!adj.runs_cover(n + 1, rows), "more balls");
        let mut no_runs = adj.clone();
        no_runs.runs.clear();
        assert!(!no_runs.runs_cover(n, rows), "no runs");
        let mut gap = adj.clone();
        gap.runs[2].rows_start += 1;
        assert!(!gap.runs_cover(n, rows), "rows between two runs");
        let mut overlap = adj.clone();
        overlap.runs[1].balls_end += 1;
        assert!(!overlap.runs_cover(n, rows), "balls in two runs");
        let mut unordered = adj.clone();
        unordered.own_first.clear();
        assert!(!unordered.runs_cover(n, rows), "a table in another order");
    }

    /// [`scene_of`] 256 balls with CSB states on its ball-ball rows. Of the neighbours' rows
    /// (which touch or nearly) 40% bonded, 15% bonded and yielded, 15% yielded without a bond,
    /// 5% broken after yield, 5% broken, the rest never bonded, with reference and plastic
    /// overlaps that let some yield this step and some flow; a tenth of the next neighbours'
    /// rows bonded and a tenth bonded and yielded (they are far apart, and break in tension);
    /// a third of the unbonded rows sliding; the walls' rows unbonded; most shear histories
    /// well inside the bonds' shear strength.
    fn csb_scene() -> Scene {
        let mut s = scene_of(256);
        let mut rng = SimRng::seeded(15);
        for (e, state) in s.ends.iter().zip(&mut s.state) {
            if e.is_wall() {
                continue;
            }
            let draw = rng.uniform();
            // neighbours touch or nearly, their bonds mostly hold; the others are mostly pulled
            // apart
            let (bonded, yielded) = if e.b == e.a + 1 {
                (0.4, 0.15)
            } else {
                (0.1, 0.1)
            };
            state.flags = if draw < bonded {
                flags::BONDED
            } else if draw < bonded + yielded {
                flags::BONDED | flags::YIELDED
            } else if draw < bonded + yielded + 0.15 {
                flags::YIELDED
            } else if draw < bonded + yielded + 0.2 {
                flags::BROKEN | flags::YIELDED
            } else if draw < bonded + yielded + 0.25 {
                flags::BROKEN
            } else {
                0
            };
            if !state.has(flags::BONDED) && rng.uniform() < 0.3 {
                state.flags |= flags::SLIDING;
            }
            // a contact never bonded yields sooner, so that some do in the first step
            state.reference_overlap = match state.flags & !flags::SLIDING {
                0 => rng.range(-4e-5, 0.0),
                _ => rng.range(-1e-5, 1e-5),
            };
            state.plastic_overlap = state.reference_overlap + rng.range(0.0, 2e-6);
            if state.has(flags::YIELDED) {
                state.yield_force = rng.range(0.05, 0.2);
            }
        }
        // most shear histories well inside the bonds' strength, a few near it; a yielded
        // bond's always inside, so that its groups meet the plastic flow rather than a break
        for (shear, state) in s.shear.iter_mut().zip(&s.state) {
            if rng.uniform() < 0.75 || state.has(flags::YIELDED) {
                shear.0 *= 0.3;
            }
        }
        s
    }

    /// The CSB law of [`csb_steps`].
    fn csb_law() -> CsbParams {
        CsbParams {
            stiffness: StiffnessRule::Direct { kn: 1e4, ks: 7e3 },
            friction: 0.3,
            strength: BondStrength {
                tensile: 1.0,
                shear: 0.12,
                unit: StrengthUnit::Force,
            },
            yield_strain: 0.17,
            rsc: 0.3,
        }
    }

    /// The CSB groups store bonds that have not yielded, bonds that have and unbonded
    /// contacts, on arrays and on AVX2 registers: a too careful group, one that handed every
    /// row of a kind back to `contact`, would keep the bits that
    /// `csb_groups_give_the_bits_of_contact_one_row_at_a_time` checks.
    #[test]
    fn csb_groups_store_each_kind_of_row() {
        let s = csb_scene();
        let (balls, walls) = bodies(&s);
        let p = csb_law();
        let viscous = Some(ViscousDamping {
            normal_ratio: 0.2,
            shear_ratio: 0.1,
        });
        for lanes in [None, avx2_groups()] {
            // bonds not yielded, yielded bonds, unbonded contacts
            let mut stored = [0; 3];
            for start in (0..s.ends.len()).step_by(BLOCK) {
                let rows = start..(start + BLOCK).min(s.ends.len());
                let ends = &s.ends[rows.clone()];
                let n = ends.len();
                let mut state = s.state[rows.clone()].to_vec();
                let mut shear = s.shear[rows.clone()].to_vec();
                let mut reading = vec![ContactReading::default(); n];
                let mut force = vec![ContactForce::default(); n];
                let mut moments = vec![ContactMoments::default(); n];
                let mut out = BlockOutputs {
                    state: &mut state,
                    reading: &mut reading,
                    shear: &mut shear,
                    force: &mut force,
                    moments: &mut moments,
                };
                let mut buffer = [Separation::default(); BLOCK];
                let (separations, checked, classes) =
                    block_separations(&balls, &walls, ends, &mut buffer, lanes);
                let mut cleared = RowBits::default();
                for i in classes.apart {
                    if !s.state[start + i].has(flags::BONDED) {
                        cleared = cleared.with(i);
                    }
                }
                let carrying = RowBits::first(n).minus(cleared);
                let block = CheckedBlock::new(checked, ends, separations, &out);
                // SAFETY: as in `general_block`
                let groups = unsafe {
                    csb_groups::CsbGroups::<true, true, true>::new(
                        &p,
                        viscous,
                        &balls,
                        1e-7,
                        (carrying, classes.touching),
                        block,
                        &s.stiffness[rows.clone()],
                        &mut out,
                    )
                };
                let grouped = groups.rows();
                let left = match lanes {
                    #[cfg(target_arch = "x86_64")]
                    Some(detected) => avx2::run(detected, groups),
                    _ => groups.one_at_a_time(),
                };
                for i in grouped.minus(left) {
                    let before = &s.state[start + i];
                    let k = match (before.has(flags::BONDED), before.has(flags::YIELDED)) {
                        (true, false) => 0,
                        (true, true) => 1,
                        (false, _) => 2,
                    };
                    stored[k] += 1;
                }
            }
            assert!(
                stored.iter().all(|&k| k >= 20),
                "AVX2 {}: bonds, yielded bonds, unbonded contacts stored {stored:?}",
                lanes.is_some()
            );
        }
    }

    /// `count` steps of [`csb_scene`] with the CSB law between balls and a linear one on the
    /// walls, through the general kernel with its CSB groups on the lanes `Some(avx2)`
    /// ([`F64s`] for `Some(None)`), or through [`contact`] for every row (`None`).
    fn csb_steps(
        s: &Scene,
        count: usize,
        (shear, rotation, viscous): (bool, bool, bool),
        lanes: Option<Avx2>,
    ) -> Outputs {
        let csb = csb_law();
        let models = ContactModels {
            ball_ball: ContactModel::CompressionSofteningBond(csb),
            ball_wall: ContactModel::Linear(LinearParams {
                stiffness: StiffnessRule::Direct { kn: 1e4, ks: 7e3 },
                friction: 0.3,
            }),
            viscous: viscous.then_some(ViscousDamping {
                normal_ratio: 0.2,
                shear_ratio: 0.1,
            }),
        };
        let (balls, walls) = bodies(s);
        let dt = 1e-7;
        let (out, ..) = steps_of(s, count, None, |columns, _| {
            macro_rules! kernels {
                ($($s:literal, $r:literal, $v:literal;)*) => {
                    match (shear, rotation, viscous, lanes) {
                        $(
                            ($s, $r, $v, Some(avx2)) => {
                                kernel::<$s, $r, $v>(&balls, &walls, &models, (dt, avx2), columns, None)
                            }
                            ($s, $r, $v, None) => for_each_block(columns, |ends, stiffness, _, mut out| {
                                for (i, e) in ends.iter().enumerate() {
                                    let g = separation(&balls, &walls, *e);
                                    contact::<$s, $r, $v>(
                                        &balls, &walls, &models, dt, *e, stiffness[i], g, out.row(i),
                                    );
                                }
                                None
                            }),
                        )*
                    }
                };
            }
            kernels! {
                false, false, false; false, false, true; false, true, false; false, true, true;
                true, false, false; true, false, true; true, true, false; true, true, true;
            }
        });
        out
    }

    /// The general kernel, its CSB groups on lanes (arrays, and AVX2 registers where the
    /// processor has them), gives the bits of `contact` on every row, after one step and
    /// after two, with each combination of shear, rotation and dashpots. The rows of the
    /// first step's groups (counted as the kernel makes them) cover bonds that stay intact,
    /// yield, break with a tensile force (in tension, or in shear while pulled) and break in
    /// shear while pressed, yielded bonds that flow and that do not, and unbonded contacts
    /// that hold, slide, yield, flow and are pulled to no force; each kind has groups whose
    /// four rows all hold and groups with a lane left to `contact`.
    #[test]
    fn csb_groups_give_the_bits_of_contact_one_row_at_a_time() {
        assert_eq!(
            ROWS_PER_TASK % BLOCK,
            0,
            "the blocks below are the kernel's"
        );
        let s = csb_scene();
        let (balls, walls) = bodies(&s);
        let touches = |i: usize| separation(&balls, &walls, s.ends[i]).overlap >= 0.0;
        // the rows the kernel groups: bonds between balls, yielded or not, and unbonded
        // contacts between balls that touch
        let grouped =
            |i: usize| !s.ends[i].is_wall() && (s.state[i].has(flags::BONDED) || touches(i));
        // a grouped row that held in the step: bonded as it was, yielded only if it was
        let held = |i: usize, after: &ContactState| {
            let kept = |flag: u8| after.has(flag) == s.state[i].has(flag);
            kept(flags::BONDED) && kept(flags::YIELDED)
        };
        for shear in [false, true] {
            for rotation in [false, true] {
                for viscous in [false, true] {
                    let features = (shear, rotation, viscous);
                    let case = format!("shear {shear}, rotation {rotation}, viscous {viscous}");
                    let [first, both] = [1, 2].map(|count| {
                        let one = csb_steps(&s, count, features, None);
                        for lanes in [None, avx2_groups()] {
                            let on_lanes = csb_steps(&s, count, features, Some(lanes));
                            assert!(
                                bits(&on_lanes) == bits(&one),
                                "{case}, {count} steps, AVX2 {}",
                                lanes.is_some()
                            );
                        }
                        one
                    });
                    // the first step's groups, as the kernel makes them: each block's bonds,
                    // then its unbonded contacts, four at a time
                    let mut groups = [[0; 2]; 2];
                    let mut in_group = vec![false; s.ends.len()];
                    for block in (0..s.ends.len()).collect::<Vec<_>>().chunks(BLOCK) {
                        for kind in [true, false] {
                            let rows: Vec<usize> = block
                                .iter()
                                .copied()
                                .filter(|&i| grouped(i) && s.state[i].has(flags::BONDED) == kind)
                                .collect();
                            for group in rows.chunks_exact(LANES) {
                                let all = group.iter().all(|&i| held(i, &first.0[i]));
                                groups[kind as usize][all as usize] += 1;
                                group.iter().for_each(|&i| in_group[i] = true);
                            }
                        }
                    }
                    assert!(
                        groups.iter().flatten().all(|&g| g >= 2),
                        "{case}: unbonded groups with a lane left, all held; bonded {groups:?}"
                    );
                    // what the scene's bonds did over the two steps
                    let mut seen = [0; 6];
                    let bonds = |&(i, _): &(usize, _)| in_group[i] && s.state[i].has(flags::BONDED);
                    for (i, state) in both.0.iter().enumerate().filter(bonds) {
                        let before = &s.state[i];
                        let k = if state.has(flags::BROKEN) {
                            if both.1[i].normal_force > 0.0 { 3 } else { 2 }
                        } else if !before.has(flags::YIELDED) {
                            state.has(flags::YIELDED) as usize
                        } else if state.plastic_overlap != before.plastic_overlap {
                            4
                        } else {
                            5
                        };
                        seen[k] += 1;
                    }
                    let pressed = if shear { seen[3] >= 1 } else { seen[3] == 0 };
                    assert!(
                        seen[0] > 20 && seen[1] >= 2 && seen[2] >= 2 && pressed,
                        "{case}: intact, yielded, broken pulled, broken pressed {seen:?}"
                    );
                    assert!(
                        seen[4] >= 2 && seen[5] >= 2,
                        "{case}: yielded bonds that flowed, that did not {seen:?}"
                    );
                    // and the first step's groups of unbonded contacts
                    let mut seen = [0; 5];
                    let unbonded =
                        |&(i, _): &(usize, _)| in_group[i] && !s.state[i].has(flags::BONDED);
                    for (i, state) in first.0.iter().enumerate().filter(unbonded) {
                        let before = &s.state[i];
                        let k = if !before.has(flags::YIELDED) && state.has(flags::YIELDED) {
                            2
                        } else if state.plastic_overlap != before.plastic_overlap {
                            3
                        } else if first.1[i].normal_force == 0.0 {
                            4
                        } else {
                            state.has(flags::SLIDING) as usize
                        };
                        seen[k] += 1;
                    }
                    // without shear the flag stays as it was, on every row
                    let slid = if shear {
                        seen[1] >= 2
                    } else {
                        (0..s.ends.len()).all(|i| {
                            first.0[i].has(flags::SLIDING) == s.state[i].has(flags::SLIDING)
                        })
                    };
                    assert!(
                        seen[0] >= 2 && slid && seen[2] >= 1 && seen[3] >= 2 && seen[4] >= 1,
                        "{case}: unbonded that held, slid, yielded, flowed, pulled {seen:?}"
                    );
                }
            }
        }
    }

    fn bits(o: &Outputs) -> Vec<u64> {
        let mut b = Vec::new();
        for i in 0..o.0.len() {
            let state = o.0[i];
            b.push(u64::from(state.flags));
            b.extend(
                [
                    state.plastic_overlap,
                    state.yield_force,
                    state.reference_overlap,
                ]
                .map(f64::to_bits),
            );
            b.extend([o.1[i].normal_force, o.1[i].overlap].map(f64::to_bits));
            for v in [o.2[i].0, o.3[i].0, o.4[i].on_a, o.4[i].on_b] {
                b.extend(v.to_array().map(f64::to_bits));
            }
        }
        b
    }

    /// The Hooke-history kernel, with its lanes, gives the bits of the general kernel's
    /// Hooke-history path, one contact at a time, with and without rotation (viscous
    /// damping is not part of this law on either path).
    #[test]
    fn hooke_kernel_gives_the_bits_of_the_general_path() {
        let s = scene();
        for rotation in [false, true] {
            let fast = run(&s, rotation, false, false);
            let touching = fast.1.iter().filter(|r| r.overlap >= 0.0).count();
            let sliding = fast.0.iter().filter(|c| c.has(flags::SLIDING)).count();
            assert!(touching > 20 && touching < fast.1.len() - 20, "{touching}");
            assert!(sliding > 5 && sliding < touching, "{sliding} of {touching}");
            assert!(fast.4.iter().any(|m| m.on_a != DVec3::ZERO) == rotation);
            for viscous in [false, true] {
                let general = run(&s, rotation, true, viscous);
                assert!(
                    bits(&fast) == bits(&general),
                    "rotation {rotation}, viscous {viscous}"
                );
            }
        }
    }

    /// The Hooke kernel's groups give the same bits on AVX2 registers as on `F64s`, in every
    /// output column and every ball sum, with and without rotation; on a processor without
    /// AVX2 only `F64s` run.
    #[test]
    fn hooke_groups_give_the_same_bits_on_avx2_registers_and_on_arrays() {
        let Some(avx2) = avx2_groups() else {
            eprintln!("no AVX2 on this processor: the kernel's groups run on F64s alone");
            return;
        };
        let s = scene();
        let (law, wall_law) = hooke_laws();
        let (balls, walls) = bodies(&s);
        let adj = build_adjacency_with(s.position.len(), &s.ends, &[], RunCut::Length(16));
        for rotation in [false, true] {
            let on = |avx2: Avx2| {
                two_steps(&s, Some(&adj.runs), |columns, sums| {
                    let params = ((&law, &wall_law), (1e-7, avx2));
                    match rotation {
                        false => {
                            hooke_kernel::<false>(&balls, &walls, params.0, params.1, columns, sums)
                        }
                        true => {
                            hooke_kernel::<true>(&balls, &walls, params.0, params.1, columns, sums)
                        }
                    }
                })
            };
            let ((arrays, fa, ta), (registers, fr, tr)) = (on(None), on(Some(avx2)));
            let sum_bits = |f: &[Force], t: &[Torque]| -> Vec<[u64; 3]> {
                f.iter()
                    .map(|x| x.0)
                    .chain(t.iter().map(|x| x.0))
                    .map(|v| v.to_array().map(f64::to_bits))
                    .collect()
            };
            assert!(
                bits(&arrays) == bits(&registers),
                "rotation {rotation}: rows"
            );
            assert!(
                sum_bits(&fa, &ta) == sum_bits(&fr, &tr),
                "rotation {rotation}: sums"
            );
            assert!(fa.iter().any(|f| f.0 != DVec3::ZERO));
        }
    }

    /// A row that names a ball past the ball columns is caught by the block's check, before
    /// any unchecked read, on arrays and on AVX2 registers alike.
    #[test]
    fn a_row_naming_a_ball_past_the_columns_is_caught_before_it_is_read() {
        let s = scene();
        let (balls, walls) = bodies(&s);
        let n = s.position.len() as u32;
        for broken in [ContactEnds { a: 0, b: n }, ContactEnds { a: n, b: 1 }] {
            let mut ends = vec![ContactEnds { a: 0, b: 1 }; 3];
            ends.push(broken);
            for avx2 in [None, avx2_groups()] {
                let caught = std::panic::catch_unwind(|| {
                    let mut buffer = [Separation::default(); BLOCK];
                    let _ = block_separations(&balls, &walls, &ends, &mut buffer, avx2);
                });
                let payload = caught.expect_err("a broken row is caught");
                let message = payload
                    .downcast_ref::<&str>()
                    .map(|m| m.to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                assert!(
                    message.contains("a contact's balls are in the ball columns"),
                    "{broken:?}: {message}"
                );
            }
        }
    }

    /// The separations on AVX2 registers give each row the bits of [`separation`]: over
    /// ball-ball rows, floors, a removed wall, coincident centres and a centre gone NaN, with
    /// the groups of four starting at each offset.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn separations_on_avx2_registers_give_the_bits_of_one_row_at_a_time() {
        let Some(detected) = avx2_groups() else {
            eprintln!("no AVX2 on this processor: the separations run one row at a time");
            return;
        };
        let mut s = scene();
        s.position[1] = s.position[0];
        s.position[9].0.y = f64::NAN;
        let (balls, walls) = bodies(&s);
        // block by block, as the kernels run them; the one-row-at-a-time path's classes too
        let seps = |ends: &[ContactEnds]| {
            let mut out = vec![Separation::default(); ends.len()];
            let mut classes = Vec::new();
            for (e, o) in ends.chunks(BLOCK).zip(out.chunks_mut(BLOCK)) {
                let work = BlockSeparations {
                    balls: &balls,
                    walls: &walls,
                    ends: e,
                    out: o,
                };
                let (_, on_lanes) = avx2::run(detected, work);
                let mut buffer = [Separation::default(); BLOCK];
                let (.., one_at_a_time) = block_separations(&balls, &walls, e, &mut buffer, None);
                assert_eq!(on_lanes, one_at_a_time);
                classes.push(on_lanes);
            }
            (out, classes)
        };
        let sep_bits =
            |g: &Separation| (g.normal.to_array().map(f64::to_bits), g.overlap.to_bits());
        // longer lists than the scene's, so that many fours are all ball-ball
        let n = s.position.len() as u32;
        let mut table = Vec::new();
        for a in 0..n {
            table.extend((a + 1..(a + 6).min(n)).map(|b| ContactEnds { a, b }));
            if a % 7 == 0 {
                table.push(ContactEnds { a, b: WALL_BIT | 1 });
            }
            if a % 11 == 0 {
                table.push(ContactEnds { a, b: WALL_BIT });
            }
        }
        let mut in_fours = 0;
        let mut seen = [0; 3];
        for start in 0..LANES {
            let ends = &table[start..];
            let (out, classes) = seps(ends);
            for (row, (g, e)) in out.iter().zip(ends).enumerate() {
                let one = separation(&balls, &walls, *e);
                assert_eq!(
                    sep_bits(g),
                    sep_bits(&one),
                    "offset {start}, row {row}: {e:?}"
                );
                // the class the Hooke kernel gives the row
                let (c, i) = (classes[row / BLOCK], row % BLOCK);
                let touching = !e.is_wall() && one.overlap >= 0.0;
                assert_eq!(c.touching.contains(i), touching, "row {row}: {e:?}");
                assert_eq!(c.apart.contains(i), one.overlap < 0.0, "row {row}: {e:?}");
                seen[if touching {
                    0
                } else if one.overlap < 0.0 {
                    1
                } else {
                    2
                }] += 1;
            }
            in_fours += ends
                .chunks_exact(LANES)
                .filter(|four| four.iter().all(|e| !e.is_wall()))
                .count();
        }
        assert!(in_fours > 10, "{in_fours}");
        assert!(
            seen.iter().all(|&k| k > 0),
            "touching, apart, neither: {seen:?}"
        );
        assert!(table.len() > BLOCK, "{} rows", table.len());
        let coincident = separation(&balls, &walls, ContactEnds { a: 0, b: 1 });
        assert_eq!(
            (coincident.normal, coincident.overlap),
            (DVec3::Z, s.radius[0].0 + s.radius[1].0)
        );
    }
}

//! Force accumulation: each ball sums the forces of its contacts in a fixed order (its list
//! in the adjacency built at the last rebuild), in parallel and without atomics, so the sums
//! are the same bits on any number of threads. In a table in `(a, b)` order most balls take
//! their rows' forces in one pass over their run's rows, which visits each list in its own
//! order ([`BallRun`]); the others, the runs' heads, gather their lists. In a step the
//! force kernel makes that pass itself, block by block while the rows are in cache
//! ([`ForcesScattered`]), and this system gathers the heads. Walls sum their contacts too.

use bevy_ecs::prelude::*;
use glam::DVec3;
use rayon::prelude::*;

use super::broadphase::{BallRun, ContactAdjacency};
use super::contact::row_bits::RowBits;
use super::step_timing::RunTiming;
use crate::components::*;
use crate::parallel::{ROWS_PER_TASK, map_reduce_parts};
use crate::resources::ModelFeatures;
use crate::table::single_chunk;

/// Set by the force kernel when it has already added this step's rows onto the interior
/// balls of every [`BallRun`], as this system's pass over each run would ([`add_run_rows`]):
/// accumulation then only gathers the lists of the runs' heads (the balls before each
/// run's interior) and sums the walls, and clears it.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ForcesScattered(pub bool);

/// Zeroes ball forces and torques and wall forces (set `ResetForces`).
pub fn reset_forces(
    mut balls: Query<(&mut Force, &mut Torque), With<Ball>>,
    mut walls: Query<&mut WallForce, With<Wall>>,
    features: Res<ModelFeatures>,
    adjacency: Option<Res<ContactAdjacency>>,
) {
    if let Ok(chunks) = balls.contiguous_iter_mut()
        && let Some((mut f, mut t)) = single_chunk(chunks, "balls")
    {
        // in parallel: at two threads a serial fill cost a fifth of the accumulation's time
        // (docs/performance.md); a fill, so the tasks cannot change the result. Cut where
        // the kernel's runs are, so each run's sums are zeroed in its thread's cache
        let (parts, start) = ContactAdjacency::ball_parts(adjacency.as_deref(), f.len());
        let f = f.bypass_change_detection();
        if features.rotation {
            let t = t.bypass_change_detection();
            map_reduce_parts(
                parts,
                &start,
                (f, t),
                &|_, (f, t): (&mut [Force], &mut [Torque])| {
                    f.fill(Force::default());
                    t.fill(Torque::default());
                },
                &|(), ()| (),
            );
        } else {
            map_reduce_parts(
                parts,
                &start,
                f,
                &|_, f: &mut [Force]| f.fill(Force::default()),
                &|(), ()| (),
            );
        }
    }
    for mut w in walls.iter_mut() {
        w.0 = DVec3::ZERO;
    }
}

/// Adds contact forces (and moments, with rotation) onto balls and walls (set `Accumulate`).
///
/// In a table in `(a, b)` order, each [`BallRun`] is one task. Its interior balls take their
/// rows' forces as the rows come, in row order: one pass over the run's rows, which a
/// ball's gathered list would visit in the same order, so the sums are the same bits. The
/// run's heads, its first balls, which rows of the run before can touch, gather their lists
/// (`gathered`). After the force kernel's pass ([`ForcesScattered`]) only the heads gather.
/// Tables in another order gather every ball. Walls sum their contacts beside the balls.
pub fn accumulate_forces(
    mut balls: Query<(&mut Force, &mut Torque), With<Ball>>,
    contacts: Query<(&ContactEnds, &ContactForce, &ContactMoments), With<Contact>>,
    mut walls: Query<(&WallId, &mut WallForce), With<Wall>>,
    adjacency: Res<ContactAdjacency>,
    features: Res<ModelFeatures>,
    mut scattered: Option<ResMut<ForcesScattered>>,
) {
    let Ok(contact_chunks) = contacts.contiguous_iter() else {
        return;
    };
    let Some((ends, cforce, cmoment)) = single_chunk(contact_chunks, "contacts") else {
        return;
    };
    let Ok(ball_chunks) = balls.contiguous_iter_mut() else {
        return;
    };
    let Some((mut force, mut torque)) = single_chunk(ball_chunks, "balls") else {
        return;
    };
    let force = force.bypass_change_detection();
    let torque = torque.bypass_change_detection();
    let adj = &*adjacency;
    if adj.offsets.len() != force.len() + 1 {
        return; // no rebuild yet: no contacts
    }
    let rotation = features.rotation;
    let outputs = ContactOutputs {
        ends,
        force: cforce,
        moments: cmoment,
    };
    // runs only over a table in (a, b) order, and only if they cover the balls; otherwise
    // every ball gathers
    // used once: accumulation run again without the kernel (a bench, a test) makes its pass
    let added_by_kernel = scattered
        .as_deref_mut()
        .is_some_and(|s| std::mem::take(&mut s.0));
    let runs_cover = adj.runs_cover(force.len(), ends.len());
    let outputs = &outputs;
    // the walls' sums beside the balls': after the kernel's pass, the walls were a third of
    // accumulation's time at 2 threads in the peer scene, on one thread
    // (docs/performance.md, "Tenth session")
    let walls = || {
        for (id, mut wf) in walls.iter_mut() {
            if let Some(rows) = adj.wall_contacts.get(id.0 as usize) {
                let mut sum = DVec3::ZERO;
                for &r in rows {
                    sum += outputs.force[r as usize].0;
                }
                wf.0 += sum;
            }
        }
    };
    if added_by_kernel {
        // this step's kernel found runs that cover the balls and the rows
        // (`ContactAdjacency::runs_cover`), and added every run's rows onto its interior
        // balls: each run's heads gather on the run's thread, the walls beside the first
        let sums = RunSums {
            runs: &adj.runs,
            force,
            torque,
            timing: None,
        };
        gather_run_heads(adj, outputs, sums, rotation, Some(walls));
        return;
    }
    let balls = || {
        if runs_cover {
            let sums = RunSums {
                runs: &adj.runs,
                force,
                torque,
                timing: None,
            };
            accumulate_runs(adj, outputs, sums, rotation);
        } else {
            gather_every_ball(adj, outputs, force, torque, rotation);
        }
    };
    rayon::join(balls, walls);
}

/// Every ball gathers its list, in tasks of [`ROWS_PER_TASK`] balls: a table in another
/// order than `(a, b)`, or without runs.
fn gather_every_ball(
    adj: &ContactAdjacency,
    outputs: &ContactOutputs,
    force: &mut [Force],
    torque: &mut [Torque],
    rotation: bool,
) {
    gather_balls(adj, outputs, 0, force, torque, rotation, ROWS_PER_TASK);
}

/// Balls `first..` (`force` and `torque` are theirs) gather their lists onto their sums, in
/// tasks of `per_task` balls.
fn gather_balls(
    adj: &ContactAdjacency,
    c: &ContactOutputs,
    first: usize,
    force: &mut [Force],
    torque: &mut [Torque],
    rotation: bool,
    per_task: usize,
) {
    (
        force.par_chunks_mut(per_task),
        torque.par_chunks_mut(per_task),
    )
        .into_par_iter()
        .enumerate()
        .for_each(|(k, (f, t))| gather_onto(adj, c, first + k * per_task, f, t, rotation));
}

/// Balls `first..` (`force` and `torque` are theirs) gather their lists onto their sums, in
/// one loop: a task of [`gather_balls`], and a run's heads in [`accumulate_run`].
fn gather_onto(
    adj: &ContactAdjacency,
    c: &ContactOutputs,
    first: usize,
    force: &mut [Force],
    torque: &mut [Torque],
    rotation: bool,
) {
    for (i, (f, t)) in (first..).zip(force.iter_mut().zip(torque)) {
        let (fi, ti) = gathered(adj, c, i, rotation);
        f.0 += fi;
        if rotation {
            t.0 += ti;
        }
    }
}

/// The contact columns accumulation reads.
struct ContactOutputs<'a> {
    ends: &'a [ContactEnds],
    force: &'a [ContactForce],
    moments: &'a [ContactMoments],
}

/// The ball sums of some consecutive runs: the runs, and the sums of their balls (from the
/// first run's `balls_start`). Accumulation's pass and the force kernel's both halve them
/// down to one run a task ([`RunSums::halves`]), with no allocation.
pub struct RunSums<'a> {
    /// The runs that cut the balls and the rows; one task each.
    pub runs: &'a [BallRun],
    /// Ball forces.
    pub force: &'a mut [Force],
    /// Ball torques.
    pub torque: &'a mut [Torque],
    /// Where the force kernel's pass times each run's task, and the index of `runs[0]`
    /// there (`None`: not timed).
    pub timing: Option<(&'a RunTiming, usize)>,
}

impl<'a> RunSums<'a> {
    /// The first half of the runs and the rest, each with its balls' sums. At least two runs.
    pub fn halves(self) -> (Self, Self) {
        let (low, high) = self.runs.split_at(self.runs.len() / 2);
        let cut = (high[0].balls_start - low[0].balls_start) as usize;
        let (f_low, f_high) = self.force.split_at_mut(cut);
        let (t_low, t_high) = self.torque.split_at_mut(cut);
        let timing_high = self.timing.map(|(t, first)| (t, first + low.len()));
        (
            RunSums {
                runs: low,
                force: f_low,
                torque: t_low,
                timing: self.timing,
            },
            RunSums {
                runs: high,
                force: f_high,
                torque: t_high,
                timing: timing_high,
            },
        )
    }
}

/// Each of `sums.runs` over its own balls, halved with `rayon::join` down to one run a task.
fn accumulate_runs(adj: &ContactAdjacency, c: &ContactOutputs, sums: RunSums, rotation: bool) {
    match sums.runs {
        [] => {}
        [run] => {
            if rotation {
                accumulate_run::<true>(adj, c, run, sums.force, sums.torque);
            } else {
                accumulate_run::<false>(adj, c, run, sums.force, sums.torque);
            }
        }
        _ => {
            let (low, high) = sums.halves();
            rayon::join(
                || accumulate_runs(adj, c, low, rotation),
                || accumulate_runs(adj, c, high, rotation),
            );
        }
    }
}

/// One [`BallRun`], whose balls are `force` and `torque`: its rows in row order onto its
/// interior balls, then the lists of its heads, the balls before `run.interior`.
fn accumulate_run<const ROTATION: bool>(
    adj: &ContactAdjacency,
    c: &ContactOutputs,
    run: &BallRun,
    force: &mut [Force],
    torque: &mut [Torque],
) {
    let base = run.balls_start as usize;
    let interior = run.interior as usize;
    let rows = run.rows_start as usize..run.rows_end as usize;
    add_run_rows::<ROTATION>(
        (
            &c.ends[rows.clone()],
            &c.force[rows.clone()],
            &c.moments[rows],
        ),
        run,
        force,
        torque,
    );
    let heads = (interior.max(base) - base).min(force.len());
    gather_onto(
        adj,
        c,
        base,
        &mut force[..heads],
        &mut torque[..heads],
        ROTATION,
    );
}

/// Consecutive rows of the contact table: their ends, forces and moments.
pub type TableRows<'a> = (&'a [ContactEnds], &'a [ContactForce], &'a [ContactMoments]);

/// Adds rows of `run` (any consecutive rows of it, in order) onto its interior balls, whose
/// sums are `force` and `torque` (the run's balls from `run.balls_start`): body 1 takes minus
/// the force and its moment, a ball body 2 the force and its moment. Accumulation's pass
/// and the force kernel's (which adds each block while it is in cache) both come here, so
/// they give the same bits.
#[inline(always)]
pub fn add_run_rows<const ROTATION: bool>(
    (ends, cforce, cmoment): TableRows,
    run: &BallRun,
    force: &mut [Force],
    torque: &mut [Torque],
) {
    add_onto_interior::<ROTATION>(ends.iter().zip(cforce).zip(cmoment), run, force, torque);
}

/// [`add_run_rows`] over the rows `at` of `rows` alone (increasing): the force kernel leaves
/// out the gaps, whose force and moments it stored as +0.0. That keeps the bits, because the
/// sums enter the kernel as +0.0 and so are never -0.0 (in IEEE round-to-nearest, `s + y` and
/// `s - y` are -0.0 only where `s` is -0.0 and `y` a zero), and adding or subtracting a zero
/// leaves every other `s` as it is (a NaN stays a NaN).
#[inline(always)]
pub fn add_run_rows_at<const ROTATION: bool>(
    (ends, cforce, cmoment): TableRows,
    at: RowBits,
    run: &BallRun,
    force: &mut [Force],
    torque: &mut [Torque],
) {
    let len = ends.len();
    // one test for every row of the three columns
    assert!(
        cforce.len() == len && cmoment.len() == len && at.below(len),
        "the rows are in the block's columns"
    );
    let rows = at.map(|i| {
        // SAFETY: `i` is below `len`, the length of all three columns (checked above)
        unsafe {
            (
                (ends.get_unchecked(i), cforce.get_unchecked(i)),
                cmoment.get_unchecked(i),
            )
        }
    });
    add_onto_interior::<ROTATION>(rows, run, force, torque);
}

/// The loop of [`add_run_rows`] and [`add_run_rows_at`], over any rows of `run` in order.
#[inline(always)]
fn add_onto_interior<'r, const ROTATION: bool>(
    rows: impl Iterator<Item = ((&'r ContactEnds, &'r ContactForce), &'r ContactMoments)>,
    run: &BallRun,
    force: &mut [Force],
    torque: &mut [Torque],
) {
    // the interior balls' sums, indexed from `interior`: one unsigned test per body finds a
    // ball of the interior, and also rejects heads, balls past the run and walls (whose
    // `b` has the top bit set), with no bounds check left to make
    let heads = (run.interior.max(run.balls_start) - run.balls_start) as usize;
    let interior = run.interior as usize;
    let heads = heads.min(force.len());
    let force = &mut force[heads..];
    let n = force.len();
    let torque = &mut torque[heads..][..n];
    for ((e, cf), cm) in rows {
        let a = (e.a as usize).wrapping_sub(interior);
        if a < n {
            force[a].0 -= cf.0;
            if ROTATION {
                torque[a].0 += cm.on_a;
            }
        }
        let b = (e.b as usize).wrapping_sub(interior);
        if b < n {
            force[b].0 += cf.0;
            if ROTATION {
                torque[b].0 += cm.on_b;
            }
        }
    }
}

/// Balls gathered in one task by [`gather_run_heads`]: a head's list is short, and the heads
/// of two runs are a few thousand balls in the peer scene.
const HEADS_PER_TASK: usize = 256;

/// After the force kernel's pass over each run ([`ForcesScattered`]): each run's heads, the
/// balls before its interior, gather their lists, in tasks of [`HEADS_PER_TASK`] balls, so
/// that the heads of one run do not fall to one thread. A head takes nothing in the pass,
/// so it gets `0 + list`, as in [`accumulate_run`]. The runs are halved as the kernel
/// halves them, so each run's heads start on the thread that computed the run's rows;
/// `beside` (the walls' sums) runs with the first run.
fn gather_run_heads(
    adj: &ContactAdjacency,
    c: &ContactOutputs,
    sums: RunSums,
    rotation: bool,
    beside: Option<impl FnOnce() + Send>,
) {
    match sums.runs {
        [] => beside.into_iter().for_each(|f| f()),
        [run] => {
            let first = run.balls_start as usize;
            let heads = ((run.interior.min(run.balls_end)) as usize).saturating_sub(first);
            let heads = heads.min(sums.force.len());
            let (f, t) = (&mut sums.force[..heads], &mut sums.torque[..heads]);
            match beside {
                Some(walls) => {
                    rayon::join(walls, || {
                        gather_balls(adj, c, first, f, t, rotation, HEADS_PER_TASK)
                    });
                }
                None => gather_balls(adj, c, first, f, t, rotation, HEADS_PER_TASK),
            }
        }
        _ => {
            let (low, high) = sums.halves();
            rayon::join(
                || gather_run_heads(adj, c, low, rotation, beside),
                || gather_run_heads(adj, c, high, rotation, None::<fn()>),
            );
        }
    }
}

/// Ball `i`'s force and moment sums over its list, in list order.
#[inline]
fn gathered(
    adj: &ContactAdjacency,
    c: &ContactOutputs,
    i: usize,
    rotation: bool,
) -> (DVec3, DVec3) {
    let (cforce, cmoment) = (c.force, c.moments);
    let mut f = DVec3::ZERO;
    let mut t = DVec3::ZERO;
    let (start, end) = (adj.offsets[i] as usize, adj.offsets[i + 1] as usize);
    if let Some(&own) = adj.own_first.get(i) {
        // a table in (a, b) order: the list is the body-2 entries, then the ball's own
        // rows, read here as one run of the table; the list's order, so the same sums
        let own = own as usize;
        for &entry in &adj.entries[start..own] {
            let row = (entry >> 1) as usize;
            f += cforce[row].0;
            if rotation {
                t += cmoment[row].on_b;
            }
        }
        if own < end {
            let first = (adj.entries[own] >> 1) as usize;
            let rows = first..first + (end - own);
            for (cf, cm) in cforce[rows.clone()].iter().zip(&cmoment[rows]) {
                f -= cf.0;
                if rotation {
                    t += cm.on_a;
                }
            }
        }
    } else {
        for &entry in &adj.entries[start..end] {
            let row = (entry >> 1) as usize;
            if entry & 1 == 0 {
                f -= cforce[row].0;
                if rotation {
                    t += cmoment[row].on_a;
                }
            } else {
                f += cforce[row].0;
                if rotation {
                    t += cmoment[row].on_b;
                }
            }
        }
    }
    (f, t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::systems::broadphase::{ADDED_ENTRY_COST, RunCut, build_adjacency_with};

    /// A small linear congruential generator: tests need varied numbers, not good ones.
    struct Lcg(u64);

    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            self.0 >> 11
        }
        /// A value whose magnitude spans six decades, so that the order of a sum shows.
        fn value(&mut self) -> f64 {
            let m = (self.next() % 1000) as f64 / 1000.0 - 0.5;
            m * 10f64.powi((self.next() % 7) as i32 - 3)
        }
        fn vector(&mut self) -> DVec3 {
            DVec3::new(self.value(), self.value(), self.value())
        }
    }

    /// A table in `(a, b)` order: each ball touches up to three balls at most `reach` rows
    /// above it, and now and then a wall (whose rows sort last).
    fn table(n: usize, reach: usize, rng: &mut Lcg) -> Vec<ContactEnds> {
        let mut ends = Vec::new();
        for a in 0..n as u32 {
            let mut bs: Vec<u32> = (0..3)
                .map(|_| a + 1 + (rng.next() % reach as u64) as u32)
                .filter(|&b| (b as usize) < n)
                .collect();
            bs.sort_unstable();
            bs.dedup();
            ends.extend(bs.into_iter().map(|b| ContactEnds { a, b }));
            if rng.next().is_multiple_of(5) {
                ends.push(ContactEnds { a, b: WALL_BIT });
            }
        }
        ends
    }

    fn bits(v: DVec3) -> [u64; 3] {
        [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()]
    }

    /// Random forces and moments for the rows of `ends`.
    fn outputs(ends: &[ContactEnds], rng: &mut Lcg) -> (Vec<ContactForce>, Vec<ContactMoments>) {
        let force = ends.iter().map(|_| ContactForce(rng.vector())).collect();
        let moments = ends
            .iter()
            .map(|_| ContactMoments {
                on_a: rng.vector(),
                on_b: rng.vector(),
            })
            .collect();
        (force, moments)
    }

    /// Accumulation in `adj`'s runs gives every ball the bits of its gathered list, with and
    /// without moments; so does the force kernel's way, each run's rows added a few at a
    /// time and then the heads gathered.
    fn assert_runs_match_gathering(adj: &ContactAdjacency, c: &ContactOutputs, n: usize) {
        for (rotation, kernel_way) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut f = vec![Force::default(); n];
            let mut t = vec![Torque::default(); n];
            if kernel_way {
                let add = match rotation {
                    true => add_run_rows::<true>,
                    false => add_run_rows::<false>,
                };
                for run in &adj.runs {
                    let balls = run.balls_start as usize..run.balls_end as usize;
                    let rows = run.rows_start as usize..run.rows_end as usize;
                    for start in rows.clone().step_by(5) {
                        let b = start..(start + 5).min(rows.end);
                        let (fb, tb) = (&mut f[balls.clone()], &mut t[balls.clone()]);
                        let (e, cf, cm) = (&c.ends[b.clone()], &c.force[b.clone()], &c.moments[b]);
                        add((e, cf, cm), run, fb, tb);
                    }
                }
                let sums = RunSums {
                    runs: &adj.runs,
                    force: &mut f,
                    torque: &mut t,
                    timing: None,
                };
                gather_run_heads(adj, c, sums, rotation, None::<fn()>);
            } else {
                let sums = RunSums {
                    runs: &adj.runs,
                    force: &mut f,
                    torque: &mut t,
                    timing: None,
                };
                accumulate_runs(adj, c, sums, rotation);
            }
            for i in 0..n {
                let (gf, gt) = gathered(adj, c, i, rotation);
                assert_eq!(bits(f[i].0), bits(DVec3::ZERO + gf), "force of ball {i}");
                let want = if rotation {
                    DVec3::ZERO + gt
                } else {
                    DVec3::ZERO
                };
                assert_eq!(bits(t[i].0), bits(want), "torque of ball {i}");
            }
        }
    }

    #[test]
    fn runs_give_the_bits_of_the_gathered_lists() {
        let mut rng = Lcg(7);
        for (n, reach, run_length) in [(200, 7, 16), (200, 40, 16), (50, 3, 1), (64, 10, 64)] {
            let ends = table(n, reach, &mut rng);
            let (force, moments) = outputs(&ends, &mut rng);
            let adj = build_adjacency_with(n, &ends, &[], RunCut::Length(run_length));
            assert_eq!(adj.runs.len(), n.div_ceil(run_length));
            let scattered = adj.interior_balls();
            if reach < run_length {
                assert!(
                    scattered > n / 2,
                    "most balls are interior: {scattered} of {n}"
                );
            }
            let c = ContactOutputs {
                ends: &ends,
                force: &force,
                moments: &moments,
            };
            assert_runs_match_gathering(&adj, &c, n);
        }
    }

    /// Leaving out the rows whose force and moments are +0.0 (the gaps the force kernel
    /// skips) gives the bits of adding every row, signs of zero included: the kept rows hold
    /// +0.0 and -0.0 components too, and some balls' sums are made only of those.
    #[test]
    fn rows_left_out_at_plus_zero_keep_the_bits_of_every_row() {
        let mut rng = Lcg(23);
        let n = 300;
        let ends = table(n, 12, &mut rng);
        let (mut force, mut moments) = outputs(&ends, &mut rng);
        let mut kept = Vec::new();
        for (i, (f, m)) in force.iter_mut().zip(&mut moments).enumerate() {
            match rng.next() % 4 {
                // a gap: what the kernel stores for one
                0 => (*f, *m) = (ContactForce::default(), ContactMoments::default()),
                // a touching contact that carries signed zeros
                1 => {
                    f.0 = DVec3::new(-0.0, 0.0, f.0.z);
                    m.on_a = DVec3::new(0.0, -0.0, -0.0);
                    kept.push(i);
                }
                _ => kept.push(i),
            }
        }
        assert!(kept.len() > n && kept.len() < ends.len() - n / 2);
        let adj = build_adjacency_with(n, &ends, &[], RunCut::Length(32));
        for rotation in [false, true] {
            let sums = |only_kept: bool| {
                let mut f = vec![Force::default(); n];
                let mut t = vec![Torque::default(); n];
                for run in &adj.runs {
                    let balls = run.balls_start as usize..run.balls_end as usize;
                    let (fb, tb) = (&mut f[balls.clone()], &mut t[balls]);
                    // block by block, as the kernel adds them
                    let (start, end) = (run.rows_start as usize, run.rows_end as usize);
                    for from in (start..end).step_by(RowBits::CAPACITY) {
                        let rows = from..(from + RowBits::CAPACITY).min(end);
                        let table = (
                            &ends[rows.clone()],
                            &force[rows.clone()],
                            &moments[rows.clone()],
                        );
                        let at = kept
                            .iter()
                            .filter(|&&i| rows.contains(&i))
                            .fold(RowBits::default(), |at, &i| at.with(i - rows.start));
                        match (only_kept, rotation) {
                            (true, true) => add_run_rows_at::<true>(table, at, run, fb, tb),
                            (true, false) => add_run_rows_at::<false>(table, at, run, fb, tb),
                            (false, true) => add_run_rows::<true>(table, run, fb, tb),
                            (false, false) => add_run_rows::<false>(table, run, fb, tb),
                        }
                    }
                }
                let forces = f.iter().map(|x| bits(x.0));
                let all: Vec<[u64; 3]> = forces.chain(t.iter().map(|x| bits(x.0))).collect();
                all
            };
            assert_eq!(sums(true), sums(false), "rotation {rotation}");
        }
        let zero_sums = (0..n)
            .filter(|&i| {
                let own = ends.iter().enumerate().filter(|(_, e)| e.a as usize == i);
                own.clone().count() > 0 && own.clone().all(|(r, _)| force[r].0.x == 0.0)
            })
            .count();
        assert!(zero_sums > 0, "some balls' x sums are zeros alone");
    }

    /// Runs cut for a thread count cover the balls in order, cost about the same each (their
    /// rows, and what they add onto their interior balls), and keep the bits.
    #[test]
    fn balanced_runs_cost_the_same_and_keep_the_bits() {
        let mut rng = Lcg(11);
        let n = 3000;
        let ends = table(n, 30, &mut rng);
        let (force, moments) = outputs(&ends, &mut rng);
        let c = ContactOutputs {
            ends: &ends,
            force: &force,
            moments: &moments,
        };
        for threads in [1, 2, 3, 5] {
            let adj = build_adjacency_with(n, &ends, &[], RunCut::Balanced(threads));
            assert_eq!(adj.runs.len(), threads);
            assert_eq!(adj.runs[0].balls_start, 0);
            assert_eq!(adj.runs[threads - 1].balls_end as usize, n);
            for w in adj.runs.windows(2) {
                assert_eq!(w[0].balls_end, w[1].balls_start);
                assert_eq!(w[0].rows_end, w[1].rows_start);
            }
            // the heads gather apart from the runs' tasks, so only the interior's entries,
            // counted here end by end, are a run's adding
            let added = |r: &BallRun| {
                let interior = r.interior as usize..r.balls_end as usize;
                let ends_in = |e: &ContactEnds| {
                    usize::from(interior.contains(&(e.a as usize)))
                        + usize::from(!e.is_wall() && interior.contains(&(e.b as usize)))
                };
                ends.iter().map(ends_in).sum::<usize>() as f64
            };
            let rows = |r: &BallRun| f64::from(r.rows_end - r.rows_start);
            let cost = |r: &BallRun| rows(r) + ADDED_ENTRY_COST * added(r);
            let costs: Vec<f64> = adj.runs.iter().map(cost).collect();
            let mean = costs.iter().sum::<f64>() / threads as f64;
            for k in &costs {
                assert!((k - mean).abs() < 0.02 * mean, "{costs:?}");
            }
            if threads > 1 {
                // a later run has heads, so it adds less and takes more rows: more than one
                // ball's rows (at most 4 here) more, which a cut by rows alone would leave
                let later = &adj.runs[threads - 1];
                assert!(later.interior > later.balls_start);
                assert!(rows(later) > rows(&adj.runs[0]) + 4.0, "{:?}", adj.runs);
            }
            if threads == 1 {
                assert_eq!(adj.interior_balls(), n, "one run gathers no ball");
            }
            assert_runs_match_gathering(&adj, &c, n);
        }
    }
}

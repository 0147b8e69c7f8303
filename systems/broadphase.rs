//! Broadphase: a cell grid builds a Verlet neighbour list (pairs closer than the sum of radii
//! plus a skin); it is rebuilt only when some ball or wall has moved far enough to matter.
//!
//! The contact table holds every listed pair, sorted by `(a, b)` ball rows. At a rebuild the
//! new pair list is merged with the old table so that contacts keep their history (shear
//! force, CSB plastic overlap, bond); a bonded contact is kept even beyond the skin. Contact
//! entities are a pool of rows: the table is rewritten in place in sorted order (old rows
//! move within the columns, no copy of the table is made), grown with one batch spawn or
//! shrunk from its end, never reshuffled, so memory order stays spatial.

use bevy_ecs::prelude::*;
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::components::*;
use crate::parallel::{CHUNK, max_by_index, min_by_index};
use crate::resources::{BallTravel, Health, SimClock, TimeStep, TimeStepRule};
use crate::simulation::{Plugin, Simulation, StepSystems};
use crate::systems::contact::model::ContactModels;
use crate::systems::contact::stiffness::PairSize;
use crate::table::single_chunk;

/// Neighbour-list settings.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct NeighborSettings {
    /// Extra distance beyond touching within which pairs are listed, m.
    pub skin: f64,
    /// When a ball's move asks for a rebuild.
    pub check: NeighborCheck,
}

/// Sets the skin, keeping the rebuild rule (the scenario's, which a sample does not carry).
pub fn set_skin(world: &mut World, skin: f64) {
    match world.get_resource_mut::<NeighborSettings>() {
        Some(mut s) => s.skin = skin,
        None => world.insert_resource(NeighborSettings {
            skin,
            check: NeighborCheck::default(),
        }),
    }
}

/// The rule that decides, from the balls' moves since the last rebuild, whether the list
/// must be rebuilt. Neither misses a contact, so at a fixed time step the balls move the
/// same to the bit under both (a statistic summed over the table's rows, which hold other
/// stale pairs, may differ in its last digit). The automatic step is re-evaluated at each
/// rebuild, so there the rule changes the run's path (docs/performance.md, "Twentieth
/// session").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NeighborCheck {
    /// Rebuild once any ball has moved half the skin (LAMMPS's `neigh_modify check yes`).
    #[default]
    HalfSkin,
    /// Past half the skin, look at the few balls that moved far: rebuild only when a pair
    /// not in the table might touch now. Fewer rebuilds where a few balls move fast
    /// (rattlers in a packing, local collapse under load), for a pass a step meanwhile.
    PairBound,
}

/// The neighbour list's bookkeeping between rebuilds.
#[derive(Resource, Default, Debug)]
pub struct NeighborList {
    /// Ball centres at the last rebuild, by row.
    pub reference: Vec<DVec3>,
    /// Wall points at the last rebuild, by wall id.
    pub wall_reference: Vec<Option<DVec3>>,
    /// Contact entities in table-row order.
    pub entities: Vec<Entity>,
    /// Set by anyone who changed what the list depends on (walls removed, models changed).
    pub rebuild_requested: bool,
    /// Number of rebuilds so far.
    pub rebuilds: u64,
    /// A bound on how far any ball is from its reference, m: the last pass's exact figure (0
    /// at a rebuild) plus the [`BallTravel`] since. While it is inside the skin's limits the
    /// displacement check skips its pass over the balls. `None`: not known (before the first
    /// rebuild, after a restore); a position written outside integration forces a pass too.
    pub travel: Option<f64>,
    /// The largest coordinate of any reference, m: with `travel` (a distance from the
    /// references), a bound on every coordinate since, for the rounding of the positions'
    /// sums.
    pub farthest: f64,
    /// Displacement checks, in any schedule, that made their pass over the balls (not saved
    /// with a sample: a restored list counts from 0).
    pub displacement_passes: u64,
    /// [`NeighborCheck::PairBound`]'s balls that moved far, `(row, move)`: kept between
    /// steps so that a check allocates nothing.
    pub fast: Vec<(u32, f64)>,
}

/// For each ball, the contacts it takes part in (CSR), and for each wall its contacts.
///
/// Accumulation walks this in a fixed order, so forces add up identically on any number of
/// threads.
#[derive(Resource, Default, Debug, Clone)]
pub struct ContactAdjacency {
    /// `offsets[i]..offsets[i+1]` indexes `entries` for ball row `i`.
    pub offsets: Vec<u32>,
    /// `contact row << 1 | side` (side 0: the ball is body 1, 1: body 2).
    pub entries: Vec<u32>,
    /// Where a ball's body-1 entries begin in `entries`, when the table is in `(a, b)` order
    /// with `a < b`: a ball's list is then its body-2 entries followed by its own rows, one
    /// contiguous run of the table, which accumulation reads straight. Empty otherwise.
    pub own_first: Vec<u32>,
    /// For each wall id, the rows of its contacts.
    pub wall_contacts: Vec<Vec<u32>>,
    /// With `own_first`: the [`BallRun`]s that cut the balls, in order. Empty otherwise.
    pub runs: Vec<BallRun>,
}

impl ContactAdjacency {
    /// The parts that systems over every ball cut their tasks into
    /// ([`map_reduce_parts`](crate::parallel::map_reduce_parts)): the [`BallRun`]s where
    /// they cut `balls` balls end to end, so that each run's balls stay with the thread that
    /// computes its forces; one part otherwise (also without an adjacency). Ball `start(k)`
    /// begins part `k`.
    pub fn ball_parts(
        adjacency: Option<&Self>,
        balls: usize,
    ) -> (usize, impl Fn(usize) -> usize + Sync + '_) {
        let runs: &[BallRun] = match adjacency {
            Some(adj) if adj.runs_cut_balls(balls) => &adj.runs,
            _ => &[],
        };
        (runs.len().max(1), move |k: usize| {
            runs.get(k).map_or(0, |r| r.balls_start as usize)
        })
    }

    /// Whether the [`BallRun`]s cut `balls` balls end to end, from ball 0.
    fn runs_cut_balls(&self, balls: usize) -> bool {
        self.runs.first().is_some_and(|r| r.balls_start == 0)
            && self
                .runs
                .last()
                .is_some_and(|r| r.balls_end as usize == balls)
            && self
                .runs
                .windows(2)
                .all(|w| w[0].balls_end == w[1].balls_start)
    }

    /// Whether the [`BallRun`]s cut `balls` balls and `rows` rows of a table in `(a, b)`
    /// order end to end: then one pass over each run's rows in row order gives each interior
    /// ball its list's sums. The force kernel and accumulation both ask this.
    pub fn runs_cover(&self, balls: usize, rows: usize) -> bool {
        let (Some(first), Some(last)) = (self.runs.first(), self.runs.last()) else {
            return false;
        };
        !self.own_first.is_empty()
            && self.offsets.len() == balls + 1
            && self.runs_cut_balls(balls)
            && first.rows_start == 0
            && last.rows_end as usize == rows
            && self
                .runs
                .windows(2)
                .all(|w| w[0].rows_end == w[1].rows_start)
    }

    /// Balls whose run adds their rows' forces to them in row order (none without runs).
    pub fn interior_balls(&self) -> usize {
        self.runs
            .iter()
            .map(|r| (r.balls_end - r.interior) as usize)
            .sum()
    }
}

/// One run of consecutive balls, `balls_start..balls_end`, and where it finds its contacts
/// in a table in `(a, b)` order. Its balls' own rows are `rows_start..rows_end`. A ball at or
/// above `interior` has every one of its rows in that range (no lower ball of an earlier run
/// touches it), so accumulation can add those rows' forces to it in row order, which is the
/// order of its gathered list: the same sums, wherever the runs are cut.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BallRun {
    /// First ball (a table row) of the run.
    pub balls_start: u32,
    /// One past its last ball.
    pub balls_end: u32,
    /// First own row of the run's balls.
    pub rows_start: u32,
    /// One past the last.
    pub rows_end: u32,
    /// First ball that no earlier run's contact touches.
    pub interior: u32,
}

/// What `balanced_run_starts` counts for one list entry that a run adds onto its ball, in
/// rows of the force kernel. Timed per run in the peer scene at 2 threads, the first run of
/// two took longer than the second by 2.7% on average with 0 (15 runs), 1.0% with 0.2 (2),
/// -0.9% with 0.25 (3), -0.4% with 0.3 (4) and -2.4% with 0.45 (4); single runs spread by
/// about 2% (docs/performance.md, "Twenty-ninth session"). The cut changes only the time,
/// never the sums.
pub const ADDED_ENTRY_COST: f64 = 0.25;

/// Bisection steps of `balanced_run_starts`: the cost per run to one part in 2^40.
const BISECTIONS: usize = 40;

/// Adds the neighbour list, the rebuild, and time-step evaluation.
pub struct BroadPhasePlugin {
    /// Skin distance, m.
    pub skin: f64,
}

impl Plugin for BroadPhasePlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.insert_resource(NeighborSettings {
            skin: self.skin,
            check: NeighborCheck::default(),
        });
        sim.world.init_resource::<NeighborList>();
        sim.world.init_resource::<ContactAdjacency>();
        sim.world.init_resource::<BallTravel>();
        sim.add_systems(
            StepSystems::BroadPhase,
            (check_displacements, rebuild_contacts.run_if(rebuild_due)).chain(),
        );
    }
    fn name(&self) -> &'static str {
        "broadphase"
    }
}

fn rebuild_due(list: Res<NeighborList>) -> bool {
    list.rebuild_requested
}

/// The fraction of the skin a bound of travel must stay short of its limits by for the check
/// to skip its pass: room for the rounding of the bound's own sums and of the pass's
/// distances, which are some 1e-16 of the skin (the positions' rounding is in the bound).
const TRAVEL_MARGIN_OF_SKIN: f64 = 1e-6;

/// Asks for a rebuild when a ball or wall moved far enough that a pair might have entered
/// the skin unseen, or when balls were added.
///
/// The balls' part is exact: their largest distance from the reference. The pass over the
/// balls that measures it is skipped while [`BallTravel`]'s bound says no ball can be near
/// the limit, so the check asks for a rebuild on the same steps as a pass every step would.
/// A position written outside integration makes the bound unknown and forces the pass: any
/// write through a typed `Mut<Position>` (a query's `&mut Position`, `World::get_mut`) and
/// any spawn updates `Position`'s summary tick. bevy 0.20's untyped `MutUntyped` does not,
/// and nothing here writes positions that way.
pub fn check_displacements(
    balls: Query<Ref<Position>, With<Ball>>,
    radii: Query<&Radius, With<Ball>>,
    contacts: Query<&ContactEnds, With<Contact>>,
    walls: Query<(&WallId, &WallPlane), With<Wall>>,
    settings: Res<NeighborSettings>,
    mut travel: ResMut<BallTravel>,
    mut list: ResMut<NeighborList>,
) {
    let BallTravel {
        since_taken: travelled,
        steps,
    } = std::mem::take(&mut *travel);
    if list.rebuild_requested {
        return;
    }
    let Ok(chunks) = balls.contiguous_iter() else {
        // the travel just taken is lost with this step: the bound with it
        list.travel = None;
        return;
    };
    // whether a position was written where change detection sees it; a column without its
    // summary tick counts as written
    let (position, moved_otherwise): (&[Position], bool) = match single_chunk(chunks, "balls") {
        Some(chunk) => {
            let (position, ticks) = ContiguousRef::split(chunk);
            (position, ticks.summary_tick_is_changed().unwrap_or(true))
        }
        None => (&[], true),
    };
    if position.len() != list.reference.len() {
        list.rebuild_requested = true;
        return;
    }
    let mut wall_move = 0.0_f64;
    for (id, plane) in walls.iter() {
        match list.wall_reference.get(id.0 as usize).copied().flatten() {
            Some(p0) => wall_move = wall_move.max(wall_travel(plane, p0)),
            None => {
                list.rebuild_requested = true;
                return;
            }
        }
    }
    let skin = settings.skin;
    // a position moves by its step give or take the rounding of the sum: at most half an
    // ulp a coordinate, under EPSILON times the largest coordinate in length, each step
    let farthest = list.farthest;
    let bound = list.travel.filter(|_| !moved_otherwise).map(|t| {
        let reach = farthest + t + travelled;
        t + travelled + steps as f64 * f64::EPSILON * reach
    });
    // the one rule, for the exact distance against the skin and for the bound against it
    // less the margin: no pair can have entered the skin unseen
    let clear =
        |ball_move: f64, limit: f64| 2.0 * ball_move < limit && ball_move + wall_move < limit;
    if let Some(t) = bound
        && clear(t, skin * (1.0 - TRAVEL_MARGIN_OF_SKIN))
    {
        list.travel = Some(t);
        return;
    }
    list.displacement_passes += 1;
    // the fields apart: the references are read while the pair bound's buffer is written
    let list = &mut *list;
    let reference = &list.reference;
    let ball_move = max_by_index(position.len(), |i| {
        (position[i].0 - reference[i]).length_squared()
    })
    .sqrt();
    let rebuild = !clear(ball_move, skin)
        && (settings.check == NeighborCheck::HalfSkin || {
            let radius: &[Radius] = radii
                .contiguous_iter()
                .ok()
                .and_then(|c| single_chunk(c, "balls"))
                .unwrap_or(&[]);
            let ends: &[ContactEnds] = contacts
                .contiguous_iter()
                .ok()
                .and_then(|c| single_chunk(c, "contacts"))
                .unwrap_or(&[]);
            let wall_reference = &list.wall_reference;
            let wall_moves = || {
                walls.iter().filter_map(|(id, plane)| {
                    let p0 = wall_reference.get(id.0 as usize).copied().flatten()?;
                    Some((id.0, *plane, wall_travel(plane, p0)))
                })
            };
            let moved = Moved {
                position,
                reference,
                radius,
                largest: ball_move.max(wall_move),
            };
            radius.len() != position.len()
                || unlisted_pair_may_touch(&moved, ends, wall_moves, skin, &mut list.fast)
        });
    if rebuild {
        list.rebuild_requested = true;
    }
    list.travel = Some(ball_move);
}

/// How far a wall has moved along its normal since the rebuild put its point at `at_rebuild`
/// (a wall slides in its own plane without changing any gap).
fn wall_travel(plane: &WallPlane, at_rebuild: DVec3) -> f64 {
    (plane.point - at_rebuild).dot(plane.normal).abs()
}

/// Balls since the last rebuild: where they are, where they were, and the largest move of
/// any ball or wall.
struct Moved<'a> {
    position: &'a [Position],
    reference: &'a [DVec3],
    radius: &'a [Radius],
    largest: f64,
}

/// Most balls [`NeighborCheck::PairBound`] looks at one by one before it asks for a rebuild
/// instead: past this, a rebuild costs less than the pairs' tests.
const PAIR_BOUND_BALLS: usize = 64;

/// The pair bound's room for rounding, relative: a test this close to its limit asks for a
/// rebuild.
const PAIR_BOUND_MARGIN: f64 = 1e-9;

/// Whether a pair missing from the table might touch now ([`NeighborCheck::PairBound`]).
///
/// A pair missing from the table was at least the skin apart at the rebuild, so it can
/// touch only if its two moves add up to the skin, and then each move is at least the skin
/// less the largest. Those few balls (`fast`, a buffer kept between steps) are tested pair
/// by pair: a pair passes if it is in the table or is apart now. A ball and a wall likewise,
/// with the wall's own move.
fn unlisted_pair_may_touch<I: Iterator<Item = (u32, WallPlane, f64)>>(
    moved: &Moved,
    ends: &[ContactEnds],
    wall_moves: impl Fn() -> I,
    skin: f64,
    fast: &mut Vec<(u32, f64)>,
) -> bool {
    // a pair's moves reaching `limit` puts each of them at `threshold` at least
    let limit = skin * (1.0 - PAIR_BOUND_MARGIN);
    if moved.largest >= limit {
        return true;
    }
    let threshold = limit - moved.largest;
    fast.clear();
    for (i, (p, r)) in moved.position.iter().zip(moved.reference).enumerate() {
        let d2 = (p.0 - *r).length_squared();
        if d2 >= threshold * threshold {
            if fast.len() == PAIR_BOUND_BALLS {
                return true;
            }
            fast.push((i as u32, d2.sqrt()));
        }
    }
    let listed = |a: u32, b: u32| ends.binary_search_by(|x| (x.a, x.b).cmp(&(a, b))).is_ok();
    // apart with room for rounding: the force kernel must see no overlap either
    let apart = |gap: f64, reach: f64| gap > reach * (1.0 + PAIR_BOUND_MARGIN);
    for (k, &(i, di)) in fast.iter().enumerate() {
        let (xi, ri) = (moved.position[i as usize].0, moved.radius[i as usize].0);
        for &(j, dj) in &fast[k + 1..] {
            let (xj, rj) = (moved.position[j as usize].0, moved.radius[j as usize].0);
            if di + dj >= limit && !listed(i.min(j), i.max(j)) && !apart(xi.distance(xj), ri + rj) {
                return true;
            }
        }
        for (id, plane, m) in wall_moves() {
            if di + m >= limit
                && !listed(i, WALL_BIT | id)
                && !apart((xi - plane.point).dot(plane.normal), ri)
            {
                return true;
            }
        }
    }
    false
}

/// Asks for a rebuild at the next step: after walls are removed, models change, or a
/// system outside the integrator grows a radius (the displacement check watches positions
/// only, so a grown ball could touch one that is not listed).
pub fn request_rebuild(world: &mut World) {
    if let Some(mut list) = world.get_resource_mut::<NeighborList>() {
        list.rebuild_requested = true;
    }
}

struct BallSnapshot {
    position: Vec<DVec3>,
    radius: Vec<f64>,
    mass: Vec<f64>,
    inertia: Vec<f64>,
    free: Vec<bool>,
}

fn snapshot_balls(world: &mut World) -> BallSnapshot {
    let mut q = world
        .query_filtered::<(&Position, &Radius, &Mass, &MomentOfInertia, &BallMotion), With<Ball>>();
    let mut s = BallSnapshot {
        position: Vec::new(),
        radius: Vec::new(),
        mass: Vec::new(),
        inertia: Vec::new(),
        free: Vec::new(),
    };
    if let Ok(chunks) = q.contiguous_iter(world)
        && let Some((p, r, m, i, motion)) = single_chunk(chunks, "balls")
    {
        s.position = p.iter().map(|x| x.0).collect();
        s.radius = r.iter().map(|x| x.0).collect();
        s.mass = m.iter().map(|x| x.0).collect();
        s.inertia = i.iter().map(|x| x.0).collect();
        s.free = motion.iter().map(|x| *x == BallMotion::Free).collect();
    }
    s
}

/// Rebuilds the neighbour list and the contact table, keeping contact history.
pub fn rebuild_contacts(world: &mut World) {
    let skin = world.resource::<NeighborSettings>().skin;
    let models = *world.resource::<ContactModels>();
    let balls = snapshot_balls(world);
    let mut walls: Vec<(u32, WallPlane)> = world
        .query_filtered::<(&WallId, &WallPlane), With<Wall>>()
        .iter(world)
        .map(|(id, p)| (id.0, *p))
        .collect();
    walls.sort_by_key(|w| w.0);

    // the old lists are rebuilt below; dropped first, they do not add to the rebuild's peak
    drop(world.remove_resource::<ContactAdjacency>());
    let pairs = find_pairs(&balls.position, &balls.radius, &walls, skin);

    let wall_exists = |id: u32| walls.iter().any(|w| w.0 == id);
    let n = balls.position.len();
    // new pairs take the old row where the pair existed; old bonded rows are kept
    let (plan, ends) = {
        let mut q = world.query_filtered::<(&ContactEnds, &ContactState), With<Contact>>();
        let (ends, state) = q
            .contiguous_iter(world)
            .ok()
            .and_then(|c| single_chunk(c, "contacts"))
            .unwrap_or((&[], &[]));
        let plan = merge_plan(&pairs, ends, state, n, wall_exists);
        let merged = merged_ends(&plan, ends, &pairs);
        (plan, merged)
    };
    // the lists need only the merged table's ends, so they are built while the columns
    // move: on two threads, beside the moves' two tasks
    let ((), adjacency) = rayon::join(
        || {
            write_merged_table(world, &plan, &ends, &pairs, |e| {
                new_contact_stiffness(&models, &balls, e)
            })
        },
        || build_adjacency(n, &ends, &walls),
    );
    let critical = {
        let mut q = world.query_filtered::<&ContactStiffness, With<Contact>>();
        let stiffness = q
            .contiguous_iter(world)
            .ok()
            .and_then(|c| single_chunk(c, "contacts"))
            .unwrap_or(&[]);
        let rotation = world.resource::<crate::resources::ModelFeatures>().rotation;
        critical_time_step(&balls, &adjacency, &ends, stiffness, &models, rotation)
    };

    // time step
    let clock = *world.resource::<SimClock>();
    let mut ts = *world.resource::<TimeStep>();
    ts.critical = critical;
    // a ball whose mass or moment of inertia underflows has no step at all
    if critical.is_finite() && critical < f64::MIN_POSITIVE {
        world.resource_mut::<Health>().fail(
            clock.step,
            format!(
                "the critical time step is {critical:.3e} s: a ball's mass or moment of inertia is too small for its stiffness to be integrated"
            ),
            "give the smallest balls a larger radius or density, or the contacts a smaller stiffness".into(),
        );
    }
    match ts.rule {
        TimeStepRule::Auto { safety } => {
            if critical.is_finite() {
                ts.dt = safety * critical;
            } else {
                // no free ball: the step would stay 0 and the run would never advance
                world.resource_mut::<Health>().fail(
                    clock.step,
                    "the automatic time step has no free ball to follow (every ball is prescribed, or there is none)".into(),
                    "give `motion.time_step` in seconds".into(),
                );
            }
        }
        TimeStepRule::Fixed(dt) => {
            ts.dt = dt;
            if dt > critical {
                world.resource_mut::<Health>().fail(
                    clock.step,
                    format!(
                        "the fixed time step {dt:.6e} s is above the critical step {critical:.6e} s"
                    ),
                    format!("use time_step <= {:.6e} s or \"auto\"", 0.8 * critical),
                );
            }
        }
    }
    *world.resource_mut::<TimeStep>() = ts;
    world.insert_resource(adjacency);

    let mut list = world.resource_mut::<NeighborList>();
    list.reference = balls.position;
    list.wall_reference.clear();
    for (id, plane) in &walls {
        let k = *id as usize;
        if list.wall_reference.len() <= k {
            list.wall_reference.resize(k + 1, None);
        }
        list.wall_reference[k] = Some(plane.point);
    }
    list.rebuild_requested = false;
    list.travel = Some(0.0);
    // a rare pass, on this thread: a parallel one would wake the workers for little
    list.farthest = list
        .reference
        .iter()
        .map(|p| p.abs().max_element())
        .fold(0.0, f64::max);
    list.rebuilds += 1;
}

/// Where a run of the merged table comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowSource {
    /// Rows `from..from + len` of the old table, history and all.
    Old {
        /// First old row.
        from: usize,
        /// Rows in the run.
        len: usize,
    },
    /// New pairs `from..from + len` of the pair list, without history.
    New {
        /// First new pair.
        from: usize,
        /// Pairs in the run.
        len: usize,
    },
}

impl RowSource {
    fn len(&self) -> usize {
        match *self {
            RowSource::Old { len, .. } | RowSource::New { len, .. } => len,
        }
    }
}

/// The merged table as runs, in row order: each pair of `pairs` (sorted) takes its old row
/// if the old table (`old_ends`, sorted, with its `old_state`) has it; an old row whose pair
/// left the list is kept if bonded and both bodies still exist.
///
/// Both lists are sorted by ball `a` first, so each range of `MERGE_BALLS` balls merges
/// its own stretches of them in a task of its own, and the ranges' runs join end to end:
/// the same plan as one merge of the whole lists.
pub fn merge_plan(
    pairs: &[ContactEnds],
    old_ends: &[ContactEnds],
    old_state: &[ContactState],
    n_balls: usize,
    wall_exists: impl Fn(u32) -> bool + Sync,
) -> Vec<RowSource> {
    let last_ball = [pairs.last(), old_ends.last()]
        .into_iter()
        .flatten()
        .map(|e| e.a as usize + 1)
        .max()
        .unwrap_or(0);
    let stretch =
        |list: &[ContactEnds], balls: usize| list.partition_point(|e| (e.a as usize) < balls);
    let kept = |j: usize| kept_after_leaving(old_ends[j], &old_state[j], n_balls, &wall_exists);
    let parts: Vec<Vec<RowSource>> = (0..last_ball.div_ceil(MERGE_BALLS))
        .into_par_iter()
        .map(|k| {
            let (lo, hi) = (k * MERGE_BALLS, (k + 1) * MERGE_BALLS);
            let mut plan = Vec::new();
            merge_stretch(
                &mut plan,
                pairs,
                stretch(pairs, lo)..stretch(pairs, hi),
                old_ends,
                stretch(old_ends, lo)..stretch(old_ends, hi),
                kept,
            );
            plan
        })
        .collect();
    let mut plan = Vec::with_capacity(parts.iter().map(Vec::len).sum());
    for source in parts.into_iter().flatten() {
        push_run(&mut plan, source);
    }
    plan
}

/// Whether an old row whose pair left the list stays: bonded, and both bodies still exist.
fn kept_after_leaving(
    e: ContactEnds,
    state: &ContactState,
    n_balls: usize,
    wall_exists: impl Fn(u32) -> bool,
) -> bool {
    state.has(flags::BONDED)
        && (!e.is_wall() || wall_exists(e.wall()))
        && (e.a as usize) < n_balls
        && (e.is_wall() || (e.b as usize) < n_balls)
}

/// Merges `pairs[new]` with `old_ends[old]` onto `plan`, as [`merge_plan`] says: an old
/// row whose pair left is kept if `kept(row)`.
fn merge_stretch(
    plan: &mut Vec<RowSource>,
    pairs: &[ContactEnds],
    new: std::ops::Range<usize>,
    old_ends: &[ContactEnds],
    old: std::ops::Range<usize>,
    kept: impl Fn(usize) -> bool,
) {
    let (mut i, mut j) = (new.start, old.start);
    while i < new.end || j < old.end {
        if j < old.end && (i >= new.end || old_ends[j] < pairs[i]) {
            if kept(j) {
                push_run(plan, RowSource::Old { from: j, len: 1 });
            }
            j += 1;
        } else if j < old.end && old_ends[j] == pairs[i] {
            push_run(plan, RowSource::Old { from: j, len: 1 });
            i += 1;
            j += 1;
        } else {
            push_run(plan, RowSource::New { from: i, len: 1 });
            i += 1;
        }
    }
}

/// Balls a task of [`merge_plan`] merges; any size gives the same plan.
const MERGE_BALLS: usize = 4096;

/// Appends `source` to `plan`, joined to the last run where it continues it.
fn push_run(plan: &mut Vec<RowSource>, source: RowSource) {
    match (plan.last_mut(), source) {
        (Some(RowSource::Old { from, len }), RowSource::Old { from: f, len: l })
            if *from + *len == f =>
        {
            *len += l
        }
        (Some(RowSource::New { from, len }), RowSource::New { from: f, len: l })
            if *from + *len == f =>
        {
            *len += l
        }
        _ => plan.push(source),
    }
}

/// The ends of the merged table, row by row, as [`write_merged_table`] will write them.
pub fn merged_ends(
    plan: &[RowSource],
    old_ends: &[ContactEnds],
    pairs: &[ContactEnds],
) -> Vec<ContactEnds> {
    let mut ends = Vec::with_capacity(plan.iter().map(RowSource::len).sum());
    for source in plan {
        match *source {
            RowSource::Old { from, len } => ends.extend_from_slice(&old_ends[from..from + len]),
            RowSource::New { from, len } => ends.extend_from_slice(&pairs[from..from + len]),
        }
    }
    ends
}

/// The stiffness of a contact made now, from its group's model.
pub fn new_contact_stiffness(
    models: &ContactModels,
    balls_radius: &impl RadiusLookup,
    e: ContactEnds,
) -> ContactStiffness {
    let size = if e.is_wall() {
        PairSize::wall(balls_radius.radius(e.a))
    } else {
        PairSize::balls(balls_radius.radius(e.a), balls_radius.radius(e.b))
    };
    let (kn, ks) = models.get(e.group()).stiffness().stiffness(size);
    ContactStiffness { kn, ks }
}

/// Radius by ball row, for code that makes contacts.
pub trait RadiusLookup {
    /// Radius of the ball in row `row`.
    fn radius(&self, row: u32) -> f64;
}

impl RadiusLookup for BallSnapshot {
    fn radius(&self, row: u32) -> f64 {
        self.radius[row as usize]
    }
}

impl RadiusLookup for [Radius] {
    fn radius(&self, row: u32) -> f64 {
        self[row as usize].0
    }
}

/// All pairs closer than `R1 + R2 + skin` (and ball-wall pairs closer than `R + skin`),
/// sorted by `(a, b)`.
pub fn find_pairs(
    position: &[DVec3],
    radius: &[f64],
    walls: &[(u32, WallPlane)],
    skin: f64,
) -> Vec<ContactEnds> {
    let n = position.len();
    if n == 0 {
        return Vec::new();
    }
    let grid = CellGrid::new(position, radius, skin);
    let per_chunk: Vec<Vec<ContactEnds>> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut out = Vec::new();
            // the ball's pairs so far are `row[..end]`; the rest is room to write candidates
            let mut row: Vec<u32> = Vec::new();
            for a in c * CHUNK..((c + 1) * CHUNK).min(n) {
                let mut end = 0;
                let (xa, ra) = (position[a], radius[a]);
                grid.for_each_run_near(xa, |items, spheres| {
                    if row.len() < end + items.len() {
                        row.resize(end + items.len(), 0);
                    }
                    // without a branch on the test, which is not predictable: every candidate
                    // is written, and only those that pass move the end past them
                    for (&b, &[x, y, z, rb]) in items.iter().zip(spheres) {
                        let reach = ra + rb + skin;
                        let near = (DVec3::new(x, y, z) - xa).length_squared() < reach * reach;
                        row[end] = b;
                        end += usize::from((b as usize > a) & near);
                    }
                });
                let row = &mut row[..end];
                row.sort_unstable();
                out.extend(row.iter().map(|&b| ContactEnds { a: a as u32, b }));
                for (id, plane) in walls {
                    if (xa - plane.point).dot(plane.normal) < ra + skin {
                        out.push(ContactEnds {
                            a: a as u32,
                            b: WALL_BIT | id,
                        });
                    }
                }
            }
            out
        })
        .collect();
    per_chunk.concat()
}

/// Uniform cell grid over the balls' bounding box, cell edge >= the largest reach.
struct CellGrid {
    origin: DVec3,
    inv_cell: f64,
    dims: [i64; 3],
    start: Vec<u32>,
    items: Vec<u32>,
    /// Each item's centre and radius, `[x, y, z, R]`, in the items' order: a search reads
    /// the candidates of a row of cells from one stretch of memory, not from the ball
    /// columns ball by ball.
    spheres: Vec<[f64; 4]>,
}

impl CellGrid {
    fn new(position: &[DVec3], radius: &[f64], skin: f64) -> Self {
        // the box and the largest radius, in parallel: min and max are exact in any order
        let empty = (
            DVec3::splat(f64::INFINITY),
            DVec3::splat(f64::NEG_INFINITY),
            0.0_f64,
        );
        let (lo, hi, rmax) = position
            .par_chunks(CHUNK)
            .zip(radius.par_chunks(CHUNK))
            .map(|(p, r)| {
                p.iter().zip(r).fold(empty, |(lo, hi, rmax), (p, r)| {
                    (lo.min(*p), hi.max(*p), rmax.max(*r))
                })
            })
            .reduce(|| empty, |a, b| (a.0.min(b.0), a.1.max(b.1), a.2.max(b.2)));
        let mut cell = (2.0 * rmax + skin).max(1e-300);
        let extent = (hi - lo).max(DVec3::splat(cell));
        // keep the grid at most a few cells per ball (a ball far away must not blow memory up)
        let max_cells = (8 * position.len()).max(64) as f64;
        while (extent.x / cell + 1.0) * (extent.y / cell + 1.0) * (extent.z / cell + 1.0)
            > max_cells
        {
            cell *= 1.5;
        }
        let dims = [
            (extent.x / cell) as i64 + 1,
            (extent.y / cell) as i64 + 1,
            (extent.z / cell) as i64 + 1,
        ];
        let inv_cell = 1.0 / cell;
        let ncell = (dims[0] * dims[1] * dims[2]) as usize;
        let cell_of = |p: DVec3| -> usize {
            let c = ((p - lo) * inv_cell).floor();
            let ix = (c.x as i64).clamp(0, dims[0] - 1);
            let iy = (c.y as i64).clamp(0, dims[1] - 1);
            let iz = (c.z as i64).clamp(0, dims[2] - 1);
            ((iz * dims[1] + iy) * dims[0] + ix) as usize
        };
        let cells: Vec<usize> = position.par_iter().map(|p| cell_of(*p)).collect();
        let mut start = vec![0u32; ncell + 1];
        for &c in &cells {
            start[c + 1] += 1;
        }
        for k in 0..ncell {
            start[k + 1] += start[k];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; position.len()];
        for (i, &c) in cells.iter().enumerate() {
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        let spheres = items
            .par_iter()
            .map(|&i| {
                let (p, r) = (position[i as usize], radius[i as usize]);
                [p.x, p.y, p.z, r]
            })
            .collect();
        Self {
            origin: lo,
            inv_cell,
            dims,
            start,
            items,
            spheres,
        }
    }

    /// `f(balls, their [x, y, z, R])` for each row of three cells (along x) of the 27 cells
    /// around `p`: each row's balls lie together in the items.
    #[inline]
    fn for_each_run_near(&self, p: DVec3, mut f: impl FnMut(&[u32], &[[f64; 4]])) {
        let c = ((p - self.origin) * self.inv_cell).floor();
        let (cx, cy, cz) = (
            (c.x as i64).clamp(0, self.dims[0] - 1),
            (c.y as i64).clamp(0, self.dims[1] - 1),
            (c.z as i64).clamp(0, self.dims[2] - 1),
        );
        for z in (cz - 1).max(0)..=(cz + 1).min(self.dims[2] - 1) {
            for y in (cy - 1).max(0)..=(cy + 1).min(self.dims[1] - 1) {
                let base = (z * self.dims[1] + y) * self.dims[0];
                let x0 = (base + (cx - 1).max(0)) as usize;
                let x1 = (base + (cx + 1).min(self.dims[0] - 1)) as usize;
                let run = self.start[x0] as usize..self.start[x1 + 1] as usize;
                f(&self.items[run.clone()], &self.spheres[run]);
            }
        }
    }
}

/// Rewrites the contact table in place as `plan` says: old runs move within the table's
/// columns, new pairs get default history and the stiffness `new_stiffness` gives, and the
/// entity pool grows by one batch spawn or shrinks from its end. `ends` is the merged
/// table's ends ([`merged_ends`]), copied whole into their column. Outputs (force, moments)
/// start at zero. The columns are independent, so two tasks share them.
///
/// No run is copied out and back: the plan's runs are in the same order in the old table
/// and the new one, so a run that moves toward the start cannot overwrite a source not yet
/// read when the runs are moved first to last, and one that moves toward the end cannot
/// when they are moved last to first. New rows are written after every move, since they
/// may land where an old run was read from.
pub fn write_merged_table(
    world: &mut World,
    plan: &[RowSource],
    ends: &[ContactEnds],
    pairs: &[ContactEnds],
    new_stiffness: impl Fn(ContactEnds) -> ContactStiffness + Sync,
) {
    let mut entities = std::mem::take(&mut world.resource_mut::<NeighborList>().entities);
    let moves = RowMoves::new(plan);
    if moves.rows > entities.len() {
        let spawned: Vec<Entity> = world
            .spawn_batch((entities.len()..moves.rows).map(|_| ContactBundle::default()))
            .collect();
        entities.extend(spawned);
    }
    let mut q = world.query_filtered::<(
        Entity,
        &mut ContactEnds,
        &mut ContactStiffness,
        &mut ContactState,
        &mut ContactReading,
        &mut ShearForce,
        &mut ContactForce,
        &mut ContactMoments,
    ), With<Contact>>();
    if let Some((ids, mut e, mut k, mut s, mut r, mut f, mut cf, mut cm)) = q
        .contiguous_iter_mut(world)
        .ok()
        .and_then(|c| single_chunk(c, "contacts"))
    {
        assert_eq!(
            ids,
            &entities[..],
            "contact table rows out of step with the pool"
        );
        let (e, k, s, r, f, cf, cm) = (
            e.bypass_change_detection(),
            k.bypass_change_detection(),
            s.bypass_change_detection(),
            r.bypass_change_detection(),
            f.bypass_change_detection(),
            cf.bypass_change_detection(),
            cm.bypass_change_detection(),
        );
        let fresh_reading = ContactReading {
            normal_force: 0.0,
            overlap: f64::NEG_INFINITY,
        };
        rayon::join(
            || {
                // the rows past the merged table are despawned below
                e[..ends.len()].copy_from_slice(ends);
                moves.apply(s, |_| ContactState::default());
                moves.apply(f, |_| ShearForce::default());
                cf.fill(ContactForce::default());
            },
            || {
                moves.apply(k, |i| new_stiffness(pairs[i]));
                moves.apply(r, |_| fresh_reading);
                cm.fill(ContactMoments::default());
            },
        );
    }
    while entities.len() > moves.rows {
        if let Some(e) = entities.pop() {
            world.despawn(e);
        }
    }
    world.resource_mut::<NeighborList>().entities = entities;
}

/// A merge plan as moves within one column: the old runs in a safe order, then the new.
struct RowMoves {
    /// `(from, len, to)` of old runs moving toward the start, first to last, then of those
    /// moving toward the end, last to first.
    old: Vec<(usize, usize, usize)>,
    /// `(first pair, len, to)` of new runs.
    new: Vec<(usize, usize, usize)>,
    /// Rows of the merged table.
    rows: usize,
}

impl RowMoves {
    fn new(plan: &[RowSource]) -> Self {
        let (mut toward_start, mut toward_end, mut new) = (Vec::new(), Vec::new(), Vec::new());
        let mut to = 0;
        for source in plan {
            match *source {
                RowSource::Old { from, len } if to < from => toward_start.push((from, len, to)),
                RowSource::Old { from, len } if to > from => toward_end.push((from, len, to)),
                RowSource::Old { .. } => {}
                RowSource::New { from, len } => new.push((from, len, to)),
            }
            to += source.len();
        }
        toward_start.extend(toward_end.into_iter().rev());
        Self {
            old: toward_start,
            new,
            rows: to,
        }
    }

    /// Applies the moves to one column; `made(i)` is the value of new pair `i`.
    fn apply<T: Copy>(&self, column: &mut [T], made: impl Fn(usize) -> T) {
        for &(from, len, to) in &self.old {
            column.copy_within(from..from + len, to);
        }
        for &(from, len, to) in &self.new {
            for (slot, i) in column[to..to + len].iter_mut().zip(from..) {
                *slot = made(i);
            }
        }
    }
}

/// Builds the per-ball and per-wall contact lists, and one run of balls per worker thread,
/// cut so that the runs cost the same (`balanced_run_starts`): each thread then computes and
/// adds its run's rows in one pass, and only the runs' heads gather their lists. When fewer
/// than three balls in four are interior, the runs are dropped and accumulation gathers
/// every ball in small tasks, as before runs. The sums do not depend on the runs, so
/// neither do the results.
pub fn build_adjacency(
    n: usize,
    ends: &[ContactEnds],
    walls: &[(u32, WallPlane)],
) -> ContactAdjacency {
    build_adjacency_with(
        n,
        ends,
        walls,
        RunCut::Balanced(rayon::current_num_threads()),
    )
}

/// How [`build_adjacency_with`] cuts the balls into runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunCut {
    /// This many runs of equal cost (`balanced_run_starts`), dropped when fewer than three
    /// balls in four are interior: [`build_adjacency`]'s cut, one run per thread.
    Balanced(usize),
    /// Runs of this many balls (at least one), always kept: tests choose them.
    Length(usize),
}

/// [`build_adjacency`] with the runs cut as `cut` says.
pub fn build_adjacency_with(
    n: usize,
    ends: &[ContactEnds],
    walls: &[(u32, WallPlane)],
    cut: RunCut,
) -> ContactAdjacency {
    let mut adjacency = contact_lists(n, ends, walls);
    if adjacency.own_first.is_empty() {
        return adjacency;
    }
    let rows = RowReach::new(n, ends);
    let starts = match cut {
        RunCut::Balanced(runs) => balanced_run_starts(&rows, &adjacency.offsets, runs),
        RunCut::Length(length) => (0..n).step_by(length.max(1)).map(|i| i as u32).collect(),
    };
    adjacency.runs = rows.runs(&starts);
    if matches!(cut, RunCut::Balanced(_)) && adjacency.interior_balls() * 4 < n * 3 {
        adjacency.runs.clear();
    }
    adjacency
}

/// The per-ball and per-wall contact lists, without runs.
fn contact_lists(n: usize, ends: &[ContactEnds], walls: &[(u32, WallPlane)]) -> ContactAdjacency {
    let mut offsets = vec![0u32; n + 1];
    for e in ends {
        offsets[e.a as usize + 1] += 1;
        if !e.is_wall() {
            offsets[e.b as usize + 1] += 1;
        }
    }
    for i in 0..n {
        offsets[i + 1] += offsets[i];
    }
    let mut fill = offsets.clone();
    let mut entries = vec![0u32; offsets[n] as usize];
    let max_wall = walls.iter().map(|w| w.0 as usize + 1).max().unwrap_or(0);
    let mut wall_contacts = vec![Vec::new(); max_wall];
    for (row, e) in ends.iter().enumerate() {
        let r = row as u32;
        entries[fill[e.a as usize] as usize] = r << 1;
        fill[e.a as usize] += 1;
        if e.is_wall() {
            if let Some(list) = wall_contacts.get_mut(e.wall() as usize) {
                list.push(r);
            }
        } else {
            entries[fill[e.b as usize] as usize] = (r << 1) | 1;
            fill[e.b as usize] += 1;
        }
    }
    // in (a, b) order with a < b, a ball's body-2 rows (from lower balls) come before its
    // own, and its own rows are consecutive
    let ordered =
        ends.windows(2).all(|w| w[0].a <= w[1].a) && ends.iter().all(|e| e.is_wall() || e.a < e.b);
    let own_first: Vec<u32> = if ordered {
        let mut own = vec![0u32; n];
        for e in ends {
            own[e.a as usize] += 1;
        }
        (0..n).map(|i| offsets[i + 1] - own[i]).collect()
    } else {
        Vec::new()
    };
    ContactAdjacency {
        offsets,
        entries,
        own_first,
        wall_contacts,
        runs: Vec::new(),
    }
}

/// Where each ball's rows begin in a table in `(a, b)` order with `a < b`, and how far the
/// rows below each ball reach: all a [`BallRun`] needs, for any cut.
struct RowReach {
    /// `first_row[i]`: the first row of ball `i` (`first_row[n]` is the table's length).
    first_row: Vec<u32>,
    /// `reach_below[i]`: the highest ball that a row of a ball below `i` touches, plus one.
    reach_below: Vec<u32>,
}

impl RowReach {
    fn new(n: usize, ends: &[ContactEnds]) -> Self {
        let mut first_row = vec![0u32; n + 1];
        let mut reach_below = vec![0u32; n + 1];
        let mut row = 0;
        for i in 0..n {
            first_row[i] = row as u32;
            let mut reach = reach_below[i];
            while row < ends.len() && ends[row].a as usize == i {
                if !ends[row].is_wall() {
                    reach = reach.max(ends[row].b + 1);
                }
                row += 1;
            }
            reach_below[i + 1] = reach;
        }
        first_row[n] = row as u32;
        Self {
            first_row,
            reach_below,
        }
    }

    /// The run of balls `start..end`: its interior begins where the rows below it stop
    /// reaching.
    fn run(&self, start: usize, end: usize) -> BallRun {
        BallRun {
            balls_start: start as u32,
            balls_end: end as u32,
            rows_start: self.first_row[start],
            rows_end: self.first_row[end],
            interior: (self.reach_below[start] as usize).clamp(start, end) as u32,
        }
    }

    /// The runs cut at `starts` (the first is ball 0).
    fn runs(&self, starts: &[u32]) -> Vec<BallRun> {
        let n = self.first_row.len() - 1;
        starts
            .iter()
            .enumerate()
            .map(|(k, &s)| {
                let end = starts.get(k + 1).map_or(n, |&e| e as usize);
                self.run(s as usize, end)
            })
            .collect()
    }
}

/// The first balls of `runs` runs of about equal cost. A run's task computes its own rows
/// and adds them onto its interior balls; its heads, the balls an earlier run's rows reach,
/// gather their lists afterwards in tasks of their own. So a run costs its rows, plus
/// [`ADDED_ENTRY_COST`] a row for each entry of its interior balls' lists (every such entry
/// is one of the run's own rows, since no earlier row reaches the interior). A run with
/// heads adds less than one without: cut by rows alone, the peer scene's second run of two
/// took 0-7% less time than the first, 2.7% on average (docs/performance.md, "Twenty-ninth
/// session"). The cut is found by bisection on the cost per run.
fn balanced_run_starts(rows: &RowReach, offsets: &[u32], runs: usize) -> Vec<u32> {
    let n = rows.first_row.len() - 1;
    let runs = runs.clamp(1, n.max(1));
    let cost = |s: usize, e: usize| {
        let interior = (rows.reach_below[s] as usize).clamp(s, e);
        f64::from(rows.first_row[e] - rows.first_row[s])
            + ADDED_ENTRY_COST * f64::from(offsets[e] - offsets[interior])
    };
    // runs of at least `per_run` each, from the left, the last taking the rest; every cut
    // below the best one still makes `runs` runs (each ball costs at least nothing)
    let cut = |per_run: f64| -> Vec<u32> {
        let mut starts = vec![0u32];
        let mut s = 0;
        for _ in 1..runs {
            let (mut lo, mut hi) = (s + 1, n);
            while lo < hi {
                let mid = (lo + hi) / 2;
                if cost(s, mid) >= per_run {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            s = lo;
            if s >= n {
                break;
            }
            starts.push(s as u32);
        }
        starts
    };
    let (mut lo, mut hi) = (0.0, cost(0, n));
    for _ in 0..BISECTIONS {
        let mid = 0.5 * (lo + hi);
        let starts = cut(mid);
        if starts.len() < runs || cost(starts[starts.len() - 1] as usize, n) < mid {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    cut(lo)
}

/// `min sqrt(m / k)` over free balls, `k` the summed normal stiffness of the ball's listed
/// contacts (and `sqrt(I / k_rot)` with rotation); a ball without contacts counts one
/// contact with its twin, so the step is finite before the first collision.
///
/// Dashpots (`contact.viscous`, hooke_history's `gamma_n` and `gamma_t`) shrink it by
/// `sqrt(1 + zeta^2) - zeta`, the central-difference limit's factor at damping ratio `zeta`
/// (Belytschko), so the undamped margin holds at any damping. `zeta` is the ball's:
/// the summed dashpots over `2 sqrt(m k)`, each bounded with the ball's own mass for the
/// pair's effective mass (from above: the step can only come out smaller).
fn critical_time_step(
    balls: &BallSnapshot,
    adj: &ContactAdjacency,
    ends: &[ContactEnds],
    stiffness: &[ContactStiffness],
    models: &ContactModels,
    rotation: bool,
) -> f64 {
    let viscous = models.viscous;
    let hooke = |group: ContactGroup| match models.get(group) {
        crate::systems::contact::model::ContactModel::HookeHistory(p) => {
            Some((p.gamma_n, p.gamma_t))
        }
        _ => None,
    };
    let (hooke_ball, hooke_wall) = (hooke(ContactGroup::BallBall), hooke(ContactGroup::BallWall));
    let damped = viscous.is_some() || hooke_ball.is_some() || hooke_wall.is_some();
    min_by_index(balls.position.len(), |i| {
        if !balls.free[i] {
            return f64::INFINITY;
        }
        let (r, m) = (balls.radius[i], balls.mass[i]);
        let (mut k, mut kr) = (0.0, 0.0);
        // dashpot coefficients, N s/m: normal, and shear times r^2 for the spin
        let (mut cn, mut cr) = (0.0, 0.0);
        for &entry in &adj.entries[adj.offsets[i] as usize..adj.offsets[i + 1] as usize] {
            let row = (entry >> 1) as usize;
            let s = &stiffness[row];
            k += s.kn;
            kr += s.ks * r * r;
            if damped {
                if let Some(v) = viscous {
                    cn += 2.0 * v.normal_ratio * (m * s.kn).sqrt();
                    cr += 2.0 * v.shear_ratio * (m * s.ks).sqrt() * r * r;
                }
                let gammas = match ends.get(row).map(ContactEnds::group) {
                    Some(ContactGroup::BallWall) => hooke_wall,
                    _ => hooke_ball,
                };
                if let Some((gn, gt)) = gammas {
                    cn += m * gn;
                    cr += m * gt * r * r;
                }
            }
        }
        if k == 0.0 {
            let (kn, ks) = models
                .ball_ball
                .stiffness()
                .stiffness(PairSize::balls(r, r));
            k = kn;
            kr = ks * r * r;
        }
        // 1 without dashpots, so undamped scenes keep their bits (and an inertia that
        // underflows to 0 keeps its step of 0, not 0 / 0)
        let shrink = |c: f64, inertia: f64, k: f64| {
            if c == 0.0 {
                return 1.0;
            }
            let zeta = c / (2.0 * (inertia * k).sqrt());
            // sqrt(1 + zeta^2) - zeta without the cancellation at large zeta
            1.0 / ((1.0 + zeta * zeta).sqrt() + zeta)
        };
        let mut best = f64::INFINITY;
        if k > 0.0 {
            best = best.min((m / k).sqrt() * shrink(cn, m, k));
        }
        if rotation && kr > 0.0 {
            let inertia = balls.inertia[i];
            best = best.min((inertia / kr).sqrt() * shrink(cr, inertia, kr));
        }
        best
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(a: u32, b: u32) -> ContactEnds {
        ContactEnds { a, b }
    }

    /// The per-ball systems' parts are the runs where these cut the balls end to end, and
    /// one part where they do not (no adjacency, no runs, a gap between runs, or runs over other
    /// balls).
    #[test]
    fn ball_parts_are_the_runs_that_cut_the_balls() {
        let run = |balls_start: u32, balls_end: u32| BallRun {
            balls_start,
            balls_end,
            ..BallRun::default()
        };
        let mut adj = ContactAdjacency::default();
        let parts = |adj: &ContactAdjacency, balls: usize| {
            let (n, start) = ContactAdjacency::ball_parts(Some(adj), balls);
            (0..n).map(start).collect::<Vec<_>>()
        };
        let (n, start) = ContactAdjacency::ball_parts(None, 10);
        assert_eq!((n, start(0)), (1, 0), "no adjacency: one part");
        assert_eq!(parts(&adj, 10), vec![0]);
        adj.runs = vec![run(0, 4), run(4, 10)];
        assert_eq!(parts(&adj, 10), vec![0, 4]);
        assert_eq!(parts(&adj, 11), vec![0], "runs over other balls");
        adj.runs = vec![run(0, 4), run(5, 10)];
        assert_eq!(parts(&adj, 10), vec![0], "a gap between runs");
        adj.runs = vec![run(1, 4), run(4, 10)];
        assert_eq!(parts(&adj, 10), vec![0], "runs that do not start at ball 0");
    }

    /// A new skin (a restored sample's, or one set from the balls) keeps the scenario's rule.
    #[test]
    fn set_skin_keeps_the_rebuild_rule() {
        let mut world = World::new();
        set_skin(&mut world, 1.0);
        assert_eq!(
            world.resource::<NeighborSettings>().check,
            NeighborCheck::HalfSkin
        );
        world.resource_mut::<NeighborSettings>().check = NeighborCheck::PairBound;
        set_skin(&mut world, 2.0);
        let s = *world.resource::<NeighborSettings>();
        assert_eq!((s.skin, s.check), (2.0, NeighborCheck::PairBound));
    }

    /// `unlisted_pair_may_touch` for balls of radius 1 and skin 1, moved from `reference`
    /// to `now`, with the table `ends` and walls `(id, plane, move)`.
    fn may_touch(
        reference: &[DVec3],
        now: &[DVec3],
        ends: &[ContactEnds],
        walls: &[(u32, WallPlane, f64)],
    ) -> bool {
        let position: Vec<Position> = now.iter().map(|p| Position(*p)).collect();
        let radius = vec![Radius(1.0); now.len()];
        let largest = now
            .iter()
            .zip(reference)
            .map(|(p, r)| (*p - *r).length())
            .chain(walls.iter().map(|w| w.2))
            .fold(0.0, f64::max);
        let moved = Moved {
            position: &position,
            reference,
            radius: &radius,
            largest,
        };
        unlisted_pair_may_touch(&moved, ends, || walls.iter().copied(), 1.0, &mut Vec::new())
    }

    /// Past half the skin the pair bound asks for a rebuild exactly when a pair off the
    /// table might touch: two balls 1.5 apart at the rebuild (skin 1, off the table) may
    /// move 0.6 and 0.45 toward each other while apart, but not until they touch, unless
    /// the table has their pair. A wall the same; too many far-moved balls, or one moved the
    /// whole skin, rebuild anyway.
    #[test]
    fn the_pair_bound_rebuilds_only_when_a_pair_off_the_table_may_touch() {
        let reference = [
            DVec3::ZERO,
            DVec3::new(3.5, 0.0, 0.0),
            DVec3::new(0.0, 9.0, 0.0),
        ];
        let at = |a: f64, b: f64| {
            [
                DVec3::new(a, 0.0, 0.0),
                DVec3::new(3.5 - b, 0.0, 0.0),
                reference[2],
            ]
        };
        // one ball past half the skin, the other still: their moves cannot close the gap
        assert!(!may_touch(&reference, &at(0.6, 0.0), &[], &[]));
        // both moved, the bound fails, but they are 0.45 apart now
        assert!(!may_touch(&reference, &at(0.6, 0.45), &[], &[]));
        // touching now, off the table: a rebuild; on the table: none
        assert!(may_touch(&reference, &at(0.8, 0.9), &[], &[]));
        assert!(!may_touch(&reference, &at(0.8, 0.9), &[pair(0, 1)], &[]));
        assert!(may_touch(&reference, &at(0.8, 0.9), &[pair(0, 2)], &[]));
        // a ball moved the whole skin
        assert!(may_touch(&reference, &at(1.0, 0.0), &[], &[]));

        // a wall at x = 2.1 at the rebuild (gap 1.1, off the table) moving toward the ball
        let wall = |x: f64, m: f64| {
            (
                3,
                WallPlane {
                    point: DVec3::new(x, 0.0, 0.0),
                    normal: -DVec3::X,
                },
                m,
            )
        };
        let far = [reference[0], DVec3::new(20.0, 0.0, 0.0), reference[2]];
        let ball_at = |a: f64| [DVec3::new(a, 0.0, 0.0), far[1], far[2]];
        assert!(!may_touch(&far, &ball_at(0.6), &[], &[wall(1.8, 0.3)]));
        assert!(!may_touch(&far, &ball_at(0.55), &[], &[wall(1.6, 0.5)]));
        assert!(may_touch(&far, &ball_at(0.7), &[], &[wall(1.6, 0.5)]));
        assert!(!may_touch(
            &far,
            &ball_at(0.7),
            &[pair(0, WALL_BIT | 3)],
            &[wall(1.6, 0.5)]
        ));

        // more far-moved balls than it tests one by one
        let many: Vec<DVec3> = (0..=PAIR_BOUND_BALLS)
            .map(|i| DVec3::new(10.0 * i as f64, 0.0, 0.0))
            .collect();
        let moved: Vec<DVec3> = many.iter().map(|p| *p + DVec3::Y * 0.6).collect();
        assert!(may_touch(&many, &moved, &[], &[]));
        assert!(!may_touch(&many[1..], &moved[1..], &[], &[]));
    }

    /// The cell search finds exactly the pairs a test of every pair finds, in `(a, b)`
    /// order, whether the balls are in spatial order or shuffled (cells then hold balls on
    /// both sides of `a`), with polydisperse radii, a stray ball far away and two walls.
    #[test]
    fn find_pairs_gives_the_pairs_of_a_test_of_every_pair() {
        let mut rng = crate::rng::SimRng::seeded(3);
        let mut balls: Vec<(DVec3, f64)> = (0..600)
            .map(|_| {
                let p = DVec3::new(
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                );
                (p, rng.range(0.04, 0.09))
            })
            .collect();
        balls.push((DVec3::splat(40.0), 0.05));
        let walls = [
            (
                0,
                WallPlane {
                    point: DVec3::ZERO,
                    normal: DVec3::Z,
                },
            ),
            (
                2,
                WallPlane {
                    point: DVec3::X,
                    normal: -DVec3::X,
                },
            ),
        ];
        let skin = 0.01;
        for spatial in [false, true] {
            let set = if spatial {
                crate::bench::spatial_order(balls.clone())
            } else {
                balls.clone()
            };
            let position: Vec<DVec3> = set.iter().map(|b| b.0).collect();
            let radius: Vec<f64> = set.iter().map(|b| b.1).collect();
            let mut every = Vec::new();
            for a in 0..set.len() {
                for b in a + 1..set.len() {
                    let reach = radius[a] + radius[b] + skin;
                    if (position[b] - position[a]).length_squared() < reach * reach {
                        every.push(pair(a as u32, b as u32));
                    }
                }
                for (id, plane) in &walls {
                    if (position[a] - plane.point).dot(plane.normal) < radius[a] + skin {
                        every.push(pair(a as u32, WALL_BIT | id));
                    }
                }
            }
            let found = find_pairs(&position, &radius, &walls, skin);
            assert!(every.len() > 1500, "{} pairs", every.len());
            assert!(found == every, "spatial order {spatial}");
        }
    }

    /// The plan merged range by range is the plan of one merge of the whole lists, over
    /// three ranges of balls, with pairs that stay, leave (bonded or not) and arrive, wall
    /// rows, a wall that is gone and balls past the last.
    #[test]
    fn merge_by_ranges_is_one_merge_of_the_whole_lists() {
        let mut rng = crate::rng::SimRng::seeded(11);
        let balls = 3 * MERGE_BALLS + 100;
        let mut every = Vec::new();
        for a in 0..balls as u32 {
            for _ in 0..4 {
                let b = a + 1 + (rng.range(0.0, 30.0) as u32);
                every.push(pair(a, b));
            }
            if rng.range(0.0, 1.0) < 0.1 {
                every.push(pair(a, WALL_BIT | (rng.range(0.0, 3.0) as u32)));
            }
        }
        every.sort_unstable();
        every.dedup();
        let (mut old_ends, mut old_state, mut pairs) = (Vec::new(), Vec::new(), Vec::new());
        for &e in &every {
            let roll = rng.range(0.0, 1.0);
            if roll < 0.8 {
                old_ends.push(e);
                let mut state = ContactState::default();
                if rng.range(0.0, 1.0) < 0.5 {
                    state.flags |= flags::BONDED;
                }
                old_state.push(state);
            }
            if !(0.6..0.8).contains(&roll) {
                pairs.push(e);
            }
        }
        let wall_exists = |id: u32| id != 2;
        let n_balls = balls - 20;
        let plan = merge_plan(&pairs, &old_ends, &old_state, n_balls, wall_exists);
        let mut serial = Vec::new();
        merge_stretch(
            &mut serial,
            &pairs,
            0..pairs.len(),
            &old_ends,
            0..old_ends.len(),
            |j| kept_after_leaving(old_ends[j], &old_state[j], n_balls, wall_exists),
        );
        assert!(serial.len() > 1000, "{} runs", serial.len());
        assert_eq!(plan, serial);
        let ends = merged_ends(&plan, &old_ends, &pairs);
        assert!(ends.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn own_rows_are_marked_only_for_a_table_in_ab_order() {
        // ball 1: body 2 of row 0, body 1 of rows 1 and 2 (a wall contact last)
        let ends = [pair(0, 1), pair(1, 2), pair(1, WALL_BIT | 3), pair(2, 3)];
        let adj = build_adjacency(4, &ends, &[]);
        assert_eq!(adj.offsets, [0, 1, 4, 6, 7]);
        assert_eq!(adj.entries, [0, 1, 2, 4, 3, 6, 7]);
        // where each ball's own rows begin in its list
        assert_eq!(adj.own_first, [0, 2, 5, 7]);
        // rows out of order, or a pair with a > b: no shortcut
        let shuffled = [pair(1, 2), pair(0, 1)];
        assert!(build_adjacency(3, &shuffled, &[]).own_first.is_empty());
        let reversed = [pair(1, 0)];
        assert!(build_adjacency(2, &reversed, &[]).own_first.is_empty());
    }

    type Row = (
        ContactEnds,
        ContactStiffness,
        ContactState,
        ContactReading,
        ShearForce,
    );

    fn table(world: &mut World) -> (Vec<Row>, bool) {
        let mut q = world.query_filtered::<(
            &ContactEnds,
            &ContactStiffness,
            &ContactState,
            &ContactReading,
            &ShearForce,
            &ContactForce,
            &ContactMoments,
        ), With<Contact>>();
        let mut outputs_zero = true;
        let rows = q
            .iter(world)
            .map(|(e, k, s, r, f, cf, cm)| {
                outputs_zero &= *cf == ContactForce::default() && *cm == ContactMoments::default();
                (*e, *k, *s, *r, *f)
            })
            .collect();
        (rows, outputs_zero)
    }

    fn made(e: ContactEnds) -> ContactStiffness {
        ContactStiffness {
            kn: f64::from(e.a),
            ks: f64::from(e.b),
        }
    }

    /// The table rewritten in place holds, row for row, what a merge into fresh columns
    /// gives: old rows carry their history, new pairs start without one, bonded rows past
    /// the skin stay while both bodies exist, whether the table grows or shrinks.
    #[test]
    fn merge_in_place_matches_a_merge_into_fresh_columns() {
        use crate::rng::SimRng;
        let mut rng = SimRng::seeded(3);
        let (balls_before, balls_after) = (30u32, 28usize);
        let candidates: Vec<ContactEnds> = (0..balls_before)
            .flat_map(|a| {
                ((a + 1)..balls_before)
                    .chain((0..3).map(|w| WALL_BIT | w))
                    .map(move |b| pair(a, b))
            })
            .collect();
        let (mut grew, mut shrank, mut kept_bonded) = (0, 0, 0);
        for round in 0..40 {
            let density = 0.05 + 0.02 * f64::from(round % 10);
            let old_pairs: Vec<ContactEnds> = candidates
                .iter()
                .copied()
                .filter(|_| rng.uniform() < density)
                .collect();
            let mut world = World::new();
            world.insert_resource(NeighborList::default());
            let plan = merge_plan(&old_pairs, &[], &[], balls_before as usize, |_| true);
            let merged = merged_ends(&plan, &[], &old_pairs);
            write_merged_table(&mut world, &plan, &merged, &old_pairs, made);
            // every old row gets its own history; some are bonded
            let mut q = world.query_filtered::<(
                &mut ContactState,
                &mut ContactReading,
                &mut ShearForce,
            ), With<Contact>>();
            for (row, (mut s, mut r, mut f)) in q.iter_mut(&mut world).enumerate() {
                let x = row as f64;
                s.plastic_overlap = x;
                if rng.uniform() < 0.3 {
                    s.flags |= flags::BONDED;
                }
                r.normal_force = -x;
                f.0 = DVec3::new(x, 2.0 * x, 3.0 * x);
            }
            let (old, _) = table(&mut world);

            let (keep, add) = (
                0.6 + 0.04 * f64::from(round % 10),
                0.02 + 0.01 * f64::from(round % 7),
            );
            let new_pairs: Vec<ContactEnds> = candidates
                .iter()
                .copied()
                .filter(|e| {
                    let was = old_pairs.contains(e);
                    let u = rng.uniform();
                    ((was && u < keep) || (!was && u < add))
                        && (e.a as usize) < balls_after
                        && (e.is_wall() || (e.b as usize) < balls_after)
                })
                .collect();
            let wall_exists = |id: u32| id != 2;

            // the reference: a merge into fresh columns, one row at a time
            let mut expected: Vec<Row> = Vec::new();
            let (mut i, mut j) = (0, 0);
            while i < new_pairs.len() || j < old.len() {
                if j < old.len() && (i >= new_pairs.len() || old[j].0 < new_pairs[i]) {
                    let e = old[j].0;
                    if old[j].2.has(flags::BONDED)
                        && (!e.is_wall() || wall_exists(e.wall()))
                        && (e.a as usize) < balls_after
                        && (e.is_wall() || (e.b as usize) < balls_after)
                    {
                        expected.push(old[j]);
                        kept_bonded += 1;
                    }
                    j += 1;
                } else if j < old.len() && old[j].0 == new_pairs[i] {
                    expected.push(old[j]);
                    (i, j) = (i + 1, j + 1);
                } else {
                    let e = new_pairs[i];
                    let reading = ContactReading {
                        normal_force: 0.0,
                        overlap: f64::NEG_INFINITY,
                    };
                    let k = made(e);
                    expected.push((
                        e,
                        k,
                        ContactState::default(),
                        reading,
                        ShearForce::default(),
                    ));
                    i += 1;
                }
            }

            let ends: Vec<ContactEnds> = old.iter().map(|r| r.0).collect();
            let state: Vec<ContactState> = old.iter().map(|r| r.2).collect();
            let plan = merge_plan(&new_pairs, &ends, &state, balls_after, wall_exists);
            let merged = merged_ends(&plan, &ends, &new_pairs);
            write_merged_table(&mut world, &plan, &merged, &new_pairs, made);
            let (got, outputs_zero) = table(&mut world);
            assert!(got == expected, "round {round}");
            assert!(
                merged.iter().eq(expected.iter().map(|r| &r.0)),
                "round {round}"
            );
            assert!(outputs_zero, "round {round}");
            assert_eq!(world.resource::<NeighborList>().entities.len(), got.len());
            if got.len() > old.len() {
                grew += 1;
            }
            if got.len() < old.len() {
                shrank += 1;
            }
        }
        assert!(grew > 5 && shrank > 5, "grew {grew}, shrank {shrank}");
        assert!(kept_bonded > 50, "{kept_bonded}");
    }
}

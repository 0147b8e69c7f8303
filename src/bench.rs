//! `csbdem bench`: fixed scenes timed on this machine, printed one `key=value` a line.
//!
//! The figures are wall-clock and noisy; compare ratios measured in one run. Each scene also
//! prints a checksum of the final state so that a speed-up that changes results shows.

use std::path::Path;
use std::time::Instant;

use bevy_ecs::prelude::*;
use glam::DVec3;

use crate::components::*;
use crate::resources::{LocalDamping, ModelFeatures, TimeStep, TimeStepRule};
use crate::simulation::{BallSpec, Simulation};
use crate::systems::DemPlugins;
use crate::systems::contact::model::{
    ContactModel, ContactModels, HookeHistoryParams, LinearParams,
};
use crate::systems::contact::stiffness::StiffnessRule;
use crate::systems::packing::box_walls;
use crate::systems::step_timing::{RunSeconds, RunTiming, StepTiming, StepTimingPlugin};

/// The shipped 33,000-ball packing (x y z r), relative to the crate root.
pub const PEER_PACKING: &str = "assets/lammps_packing_33k.xyzr";

/// Balls of the packing file in spatial (cell) order, with their file index as id.
pub fn packing_in_spatial_order(path: &Path) -> Result<Vec<(DVec3, f64)>, String> {
    let balls = crate::sample::read_xyzr(path).map_err(|e| e.to_string())?;
    Ok(spatial_order(balls))
}

/// Sorts balls by a cell grid (z, y, x) of cell edge one mean diameter: neighbours end up
/// close in memory, which the force kernel's gathers need.
pub fn spatial_order(mut balls: Vec<(DVec3, f64)>) -> Vec<(DVec3, f64)> {
    if balls.is_empty() {
        return balls;
    }
    let d = 2.0 * balls.iter().map(|b| b.1).sum::<f64>() / balls.len() as f64;
    let lo = balls
        .iter()
        .fold(DVec3::splat(f64::INFINITY), |m, b| m.min(b.0));
    let key = |p: DVec3| {
        let c = ((p - lo) / d).floor();
        (c.z as i64, c.y as i64, c.x as i64)
    };
    balls.sort_by_key(|b| key(b.0));
    balls
}

/// Timings of one scene at one thread count.
#[derive(Clone, Debug, Default)]
pub struct Timing {
    /// Balls.
    pub balls: usize,
    /// Touching contacts at the end.
    pub contacts: usize,
    /// Listed pairs (Verlet list) at the end.
    pub pairs: usize,
    /// Whole step, ns per ball per step.
    pub ns_per_particle_step: f64,
    /// Whole step, ns per touching contact per step.
    pub ns_per_contact_step: f64,
    /// Force kernel + accumulation + integration only, ns per listed pair per step.
    pub core_ns_per_pair_step: f64,
    /// Each step set inside the timed steps, ns per ball per step ([`StepTiming`]).
    pub in_step: Vec<(&'static str, f64)>,
    /// Per-system ns per listed pair per step: (name, value).
    pub systems: Vec<(&'static str, f64)>,
    /// Neighbour-list rebuilds during the timed steps.
    pub rebuilds: u64,
    /// Timed steps whose displacement check made its pass over the balls.
    pub displacement_passes: u64,
    /// Checksum of positions and velocities at the end.
    pub checksum: u64,
}

/// FNV-1a over the bits of every ball's position and velocity, in id order.
pub fn state_checksum(world: &mut World) -> u64 {
    let mut q = world.query::<(&BallId, &Position, &Velocity)>();
    let mut rows: Vec<(u32, DVec3, DVec3)> =
        q.iter(world).map(|(i, p, v)| (i.0, p.0, v.0)).collect();
    rows.sort_by_key(|r| r.0);
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (_, p, v) in rows {
        for x in [p.x, p.y, p.z, v.x, v.y, v.z] {
            for b in x.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    }
    h
}

/// The core scene: the shipped packing in a closed box, linear contacts (kn 3e4 N/m),
/// density 2500, auto time step; `shear` and `rotation` switch those parts of the model on.
pub fn core_scene(root: &Path, shear: bool, rotation: bool) -> Result<Simulation, String> {
    let balls = packing_in_spatial_order(&root.join(PEER_PACKING))?;
    let model = ContactModel::Linear(LinearParams {
        stiffness: StiffnessRule::Direct {
            kn: 3.0e4,
            ks: 1.5e4,
        },
        friction: if shear { 0.5 } else { 0.0 },
    });
    let models = ContactModels {
        ball_ball: model,
        ball_wall: model,
        viscous: None,
    };
    let mut sim = Simulation::new();
    sim.world.insert_resource(TimeStep {
        dt: 1e-7,
        rule: TimeStepRule::Fixed(1e-7),
        critical: f64::INFINITY,
    });
    sim.world.insert_resource(ModelFeatures { shear, rotation });
    sim.world.insert_resource(LocalDamping(0.7));
    let mean_r = balls.iter().map(|b| b.1).sum::<f64>() / balls.len().max(1) as f64;
    sim.add_plugin(DemPlugins {
        models,
        skin: 0.2 * mean_r,
        rotation,
        measure_every: 1_000_000,
    });
    spawn_packing(&mut sim, &balls, 0.01);
    // compress a little so the packing carries load: the top wall moves down
    if let Some(top) = sim.wall_by_name("z+")
        && let Some(mut v) = sim.world.get_mut::<WallVelocity>(top)
    {
        v.0 = DVec3::new(0.0, 0.0, -0.25);
    }
    Ok(sim)
}

fn count_contacts(sim: &mut Simulation) -> (usize, usize) {
    let mut q = sim.world.query::<&ContactReading>();
    let touching = q.iter(&sim.world).filter(|s| s.overlap >= 0.0).count();
    (touching, sim.contact_count())
}

/// Neighbour-list rebuilds so far (0 before the broad phase exists).
fn rebuilds(sim: &Simulation) -> u64 {
    neighbor_count(sim, |l| l.rebuilds)
}

/// Displacement checks so far that made their pass over the balls (0 before the broad phase
/// exists): the others knew from the balls' travel that no ball could be near the skin.
fn displacement_passes(sim: &Simulation) -> u64 {
    neighbor_count(sim, |l| l.displacement_passes)
}

/// A count the neighbour list keeps (0 before the broad phase exists).
fn neighbor_count(
    sim: &Simulation,
    count: impl Fn(&crate::systems::broadphase::NeighborList) -> u64,
) -> u64 {
    sim.world
        .get_resource::<crate::systems::broadphase::NeighborList>()
        .map_or(0, count)
}

/// Times `steps` steps after `warmup`, then each hot system alone.
pub fn time_scene(sim: &mut Simulation, warmup: u64, steps: u64) -> Result<Timing, String> {
    sim.add_plugin(StepTimingPlugin);
    sim.step_n(warmup).map_err(|d| d.to_string())?;
    let r0 = rebuilds(sim);
    let p0 = displacement_passes(sim);
    sim.world.resource_mut::<StepTiming>().reset();
    let t = Instant::now();
    sim.step_n(steps).map_err(|d| d.to_string())?;
    let total = t.elapsed().as_secs_f64();
    let checksum = state_checksum(&mut sim.world);
    let (contacts, pairs) = count_contacts(sim);
    let balls = sim.ball_count();
    let in_step = sim.world.resource::<StepTiming>().ns_per_ball_step(balls);
    let mut timing = Timing {
        balls,
        contacts,
        pairs,
        ns_per_particle_step: total * 1e9 / (steps as f64 * balls as f64),
        ns_per_contact_step: total * 1e9 / (steps as f64 * contacts.max(1) as f64),
        rebuilds: rebuilds(sim) - r0,
        displacement_passes: displacement_passes(sim) - p0,
        checksum,
        in_step,
        ..Default::default()
    };
    let (systems, core) = time_systems(sim, steps.clamp(1, 200), pairs);
    timing.systems = systems;
    timing.core_ns_per_pair_step = core;
    Ok(timing)
}

/// Times each hot system alone on the current state, `reps` runs in five batches, in ns per
/// listed pair per step (the fastest batch: the machine is shared); also returns the sum of
/// force, accumulation and integration. The state moves on while it runs.
pub fn time_systems(
    sim: &mut Simulation,
    reps: u64,
    pairs: usize,
) -> (Vec<(&'static str, f64)>, f64) {
    let mut out = Vec::new();
    let rotation = sim.world.resource::<ModelFeatures>().rotation;
    let mut core = 0.0;
    let time_one = |name: &'static str, sched: &mut Schedule, sim: &mut Simulation| {
        let best = fastest_batch(reps, || sched.run(&mut sim.world));
        (name, best * 1e9 / pairs.max(1) as f64)
    };
    use crate::systems::{accumulate, contact, integrate};
    let mut scheds: Vec<(&'static str, Schedule)> = Vec::new();
    let mut s = Schedule::default();
    s.add_systems(contact::force::compute_contact_forces);
    scheds.push(("force", s));
    let mut s = Schedule::default();
    s.add_systems((accumulate::reset_forces, accumulate::accumulate_forces).chain());
    scheds.push(("accumulate", s));
    let mut s = Schedule::default();
    if rotation {
        s.add_systems(
            (
                integrate::integrate_translation,
                integrate::integrate_rotation,
            )
                .chain(),
        );
    } else {
        s.add_systems(integrate::integrate_translation);
    }
    scheds.push(("integrate", s));
    let mut s = Schedule::default();
    // the systems timed before moved the balls past the skin without a rebuild; the check
    // returns at once when a rebuild is already due, so the flag is cleared before each run,
    // and so is the bound of travel that would let it skip its pass over the balls
    s.add_systems(
        (
            |mut list: ResMut<crate::systems::broadphase::NeighborList>| {
                list.rebuild_requested = false;
                list.travel = None;
            },
            crate::systems::broadphase::check_displacements,
        )
            .chain(),
    );
    scheds.push(("displacement_check", s));
    for (name, mut sched) in scheds {
        if name == "accumulate" {
            // the force kernel timed above added each run's rows onto its balls; this times
            // the pass accumulation makes when the kernel has not (a world without
            // `ForcesScattered`, or runs dropped), so `core` counts that pass twice
            sim.world
                .insert_resource(crate::systems::accumulate::ForcesScattered(false));
        }
        let (n, ns) = time_one(name, &mut sched, sim);
        if n != "displacement_check" {
            core += ns;
        }
        out.push((n, ns));
    }
    (out, core)
}

/// Seconds of one call of `run`, from `reps` calls in five batches after a first one: the
/// fastest batch, since the machine is shared and that batch is the least disturbed.
fn fastest_batch(reps: u64, mut run: impl FnMut()) -> f64 {
    run();
    let batch = reps.div_ceil(5).max(1);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..batch {
            run();
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    best / batch as f64
}

/// What [`compute_contact_forces`](crate::systems::contact::force::compute_contact_forces)
/// reads from the world, for running its kernel outside the schedule.
type KernelParams = (
    crate::systems::contact::force::BallQuery<'static, 'static>,
    crate::systems::contact::force::WallQuery<'static, 'static>,
    crate::systems::contact::force::ContactQuery<'static, 'static>,
    Res<'static, ContactModels>,
    Res<'static, ModelFeatures>,
    Res<'static, TimeStep>,
);

/// Rows of the table windows [`force_on_windows`] times the kernel on.
pub const FORCE_WINDOWS: [usize; 2] = [20_000, 200_000];

/// The force kernel alone on windows of the contact table, in ns per pair of the window:
/// for each size in [`FORCE_WINDOWS`] smaller than the table, its middle rows, `reps` runs in
/// five batches (the fastest). The pairs are of the same sample as the whole table's, so a
/// window that costs less per pair than the table shows what the table's size costs, apart
/// from its mix of contacts. The window's contact rows move on (outputs, shear history); the
/// balls do not move.
pub fn force_on_windows(sim: &mut Simulation, reps: u64) -> Vec<(usize, f64)> {
    use crate::systems::contact::force::{self, KernelScene};
    use bevy_ecs::system::SystemState;
    let pairs = sim.contact_count();
    let mut out = Vec::new();
    let world = &mut sim.world;
    let mut params: SystemState<KernelParams> = SystemState::new(world);
    let mut walls_cache = Vec::new();
    for rows in FORCE_WINDOWS.into_iter().filter(|&k| k < pairs) {
        let start = (pairs - rows) / 2;
        // a scene without those resources has no kernel to time
        let Ok((balls, walls, mut contacts, models, features, time_step)) = params.get_mut(world)
        else {
            break;
        };
        let scene = KernelScene {
            models: &models,
            features: *features,
            dt: time_step.dt,
        };
        let window = Some(start..start + rows);
        let seconds = fastest_batch(reps, || {
            force::contact_forces_on_rows(
                &balls,
                &walls,
                &mut contacts,
                scene,
                window.clone(),
                &mut walls_cache,
            )
        });
        out.push((rows, seconds * 1e9 / rows as f64));
    }
    out
}

/// Prints the figures of [`time_systems`] as `prefix_key=value` lines.
pub fn print_systems(prefix: &str, systems: &[(&'static str, f64)], core: f64) {
    println!(
        "{prefix}_core_ns_per_pair_step={core:.2} (force + accumulation + integration, each alone)"
    );
    for (name, ns) in systems {
        println!("{prefix}_{name}_ns_per_pair_step={ns:.2}");
    }
}

/// Prints [`StepTiming`]'s figures as `prefix_in_step_<set>_ns_per_particle_step` lines.
pub fn print_in_step(prefix: &str, sets: &[(&'static str, f64)]) {
    for (set, ns) in sets {
        println!("{prefix}_in_step_{set}_ns_per_particle_step={ns:.2}");
    }
}

/// Prints the force kernel's seconds in each run of balls (one a thread; nothing without
/// runs) and, with two or more, the slowest over the fastest and each run's wait for the
/// last of its step: the step waits for the slowest run of each step.
pub fn print_kernel_runs(prefix: &str, runs: &RunSeconds) {
    if runs.busy.is_empty() {
        return;
    }
    let list = |s: &[f64]| {
        s.iter()
            .map(|s| format!("{s:.4}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    println!(
        "{prefix}_kernel_run_s={} (the force kernel's task for each run of balls, one a \
         thread, over the timed steps)",
        list(&runs.busy)
    );
    let (fastest, slowest) = runs
        .busy
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
    if runs.busy.len() > 1 && fastest > 0.0 {
        println!(
            "{prefix}_kernel_run_spread={:.3} (slowest run over fastest)",
            slowest / fastest
        );
        println!(
            "{prefix}_kernel_run_wait_s={} (each run's thread waiting for the last run of its \
             step)",
            list(&runs.waited)
        );
    }
}

/// Prints which registers the force kernel's lanes used: timings from processors with and
/// without AVX2 are not comparable.
pub fn print_lanes(prefix: &str) {
    println!(
        "{prefix}_kernel_lanes={} (registers of the force kernel's groups of four contacts)",
        crate::systems::contact::force::lane_registers()
    );
}

/// Prints a timing as `prefix_key=value` lines.
pub fn print(prefix: &str, t: &Timing) {
    println!("{prefix}_balls={}", t.balls);
    print_lanes(prefix);
    println!("{prefix}_contacts={}", t.contacts);
    println!("{prefix}_listed_pairs={}", t.pairs);
    println!(
        "{prefix}_ns_per_particle_step={:.2}",
        t.ns_per_particle_step
    );
    println!("{prefix}_ns_per_contact_step={:.2}", t.ns_per_contact_step);
    print_systems(prefix, &t.systems, t.core_ns_per_pair_step);
    print_in_step(prefix, &t.in_step);
    println!("{prefix}_rebuilds={}", t.rebuilds);
    print_displacement_passes(prefix, t.displacement_passes);
    println!("{prefix}_checksum={:016x}", t.checksum);
}

/// The shipped packing's scenes: a closed box of six walls and the balls, density 2500.
pub fn spawn_packing(sim: &mut Simulation, balls: &[(DVec3, f64)], edge: f64) {
    for w in box_walls(edge) {
        sim.spawn_wall(w);
    }
    sim.spawn_balls(balls.iter().map(|(p, r)| BallSpec {
        position: *p,
        radius: *r,
        density: 2500.0,
        velocity: DVec3::ZERO,
        motion: BallMotion::Free,
    }));
}

/// Edge of the peer scene's box, m (`lammps/in.bench`: `L`).
pub const PEER_EDGE: f64 = 0.01;
/// Speed of the peer scene's top wall, downwards, m/s.
pub const PEER_TOP_SPEED: f64 = 0.25;
/// Time step of the peer scene, s.
pub const PEER_DT: f64 = 1.0e-7;
/// Neighbour skin of the peer scene, m (LAMMPS `neighbor 3.3e-5 bin`).
pub const PEER_SKIN: f64 = 3.3e-5;
/// Steps between two samples of the peer force history (LAMMPS `fix print 100`).
pub const PEER_SAMPLE_EVERY: u64 = 100;

/// The contact law of the peer scene: `gran/hooke/history 3e4 1.5e4 5e5 2.5e5 0.5 1`, the
/// same for ball-ball and ball-wall contacts.
pub fn peer_params() -> HookeHistoryParams {
    HookeHistoryParams {
        kn: 3.0e4,
        kt: 1.5e4,
        gamma_n: 5.0e5,
        gamma_t: 2.5e5,
        friction: 0.5,
    }
}

/// The LAMMPS peer scene (`../shared/bench/lammps/in.bench`): the shipped 33,000-ball packing
/// in spatial order, density 2500, Hooke law with shear history on every contact, no
/// gravity, no local damping, dt 1e-7 s, five fixed walls and the top wall `z+` moving down
/// at 0.25 m/s from time 0.
pub fn peer_scene(root: &Path) -> Result<Simulation, String> {
    peer_scene_with_skin(root, PEER_SKIN)
}

/// Allowed neighbour skins of the peer scene, m: above zero, below a tenth of the box.
pub const PEER_SKIN_RANGE: (f64, f64) = (0.0, 0.1 * PEER_EDGE);

/// [`peer_scene`] with another neighbour skin, m. The skin is a speed knob, not physics:
/// a contact carries no history once its bodies separate, and a listed pair with a gap adds
/// exact zeros, so any skin gives the same bits (tested in `tests/peer_physics.rs`).
pub fn peer_scene_with_skin(root: &Path, skin: f64) -> Result<Simulation, String> {
    peer_scene_copies(root, skin, 1)
}

/// Allowed copies of the shipped packing along each axis (`--copies`): 3 is 891,000 balls.
/// Two timed steps of it peaked at 1.5 GB resident, and a long run would take about 2.6 GB
/// (docs/performance.md, "Thirteenth session").
pub const PEER_COPIES_RANGE: (u32, u32) = (1, 3);

/// `copies` if it is within [`PEER_COPIES_RANGE`], else the error naming the flag and the
/// range: the CLI checks it before any work, the scene builder for any other caller.
pub fn check_copies(copies: u32) -> Result<u32, String> {
    let (fewest, most) = PEER_COPIES_RANGE;
    if (fewest..=most).contains(&copies) {
        Ok(copies)
    } else {
        Err(format!(
            "--copies: {copies} is outside the allowed range {fewest} to {most}"
        ))
    }
}

/// Edge of the box of `copies` copies of the peer packing along each axis, m.
pub fn peer_box_edge(copies: u32) -> f64 {
    copies as f64 * PEER_EDGE
}

/// The shipped packing repeated `copies` times along x, y and z: `copies^3` blocks of 33,000
/// balls, each moved by a whole box edge, so that the same scene can be timed at 8 or 27
/// times the balls (the linearity of a step in N, against LAMMPS on the same packing:
/// `docs/tools/peer_packing_copies.py` writes its data file). Two blocks overlap only where
/// the original's balls overlapped its walls, by at most 1.03e-8 m each; at 2 copies, four
/// pairs overlap, by at most 1.82e-9 m.
pub fn peer_packing_copies(balls: &[(DVec3, f64)], copies: u32) -> Vec<(DVec3, f64)> {
    let mut out = Vec::with_capacity(balls.len() * (copies as usize).pow(3));
    for k in 0..copies {
        for j in 0..copies {
            for i in 0..copies {
                let shift = DVec3::new(i as f64, j as f64, k as f64) * PEER_EDGE;
                out.extend(balls.iter().map(|&(p, r)| (p + shift, r)));
            }
        }
    }
    out
}

/// [`peer_scene_with_skin`] on [`peer_packing_copies`], in a box of edge `copies` x 10 mm
/// (the walls, the top wall's speed and the law as in the peer scene). One copy is the peer
/// scene itself, to the bit.
pub fn peer_scene_copies(root: &Path, skin: f64, copies: u32) -> Result<Simulation, String> {
    let (lo, hi) = PEER_SKIN_RANGE;
    if !(skin > lo && skin < hi) {
        return Err(format!(
            "--skin: {skin} m is outside the allowed range ({lo} m, {hi} m), both excluded"
        ));
    }
    check_copies(copies)?;
    let packing = crate::sample::read_xyzr(&root.join(PEER_PACKING)).map_err(|e| e.to_string())?;
    let balls = spatial_order(peer_packing_copies(&packing, copies));
    let model = ContactModel::HookeHistory(peer_params());
    let models = ContactModels {
        ball_ball: model,
        ball_wall: model,
        viscous: None,
    };
    let mut sim = Simulation::new();
    sim.world.insert_resource(TimeStep {
        dt: PEER_DT,
        rule: TimeStepRule::Fixed(PEER_DT),
        critical: f64::INFINITY,
    });
    sim.world.insert_resource(ModelFeatures {
        shear: true,
        rotation: true,
    });
    sim.world.insert_resource(LocalDamping(0.0));
    sim.add_plugin(DemPlugins {
        models,
        skin,
        rotation: true,
        measure_every: 1_000_000,
    });
    spawn_packing(&mut sim, &balls, peer_box_edge(copies));
    let top = sim
        .wall_by_name("z+")
        .ok_or_else(|| "the box has no `z+` wall".to_string())?;
    if let Some(mut v) = sim.world.get_mut::<WallVelocity>(top) {
        v.0 = DVec3::new(0.0, 0.0, -PEER_TOP_SPEED);
    }
    Ok(sim)
}

/// One sample of the peer force history.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeerSample {
    /// LAMMPS step number: the forces were evaluated with the positions of this step.
    pub step: u64,
    /// Time of that step, s.
    pub time: f64,
    /// Height of the top wall at that step, m.
    pub ztop: f64,
    /// z-force of the balls on the top wall, N (positive: the packing pushes the wall up).
    pub fz_on_wall: f64,
}

impl PeerSample {
    /// z-force of the top wall on the balls, N: LAMMPS's `Fz_topwall` (negative).
    pub fn fz_on_balls(&self) -> f64 {
        -self.fz_on_wall
    }
}

/// The result of one peer run.
#[derive(Clone, Debug, Default)]
pub struct PeerRun {
    /// Balls.
    pub balls: usize,
    /// Touching ball-ball contacts, averaged over the sample points of the timed part
    /// (its first step, every 500th step and its last step, as LAMMPS's thermo rows).
    pub contacts: f64,
    /// Wall-clock seconds of the timed steps.
    pub seconds: f64,
    /// Timed steps.
    pub steps: u64,
    /// Neighbour-list rebuilds during the timed steps.
    pub rebuilds: u64,
    /// Timed steps whose displacement check made its pass over the balls.
    pub displacement_passes: u64,
    /// Checksum of positions and velocities at the end.
    pub checksum: u64,
    /// The force history, every [`PEER_SAMPLE_EVERY`] steps.
    pub history: Vec<PeerSample>,
    /// Each step set inside the timed steps, ns per ball per step ([`StepTiming`]).
    pub in_step: Vec<(&'static str, f64)>,
    /// Each run of balls' seconds in the force kernel over the timed steps ([`RunTiming`]).
    pub kernel_runs: RunSeconds,
}

impl PeerRun {
    /// Whole step, ns per ball per step.
    pub fn ns_per_particle_step(&self) -> f64 {
        self.seconds * 1e9 / (self.steps.max(1) as f64 * self.balls.max(1) as f64)
    }
    /// Whole step, ns per touching contact per step.
    pub fn ns_per_contact_step(&self) -> f64 {
        self.seconds * 1e9 / (self.steps.max(1) as f64 * self.contacts.max(1.0))
    }
    /// The last sample.
    pub fn last(&self) -> Option<PeerSample> {
        self.history.last().copied()
    }
}

fn touching_ball_pairs(sim: &mut Simulation) -> usize {
    let mut q = sim
        .world
        .query_filtered::<(&ContactEnds, &ContactReading), With<Contact>>();
    q.iter(&sim.world)
        .filter(|(e, r)| !e.is_wall() && r.overlap > 0.0)
        .count()
}

/// Runs the peer scene as LAMMPS does: force evaluations at steps `0..=warmup` untimed, then
/// `steps` timed steps (`warmup+1..=warmup+steps`); LAMMPS's `run 200` + `run 3000` evaluate
/// the same steps (its step 0 and step-200 evaluations are the runs' setups). Samples the
/// top-wall force every 100 steps; only the `step` calls are timed.
pub fn run_peer(sim: &mut Simulation, warmup: u64, steps: u64) -> Result<PeerRun, String> {
    let top = sim
        .wall_by_name("z+")
        .ok_or_else(|| "the scene has no `z+` wall".to_string())?;
    let last = warmup + steps;
    let mut run = PeerRun {
        balls: sim.ball_count(),
        steps,
        ..Default::default()
    };
    let mut counts: Vec<usize> = Vec::new();
    let (mut r0, mut p0) = (0, 0);
    sim.add_plugin(StepTimingPlugin);
    for k in 0..=last {
        if k == warmup + 1 {
            r0 = rebuilds(sim);
            p0 = displacement_passes(sim);
            sim.world.resource_mut::<StepTiming>().reset();
            sim.world.resource_mut::<RunTiming>().reset();
        }
        let z = sim
            .world
            .get::<WallPlane>(top)
            .map(|p| p.point.z)
            .unwrap_or(f64::NAN);
        let time = sim.time();
        let t = Instant::now();
        sim.step().map_err(|d| d.to_string())?;
        if k > warmup {
            run.seconds += t.elapsed().as_secs_f64();
        }
        if k % PEER_SAMPLE_EVERY == 0 {
            let f = sim
                .world
                .get::<WallForce>(top)
                .map(|f| f.0.z)
                .unwrap_or(f64::NAN);
            run.history.push(PeerSample {
                step: k,
                time,
                ztop: z,
                fz_on_wall: f,
            });
        }
        if k >= warmup && ((k - warmup) == 0 || k % 500 == 0 || k == last) {
            counts.push(touching_ball_pairs(sim));
        }
    }
    run.contacts = counts.iter().sum::<usize>() as f64 / counts.len().max(1) as f64;
    run.rebuilds = rebuilds(sim) - r0;
    run.displacement_passes = displacement_passes(sim) - p0;
    run.checksum = state_checksum(&mut sim.world);
    run.in_step = sim
        .world
        .resource::<StepTiming>()
        .ns_per_ball_step(run.balls);
    run.kernel_runs = sim.world.resource::<RunTiming>().totals();
    Ok(run)
}

/// After a run: each hot system alone on the final state ([`time_systems`], 200 runs),
/// with the listed pairs it divides by.
pub fn system_breakdown(sim: &mut Simulation) -> (usize, Vec<(&'static str, f64)>, f64) {
    let (_, pairs) = count_contacts(sim);
    let (systems, core) = time_systems(sim, 200, pairs);
    (pairs, systems, core)
}

/// Writes a peer force history as CSV (`step,time_s,ztop_m,fz_wall_on_balls_n,
/// fz_balls_on_wall_n`), comparable with LAMMPS's `stress_strain.txt` (whose `Fz_topwall` is
/// the wall's force on the balls).
pub fn write_peer_history(path: &Path, history: &[PeerSample]) -> Result<(), String> {
    use std::fmt::Write as _;
    let mut s = String::from("step,time_s,ztop_m,fz_wall_on_balls_n,fz_balls_on_wall_n\n");
    for h in history {
        let _ = writeln!(
            s,
            "{},{:.6e},{:.8e},{:.9e},{:.9e}",
            h.step,
            h.time,
            h.ztop,
            h.fz_on_balls(),
            h.fz_on_wall
        );
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::write(path, s).map_err(|e| format!("{}: {e}", path.display()))
}

/// Reads a LAMMPS `stress_strain.txt` (`step time ztop Fz_topwall sigma_zz`); a step printed
/// twice (a run's setup) keeps its first row, which follows the dynamics.
pub fn read_lammps_history(path: &Path) -> Result<Vec<PeerSample>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out: Vec<PeerSample> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{}:{}: {e}", path.display(), i + 1))?;
        if f.len() < 4 {
            return Err(format!("{}:{}: expected 4 columns", path.display(), i + 1));
        }
        let step = f[0] as u64;
        if out.last().is_some_and(|s| s.step == step) {
            continue;
        }
        out.push(PeerSample {
            step,
            time: f[1],
            ztop: f[2],
            fz_on_wall: -f[3],
        });
    }
    Ok(out)
}

/// Peak resident memory of this process (`VmHWM` of `/proc/self/status`), bytes, if known.
pub fn peak_memory_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// One timing of the paper scene's loading stage.
#[derive(Clone, Debug)]
pub struct PaperTiming {
    /// Ball scale of the sample.
    pub scale: f64,
    /// Worker threads.
    pub threads: usize,
    /// Balls.
    pub balls: usize,
    /// Force-carrying contacts at the end.
    pub contacts: usize,
    /// Timed loading steps.
    pub steps: u64,
    /// Runs of those steps from the same restored state; the figures are the fastest run's.
    pub repeats: u32,
    /// Neighbour-list rebuilds in the timed steps (a less settled sample rebuilds more often).
    pub rebuilds: u64,
    /// Timed steps whose displacement check made its pass over the balls.
    pub displacement_passes: u64,
    /// Loading, ns per ball per step.
    pub ns_per_particle_step: f64,
    /// Loading, ns per force-carrying contact per step.
    pub ns_per_contact_step: f64,
    /// Checksum of the final state.
    pub checksum: u64,
    /// Listed pairs at the end, the unit of the per-system figures.
    pub pairs: usize,
    /// ns per listed pair of each hot system, run alone after the timed runs (as
    /// `csbdem bench --scene peer` prints them): where the time per ball-step grows with N.
    pub systems: Vec<(&'static str, f64)>,
    /// Force, accumulation and integration summed, ns per listed pair.
    pub core: f64,
    /// Each step set inside the fastest run's steps, ns per ball per step ([`StepTiming`]).
    pub in_step: Vec<(&'static str, f64)>,
    /// Each run of balls' seconds in the force kernel, in the fastest run.
    pub kernel_runs: RunSeconds,
    /// The force kernel alone on windows of the table ([`force_on_windows`]): rows, ns per
    /// pair; at one thread only.
    pub force_windows: Vec<(usize, f64)>,
}

/// The paper's CSB scene under uniaxial loading (scenarios/uniaxial.toml at `scale`): the
/// sample is packed once with a step cap (`pack_steps`; the full packing to a ratio of 1e-4
/// is what `run` does and takes far longer), bonded and released for 200 steps; then `steps`
/// loading steps (top platen at the scenario's speed, CSB with friction and rotation) are
/// timed at each thread count from the same restored state, at least three times and until
/// about `ball_steps` ball-steps are timed, and the fastest run is kept: a small sample's run
/// lasts under a second, and one disturbance of this shared machine would decide its figure.
/// Every repeat must end in the same state.
pub fn paper_timings(
    root: &Path,
    scale: f64,
    pack_steps: u64,
    steps: u64,
    threads: &[usize],
    ball_steps: f64,
) -> Result<Vec<PaperTiming>, String> {
    let plan = PaperPlan {
        pack_steps,
        steps,
        ball_steps,
        rounds: 1,
    };
    let mut per_scale = paper_timings_in_rounds(root, &[scale], threads, &plan)?;
    Ok(per_scale.pop().unwrap_or_default())
}

/// How [`paper_timings_in_rounds`] times the paper scene.
#[derive(Clone, Copy, Debug)]
pub struct PaperPlan {
    /// Packing steps (the cap).
    pub pack_steps: u64,
    /// Timed loading steps.
    pub steps: u64,
    /// Ball-steps to time at each scale and thread count: the runs they take, from 3 to 1,000.
    pub ball_steps: f64,
    /// Rounds over the scales and thread counts; each round runs its share of every
    /// scale's repeats, so that a slow spell of the machine falls on all of them. At most the
    /// fewest repeats of a scale (at least three).
    pub rounds: u32,
}

/// [`paper_timings`] at several scales, the runs in rounds: each scale is packed once, then
/// every round runs each scale at each thread count its share of the repeats (one round is
/// one scale after the other). A ratio between two scales (the linearity target) then comes
/// from runs spread over the same minutes. One list of timings per scale, in `scales` order.
pub fn paper_timings_in_rounds(
    root: &Path,
    scales: &[f64],
    threads: &[usize],
    plan: &PaperPlan,
) -> Result<Vec<Vec<PaperTiming>>, String> {
    let samples: Vec<PaperSample> = scales
        .iter()
        .map(|&scale| PaperSample::prepare(root, scale, plan))
        .collect::<Result<_, _>>()?;
    let mut pools = Vec::new();
    for &n in threads {
        pools.push(
            rayon::ThreadPoolBuilder::new()
                .num_threads(n.max(1))
                .build()
                .map_err(|e| e.to_string())?,
        );
    }
    // every round runs each scale at least once, so that the last has a run to break down
    let fewest = samples.iter().map(|s| s.repeats).min().unwrap_or(1);
    let rounds = plan.rounds.clamp(1, fewest.max(1));
    let mut best: Vec<Vec<FastestRun>> = samples
        .iter()
        .map(|_| threads.iter().map(|_| FastestRun::default()).collect())
        .collect();
    let mut timings: Vec<Vec<PaperTiming>> = samples.iter().map(|_| Vec::new()).collect();
    for round in 0..rounds {
        for (k, sample) in samples.iter().enumerate() {
            let share = round_share(sample.repeats, rounds, round);
            for (j, (&n, pool)) in threads.iter().zip(&pools).enumerate() {
                let fastest = &mut best[k][j];
                let last = pool.install(|| -> Result<Option<Simulation>, String> {
                    let mut last = None;
                    for _ in 0..share {
                        let mut run = sample.run()?;
                        fastest.add(&mut run, sample.scale, n)?;
                        last = Some(run.sim);
                    }
                    Ok(last)
                })?;
                if round + 1 == rounds {
                    timings[k].push(pool.install(|| fastest.timing(sample, n, last)));
                }
            }
        }
    }
    Ok(timings)
}

/// Round `round`'s share of `repeats` runs over `rounds` rounds: as even as they go, the
/// remainder in the first rounds.
pub fn round_share(repeats: u32, rounds: u32, round: u32) -> u32 {
    let rounds = rounds.max(1);
    repeats / rounds + u32::from(round < repeats % rounds)
}

/// The paper scene packed, bonded and released once at one scale: the state each timed run
/// restores, and the loading stage it runs.
struct PaperSample {
    /// Ball scale.
    scale: f64,
    /// The whole scenario, which builds each run's simulation.
    scenario: crate::scenario::Scenario,
    /// The scenario from its `load` stage on.
    load: crate::scenario::Scenario,
    /// The released sample.
    state: crate::sample::SampleState,
    /// Timed loading steps.
    steps: u64,
    /// Runs at each thread count.
    repeats: u32,
}

impl PaperSample {
    /// Packs (capped at `plan.pack_steps`), bonds and releases the sample at `scale`, and
    /// sets its repeats from `plan.ball_steps`.
    fn prepare(root: &Path, scale: f64, plan: &PaperPlan) -> Result<Self, String> {
        use crate::runner::run_protocol;
        use crate::scenario::{self, build};
        let path = root.join("scenarios/uniaxial.toml");
        let overrides = [
            format!("stage.pack.pack.scale={scale}"),
            format!(
                "stage.pack.pack.grow_steps={}",
                (plan.pack_steps / 2).max(1)
            ),
            format!("stage.pack.until={{ steps = {} }}", plan.pack_steps),
            "stage.release.until={ steps = 200 }".to_string(),
            format!("stage.load.until={{ steps = {} }}", plan.steps),
        ];
        let loaded = scenario::load(&path, &overrides).map_err(|e| e.to_string())?;
        let s = loaded.scenario;
        let load_at = s
            .stages
            .iter()
            .position(|st| st.name == "load")
            .ok_or("scenarios/uniaxial.toml has no `load` stage")?;
        // pack, bond and release once
        let mut prep = s.clone();
        prep.stages.truncate(load_at);
        let mut sim = build::simulation(&s);
        let (_, failure) = run_protocol(&mut sim, &prep, "uniaxial.toml", true, |_, _| Ok(()));
        if let Some(f) = failure {
            return Err(f.to_string());
        }
        let state = crate::sample::SampleState::from_simulation(&mut sim);
        let mut load = s.clone();
        load.stages.drain(0..load_at);
        let ball_steps_a_run = sim.ball_count().max(1) as f64 * plan.steps.max(1) as f64;
        let repeats = ((plan.ball_steps / ball_steps_a_run).ceil() as u32).clamp(3, 1000);
        Ok(PaperSample {
            scale,
            scenario: s,
            load,
            state,
            steps: plan.steps,
            repeats,
        })
    }

    /// One timed run of the loading steps from the restored sample, on the current rayon
    /// pool.
    fn run(&self) -> Result<TimedRun, String> {
        let mut sim = crate::scenario::build::simulation(&self.scenario);
        sim.add_plugin(StepTimingPlugin);
        crate::sample::restore(&mut sim, &self.state);
        let before = (rebuilds(&sim), displacement_passes(&sim));
        let (stages, failure) =
            crate::runner::run_protocol(&mut sim, &self.load, "uniaxial.toml", true, |_, _| Ok(()));
        if let Some(f) = failure {
            return Err(f.to_string());
        }
        Ok(TimedRun {
            seconds: stages.first().map(|r| r.wall_seconds).unwrap_or(0.0),
            rebuilt: rebuilds(&sim) - before.0,
            passes: displacement_passes(&sim) - before.1,
            sim,
        })
    }
}

/// One timed run of [`PaperSample::run`].
struct TimedRun {
    /// Wall seconds of the loading steps.
    seconds: f64,
    /// Neighbour-list rebuilds in them.
    rebuilt: u64,
    /// Displacement checks in them that made their pass over the balls.
    passes: u64,
    /// The simulation they end with.
    sim: Simulation,
}

/// The fastest run so far at one scale and thread count, and the state every run must end in.
#[derive(Default)]
struct FastestRun {
    /// Wall seconds of the fastest run so far.
    seconds: Option<f64>,
    /// Runs so far.
    runs: u32,
    /// The first run's end state, which every run must end in.
    checksum: Option<u64>,
    /// Balls of the first run (as of every run: they all end in one state).
    balls: usize,
    /// Force-carrying contacts at the first run's end.
    contacts: usize,
    /// Rebuilds in the first run's timed steps.
    rebuilt: u64,
    /// Displacement passes in them.
    passes: u64,
    /// Each step set inside the fastest run, ns per ball per step.
    in_step: Vec<(&'static str, f64)>,
    /// Each run of balls' seconds in the force kernel, in the fastest run.
    kernel_runs: RunSeconds,
}

impl FastestRun {
    /// Takes one run's figures; an end state other than the first run's is an error.
    fn add(&mut self, run: &mut TimedRun, scale: f64, n: usize) -> Result<(), String> {
        self.runs += 1;
        let sim = &mut run.sim;
        if self.seconds.is_none_or(|best| run.seconds < best) {
            self.seconds = Some(run.seconds);
            let balls = sim.ball_count();
            self.in_step = sim.world.resource::<StepTiming>().ns_per_ball_step(balls);
            self.kernel_runs = sim.world.resource::<RunTiming>().totals();
        }
        let sum = state_checksum(&mut sim.world);
        match self.checksum {
            // every run ends in the state of the first, so its counts stand for all
            None => {
                self.checksum = Some(sum);
                self.rebuilt = run.rebuilt;
                self.passes = run.passes;
                self.balls = sim.ball_count();
                self.contacts = crate::systems::statistics::measure(&mut sim.world).active_contacts;
                Ok(())
            }
            Some(first) if first != sum => Err(format!(
                "scale {scale}, {n} threads: two runs from the same state ended in different \
                 states (checksums {first:016x} and {sum:016x})"
            )),
            Some(_) => Ok(()),
        }
    }

    /// The timing, with each hot system alone on `last`, the last run's final state (every
    /// run ends in the same one).
    fn timing(&self, sample: &PaperSample, n: usize, mut last: Option<Simulation>) -> PaperTiming {
        let (pairs, systems, core, force_windows) = match last.as_mut() {
            Some(sim) => {
                let (pairs, systems, core) = system_breakdown(sim);
                // one thread: a window of 20,000 rows is too few tasks for two
                let windows = if n == 1 {
                    force_on_windows(sim, 200)
                } else {
                    Vec::new()
                };
                (pairs, systems, core, windows)
            }
            None => (0, Vec::new(), 0.0, Vec::new()),
        };
        let best = self.seconds.unwrap_or(0.0);
        let steps = sample.steps;
        PaperTiming {
            scale: sample.scale,
            threads: n,
            balls: self.balls,
            contacts: self.contacts,
            steps,
            repeats: self.runs,
            rebuilds: self.rebuilt,
            displacement_passes: self.passes,
            ns_per_particle_step: best * 1e9 / (steps as f64 * self.balls.max(1) as f64),
            ns_per_contact_step: best * 1e9 / (steps as f64 * self.contacts.max(1) as f64),
            checksum: self.checksum.unwrap_or_default(),
            pairs,
            systems,
            core,
            in_step: self.in_step.clone(),
            kernel_runs: self.kernel_runs.clone(),
            force_windows,
        }
    }
}

/// Bytes a step's force kernel streams over, MB: the contact table's columns it reads or
/// writes (`pairs` rows) and the ball columns it reads or adds onto (`balls` rows). Set
/// against `csbdem bench --scene memory`, it says whether the table stays in cache.
pub fn kernel_working_set(pairs: usize, balls: usize) -> (f64, f64) {
    use std::mem::size_of;
    let row = size_of::<ContactEnds>()
        + size_of::<ContactStiffness>()
        + size_of::<ContactState>()
        + size_of::<ContactReading>()
        + size_of::<ShearForce>()
        + size_of::<ContactForce>()
        + size_of::<ContactMoments>();
    let ball = size_of::<Position>()
        + size_of::<Velocity>()
        + size_of::<AngularVelocity>()
        + size_of::<Radius>()
        + size_of::<Mass>()
        + size_of::<Force>()
        + size_of::<Torque>();
    let mb = |bytes: usize| bytes as f64 / (1024.0 * 1024.0);
    (mb(pairs * row), mb(balls * ball))
}

/// Prints how many timed steps' displacement checks made their pass over the balls.
pub fn print_displacement_passes(prefix: &str, passes: u64) {
    println!(
        "{prefix}_displacement_passes={passes} (timed steps whose displacement check read every \
         ball; the others knew from the balls' travel that none was near the skin)"
    );
}

/// Prints a paper-scene timing as `prefix_key=value` lines.
pub fn print_paper(prefix: &str, t: &PaperTiming) {
    println!("{prefix}_balls={}", t.balls);
    print_lanes(prefix);
    println!("{prefix}_contacts={}", t.contacts);
    println!(
        "{prefix}_steps={} (loading, after a capped packing, bonding and 200 release steps)",
        t.steps
    );
    println!(
        "{prefix}_repeats={} (runs from the same state; figures of the fastest)",
        t.repeats
    );
    println!("{prefix}_rebuilds={} (in the timed steps)", t.rebuilds);
    print_displacement_passes(prefix, t.displacement_passes);
    println!(
        "{prefix}_ns_per_particle_step={:.2}",
        t.ns_per_particle_step
    );
    println!("{prefix}_ns_per_contact_step={:.2}", t.ns_per_contact_step);
    println!("{prefix}_listed_pairs={} (at the end)", t.pairs);
    let (table, balls) = kernel_working_set(t.pairs, t.balls);
    println!(
        "{prefix}_kernel_working_set_mb={:.1} (contact columns {table:.1}, ball columns \
         {balls:.1}; against `--scene memory`)",
        table + balls
    );
    print_systems(prefix, &t.systems, t.core);
    for (rows, ns) in &t.force_windows {
        println!(
            "{prefix}_force_window_{rows}_ns_per_pair_step={ns:.2} (the kernel alone on the \
             table's middle {rows} rows)"
        );
    }
    print_in_step(prefix, &t.in_step);
    print_kernel_runs(prefix, &t.kernel_runs);
    println!("{prefix}_checksum={:016x}", t.checksum);
}

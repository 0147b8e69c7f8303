//! Runs a scenario's protocol stage by stage and writes its outputs.
//!
//! Outputs go to one folder: `summary.json` and one CSV (and chart) per recorded table. They
//! are written atomically at every stage end and when a run stops early, so a failure loses
//! nothing already measured.
//!
//! Long runs survive interruption: with `output.checkpoint_every` a [`crate::checkpoint`]
//! is written every so many steps, and on Ctrl-C or SIGTERM ([`request_interrupt`]) the run
//! finishes the step, writes a checkpoint and its outputs and stops with
//! [`RunError::Interrupted`]; [`resume`] continues it bit for bit.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use bevy_ecs::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};

use crate::checkpoint::{self, Checkpoint};

use crate::components::*;
use crate::resources::{Diagnosis, SimClock, TimeStep};
use crate::scenario::{LoadedScenario, Scenario, ScenarioError, TableKind, Until, build};
use crate::simulation::{Simulation, StepSystems};
use crate::systems::broadphase::NeighborList;
use crate::systems::output::recorders::Recorders;
use crate::systems::output::report::Report;
use crate::systems::output::{atomic, earlier_run, figures};
use crate::systems::packing::RadiusGrowth;
use crate::systems::statistics::{Measurements, measure};
use crate::systems::step_timing::{RunTiming, StepTiming, StepTimingPlugin};
use crate::table::single_chunk;

/// Where and how to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Output folder.
    pub out_dir: PathBuf,
    /// Worker threads (None: all cores).
    pub threads: Option<usize>,
    /// No progress bar.
    pub quiet: bool,
    /// Time each step set ([`StepTimingPlugin`]) and write the seconds to summary.json as
    /// `step_seconds`, as YADE's `timing.stats()` does per engine.
    pub timing: bool,
}

/// Why a run could not complete.
#[derive(Debug)]
pub enum RunError {
    /// The scenario asks for something impossible (names the file and key), found once the
    /// run had begun: at the start of a stage after the first.
    Scenario(ScenarioError),
    /// The scenario cannot begin (a file it reads, a key the first stage's actions check):
    /// refused before anything was written, so the output folder is as it was.
    Refused(ScenarioError),
    /// The simulation went wrong (instability, bad time step); outputs so far are written.
    Unstable(Diagnosis),
    /// A stage's end condition was not met within its step budget.
    StageBudget {
        /// Stage name.
        stage: String,
        /// Steps taken.
        steps: u64,
    },
    /// Files could not be written.
    Io(String),
    /// The run could not start (its worker threads, its output folder): nothing was made,
    /// cleared or written.
    NotStarted(String),
    /// Ctrl-C or SIGTERM: the step was finished, a checkpoint and the outputs so far written.
    Interrupted {
        /// The output folder (`csbdem run --resume` it).
        dir: PathBuf,
        /// Steps taken in the whole run.
        step: u64,
        /// Stage the run was in.
        stage: String,
    },
    /// The output folder already holds files and neither `--force` nor `--resume` was given.
    OutputExists(PathBuf),
    /// The output path names a file, not a folder.
    OutputNotFolder(PathBuf),
    /// A checkpoint could not be read or does not fit this build (names the file).
    Checkpoint(String),
}

impl RunError {
    /// Whether the run stopped before it made, cleared or wrote anything in its output
    /// folder: a scenario refused before it began, or a folder it would not use.
    pub fn left_folder_as_it_was(&self) -> bool {
        matches!(
            self,
            RunError::Refused(_)
                | RunError::NotStarted(_)
                | RunError::OutputExists(_)
                | RunError::OutputNotFolder(_)
        )
    }
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Scenario(e) | RunError::Refused(e) => write!(f, "{e}"),
            RunError::Unstable(d) => write!(f, "the simulation stopped: {d}"),
            RunError::StageBudget { stage, steps } => write!(
                f,
                "stage `{stage}` did not reach its end condition within {steps} steps (max_steps)"
            ),
            RunError::Io(e) | RunError::NotStarted(e) => write!(f, "{e}"),
            RunError::Interrupted { dir, step, stage } => write!(
                f,
                "interrupted at step {step} (stage `{stage}`); checkpoint and outputs so far written in {}; continue with `csbdem run --resume {}`",
                dir.display(),
                dir.display()
            ),
            RunError::OutputExists(dir) => write!(
                f,
                "the output folder {} already holds files; give --force to overwrite them, --out for another folder, or --resume {} to continue its checkpoint",
                dir.display(),
                dir.display()
            ),
            RunError::OutputNotFolder(path) => write!(
                f,
                "the output path {} is a file, not a folder: give --out a folder",
                path.display()
            ),
            RunError::Checkpoint(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for RunError {}

/// Default step budget of a stage whose condition is not a step count.
pub const DEFAULT_MAX_STEPS: u64 = 50_000_000;

static INTERRUPT: AtomicBool = AtomicBool::new(false);

/// Asks every run in this process to stop after its current step, writing a checkpoint and
/// its outputs (what the Ctrl-C / SIGTERM handler calls). Returns whether it was already
/// asked. The request stays for the life of the process: every later run stops too.
pub fn request_interrupt() -> bool {
    INTERRUPT.swap(true, Ordering::SeqCst)
}

/// Whether [`request_interrupt`] was called.
pub fn interrupt_requested() -> bool {
    INTERRUPT.load(Ordering::SeqCst)
}

/// Refuses an output folder that exists and is not empty, unless `force`: outputs of an
/// earlier run are never overwritten by accident.
pub fn check_output_folder(dir: &Path, force: bool) -> Result<(), RunError> {
    if dir.exists() && !dir.is_dir() {
        return Err(RunError::OutputNotFolder(dir.into()));
    }
    if force {
        return Ok(());
    }
    let occupied = std::fs::read_dir(dir).is_ok_and(|mut entries| entries.next().is_some());
    if occupied {
        Err(RunError::OutputExists(dir.into()))
    } else {
        Ok(())
    }
}

fn pool_and_folder(opts: &RunOptions) -> Result<rayon::ThreadPool, RunError> {
    let pool = worker_pool(opts)?;
    create_folder(opts)?;
    Ok(pool)
}

/// The run's worker threads.
fn worker_pool(opts: &RunOptions) -> Result<rayon::ThreadPool, RunError> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = opts.threads {
        builder = builder.num_threads(n);
    }
    builder
        .build()
        .map_err(|e| RunError::NotStarted(format!("cannot start worker threads: {e}")))
}

/// The temporaries of a write that an earlier process was killed in the middle of
/// ([`crate::systems::output::atomic::remove_leftovers`]).
fn remove_leftovers(opts: &RunOptions) -> Result<(), RunError> {
    crate::systems::output::atomic::remove_leftovers(&opts.out_dir)
        .map(|_| ())
        .map_err(|e| {
            RunError::Io(format!(
                "cannot remove a leftover temporary file in {}: {e}",
                opts.out_dir.display()
            ))
        })
}

/// The output folder, made if absent.
fn create_folder(opts: &RunOptions) -> Result<(), RunError> {
    std::fs::create_dir_all(&opts.out_dir).map_err(|e| {
        RunError::NotStarted(format!(
            "cannot create the output folder {}: {e}",
            opts.out_dir.display()
        ))
    })
}

/// Runs a loaded scenario; returns the summary that was written. The simulation is built
/// and the first stage's actions applied before the output folder is touched: a scenario
/// that cannot begin (a bad ball file, a ball the first stage names that is not there) is
/// [`RunError::Refused`] and leaves the folder as it was. Then a checkpoint left in the
/// folder by an earlier run is removed, so `--resume` never continues a stale one, and so
/// are the files an earlier run's `summary.json` lists
/// ([`earlier_run::remove_earlier_outputs`]): a caller that must keep a folder's outputs
/// checks it first, as the CLI does with [`check_output_folder`].
pub fn run(loaded: &LoadedScenario, opts: &RunOptions) -> Result<Value, RunError> {
    let begun = Instant::now();
    let pool = worker_pool(opts)?;
    let threads = pool.current_num_threads();
    pool.install(|| {
        let mut sim = build::simulation_for(loaded).map_err(RunError::Refused)?;
        // the first stage begins here, as the protocol would begin it, so that its checks
        // come before anything is removed or written
        let s = &loaded.scenario;
        let first = RunPosition {
            stage: 0,
            started: !s.stages.is_empty(),
            steps: 0,
            start_time: sim.time(),
            rebuilds_at_start: neighbour_rebuilds(&sim),
        };
        if first.started {
            build::apply_stage_start(&mut sim, s, 0).map_err(|(key, msg)| {
                let file = loaded.path.display().to_string();
                RunError::Refused(ScenarioError::new(&file, &key, msg))
            })?;
        }
        create_folder(opts)?;
        remove_leftovers(opts)?;
        let stale = opts.out_dir.join(checkpoint::FILE_NAME);
        if stale.exists() {
            std::fs::remove_file(&stale)
                .map_err(|e| RunError::Io(format!("cannot remove {}: {e}", stale.display())))?;
        }
        // only a forced run finds an earlier run's files here
        let removed = earlier_run::remove_earlier_outputs(&opts.out_dir)
            .map_err(|e| RunError::Io(e.to_string()))?;
        if !removed.is_empty() && !opts.quiet {
            eprintln!(
                "removed {} files of the earlier run in {} (listed in its summary.json)",
                removed.len(),
                opts.out_dir.display()
            );
        }
        if opts.timing {
            sim.add_plugin(StepTimingPlugin);
        }
        execute(sim, loaded, opts, threads, first, &[], begun)
    })
}

/// Continues the run whose checkpoint is in `opts.out_dir` (`csbdem run --resume DIR`),
/// from the scenario stored in the checkpoint; the result equals the uninterrupted run's bit
/// for bit (wall-clock times aside).
pub fn resume(opts: &RunOptions) -> Result<Value, RunError> {
    let path = opts.out_dir.join(checkpoint::FILE_NAME);
    let ck = Checkpoint::read(&path).map_err(RunError::Checkpoint)?;
    let loaded = ck.scenario().map_err(RunError::Scenario)?;
    let pool = pool_and_folder(opts)?;
    let threads = pool.current_num_threads();
    pool.install(|| {
        remove_leftovers(opts)?;
        let mut empty = loaded.scenario.clone();
        empty.bodies.balls.clear();
        empty.bodies.walls.clear();
        let mut sim = build::simulation(&empty);
        ck.restore_into(&mut sim)
            .map_err(|e| RunError::Checkpoint(format!("{}: {e}", path.display())))?;
        if opts.timing {
            // the steps of this process only: a checkpoint does not keep wall times
            sim.add_plugin(StepTimingPlugin);
        }
        execute(
            sim,
            &loaded,
            opts,
            threads,
            ck.position,
            &ck.stages,
            Instant::now(),
        )
    })
}

/// Where the protocol stands: what a checkpoint saves and a resumed run starts from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunPosition {
    /// Index of the current stage.
    pub stage: usize,
    /// Whether the stage's start actions were applied (a resumed run does not repeat them).
    pub started: bool,
    /// Steps taken in the stage.
    pub steps: u64,
    /// Simulated time when the stage started, s.
    pub start_time: f64,
    /// Neighbour-list rebuilds before the stage started, so that a resumed stage reports
    /// its own.
    pub rebuilds_at_start: u64,
}

/// The stage a run stopped in (an error, a budget, an interruption), as far as it got:
/// `summary.json`'s `stopped_stage`.
#[derive(Resource, Clone, Debug, PartialEq)]
pub struct StoppedStage(pub StageRecord);

/// What one stage did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    /// Stage name.
    pub name: String,
    /// Steps taken.
    pub steps: u64,
    /// Simulated time spent, s.
    pub simulated_time_s: f64,
    /// Wall-clock time spent, s, with the stage's start actions (except the first stage's
    /// in `csbdem run`, applied before the output folder is touched; the run's own
    /// `wall_seconds` counts them).
    pub wall_seconds: f64,
    /// Neighbour-list rebuilds in the stage: what the Verlet skin costs there, as PFC's and
    /// LAMMPS's neighbour statistics show it.
    pub neighbour_rebuilds: u64,
}

/// Runs the stages of `s` on a simulation built from it, without writing files; calls
/// `on_stage_end` after each stage. This is the headless entry point tests use.
pub fn run_protocol(
    sim: &mut Simulation,
    s: &Scenario,
    file: &str,
    quiet: bool,
    on_stage_end: impl FnMut(&mut Simulation, &[StageRecord]) -> Result<(), RunError>,
) -> (Vec<StageRecord>, Option<RunError>) {
    let no_pause = |_: &mut Simulation, _: RunPosition, _: &[StageRecord]| Ok(());
    run_protocol_from(
        sim,
        s,
        file,
        quiet,
        RunPosition::default(),
        &[],
        no_pause,
        on_stage_end,
    )
}

/// [`run_protocol`] from `from` (a checkpoint's position, with the records `done` of the
/// stages finished before it); a started stage continues without repeating its start
/// actions. `between` is called after every step that did not end its stage and before
/// every stage but the first, with where the run stands: it writes checkpoints, and an
/// error from it stops the run (an interruption).
#[allow(clippy::too_many_arguments)]
pub fn run_protocol_from(
    sim: &mut Simulation,
    s: &Scenario,
    file: &str,
    quiet: bool,
    from: RunPosition,
    done: &[StageRecord],
    mut between: impl FnMut(&mut Simulation, RunPosition, &[StageRecord]) -> Result<(), RunError>,
    mut on_stage_end: impl FnMut(&mut Simulation, &[StageRecord]) -> Result<(), RunError>,
) -> (Vec<StageRecord>, Option<RunError>) {
    let mut progress = Progress::new(quiet);
    let mut stages = done.to_vec();
    let mut failure = None;
    for (i, st) in s.stages.iter().enumerate().skip(from.stage) {
        let resumed = i == from.stage && from.started;
        if i > from.stage || (i > 0 && !resumed) {
            let here = RunPosition {
                stage: i,
                started: false,
                steps: 0,
                start_time: sim.time(),
                rebuilds_at_start: neighbour_rebuilds(sim),
            };
            if let Err(e) = between(sim, here, &stages) {
                // stopped before the stage began: it is named, with nothing done
                sim.world.insert_resource(StoppedStage(StageRecord {
                    name: st.name.clone(),
                    steps: 0,
                    simulated_time_s: 0.0,
                    wall_seconds: 0.0,
                    neighbour_rebuilds: 0,
                }));
                failure = Some(e);
                break;
            }
        }
        let stage_start = Instant::now();
        let (t0, k0, r0) = if resumed {
            (from.start_time, from.steps, from.rebuilds_at_start)
        } else {
            (sim.time(), 0, neighbour_rebuilds(sim))
        };
        // what the stage did by now: its record when it ends, or the summary's
        // `stopped_stage` when it stops
        let record = |sim: &Simulation, steps: u64| StageRecord {
            name: st.name.clone(),
            steps,
            simulated_time_s: sim.time() - t0,
            wall_seconds: stage_start.elapsed().as_secs_f64(),
            neighbour_rebuilds: neighbour_rebuilds(sim).saturating_sub(r0),
        };
        if !resumed && let Err((key, msg)) = build::apply_stage_start(sim, s, i) {
            sim.world.insert_resource(StoppedStage(record(sim, 0)));
            failure = Some(RunError::Scenario(ScenarioError::new(file, &key, msg)));
            break;
        }
        let mut taken = k0;
        let result = match &st.until {
            Some(until) => {
                let mut pause = |sim: &mut Simulation, k: u64| {
                    let here = RunPosition {
                        stage: i,
                        started: true,
                        steps: k,
                        start_time: t0,
                        rebuilds_at_start: r0,
                    };
                    between(sim, here, &stages)
                };
                let run = StageRun {
                    until,
                    max_steps: st.max_steps,
                    name: &st.name,
                    t0,
                    k0,
                };
                run_stage(sim, &run, &mut progress, &mut pause, &mut taken)
            }
            None => Ok(0),
        };
        let steps = match result {
            Ok(n) => n,
            Err(e) => {
                // the summary says how far the stage got, beside the stages that ended
                sim.world.insert_resource(StoppedStage(record(sim, taken)));
                failure = Some(e);
                break;
            }
        };
        build::finish_stage(sim, s, i);
        stages.push(record(sim, steps));
        if let Err(e) = on_stage_end(sim, &stages) {
            failure = Some(e);
            break;
        }
    }
    progress.finish();
    (stages, failure)
}

/// Rebuilds of the neighbour list so far (0 without a broad phase).
fn neighbour_rebuilds(sim: &Simulation) -> u64 {
    sim.world
        .get_resource::<NeighborList>()
        .map_or(0, |l| l.rebuilds)
}

/// Runs the protocol of `loaded` on `sim` from `from`, with checkpoints and interruption,
/// writing the outputs at every stage end and when it stops; the summary's wall time counts
/// from `started`.
fn execute(
    mut sim: Simulation,
    loaded: &LoadedScenario,
    opts: &RunOptions,
    threads: usize,
    from: RunPosition,
    done: &[StageRecord],
    started: Instant,
) -> Result<Value, RunError> {
    let s = &loaded.scenario;
    let file = loaded.path.display().to_string();
    let every = s.output.checkpoint_every;
    let ck_path = opts.out_dir.join(checkpoint::FILE_NAME);
    let between = |sim: &mut Simulation, at: RunPosition, stages: &[StageRecord]| {
        let interrupted = interrupt_requested();
        let periodic = at.started && every.is_some_and(|n| sim.steps().is_multiple_of(n));
        if interrupted || periodic {
            Checkpoint::capture(sim, loaded, at, stages)
                .and_then(|ck| ck.write(&ck_path))
                .map_err(RunError::Io)?;
        }
        if interrupted {
            return Err(RunError::Interrupted {
                dir: opts.out_dir.clone(),
                step: sim.steps(),
                stage: s.stages[at.stage].name.clone(),
            });
        }
        Ok(())
    };
    let on_stage_end = |sim: &mut Simulation, stages: &[StageRecord]| {
        let index = stages.len() - 1;
        if let Some(name) = &s.stages[index].save_sample {
            let path = opts.out_dir.join(name);
            crate::sample::save(sim, &path).map_err(|e| RunError::Io(e.to_string()))?;
        }
        if s.stages[index]
            .until
            .as_ref()
            .is_some_and(|u| u.strain.is_some())
        {
            build::render_uniaxial_chart(sim, &opts.out_dir);
        }
        if s.stages[index]
            .until
            .as_ref()
            .is_some_and(|u| u.cycles.is_some())
        {
            crate::systems::output::cycles::write_cycle_outputs(&mut sim.world, &opts.out_dir);
        }
        write_outputs(sim, loaded, opts, threads, stages, started, None).map(|_| ())
    };
    let (stages, failure) = run_protocol_from(
        &mut sim,
        s,
        &file,
        opts.quiet,
        from,
        done,
        between,
        on_stage_end,
    );
    let summary = write_outputs(
        &mut sim,
        loaded,
        opts,
        threads,
        &stages,
        started,
        failure.as_ref(),
    )?;
    match failure {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

/// One stage to step: its end condition, budget, and where it starts.
struct StageRun<'a> {
    until: &'a Until,
    max_steps: Option<u64>,
    name: &'a str,
    /// Simulated time at the stage start, s.
    t0: f64,
    /// Steps already taken in the stage (a resumed run).
    k0: u64,
}

/// Steps one stage until its condition holds; returns the steps taken. `pause` runs after
/// every step that does not end the stage, with the steps taken so far; `taken` holds them
/// too, for a stage that stops with an error.
fn run_stage(
    sim: &mut Simulation,
    stage: &StageRun,
    progress: &mut Progress,
    pause: &mut impl FnMut(&mut Simulation, u64) -> Result<(), RunError>,
    taken: &mut u64,
) -> Result<u64, RunError> {
    let (until, name, t0) = (stage.until, stage.name, stage.t0);
    // a step count below the budget ends the stage; above it, the budget stops it as it
    // stops any condition not met (so `--set` of a short `until` keeps the file's budget)
    let budget = match (until.steps, stage.max_steps) {
        (Some(n), Some(m)) => n.min(m),
        (Some(n), None) => n,
        (None, m) => m.unwrap_or(DEFAULT_MAX_STEPS),
    };
    let mut first_ratio: Option<f64> = None;
    for k in stage.k0 + 1..=budget {
        sim.step().map_err(RunError::Unstable)?;
        *taken = k;
        let (done, fraction) = condition(sim, until, k, t0, &mut first_ratio);
        progress.update(name, fraction);
        if done {
            return Ok(k);
        }
        pause(sim, k)?;
    }
    if until.steps.is_some_and(|n| n <= budget) {
        return Ok(budget);
    }
    Err(RunError::StageBudget {
        stage: name.to_string(),
        steps: budget,
    })
}

/// Relative tolerance on overlap and time targets, so that a target reached up to
/// floating-point round-off counts as reached.
const TARGET_TOLERANCE: f64 = 1e-9;

fn condition(
    sim: &mut Simulation,
    until: &Until,
    k: u64,
    t0: f64,
    first_ratio: &mut Option<f64>,
) -> (bool, f64) {
    if let Some(n) = until.steps {
        return (k >= n, k as f64 / n as f64);
    }
    if let Some(t) = until.time {
        let dt = sim.time() - t0;
        return (dt >= t * (1.0 - TARGET_TOLERANCE), dt / t);
    }
    if let Some(x) = until.overlap_above {
        let o = max_ball_overlap(&mut sim.world);
        let tol = TARGET_TOLERANCE * x.abs().max(f64::MIN_POSITIVE);
        return (o >= x - tol, (o / x).clamp(0.0, 1.0));
    }
    if let Some(x) = until.overlap_below {
        let o = max_ball_overlap(&mut sim.world);
        let tol = TARGET_TOLERANCE * x.abs().max(1e-300);
        return (o <= x + tol, 0.0);
    }
    if let Some(target) = until.strain {
        let e = crate::systems::loading::read_specimen(&mut sim.world)
            .map(|r| r.strain)
            .unwrap_or(0.0);
        // compression is positive; a negative target is an extension
        let reach = target * (1.0 - TARGET_TOLERANCE);
        let done = if target > 0.0 { e >= reach } else { e <= reach };
        return (done, e / target);
    }
    if let Some(n) = until.cycles {
        let done = sim
            .world
            .get_resource::<crate::systems::servo::ServoControl>()
            .filter(|sv| sv.active)
            .and_then(|sv| sv.target.cycles_at(sim.time()))
            .unwrap_or(0.0);
        return (done >= n * (1.0 - TARGET_TOLERANCE), done / n);
    }
    if let Some(r) = until.unbalanced_force_ratio {
        if sim
            .world
            .get_resource::<RadiusGrowth>()
            .is_some_and(|g| !g.done())
        {
            return (false, 0.0);
        }
        let m = *sim.world.resource::<Measurements>();
        if m.step != sim.steps() {
            return (false, progress_of_ratio(*first_ratio, None, r));
        }
        let now = m.unbalanced_force_ratio;
        first_ratio.get_or_insert(now);
        return (now <= r, progress_of_ratio(*first_ratio, Some(now), r));
    }
    (true, 1.0)
}

fn progress_of_ratio(first: Option<f64>, now: Option<f64>, target: f64) -> f64 {
    match (first, now) {
        (Some(a), Some(b)) if a > target && b.is_finite() && a.is_finite() => {
            ((a / b).ln() / (a / target).ln()).clamp(0.0, 1.0)
        }
        _ => 0.0,
    }
}

/// The largest overlap of any listed ball-ball pair, from the current positions, m.
pub fn max_ball_overlap(world: &mut World) -> f64 {
    let mut balls = world.query_filtered::<(&Position, &Radius), With<Ball>>();
    let (pos, rad): (Vec<_>, Vec<_>) = match balls
        .contiguous_iter(world)
        .ok()
        .and_then(|c| single_chunk(c, "balls"))
    {
        Some((p, r)) => (p.to_vec(), r.to_vec()),
        None => return f64::NEG_INFINITY,
    };
    let mut q = world.query_filtered::<&ContactEnds, With<Contact>>();
    let mut best = f64::NEG_INFINITY;
    if let Some(ends) = q
        .contiguous_iter(world)
        .ok()
        .and_then(|c| single_chunk(c, "contacts"))
    {
        for e in ends.iter().filter(|e| !e.is_wall()) {
            let (a, b) = (e.a as usize, e.b as usize);
            best = best.max(rad[a].0 + rad[b].0 - (pos[b].0 - pos[a].0).length());
        }
    }
    best
}

#[allow(clippy::too_many_arguments)]
fn write_outputs(
    sim: &mut Simulation,
    loaded: &LoadedScenario,
    opts: &RunOptions,
    threads: usize,
    stages: &[StageRecord],
    started: Instant,
    failure: Option<&RunError>,
) -> Result<Value, RunError> {
    let io =
        |e: std::io::Error, p: &Path| RunError::Io(format!("cannot write {}: {e}", p.display()));
    let dir = &opts.out_dir;
    let mut files = Vec::new();
    let tables: Vec<(TableKind, crate::systems::output::recorders::Table)> = sim
        .world
        .resource::<Recorders>()
        .tables
        .iter()
        .map(|(k, t)| (*k, t.clone()))
        .collect();
    for (kind, table) in &tables {
        let path = dir.join(format!("{}.csv", kind.file_stem()));
        table.write_csv(&path).map_err(|e| io(e, &path))?;
        files.push(
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        );
        if let Some(png) =
            figures::chart_for(*kind, table, dir).map_err(|e| RunError::Io(e.to_string()))?
        {
            files.push(png);
        }
    }
    files.extend(
        crate::systems::output::microstructure::write(&mut sim.world, dir).map_err(RunError::Io)?,
    );
    files.extend(stage_end_files(&loaded.scenario, stages, dir));
    let summary = summary(
        sim,
        &loaded.scenario,
        &loaded.name(),
        threads,
        stages,
        started,
        failure,
        files,
    );
    let path = dir.join(earlier_run::SUMMARY);
    let text = serde_json::to_string_pretty(&summary).unwrap_or_default();
    atomic::write(&path, text.as_bytes()).map_err(|e| io(e, &path))?;
    Ok(summary)
}

/// The files the stages that ended wrote at their ends (the uniaxial chart after a strain
/// end, the cyclic table and charts after a cycles end), from the scenario and the stage
/// records, so that a resumed run lists those of the stages before its checkpoint too.
fn stage_end_files(s: &Scenario, stages: &[StageRecord], dir: &Path) -> Vec<String> {
    let mut files = Vec::new();
    for st in s.stages.iter().take(stages.len()) {
        let Some(u) = &st.until else {
            continue;
        };
        let names: &[&str] = if u.strain.is_some() {
            &[build::UNIAXIAL_CHART]
        } else if u.cycles.is_some() {
            &crate::systems::output::cycles::CYCLE_FILES
        } else {
            &[]
        };
        for name in names {
            if dir.join(name).exists() && !files.iter().any(|f| f == name) {
                files.push(name.to_string());
            }
        }
    }
    files
}

#[allow(clippy::too_many_arguments)]
fn summary(
    sim: &mut Simulation,
    s: &Scenario,
    name: &str,
    threads: usize,
    stages: &[StageRecord],
    started: Instant,
    failure: Option<&RunError>,
    files: Vec<String>,
) -> Value {
    let m = measure(&mut sim.world);
    let balls = sim.ball_count();
    let contacts = m.active_contacts;
    let clock = *sim.world.resource::<SimClock>();
    let ts = *sim.world.resource::<TimeStep>();
    let mut out = Map::new();
    out.insert("scenario".into(), json!(name));
    out.insert("seed".into(), json!(s.seed));
    out.insert("density_scaling".into(), json!(s.motion.density_scaling));
    out.insert("balls".into(), json!(balls));
    out.insert("contacts".into(), json!(contacts));
    out.insert("listed_pairs".into(), json!(sim.contact_count()));
    out.insert("bonded_contacts".into(), json!(m.bonded_contacts));
    out.insert("yielded_contacts".into(), json!(m.yielded_contacts));
    out.insert("broken_bonds".into(), json!(m.broken_bonds));
    out.insert("steps".into(), json!(clock.step));
    out.insert("simulated_time_s".into(), json!(clock.time));
    out.insert("time_step_s".into(), json!(ts.dt));
    out.insert("critical_time_step_s".into(), finite_or_null(ts.critical));
    out.insert(
        "wall_seconds".into(),
        json!(started.elapsed().as_secs_f64()),
    );
    out.insert("threads".into(), json!(threads));
    if let Some(t) = sim.world.get_resource::<StepTiming>() {
        let sets: Map<String, Value> = StepSystems::ORDER
            .iter()
            .zip(t.seconds)
            .map(|(set, s)| (set.key().to_string(), json!(s)))
            .collect();
        out.insert("step_seconds".into(), Value::Object(sets));
        out.insert("timed_steps".into(), json!(t.steps));
    }
    if let Some(runs) = sim.world.get_resource::<RunTiming>().map(RunTiming::totals)
        && !runs.busy.is_empty()
    {
        out.insert("kernel_run_seconds".into(), json!(runs.busy));
        out.insert("kernel_run_wait_seconds".into(), json!(runs.waited));
    }
    out.insert("plugins".into(), json!(sim.plugins()));
    out.insert(
        "unbalanced_force_ratio".into(),
        finite_or_null(m.unbalanced_force_ratio),
    );
    out.insert("kinetic_energy_j".into(), json!(m.kinetic_energy));
    let record = |r: &StageRecord| json!({"name": r.name, "steps": r.steps, "simulated_time_s": r.simulated_time_s, "wall_seconds": r.wall_seconds, "neighbour_rebuilds": r.neighbour_rebuilds});
    out.insert(
        "stages".into(),
        Value::Array(stages.iter().map(record).collect()),
    );
    if failure.is_some()
        && let Some(StoppedStage(r)) = sim.world.get_resource::<StoppedStage>()
    {
        out.insert("stopped_stage".into(), record(r));
    }
    if let Some(r) = sim.world.get_resource::<Report>() {
        r.merge_into(&mut out);
    }
    out.insert("files".into(), json!(files));
    // a summary written at a stage's end, with stages still to run, is not a completed run
    let every_stage = stages.len() == s.stages.len();
    out.insert("completed".into(), json!(failure.is_none() && every_stage));
    if let Some(f) = failure {
        out.insert("failure".into(), json!(f.to_string()));
    }
    Value::Object(out)
}

fn finite_or_null(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// A progress bar with ETA on runs longer than a second, none when quiet.
struct Progress {
    quiet: bool,
    started: Instant,
    last: Instant,
    bar: Option<indicatif::ProgressBar>,
    stage: String,
}

impl Progress {
    fn new(quiet: bool) -> Self {
        Self {
            quiet,
            started: Instant::now(),
            last: Instant::now(),
            bar: None,
            stage: String::new(),
        }
    }

    fn update(&mut self, stage: &str, fraction: f64) {
        if self.quiet {
            return;
        }
        let now = Instant::now();
        if now.duration_since(self.last).as_millis() < 100 {
            return;
        }
        self.last = now;
        if self.bar.is_none() && now.duration_since(self.started).as_secs_f64() > 1.0 {
            let bar = indicatif::ProgressBar::new(1000);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{msg:>12} [{elapsed_precise}] {wide_bar} {percent:>3}% eta {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            self.bar = Some(bar);
        }
        if let Some(bar) = &self.bar {
            if self.stage != stage {
                self.stage = stage.to_string();
                bar.set_message(self.stage.clone());
                bar.reset();
            }
            bar.set_position((fraction.clamp(0.0, 1.0) * 1000.0) as u64);
        }
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

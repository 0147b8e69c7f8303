//! The command line: `csbdem run SCENARIO.toml [--out DIR] [--set key=value]... [--threads N]
//! [--force] [--quiet]`, `csbdem run --resume DIR`, `csbdem sweep`, `csbdem calibrate`,
//! `csbdem study speed-error`, `csbdem bench`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

use crate::runner::{self, RunOptions};
use crate::scenario;

/// csbdem: discrete element simulation of crushable porous materials (CSB model).
#[derive(Parser, Debug)]
#[command(name = "csbdem", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The options of the commands that run a scenario many times (sweep, calibrate, study).
#[derive(clap::Args, Debug)]
pub struct BatchArgs {
    /// Fixed overrides applied to every run (calibrate keeps them in calibrated.toml).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output folder (default: `out/<scenario name>_sweep`, `_calibration` or `_speed_error`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Runs at once, at least 1 (default: the number of cores).
    #[arg(long, value_parser = at_least_one)]
    pub jobs: Option<usize>,
    /// No progress lines.
    #[arg(long)]
    pub quiet: bool,
    /// Write into an output folder that already holds files (as `run --force`); without it
    /// such a folder is refused, so an earlier batch is never overwritten by accident.
    #[arg(long)]
    pub force: bool,
}

impl BatchArgs {
    /// `--jobs`, or the number of cores.
    fn jobs(&self) -> usize {
        self.jobs.unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
    }

    /// `--out`, or `out/<scenario name>_<suffix>` (the scenario is loaded with `--set` for
    /// its name, so a bad file or key is reported here); a folder that holds files needs
    /// `--force`.
    fn out_dir(&self, scenario_path: &std::path::Path, suffix: &str) -> Result<PathBuf, String> {
        let name = scenario::load(scenario_path, &self.set)
            .map_err(|e| e.to_string())?
            .name();
        let out = self
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("out").join(format!("{name}_{suffix}")));
        runner::check_output_folder(&out, self.force).map_err(|e| match e {
            runner::RunError::OutputExists(dir) => format!(
                "the output folder {} already holds files; give --force to overwrite them, or --out for another folder",
                dir.display()
            ),
            other => other.to_string(),
        })?;
        Ok(out)
    }
}

/// Subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a scenario file (Ctrl-C or SIGTERM: finish the step, write a checkpoint and the
    /// outputs so far, exit with status 130).
    Run {
        /// The scenario (TOML).
        #[arg(required_unless_present = "resume")]
        scenario: Option<PathBuf>,
        /// Output folder (default: `out/<scenario name>`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a scenario key, e.g. `--set contact.ball_ball.rsc=0.2` (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Continue the run whose checkpoint.csbs is in DIR, bit for bit as if never
        /// interrupted. The scenario comes from the checkpoint (as first run, overrides
        /// included), not from the file on disk: editing the file does not change a resumed run.
        #[arg(long, value_name = "DIR", conflicts_with_all = ["scenario", "out", "set", "force"])]
        resume: Option<PathBuf>,
        /// Write into an output folder that already holds files: the files the earlier
        /// run's summary.json lists are removed first, other files are kept.
        #[arg(long)]
        force: bool,
        /// Worker threads (default: all cores); results do not depend on it.
        #[arg(long)]
        threads: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Time each step set and write the seconds to summary.json (`step_seconds`).
        #[arg(long)]
        timing: bool,
    },
    /// Run a scenario over a grid of parameter values (one folder per point, sweep.csv).
    Sweep {
        /// The scenario (TOML).
        scenario: PathBuf,
        /// A swept key and its values: `key=v1,v2,...` (repeat for a grid).
        #[arg(long = "param", value_name = "KEY=V1,V2", required = true)]
        params: Vec<String>,
        /// `--set`, `--out`, `--jobs`, `--quiet`.
        #[command(flatten)]
        batch: BatchArgs,
    },
    /// Fit the CSB parameters (emod, eps_ysc, rsc) to a target E, yield strength, plateau
    /// slope or curve (writes calibration.csv and calibrated.toml).
    Calibrate {
        /// The scenario (TOML) with a stage that sets `contact.ball_ball.model = "csb"`.
        scenario: PathBuf,
        /// A target: `elastic_modulus_pa=83.2e6`, `yield_strength_pa=5.72e6` or
        /// `plateau_slope_pa=...` (repeatable).
        #[arg(long = "target", value_name = "KEY=VALUE")]
        targets: Vec<String>,
        /// An experimental curve (`strain,stress_pa` rows): its RMS distance is reported and
        /// it supplies any target not given.
        #[arg(long)]
        target_curve: Option<PathBuf>,
        /// The free parameters, e.g. `emod,eps_ysc` or `emod,eps_ysc,rsc`.
        #[arg(long, default_value = "emod,eps_ysc")]
        free: String,
        /// Evaluations allowed on the small sample.
        #[arg(long, default_value_t = 20)]
        budget: usize,
        /// Largest error accepted on each target: relative for E and the yield strength; for
        /// the plateau slope, its difference over the E target (else 10x the yield target,
        /// else the slope target itself), as the slope scatters by 1-2% of E.
        #[arg(long, default_value_t = 0.005)]
        tolerance: f64,
        /// Pack scale of the small-sample phase, above 0 (default: 3.0 if the scenario's is
        /// finer).
        #[arg(long, value_parser = positive_number)]
        scale_first: Option<f64>,
        /// Skip the confirmation run at the scenario's own scale.
        #[arg(long)]
        no_confirm: bool,
        /// `--set`, `--out`, `--jobs`, `--quiet`.
        #[command(flatten)]
        batch: BatchArgs,
    },
    /// Studies that run a scenario many times and report on the set.
    Study {
        /// Which study.
        #[command(subcommand)]
        study: StudyCommand,
    },
    /// Time fixed scenes and print `key=value` figures.
    Bench {
        /// Scene to time.
        #[arg(long, value_enum, default_value_t = BenchScene::Core)]
        scene: BenchScene,
        /// Thread counts to time (default: 1 and 2).
        #[arg(long)]
        threads: Vec<usize>,
        /// Timed steps (default: 1000 for `core`, 3000 for `peer`, 500 for `paper`; `memory` takes
        /// none).
        #[arg(long)]
        steps: Option<u64>,
        /// Warm-up steps before the timed ones (default: 200; `core` and `peer` only, the paper
        /// scene has its own packing and release).
        #[arg(long)]
        warmup: Option<u64>,
        /// Folder for the peer scene's force history (default: out/bench).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Runs of the peer scene at each thread count, in rounds over the thread counts
        /// (default: 3, as the paper scene's at least three): the fastest run's figures are
        /// printed, so that a busy spell shorter than the rounds does not set the speed-up;
        /// every run must end in the same state.
        #[arg(long)]
        repeats: Option<u64>,
        /// Neighbour skin of the peer scene, m (default: LAMMPS's 3.3e-5 of `in.bench`);
        /// a speed knob only: every skin gives the same checksum.
        #[arg(long)]
        skin: Option<f64>,
        /// Copies of the peer scene's packing along each axis (default: 1, the shipped
        /// scene; up to 3), in a box of edge copies x 10 mm: the same scene at 8 or 27 times
        /// the balls, for the step's cost against N.
        #[arg(long)]
        copies: Option<u32>,
        /// Ball scales of the paper scene (default: 3.0, 1.5 and 1.0), so that one scale can
        /// be timed alone; the ratio of scale 1.0 to 3.0 is printed when both are timed.
        #[arg(long, value_delimiter = ',')]
        scales: Vec<f64>,
    },
}

/// The studies of `csbdem study`.
#[derive(Subcommand, Debug)]
pub enum StudyCommand {
    /// Wall time against error of the numerical knobs of a uniaxial scenario (platen speed,
    /// time-step safety, local damping, density scaling, ball scale) against a slow, small-
    /// step reference on the same sample; writes speed_error.csv and a Pareto chart.
    SpeedError {
        /// The uniaxial scenario (TOML): a pack stage, a CSB bond stage, a loading stage.
        scenario: PathBuf,
        /// Ball scale of the speed, safety, damping and density runs, above 0.
        #[arg(long, default_value_t = 3.0, value_parser = positive_number)]
        scale: f64,
        /// Platen speeds, m/s (the slowest of these and the scenario's own is the reference's).
        #[arg(long, value_delimiter = ',', default_value = "0.125,0.25,0.5,1,2,4")]
        platen_speeds: Vec<f64>,
        /// Time-step safety factors (the smallest of these and the scenario's own is the
        /// reference's).
        #[arg(long, value_delimiter = ',', default_value = "0.3,0.5,0.65,0.8,0.95")]
        safeties: Vec<f64>,
        /// Local damping coefficients.
        #[arg(long, value_delimiter = ',', default_value = "0.3,0.5,0.7,0.9")]
        local_dampings: Vec<f64>,
        /// Density scaling factors (1 is off).
        #[arg(long, value_delimiter = ',', default_value = "1,4,16")]
        density_scalings: Vec<f64>,
        /// Ball scales of the resolution runs, each with its own packing (`none`: skip).
        #[arg(long, default_value = "3.0,2.0,1.5")]
        scales: String,
        /// Skip the checks of the reference (a repeat with a 2% smaller step, which measures
        /// the noise of the errors, and a run at half its speed, which shows whether it has
        /// converged); they cost about three reference runs.
        #[arg(long)]
        no_reference_check: bool,
        /// `--set`, `--out`, `--jobs`, `--quiet`.
        #[command(flatten)]
        batch: BatchArgs,
    },
}

/// A count of at least 1 (`--jobs`).
fn at_least_one(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        Ok(n) => Err(format!("{n} is outside the allowed range [1, inf)")),
        Err(_) => Err(format!("`{text}` is not a whole number")),
    }
}

/// A number above 0 (and finite), for options whose range clap cannot state for `f64`.
fn positive_number(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is outside the allowed range (0, inf)")),
        Err(_) => Err(format!("`{text}` is not a number")),
    }
}

/// Parses the arguments and runs; errors go to stderr with a non-zero exit. A reader that
/// leaves early (`csbdem bench | head`) ends the program quietly with [`BROKEN_PIPE_EXIT`].
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    broken_pipe::quiet_its_panic();
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| dispatch(cli))) {
        Ok(code) => code,
        Err(payload) if broken_pipe::is_its_panic(payload.as_ref()) => {
            ExitCode::from(BROKEN_PIPE_EXIT)
        }
        Err(payload) => std::panic::resume_unwind(payload),
    }
}

/// Exit status when stdout's reader has gone: the shell's for a program stopped by SIGPIPE.
pub const BROKEN_PIPE_EXIT: u8 = 141;

/// Printing to a closed pipe. Rust ignores SIGPIPE, so `println!` panics on the write instead;
/// the panic still unwinds (open output files are flushed as their writers drop), and only
/// its message and backtrace are kept off the terminal. Any other failure to print, a full
/// disk say, is still reported.
mod broken_pipe {
    use std::any::Any;

    /// Whether a panic's payload is `println!`'s on a closed stdout pipe.
    pub fn is_its_panic(payload: &(dyn Any + Send)) -> bool {
        let text = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        text.starts_with("failed printing to stdout") && text.contains("Broken pipe")
    }

    /// Installs a panic hook that says nothing for that panic and defers to the one before
    /// for every other.
    pub fn quiet_its_panic() {
        let before = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !is_its_panic(info.payload()) {
                before(info);
            }
        }));
    }
}

/// Runs the parsed command.
fn dispatch(cli: Cli) -> ExitCode {
    match cli.command {
        Command::Sweep {
            scenario,
            params,
            batch,
        } => sweep(&scenario, &params, &batch),
        Command::Study { study } => study_command(study),
        Command::Bench {
            scene,
            threads,
            steps,
            warmup,
            out,
            repeats,
            skin,
            copies,
            scales,
        } => {
            let options = BenchOptions {
                steps,
                warmup,
                out,
                repeats,
                skin,
                copies,
                scales,
            };
            bench(scene, &threads, &options)
        }
        Command::Calibrate {
            scenario,
            targets,
            target_curve,
            free,
            budget,
            tolerance,
            scale_first,
            no_confirm,
            batch,
        } => {
            let args = CalibrateArgs {
                targets,
                target_curve,
                free,
                budget,
                tolerance,
                scale_first,
                confirm: !no_confirm,
                batch,
            };
            calibrate(&scenario, args)
        }
        Command::Run {
            scenario,
            out,
            set,
            resume,
            force,
            threads,
            quiet,
            timing,
        } => {
            if threads == Some(0) {
                eprintln!("error: --threads must be at least 1");
                return ExitCode::from(2);
            }
            let (loaded, out_dir) = match (&resume, &scenario) {
                (Some(dir), _) => (None, dir.clone()),
                (None, Some(path)) => {
                    let loaded = match scenario::load(path, &set) {
                        Ok(l) => l,
                        Err(e) => {
                            eprintln!("error: {e}");
                            return ExitCode::from(2);
                        }
                    };
                    let out_dir = out
                        .clone()
                        .unwrap_or_else(|| PathBuf::from("out").join(loaded.name()));
                    if let Err(e) = runner::check_output_folder(&out_dir, force) {
                        eprintln!("error: {e}");
                        return ExitCode::from(2);
                    }
                    (Some(loaded), out_dir)
                }
                (None, None) => {
                    eprintln!("error: give a scenario file or --resume DIR");
                    return ExitCode::from(2);
                }
            };
            install_interrupt_handler();
            let opts = RunOptions {
                out_dir: out_dir.clone(),
                threads,
                quiet,
                timing,
            };
            let result = match &loaded {
                Some(l) => runner::run(l, &opts),
                None => runner::resume(&opts),
            };
            match result {
                Ok(summary) => {
                    if !quiet {
                        println!(
                            "{}: {} balls, {} steps, {:.3} s simulated, {:.2} s wall; outputs in {}",
                            summary["scenario"].as_str().unwrap_or("run"),
                            summary["balls"],
                            summary["steps"],
                            summary["simulated_time_s"].as_f64().unwrap_or(0.0),
                            summary["wall_seconds"].as_f64().unwrap_or(0.0),
                            out_dir.display()
                        );
                    }
                    ExitCode::SUCCESS
                }
                Err(e @ runner::RunError::Interrupted { .. }) => {
                    eprintln!("error: {e}");
                    ExitCode::from(INTERRUPTED_EXIT)
                }
                Err(e @ (runner::RunError::Checkpoint(_) | runner::RunError::Refused(_))) => {
                    eprintln!("error: {e}");
                    ExitCode::from(2)
                }
                Err(e @ runner::RunError::NotStarted(_)) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    eprintln!("outputs written so far are in {}", out_dir.display());
                    // bad input found once the run had begun is bad input all the same
                    match e {
                        runner::RunError::Scenario(_) => ExitCode::from(2),
                        _ => ExitCode::FAILURE,
                    }
                }
            }
        }
    }
}

/// Exit status of a run stopped by Ctrl-C or SIGTERM (after writing its checkpoint).
pub const INTERRUPTED_EXIT: u8 = 130;

/// Makes a batch command's output folder before its runs, so that a folder that cannot be
/// made (a file in its path) is found before the work, not after it. Returns whether the
/// folder is new.
fn batch_folder(out: &std::path::Path) -> Result<bool, ExitCode> {
    let new = !out.exists();
    std::fs::create_dir_all(out).map_err(|e| {
        eprintln!(
            "error: cannot create the output folder {}: {e}",
            out.display()
        );
        ExitCode::from(2)
    })?;
    Ok(new)
}

/// The exit status of a batch command that stopped with an error: 2 for bad input (and a
/// folder [`batch_folder`] made, `new`, is removed if it is still empty), 130 if Ctrl-C or
/// SIGTERM stopped it, else 1.
fn batch_failed(out: &std::path::Path, new: bool, bad_input: bool) -> ExitCode {
    if bad_input {
        if new {
            // only an empty folder goes: `remove_dir` refuses any other
            let _ = std::fs::remove_dir(out);
        }
        ExitCode::from(2)
    } else if runner::interrupt_requested() {
        ExitCode::from(INTERRUPTED_EXIT)
    } else {
        ExitCode::FAILURE
    }
}

/// Ctrl-C and SIGTERM ask the runs to stop after their step ([`runner::request_interrupt`]);
/// a second one stops the process at once, writing nothing more.
fn install_interrupt_handler() {
    let result = ctrlc::set_handler(|| {
        if runner::request_interrupt() {
            eprintln!("\nsecond interrupt: stopping now, writing nothing more");
            std::process::exit(i32::from(INTERRUPTED_EXIT));
        }
        eprintln!("\ninterrupt: finishing the step, then writing what is done");
    });
    if let Err(e) = result {
        eprintln!("warning: Ctrl-C will not write a checkpoint: {e}");
    }
}

/// The scene-specific knobs of `csbdem bench`, as given.
struct BenchOptions {
    /// `--steps`.
    steps: Option<u64>,
    /// `--warmup`.
    warmup: Option<u64>,
    /// `--out`.
    out: Option<PathBuf>,
    /// `--repeats`.
    repeats: Option<u64>,
    /// `--skin`.
    skin: Option<f64>,
    /// `--copies`.
    copies: Option<u32>,
    /// `--scales` (empty: not given).
    scales: Vec<f64>,
}

/// The scenes of `csbdem bench`; clap refuses any other name, listing these.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BenchScene {
    /// The 33,000-ball packing with linear contacts, frictionless and with friction.
    Core,
    /// The LAMMPS peer scene of `../shared/bench`: the Hooke law with history.
    Peer,
    /// The CSB uniaxial loading at ball scales 3.0, 1.5 and 1.0.
    Paper,
    /// The machine's streaming bandwidth by working set.
    Memory,
}

impl BenchScene {
    /// The name `--scene` takes.
    fn name(self) -> &'static str {
        match self {
            Self::Core => "core",
            Self::Peer => "peer",
            Self::Paper => "paper",
            Self::Memory => "memory",
        }
    }
}

impl BenchOptions {
    /// Each given flag with the scenes that read it: a flag given to a scene that would
    /// ignore it is refused, so that no figure is printed for a knob it did not turn.
    fn given(&self) -> [(&'static str, bool, &'static [BenchScene]); 7] {
        use BenchScene::*;
        [
            ("--repeats", self.repeats.is_some(), &[Peer]),
            ("--steps", self.steps.is_some(), &[Core, Peer, Paper]),
            ("--warmup", self.warmup.is_some(), &[Core, Peer]),
            ("--out", self.out.is_some(), &[Peer]),
            ("--skin", self.skin.is_some(), &[Peer]),
            ("--copies", self.copies.is_some(), &[Peer]),
            ("--scales", !self.scales.is_empty(), &[Paper]),
        ]
    }
}

/// The paper scene's ball scales and their labels in the printed keys.
const PAPER_SCALES: [(f64, &str); 3] = [(3.0, "s30"), (1.5, "s15"), (1.0, "s10")];

fn bench(scene: BenchScene, threads: &[usize], options: &BenchOptions) -> ExitCode {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (flag, given, scenes) in options.given() {
        if given && !scenes.contains(&scene) {
            let names: Vec<&str> = scenes.iter().map(|s| s.name()).collect();
            let scene = scene.name();
            eprintln!(
                "error: {flag} does not apply to the {scene} scene (`--scene {scene}`); it \
                 applies to: {}",
                names.join(", ")
            );
            return ExitCode::from(2);
        }
    }
    let steps = options.steps;
    let warmup = options.warmup.unwrap_or(200);
    let out = options
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join("bench"));
    let skin = options.skin;
    let repeats = options.repeats.unwrap_or(PEER_REPEATS);
    if repeats == 0 {
        eprintln!("error: --repeats must be at least 1");
        return ExitCode::from(2);
    }
    if let Some(Err(e)) = options.copies.map(crate::bench::check_copies) {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    let mut scales = Vec::new();
    for &x in &options.scales {
        match PAPER_SCALES.iter().find(|(s, _)| *s == x) {
            Some(&(s, label)) => scales.push((s, label)),
            None => {
                eprintln!(
                    "error: --scales: {x} is not a paper bench scale; allowed: 3.0, 1.5, 1.0"
                );
                return ExitCode::from(2);
            }
        }
    }
    if scales.is_empty() {
        scales = PAPER_SCALES.to_vec();
    }
    let threads: Vec<usize> = if threads.is_empty() {
        vec![1, 2]
    } else {
        threads.to_vec()
    };
    if threads.contains(&0) {
        eprintln!("error: --threads must be at least 1");
        return ExitCode::from(2);
    }
    match scene {
        BenchScene::Core => {}
        BenchScene::Peer => {
            let skin = skin.unwrap_or(crate::bench::PEER_SKIN);
            let run = PeerBench {
                steps: steps.unwrap_or(3000),
                warmup,
                skin,
                repeats,
                copies: options.copies.unwrap_or(1),
            };
            return bench_peer(root, &threads, &run, &out);
        }
        BenchScene::Paper => return bench_paper(root, &threads, steps.unwrap_or(500), &scales),
        BenchScene::Memory => return bench_memory(&threads),
    }
    let steps = steps.unwrap_or(1000);
    for &n in &threads {
        let pool = match bench_pool(n) {
            Ok(p) => p,
            Err(code) => return code,
        };
        for (label, shear, rotation) in [("frictionless", false, false), ("friction", true, true)] {
            let result = pool.install(|| {
                let mut sim = crate::bench::core_scene(root, shear, rotation)?;
                crate::bench::time_scene(&mut sim, warmup, steps)
            });
            match result {
                Ok(t) => crate::bench::print(&format!("csbdem_core_{label}_t{n}"), &t),
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::FAILURE;
                }
            }
        }
    }
    ExitCode::SUCCESS
}

/// A pool of `n` threads for one timing, or the exit code after printing why there is none.
fn bench_pool(n: usize) -> Result<rayon::ThreadPool, ExitCode> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n.max(1))
        .build()
        .map_err(|e| {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        })
}

/// `csbdem bench --scene memory`: the STREAM triad at each working set and thread count, so
/// that the paper scene's contact table ([`crate::bench::kernel_working_set`]) can be set
/// against where the machine's bandwidth falls.
fn bench_memory(threads: &[usize]) -> ExitCode {
    use crate::memory_stream::{TRIAD_BYTES_PER_ELEMENT, TRIAD_WORKING_SETS_MB, passes_for, triad};
    for &n in threads {
        let pool = match bench_pool(n) {
            Ok(p) => p,
            Err(code) => return code,
        };
        for mb in TRIAD_WORKING_SETS_MB {
            let (figure, last) = pool.install(|| triad(mb, passes_for(mb)));
            std::hint::black_box(last);
            println!(
                "csbdem_memory_t{n}_triad_{mb}mb_gb_per_s={:.1} (a = b + 3 c over {mb} MB in \
                 all, {TRIAD_BYTES_PER_ELEMENT} counted bytes per element, fastest pass)",
                figure.gb_per_s
            );
        }
    }
    ExitCode::SUCCESS
}

/// Ball-steps the paper bench times at each scale at least (repeats of the loading steps), so
/// that the small samples are timed as long as the large one.
const PAPER_BALL_STEPS: f64 = 5.0e7;

/// Rounds of the paper bench over its scales and thread counts: the fastest run of each comes
/// from the same minutes of this shared machine, so a slow spell cannot fall on one scale
/// alone and decide the ratio between scales (docs/performance.md, "Fifteenth session").
const PAPER_ROUNDS: u32 = 3;

/// `csbdem bench --scene paper`: the loading stage of the paper's CSB scene at ball scales
/// 3.0, 1.5 and 1.0, at each thread count, in [`PAPER_ROUNDS`] rounds over them; then how the
/// time per ball-step changes from scale 3.0 to 1.0 (the issue asks for linear in N: within
/// 20%). Every scale is packed first and the figures are printed after the last round, so a
/// failure prints none.
fn bench_paper(
    root: &std::path::Path,
    threads: &[usize],
    steps: u64,
    scales: &[(f64, &'static str)],
) -> ExitCode {
    let plan = crate::bench::PaperPlan {
        pack_steps: 3000,
        steps,
        ball_steps: PAPER_BALL_STEPS,
        rounds: PAPER_ROUNDS,
    };
    let values: Vec<f64> = scales.iter().map(|&(scale, _)| scale).collect();
    let timings = match crate::bench::paper_timings_in_rounds(root, &values, threads, &plan) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let per_scale: Vec<(&str, Vec<crate::bench::PaperTiming>)> = scales
        .iter()
        .map(|&(_, label)| label)
        .zip(timings)
        .collect();
    for (label, ts) in &per_scale {
        for t in ts {
            crate::bench::print_paper(&format!("csbdem_paper_{label}_t{}", t.threads), t);
        }
    }
    let timed = |label: &str| per_scale.iter().find(|(l, _)| *l == label).map(|(_, t)| t);
    if let (Some(coarse), Some(fine)) = (timed("s30"), timed("s10")) {
        for (c, f) in coarse.iter().zip(fine) {
            println!(
                "csbdem_paper_t{}_ns_per_particle_step_ratio_s10_over_s30={:.3}",
                c.threads,
                f.ns_per_particle_step / c.ns_per_particle_step
            );
        }
    }
    ExitCode::SUCCESS
}

/// How the peer scene is timed.
struct PeerBench {
    /// Timed steps.
    steps: u64,
    /// Steps before the timed ones.
    warmup: u64,
    /// Neighbour skin, m.
    skin: f64,
    /// Runs at each thread count.
    repeats: u64,
    /// Copies of the packing along each axis.
    copies: u32,
}

/// Runs of the peer scene at each thread count unless `--repeats` says otherwise: the
/// fastest of three, as the paper scene takes, so that one busy spell of a shared machine
/// does not set the printed speed-up.
const PEER_REPEATS: u64 = 3;

/// `csbdem bench --scene peer`: the LAMMPS peer scene at each thread count, `repeats` times in
/// rounds over the thread counts, then the fastest run of each, and the speed-up over one
/// thread.
fn bench_peer(
    root: &std::path::Path,
    threads: &[usize],
    plan: &PeerBench,
    out: &std::path::Path,
) -> ExitCode {
    use crate::bench;
    type Breakdown = (usize, Vec<(&'static str, f64)>, f64);
    let PeerBench {
        steps,
        warmup,
        skin,
        repeats,
        copies,
    } = *plan;
    let mut pools = Vec::new();
    for &n in threads {
        match bench_pool(n) {
            Ok(p) => pools.push(p),
            Err(code) => return code,
        }
    }
    let mut fastest: Vec<Option<bench::PeerRun>> = threads.iter().map(|_| None).collect();
    // each system alone on the final state, once per thread count: every run ends in the
    // same state (checked below), so the last round's serves for the fastest
    let mut breakdowns: Vec<Option<Breakdown>> = threads.iter().map(|_| None).collect();
    let mut first_checksum = None;
    for round in 1..=repeats {
        let runs = threads
            .iter()
            .zip(&pools)
            .zip(&mut fastest)
            .zip(&mut breakdowns);
        for (((&n, pool), best), breakdown) in runs {
            let result = pool.install(|| {
                let mut sim = bench::peer_scene_copies(root, skin, copies)?;
                let run = bench::run_peer(&mut sim, warmup, steps)?;
                let systems = (round == repeats).then(|| bench::system_breakdown(&mut sim));
                Ok::<_, String>((run, systems))
            });
            let (run, systems) = match result {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::FAILURE;
                }
            };
            if systems.is_some() {
                *breakdown = systems;
            }
            let checksum = run.checksum;
            if *first_checksum.get_or_insert(checksum) != checksum {
                eprintln!(
                    "error: run {round} at {n} threads ended in another state (checksum \
                     {checksum:016x} against {:016x}): the step is not deterministic",
                    first_checksum.unwrap_or(checksum)
                );
                return ExitCode::FAILURE;
            }
            if best.as_ref().is_none_or(|b| run.seconds < b.seconds) {
                *best = Some(run);
            }
        }
    }
    let t1 = threads
        .iter()
        .zip(&fastest)
        .find(|(n, _)| **n == 1)
        .and_then(|(_, t)| t.as_ref())
        .map(|run| run.ns_per_particle_step());
    for ((&n, best), breakdown) in threads.iter().zip(fastest).zip(breakdowns) {
        let (Some(run), Some((pairs, systems, core))) = (best, breakdown) else {
            continue;
        };
        let p = format!("csbdem_peer_t{n}");
        println!("{p}_balls={}", run.balls);
        bench::print_lanes(&p);
        println!(
            "{p}_copies={copies} (the shipped packing {copies} times along each axis, box edge \
             {} m)",
            bench::peer_box_edge(copies)
        );
        println!("{p}_skin_m={skin:e}");
        println!("{p}_steps={} (after {} warm-up steps)", run.steps, warmup);
        println!(
            "{p}_repeats={repeats} (runs in rounds over the thread counts; figures of the \
             fastest, each system alone on the last run's final state)"
        );
        println!("{p}_loop_s={:.4}", run.seconds);
        println!("{p}_contacts_avg={:.0}", run.contacts);
        println!("{p}_ns_per_particle_step={:.2}", run.ns_per_particle_step());
        println!("{p}_ns_per_contact_step={:.2}", run.ns_per_contact_step());
        if let Some(one) = t1.filter(|_| n != 1) {
            println!(
                "csbdem_peer_speedup_t{n}_over_t1={:.3}",
                one / run.ns_per_particle_step()
            );
        }
        println!("{p}_rebuilds={}", run.rebuilds);
        bench::print_displacement_passes(&p, run.displacement_passes);
        println!("{p}_listed_pairs={pairs} (at the end)");
        bench::print_systems(&p, &systems, core);
        bench::print_in_step(&p, &run.in_step);
        bench::print_kernel_runs(&p, &run.kernel_runs);
        if let Some(bytes) = bench::peak_memory_bytes() {
            println!(
                "{p}_peak_memory_bytes_per_ball={:.0} (process VmHWM so far)",
                bytes as f64 / run.balls.max(1) as f64
            );
        }
        println!("{p}_checksum={:016x}", run.checksum);
        if let Some(last) = run.last() {
            println!(
                "{p}_fz_top={:.9} (step {}: force of the balls on the top wall, +z up, N)",
                last.fz_on_wall, last.step
            );
            println!(
                "{p}_fz_top_lammps={:.9} (same, LAMMPS's sign: force of the wall on the balls)",
                last.fz_on_balls()
            );
            if n == threads[0] {
                println!("csbdem_peer_fz_top={:.9}", last.fz_on_wall);
            }
        }
        // another size keeps its own file: a run of copies does not overwrite the scene's
        let size = if copies == 1 {
            String::new()
        } else {
            format!("_x{copies}")
        };
        let path = out.join(format!("peer{size}_t{n}_history.csv"));
        match bench::write_peer_history(&path, &run.history) {
            Ok(()) => println!("{p}_history={}", path.display()),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::FAILURE;
            }
        }
    }
    ExitCode::SUCCESS
}

fn sweep(scenario_path: &std::path::Path, params: &[String], batch: &BatchArgs) -> ExitCode {
    let (set, quiet, jobs) = (&batch.set, batch.quiet, batch.jobs());
    let params: Result<Vec<_>, _> = params
        .iter()
        .map(|p| crate::sweep::parse_param(p))
        .collect();
    let params = match params {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let out = match batch.out_dir(scenario_path, "sweep") {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    // every point checked before a folder is made
    let (points, loaded) = match crate::sweep::load_points(scenario_path, set, &params, &out) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = std::fs::create_dir_all(&out) {
        eprintln!("error: cannot create {}: {e}", out.display());
        return ExitCode::FAILURE;
    }
    // Ctrl-C or SIGTERM: the running points write checkpoints, sweep.csv still comes
    install_interrupt_handler();
    let results = crate::sweep::run(&points, &loaded, jobs, quiet);
    if let Err(e) = crate::sweep::write_outputs(&out, &params, &results) {
        eprintln!(
            "error: cannot write the sweep outputs in {}: {e}",
            out.display()
        );
        return ExitCode::FAILURE;
    }
    let failed = results.iter().filter(|r| r.outcome.is_err()).count();
    for r in results.iter().filter(|r| r.outcome.is_err()) {
        if let Err(e) = &r.outcome {
            eprintln!("point {:?} failed: {e}", r.point.assignments);
        }
    }
    if !quiet {
        println!(
            "{} points, {failed} failed; {}",
            results.len(),
            out.join("sweep.csv").display()
        );
    }
    if runner::interrupt_requested() {
        eprintln!(
            "interrupted: sweep.csv in {} has the points run so far; continue an interrupted point with `csbdem run --resume` on its folder",
            out.display()
        );
        ExitCode::from(INTERRUPTED_EXIT)
    } else if failed > 0 {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

fn study_command(study: StudyCommand) -> ExitCode {
    use crate::speed_error as se;
    let StudyCommand::SpeedError {
        scenario: scenario_path,
        scale,
        platen_speeds,
        safeties,
        local_dampings,
        density_scalings,
        scales,
        no_reference_check,
        batch,
    } = study;
    let usage = |e: String| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    };
    let scales: Vec<f64> = if scales.trim() == "none" {
        Vec::new()
    } else {
        let parsed: Result<Vec<f64>, _> = scales.split(',').map(|v| v.trim().parse()).collect();
        match parsed {
            Ok(v) => v,
            Err(_) => {
                return usage(format!(
                    "--scales `{scales}`: expected numbers like 3.0,2.0,1.5 or `none`"
                ));
            }
        }
    };
    // the other values become scenario keys and are checked (key and range named) with
    // every run's scenario before anything runs
    if let Some(v) = platen_speeds.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
        return usage(format!(
            "--platen-speeds: {v} is outside the allowed range (0, inf) m/s"
        ));
    }
    let out = match batch.out_dir(&scenario_path, "speed_error") {
        Ok(o) => o,
        Err(e) => return usage(e),
    };
    let settings = se::StudySettings {
        study_scale: scale,
        platen_speeds,
        safeties,
        local_dampings,
        density_scalings,
        scales,
        check_reference: !no_reference_check,
        jobs: batch.jobs(),
        overrides: batch.set,
        quiet: batch.quiet,
    };
    let new = match batch_folder(&out) {
        Ok(new) => new,
        Err(code) => return code,
    };
    // Ctrl-C or SIGTERM: the running runs stop after their step, the rest do not start,
    // and the finished ones are written and reported
    install_interrupt_handler();
    let study = match se::run(&scenario_path, &settings) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return batch_failed(&out, new, e.bad_input);
        }
    };
    if let Err(e) = se::write_outputs(&study, &out) {
        eprintln!(
            "error: cannot write the study outputs in {}: {e}",
            out.display()
        );
        return ExitCode::FAILURE;
    }
    print!("{}", se::report(&study));
    println!(
        "outputs: {}, {}",
        out.join("speed_error.csv").display(),
        out.join("speed_error.png").display()
    );
    if runner::interrupt_requested() {
        eprintln!(
            "interrupted: speed_error.csv in {} has the runs finished before it",
            out.display()
        );
        ExitCode::from(INTERRUPTED_EXIT)
    } else if study.runs.iter().any(|r| r.failure.is_some()) {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

/// The options of `csbdem calibrate`.
struct CalibrateArgs {
    targets: Vec<String>,
    target_curve: Option<PathBuf>,
    free: String,
    budget: usize,
    tolerance: f64,
    scale_first: Option<f64>,
    confirm: bool,
    batch: BatchArgs,
}

fn calibrate(scenario_path: &std::path::Path, a: CalibrateArgs) -> ExitCode {
    use crate::calibrate as cal;
    let usage = |e: String| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    };
    let free = match cal::parse_free(&a.free) {
        Ok(f) => f,
        Err(e) => return usage(e),
    };
    let mut targets = cal::Targets::default();
    for t in &a.targets {
        match cal::parse_target(t) {
            // a second value would silently replace the first
            Ok((k, _)) if targets.get(k).is_some() => {
                return usage(format!(
                    "--target `{}` is given twice: give each target once",
                    k.key()
                ));
            }
            Ok((k, v)) => targets.set(k, v),
            Err(e) => return usage(e),
        }
    }
    if let Some(p) = &a.target_curve {
        match cal::read_curve_file(p) {
            Ok(c) if cal::measure_curve(&c).is_none() => {
                return usage(format!(
                    "{}: --target-curve: the curve has no linear stage and plateau to measure",
                    p.display()
                ));
            }
            Ok(c) => targets.curve = Some(c),
            Err(e) => return usage(e),
        }
    }
    if targets == cal::Targets::default() {
        return usage("give at least one --target or a --target-curve".into());
    }
    let out = match a.batch.out_dir(scenario_path, "calibration") {
        Ok(o) => o,
        Err(e) => return usage(e),
    };
    let settings = cal::Settings {
        free,
        targets,
        budget: a.budget,
        tolerance: a.tolerance,
        scale_first: a.scale_first,
        confirm: a.confirm,
        jobs: a.batch.jobs(),
        overrides: a.batch.set,
        start: None,
        verbose: !a.batch.quiet,
    };
    let new = match batch_folder(&out) {
        Ok(new) => new,
        Err(code) => return code,
    };
    // Ctrl-C or SIGTERM: the running evaluations stop after their step, and the ones
    // finished are written, the best of them as calibrated.toml
    install_interrupt_handler();
    let result = match cal::calibrate(scenario_path, &settings) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return batch_failed(&out, new, e.bad_input);
        }
    };
    if let Err(e) = cal::write_outputs(&result, &out) {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    println!("{}", cal::report(&result));
    println!(
        "outputs: {}, {}",
        out.join("calibration.csv").display(),
        out.join("calibrated.toml").display()
    );
    if runner::interrupt_requested() {
        eprintln!(
            "interrupted: calibration.csv in {} has the evaluations finished before it",
            out.display()
        );
        ExitCode::from(INTERRUPTED_EXIT)
    } else if result.converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

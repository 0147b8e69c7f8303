//! The command line: `csbdem run SCENARIO.toml [--out DIR] [--set key=value]... [--threads N] [--quiet]`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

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

/// Subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a scenario file.
    Run {
        /// The scenario (TOML).
        scenario: PathBuf,
        /// Output folder (default: out/<scenario name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a scenario key, e.g. `--set contact.ball_ball.rsc=0.2` (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Worker threads (default: all cores); results do not depend on it.
        #[arg(long)]
        threads: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
}

/// Parses the arguments and runs; errors go to stderr with a non-zero exit.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Run {
            scenario,
            out,
            set,
            threads,
            quiet,
        } => {
            if threads == Some(0) {
                eprintln!("error: --threads must be at least 1");
                return ExitCode::from(2);
            }
            let loaded = match scenario::load(&scenario, &set) {
                Ok(l) => l,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let out_dir = out.unwrap_or_else(|| PathBuf::from("out").join(loaded.name()));
            let opts = RunOptions {
                out_dir: out_dir.clone(),
                threads,
                quiet,
            };
            match runner::run(&loaded, &opts) {
                Ok(summary) => {
                    if !quiet {
                        println!(
                            "{}: {} balls, {} steps, {:.3} s simulated, {:.2} s wall; outputs in {}",
                            loaded.name(),
                            summary["balls"],
                            summary["steps"],
                            summary["simulated_time_s"].as_f64().unwrap_or(0.0),
                            summary["wall_seconds"].as_f64().unwrap_or(0.0),
                            out_dir.display()
                        );
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    eprintln!("outputs written so far are in {}", out_dir.display());
                    ExitCode::FAILURE
                }
            }
        }
    }
}

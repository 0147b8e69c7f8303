//! Checkpoints: everything a run needs to continue where it stopped, bit for bit.
//!
//! A checkpoint is the file [`FILE_NAME`] in the output folder, written atomically every
//! `output.checkpoint_every` steps and when a run is interrupted (Ctrl-C, SIGTERM). It holds
//! the complete simulation state ([`SampleState`], the sample-file payload), the run's
//! progress ([`RunPosition`]: current stage, steps taken in it, its start time; the records of
//! the stages already finished), what the run measured so far (the [`Recorders`] tables,
//! the [`Report`] figures, the microstructure [`Snapshots`], the last [`CycleAnalysis`]), the
//! stage-made and step-carried resources a state does not hold (the loaded [`Specimen`], the
//! packing's [`RadiusGrowth`], the [`ServoControl`], the watchdog's [`EnergyWatch`]), the
//! plugins scheduled, and the scenario as it was run (the file with its `--set`
//! overrides applied, as TOML). `csbdem run --resume DIR` rebuilds the run from the
//! scenario stored here, not from the file on disk, so an edited file cannot silently
//! change a resumed run.
//!
//! File layout (integers little-endian), the sample file's with its own magic and version:
//!
//! | bytes | content |
//! | --- | --- |
//! | 0..8 | magic `CSBDEMC\0` |
//! | 8..12 | format version, u32 ([`FORMAT_VERSION`]) |
//! | 12..20 | payload length in bytes, u64 |
//! | 20..28 | FNV-1a 64 checksum of the payload, u64 |
//! | 28.. | payload: [`Checkpoint`] encoded with postcard |

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::runner::{RunPosition, StageRecord};
use crate::sample::SampleState;
use crate::sample::state::{HEADER_LEN, fnv1a64};
use crate::scenario::{LoadedScenario, TableKind};
use crate::simulation::{Plugin, Simulation};
use crate::systems::loading::Specimen;
use crate::systems::microstructure::Snapshots;
use crate::systems::output::cycles::CycleAnalysis;
use crate::systems::output::recorders::{Recorders, Table};
use crate::systems::output::report::Report;
use crate::systems::packing::{RadiusGrowth, RadiusGrowthPlugin};
use crate::systems::servo::ServoControl;
use crate::systems::step_timing::StepTimingPlugin;
use crate::systems::watchdog::EnergyWatch;

/// Name of the checkpoint file in the output folder.
pub const FILE_NAME: &str = "checkpoint.csbs";

/// First eight bytes of every checkpoint file.
pub const MAGIC: [u8; 8] = *b"CSBDEMC\0";

/// Version of the checkpoint layout this build writes and reads; bumped on any change to
/// [`Checkpoint`] (or to [`SampleState`], which it embeds). 2: the stages' neighbour
/// rebuilds.
pub const FORMAT_VERSION: u32 = 2;

/// One recorded table with owned column names (the live table uses static names).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedTable {
    /// Which table.
    pub kind: TableKind,
    /// Column names.
    pub columns: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<f64>>,
}

/// Everything a run needs to continue: the payload of a checkpoint file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The scenario file the run was started from (names it in messages; relative paths in
    /// it were resolved from its folder when the run started).
    pub scenario_file: String,
    /// The scenario's name (the output name).
    pub scenario_name: String,
    /// The scenario as run, `--set` overrides applied, as TOML.
    pub scenario_toml: String,
    /// Where the protocol stands.
    pub position: RunPosition,
    /// The stages finished so far.
    pub stages: Vec<StageRecord>,
    /// Plugins scheduled, in order (the packing adds one at its stage start).
    pub plugins: Vec<String>,
    /// The complete simulation state.
    pub state: SampleState,
    /// Recorded tables.
    pub tables: Vec<SavedTable>,
    /// Tables recording in the current stage and their step interval.
    pub active: Vec<(TableKind, u64)>,
    /// The [`Report`] figures as JSON text (exact: shortest round-trip numbers).
    pub report_json: String,
    /// Microstructure snapshots taken and pending.
    pub snapshots: Option<Snapshots>,
    /// The specimen under load, if one was defined.
    pub specimen: Option<Specimen>,
    /// The packing's radius growth, if a packing ran.
    pub radius_growth: Option<RadiusGrowth>,
    /// The stress servo's settings and last reading, if a stage used one.
    pub servo: Option<ServoControl>,
    /// The energy watchdog's memory.
    pub energy_watch: Option<EnergyWatch>,
    /// What the last cyclic stage measured.
    pub cycles: Option<CycleAnalysis>,
}

impl Checkpoint {
    /// Captures a run at `position` (read only: taking a checkpoint never changes the run).
    pub fn capture(
        sim: &mut Simulation,
        loaded: &LoadedScenario,
        position: RunPosition,
        stages: &[StageRecord],
    ) -> Result<Self, String> {
        let scenario_toml = toml::to_string(&loaded.scenario)
            .map_err(|e| format!("cannot write the scenario into the checkpoint: {e}"))?;
        let world = &mut sim.world;
        let (tables, active) = match world.get_resource::<Recorders>() {
            Some(r) => (
                r.tables
                    .iter()
                    .map(|(k, t)| SavedTable {
                        kind: *k,
                        columns: t.columns.iter().map(|c| c.to_string()).collect(),
                        rows: t.rows.clone(),
                    })
                    .collect(),
                r.active.iter().map(|(k, n)| (*k, *n)).collect(),
            ),
            None => (Vec::new(), Vec::new()),
        };
        let report_json = match world.get_resource::<Report>() {
            Some(r) => serde_json::to_string(&r.values)
                .map_err(|e| format!("cannot write the report into the checkpoint: {e}"))?,
            None => "{}".to_string(),
        };
        let snapshots = world.get_resource::<Snapshots>().cloned();
        let specimen = world.get_resource::<Specimen>().cloned();
        let radius_growth = world.get_resource::<RadiusGrowth>().cloned();
        let servo = world.get_resource::<ServoControl>().cloned();
        let energy_watch = world.get_resource::<EnergyWatch>().copied();
        let cycles = world.get_resource::<CycleAnalysis>().cloned();
        Ok(Self {
            scenario_file: loaded.path.display().to_string(),
            scenario_name: loaded.name(),
            scenario_toml,
            position,
            stages: stages.to_vec(),
            plugins: sim.plugins().iter().map(|p| p.to_string()).collect(),
            state: SampleState::from_simulation(sim),
            tables,
            active,
            report_json,
            snapshots,
            specimen,
            radius_growth,
            servo,
            energy_watch,
            cycles,
        })
    }

    /// The scenario stored in the checkpoint, validated again; it keeps its original file
    /// name so messages and the output name are those of the interrupted run.
    pub fn scenario(&self) -> Result<LoadedScenario, crate::scenario::ScenarioError> {
        let scenario = crate::scenario::parse(&self.scenario_toml, &self.scenario_file, &[])?;
        Ok(LoadedScenario {
            scenario,
            path: PathBuf::from(&self.scenario_file),
        })
    }

    /// Puts the checkpointed state into `sim`, a simulation built from [`Self::scenario`]
    /// without bodies: the state, the plugins added during the run, the tables, report,
    /// snapshots and stage resources. The error says what does not match.
    pub fn restore_into(&self, sim: &mut Simulation) -> Result<(), String> {
        // plugins a run adds on its way, in the checkpoint's order: the packing's growth at
        // its stage, and rotation that a restored sample's features switched on (a scenario
        // without rotation of its own, from a sample of a rotating run)
        for name in &self.plugins {
            match name.as_str() {
                "radius_growth" => {
                    sim.add_plugin(RadiusGrowthPlugin);
                }
                "rotation" => {
                    sim.add_plugin(crate::systems::RotationPlugin);
                }
                _ => {}
            }
        }
        // step timing only measures: a run timed or not resumes either way
        let timing = StepTimingPlugin.name();
        let now: Vec<&str> = sim
            .plugins()
            .iter()
            .copied()
            .filter(|p| *p != timing)
            .collect();
        let saved: Vec<&str> = self
            .plugins
            .iter()
            .map(String::as_str)
            .filter(|p| *p != timing)
            .collect();
        if now != saved {
            return Err(format!(
                "the checkpoint's run scheduled the plugins [{}], this build schedules [{}] for its scenario",
                saved.join(", "),
                now.join(", ")
            ));
        }
        crate::sample::restore(sim, &self.state);
        let values = serde_json::from_str(&self.report_json)
            .map_err(|e| format!("the report in the checkpoint does not decode: {e}"))?;
        let world = &mut sim.world;
        world.insert_resource(Report { values });
        world.insert_resource(Recorders {
            tables: self
                .tables
                .iter()
                .map(|t| {
                    (
                        t.kind,
                        Table {
                            columns: t.columns.iter().map(|c| static_name(c)).collect(),
                            rows: t.rows.clone(),
                        },
                    )
                })
                .collect(),
            active: self.active.iter().copied().collect(),
        });
        if let Some(s) = &self.snapshots {
            world.insert_resource(s.clone());
        }
        if let Some(s) = &self.specimen {
            world.insert_resource(s.clone());
        }
        if let Some(g) = &self.radius_growth {
            world.insert_resource(g.clone());
        }
        if let Some(c) = &self.servo {
            world.insert_resource(c.clone());
        }
        if let Some(w) = self.energy_watch {
            world.insert_resource(w);
        }
        if let Some(c) = &self.cycles {
            world.insert_resource(c.clone());
        }
        Ok(())
    }

    /// The checkpoint file bytes: header, then the postcard payload.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let payload = postcard::to_stdvec(self).map_err(|e| e.to_string())?;
        Ok(crate::sample::state::framed(
            &MAGIC,
            FORMAT_VERSION,
            &payload,
        ))
    }

    /// Reads checkpoint bytes; `path` names the file in the error.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, String> {
        let p = path.display();
        let head = |at: usize, n: usize| bytes.get(at..at + n);
        if head(0, 8) != Some(&MAGIC[..]) {
            return Err(format!(
                "{p}: not a csbdem checkpoint file (it does not start with {:?})",
                String::from_utf8_lossy(&MAGIC)
            ));
        }
        let (Some(version), Some(len), Some(stored)) = (
            head(8, 4)
                .and_then(|b| b.try_into().ok())
                .map(u32::from_le_bytes),
            head(12, 8)
                .and_then(|b| b.try_into().ok())
                .map(u64::from_le_bytes),
            head(20, 8)
                .and_then(|b| b.try_into().ok())
                .map(u64::from_le_bytes),
        ) else {
            return Err(format!("{p}: truncated checkpoint header"));
        };
        if version != FORMAT_VERSION {
            return Err(format!(
                "{p}: checkpoint format version {version}, this build reads version {FORMAT_VERSION}"
            ));
        }
        let payload = &bytes[HEADER_LEN..];
        if payload.len() as u64 != len {
            return Err(format!(
                "{p}: the payload has {} bytes, the header says {len}: the file is truncated or damaged",
                payload.len()
            ));
        }
        let computed = fnv1a64(payload);
        if computed != stored {
            return Err(format!(
                "{p}: checksum mismatch (header {stored:#018x}, payload {computed:#018x}): the file is corrupt"
            ));
        }
        let (ck, rest) = postcard::take_from_bytes::<Self>(payload)
            .map_err(|e| format!("{p}: the checkpoint does not decode: {e}"))?;
        if !rest.is_empty() {
            return Err(format!(
                "{p}: {} bytes left over after the checkpoint",
                rest.len()
            ));
        }
        ck.state
            .check()
            .map_err(|e| format!("{p}: inconsistent state: {e}"))?;
        Ok(ck)
    }

    /// Writes the checkpoint atomically (whole or not at all).
    pub fn write(&self, path: &Path) -> Result<(), String> {
        let bytes = self
            .to_bytes()
            .map_err(|e| format!("cannot encode the checkpoint {}: {e}", path.display()))?;
        crate::systems::output::atomic::write(path, &bytes)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))
    }

    /// Reads a checkpoint file; the error names the file and what is wrong.
    pub fn read(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| {
            format!(
                "{}: cannot read the checkpoint: {e}{}",
                path.display(),
                if e.kind() == std::io::ErrorKind::NotFound {
                    " (a run writes it with `output.checkpoint_every` and when interrupted)"
                } else {
                    ""
                }
            )
        })?;
        Self::from_bytes(&bytes, path)
    }
}

/// The static column name of a recorded table. Tables name their columns with string
/// literals; a restored table gets the same names, made static once per resumed table
/// column (a few dozen bytes for the life of the process).
fn static_name(name: &str) -> &'static str {
    Box::leak(name.to_string().into_boxed_str())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_scenarios_survive_the_toml_round_trip() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut n = 0;
        for dir in ["scenarios", "tests/good"] {
            for e in std::fs::read_dir(root.join(dir)).unwrap() {
                let p = e.unwrap().path();
                if p.extension().is_none_or(|x| x != "toml") {
                    continue;
                }
                let loaded = crate::scenario::load(&p, &[]).unwrap();
                let text = toml::to_string(&loaded.scenario).unwrap();
                let back = crate::scenario::parse(&text, "x", &[]).unwrap();
                assert_eq!(back, loaded.scenario, "{}", p.display());
                n += 1;
            }
        }
        assert!(n > 3);
    }

    #[test]
    fn damaged_checkpoints_are_refused_by_name() {
        let p = Path::new("run/checkpoint.csbs");
        let e = Checkpoint::from_bytes(b"CSBDEMS\0xxxx", p).unwrap_err();
        assert!(
            e.contains("run/checkpoint.csbs: not a csbdem checkpoint"),
            "{e}"
        );
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        let e = Checkpoint::from_bytes(&b, p).unwrap_err();
        assert!(e.contains("truncated"), "{e}");
        b.extend_from_slice(&3u64.to_le_bytes());
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&[1, 2, 3]);
        let e = Checkpoint::from_bytes(&b, p).unwrap_err();
        assert!(e.contains("checksum mismatch"), "{e}");
    }
}

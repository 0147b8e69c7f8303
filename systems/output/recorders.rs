//! Recorded tables: systems in the `Output` set append rows while a stage asks for them;
//! the runner writes them as CSV. They read the state and never write it.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use bevy_ecs::prelude::*;

use crate::components::*;
use crate::resources::{Health, SimClock, TimeStep};
use crate::scenario::TableKind;
use crate::simulation::{Plugin, Simulation, StepSystems};
use crate::table::single_chunk;

/// A table of numbers with named columns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    /// Column names.
    pub columns: Vec<&'static str>,
    /// Rows, each as long as `columns`.
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    /// An empty table with these columns.
    pub fn new(columns: &[&'static str]) -> Self {
        Self {
            columns: columns.to_vec(),
            rows: Vec::new(),
        }
    }

    /// The values of one column.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.columns.iter().position(|c| *c == name)?;
        Some(self.rows.iter().map(|r| r[i]).collect())
    }

    /// The `(strain, stress_pa)` rows as a curve (None without those columns).
    pub fn curve(&self) -> Option<Vec<crate::analysis::curve::CurvePoint>> {
        let (strain, stress) = (self.column("strain")?, self.column("stress_pa")?);
        Some(
            strain
                .into_iter()
                .zip(stress)
                .map(|(strain, stress)| crate::analysis::curve::CurvePoint { strain, stress })
                .collect(),
        )
    }

    /// CSV text: a header line and one line per row, numbers in shortest round-trip form,
    /// counts and indices ([`COUNT_COLUMNS`]) as integers. A value that does not apply (NaN
    /// in the table: the servo target outside servo stages, a modulus that could not be
    /// fitted) is an empty field, CSV's missing value: no output holds `NaN`, which would
    /// read as a run gone wrong (the watchdog stops those).
    pub fn to_csv(&self) -> String {
        let mut s = self.columns.join(",");
        s.push('\n');
        let counts: Vec<bool> = self
            .columns
            .iter()
            .map(|c| COUNT_COLUMNS.contains(c))
            .collect();
        for r in &self.rows {
            for (i, v) in r.iter().enumerate() {
                if i > 0 {
                    s.push(',');
                }
                if v.is_nan() {
                    continue;
                }
                // a count is a whole number well inside f64's exact integers
                if counts.get(i) == Some(&true) && v.fract() == 0.0 && v.abs() < 9.0e15 {
                    let _ = write!(s, "{}", *v as i64);
                } else {
                    let _ = write!(s, "{v:?}");
                }
            }
            s.push('\n');
        }
        s
    }

    /// Writes the CSV atomically.
    pub fn write_csv(&self, path: &Path) -> std::io::Result<()> {
        super::atomic::write(path, self.to_csv().as_bytes())
    }
}

/// Columns that hold counts or indices (steps, ball ids, contacts, cycles): written as
/// integers, `15567` rather than `15567.0`.
pub const COUNT_COLUMNS: [&str; 7] = [
    "step",
    "ball_a",
    "ball_b",
    "cycle",
    "yielded_contacts",
    "broken_bonds",
    "contacts",
];

/// A CSV text field: quoted, with `""` for a quote, when it holds a comma, a quote or a line
/// break (an array value such as `[0.0,0.0,-0.1]`, an error message), as RFC 4180 reads it.
pub fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// All recorded tables and which are recording in the current stage (and how often).
#[derive(Resource, Default, Debug)]
pub struct Recorders {
    /// Tables by kind.
    pub tables: BTreeMap<TableKind, Table>,
    /// Active tables and their step interval.
    pub active: BTreeMap<TableKind, u64>,
}

/// Adds the recorders.
pub struct RecorderPlugin;

impl Plugin for RecorderPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.init_resource::<Recorders>();
        sim.add_systems(StepSystems::Output, record_tables);
    }
    fn name(&self) -> &'static str {
        "recorders"
    }
}

fn due(world: &World, kind: TableKind) -> bool {
    let step = world.resource::<SimClock>().step;
    world
        .resource::<Recorders>()
        .active
        .get(&kind)
        .is_some_and(|every| step.is_multiple_of(*every))
}

/// Appends the rows of every table due this step. A step that failed its checks records
/// nothing, and a row that is not finite (an energy that overflowed) fails the step with a
/// diagnosis instead of reaching a file.
pub fn record_tables(world: &mut World) {
    if world.resource::<Recorders>().active.is_empty()
        || world.resource::<Health>().failure.is_some()
    {
        return;
    }
    // forces were evaluated at the start of the step, before the clock advanced
    let clock = *world.resource::<SimClock>();
    let t_force = clock.time - world.resource::<TimeStep>().dt;
    if due(world, TableKind::ContactForce) {
        let rows = contact_force_rows(world, t_force, clock.step);
        let mut rec = world.resource_mut::<Recorders>();
        let table = rec
            .tables
            .entry(TableKind::ContactForce)
            .or_insert_with(|| {
                Table::new(&[
                    "time",
                    "step",
                    "ball_a",
                    "ball_b",
                    "overlap",
                    "normal_force",
                    "shear_force",
                ])
            });
        table.rows.extend(rows);
    }
    if due(world, TableKind::StressStrain)
        && let Some(row) = stress_strain_row(world, t_force)
    {
        // every column but the servo target (NaN without a servo) is a number
        let checked = STRESS_STRAIN_COLUMNS.iter().zip(row.iter().copied());
        if fails_unless_finite(
            world,
            "stress-strain reading",
            checked,
            Some("target_stress_pa"),
        ) {
            return;
        }
        world
            .resource_mut::<Recorders>()
            .tables
            .entry(TableKind::StressStrain)
            .or_insert_with(|| Table::new(&STRESS_STRAIN_COLUMNS))
            .rows
            .push(row);
    }
    if due(world, TableKind::Energy) {
        let row = energy_row(world, t_force);
        let checked = ["time", "kinetic_energy", "elastic_energy"].iter().zip(row);
        if fails_unless_finite(world, "energy", checked, None) {
            return;
        }
        let mut rec = world.resource_mut::<Recorders>();
        rec.tables
            .entry(TableKind::Energy)
            .or_insert_with(|| {
                Table::new(&[
                    "time",
                    "step",
                    "kinetic_energy",
                    "elastic_energy",
                    "total_energy",
                ])
            })
            .rows
            .push(vec![
                row[0],
                clock.step as f64,
                row[1],
                row[2],
                row[1] + row[2],
            ]);
    }
}

/// Fails the step if a column of a row (but the one `may_be_nan`) is not a number: a row that is not
/// finite is a diagnosis, not a line of a file. Returns whether it failed.
fn fails_unless_finite<'a>(
    world: &mut World,
    what: &str,
    mut columns: impl Iterator<Item = (&'a &'static str, f64)>,
    may_be_nan: Option<&str>,
) -> bool {
    let Some((name, v)) = columns.find(|(name, v)| Some(**name) != may_be_nan && !v.is_finite())
    else {
        return false;
    };
    let step = world.resource::<SimClock>().step;
    world.resource_mut::<Health>().fail(
        step,
        format!("the {what} is not finite ({name} = {v})"),
        "the run is unstable: try a smaller safety factor or time step".into(),
    );
    true
}

/// A row of the specimen as the step's forces saw it: strain from the platens before this
/// step moved them, at the forces' time, so that a row's strain and stress are one state.
fn stress_strain_row(world: &mut World, time: f64) -> Option<Vec<f64>> {
    let r = crate::systems::loading::read_specimen_at_forces(world)?;
    let m = crate::systems::statistics::measure(world);
    Some(vec![
        r.strain,
        r.stress,
        m.yielded_contacts as f64,
        m.broken_bonds as f64,
        m.active_contacts as f64,
        time,
        m.unbalanced_force_ratio,
        m.kinetic_energy,
        r.top_force,
        r.bottom_force,
        crate::systems::servo::current_target(world),
    ])
}

/// Columns of the stress-strain table; `target_stress_pa` is the servo's target in the
/// step (NaN in the table, an empty field in the CSV, when no servo drives a platen).
pub const STRESS_STRAIN_COLUMNS: [&str; 11] = [
    "strain",
    "stress_pa",
    "yielded_contacts",
    "broken_bonds",
    "contacts",
    "time",
    "unbalanced_force_ratio",
    "kinetic_energy",
    "top_force",
    "bottom_force",
    "target_stress_pa",
];

fn contact_force_rows(world: &mut World, time: f64, step: u64) -> Vec<Vec<f64>> {
    let ids = crate::simulation::ball_ids_by_row(world);
    let mut q =
        world.query_filtered::<(&ContactEnds, &ContactReading, &ShearForce), With<Contact>>();
    let mut rows = Vec::new();
    if let Some((ends, reading, shear)) = q
        .contiguous_iter(world)
        .ok()
        .and_then(|c| single_chunk(c, "contacts"))
    {
        for i in 0..ends.len() {
            if ends[i].is_wall() {
                continue;
            }
            rows.push(vec![
                time,
                step as f64,
                ids[ends[i].a as usize] as f64,
                ids[ends[i].b as usize] as f64,
                reading[i].overlap,
                reading[i].normal_force,
                shear[i].0.length(),
            ]);
        }
    }
    rows
}

/// `[time, kinetic, elastic]`: kinetic energy of the balls and energy stored in the normal
/// and shear springs (`Fn^2 / 2kn + |Fs|^2 / 2ks`), J.
fn energy_row(world: &mut World, time: f64) -> [f64; 3] {
    let mut kinetic = 0.0;
    let mut q = world
        .query_filtered::<(&Mass, &Velocity, &MomentOfInertia, &AngularVelocity), With<Ball>>();
    for (m, v, i, w) in q.iter(world) {
        kinetic += 0.5 * m.0 * v.0.length_squared() + 0.5 * i.0 * w.0.length_squared();
    }
    let mut elastic = 0.0;
    let mut c =
        world.query_filtered::<(&ContactStiffness, &ContactReading, &ShearForce), With<Contact>>();
    for (k, r, fs) in c.iter(world) {
        if k.kn > 0.0 {
            elastic += 0.5 * r.normal_force * r.normal_force / k.kn;
        }
        if k.ks > 0.0 {
            elastic += 0.5 * fs.0.length_squared() / k.ks;
        }
    }
    [time, kinetic, elastic]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_field_with_a_comma_or_quote_is_quoted() {
        assert_eq!(csv_field("0.2"), "0.2");
        assert_eq!(csv_field("[0.0,0.0,-0.1]"), "\"[0.0,0.0,-0.1]\"");
        assert_eq!(csv_field("\"a\""), "\"\"\"a\"\"\"");
    }

    /// Counts are written as integers, every other column in round-trip form, a count
    /// that is not a whole number (none should be) keeps its digits, and a value that does
    /// not apply (NaN) is an empty field.
    #[test]
    fn counts_are_written_as_integers() {
        let mut t = Table::new(&["step", "strain", "contacts", "target_stress_pa"]);
        t.rows.push(vec![100.0, 0.5, 15567.0, f64::NAN]);
        t.rows.push(vec![200.0, 1.0, 2.5, 3.0]);
        assert_eq!(
            t.to_csv(),
            "step,strain,contacts,target_stress_pa\n100,0.5,15567,\n200,1.0,2.5,3.0\n"
        );
    }
}

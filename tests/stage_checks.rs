//! What a stage measures and sets is what it says: a strain target of either sign ends its
//! stage when reached, a ball velocity reaches balls read from a file (and names a ball that
//! is not there), gravity weighs the material's mass under density scaling, and a row of the
//! stress-strain table pairs its stress with the platen positions that made it.

use std::path::{Path, PathBuf};

use csbdem::components::{BallId, Velocity, WallForce, WallName};
use csbdem::runner::{RunError, RunPosition, StoppedStage, run_protocol, run_protocol_from};
use csbdem::scenario::{self, TableKind, build};
use csbdem::systems::output::recorders::Recorders;

/// A free ball between a floor at z = 0 and a roof at z = 1 m, with a stage that defines the
/// specimen; `motion` and `stages` are appended.
fn platens(ball_z: f64, motion: &str, stages: &str) -> String {
    format!(
        r#"version = 1
[bodies]
density = 1000.0
balls = [{{ position = [0, 0, {ball_z}], radius = 0.1, motion = "prescribed" }}]
walls = [{{ name = "floor", point = [0, 0, 0], normal = [0, 0, 1] }}, {{ name = "roof", point = [0, 0, 1], normal = [0, 0, -1] }}]
[contact.ball_ball]
model = "linear"
kn = 1000.0
[contact.ball_wall]
model = "linear"
kn = 1000.0
[motion]
rotation = "off"
{motion}
[[stage]]
name = "specimen"
specimen = {{ top = "roof", bottom = "floor", area = 0.5 }}
{stages}"#
    )
}

/// Runs a scenario's text: the simulation, the completed stages' steps, and the failure's
/// message if it stopped.
fn run_protocol_text(text: &str) -> (csbdem::Simulation, Vec<u64>, Option<String>) {
    let s = scenario::parse(text, "stage_checks.toml", &[]).expect("scenario is valid");
    let mut sim = build::simulation(&s);
    let (records, failure) = run_protocol(&mut sim, &s, "stage_checks.toml", true, |_, _| Ok(()));
    let steps = records.iter().map(|r| r.steps).collect();
    (sim, steps, failure.map(|e| e.to_string()))
}

/// Runs a scenario's text that must complete.
fn run_text(text: &str) -> (csbdem::Simulation, Vec<u64>) {
    let (sim, steps, failure) = run_protocol_text(text);
    assert!(failure.is_none(), "{failure:?}");
    (sim, steps)
}

/// The roof moves up at 0.1 m/s, 1 ms a step: 1% extension of the 1 m gap takes 100 steps.
/// A negative target used to hold at once (the test was `strain >= target`).
#[test]
fn a_negative_strain_target_ends_an_extension_when_it_is_reached() {
    let (_, steps) = run_text(&platens(
        0.5,
        "time_step = 1e-3",
        r#"
[[stage]]
name = "pull"
wall_velocity = [{ wall = "roof", velocity = [0, 0, 0.1] }]
until = { strain = -0.01 }
"#,
    ));
    assert_eq!(steps, vec![0, 100], "steps of each stage");
}

/// The stress-strain table's rows are written after the step has moved the platens, but the
/// step's forces came from the positions before the move: a row takes its strain from those.
/// A ball held just under the roof (touching at strain 0) while the roof comes down gives a
/// roof force `kn x overlap = kn x strain x H` and none on the floor, so each row's stress
/// is `kn strain H / (2 area)` exactly; with the platens after the move it was one step off.
#[test]
fn a_stress_strain_row_pairs_its_stress_with_the_platens_that_made_it() {
    let (sim, _) = run_text(&platens(
        0.9,
        "time_step = 1e-3",
        r#"
[[stage]]
name = "press"
wall_velocity = [{ wall = "roof", velocity = [0, 0, -0.01] }]
record = [{ table = "stress_strain", every = 10 }]
until = { steps = 200 }
"#,
    ));
    let table = &sim.world.resource::<Recorders>().tables[&TableKind::StressStrain];
    let strain = table.column("strain").expect("strain column");
    let stress = table.column("stress_pa").expect("stress column");
    let time = table.column("time").expect("time column");
    assert_eq!(strain.len(), 20);
    for (i, ((e, s), t)) in strain.iter().zip(&stress).zip(&time).enumerate() {
        // row i is written after step 10 (i + 1); its forces are those of step 10 (i + 1) - 1
        let before = (10 * (i + 1) - 1) as f64;
        // sums of 1e-5 m moves near 1 m: rounding up to some 1e-14
        assert!((e - before * 1e-5).abs() < 1e-12, "row {i}: strain {e}");
        assert!((t - before * 1e-3).abs() < 1e-12, "row {i}: time {t}");
        let paired = 1000.0 * e * 1.0 / (2.0 * 0.5);
        assert!(
            (s - paired).abs() < 1e-9 * paired.max(1e-6),
            "row {i}: {s} against {paired}"
        );
    }
}

/// The floor force once a ball has settled on it under gravity, with local damping.
fn settled_floor_force(density_scaling: f64) -> f64 {
    let text = format!(
        r#"version = 1
[bodies]
density = 1000.0
balls = [{{ position = [0, 0, 0.1], radius = 0.1 }}]
walls = [{{ name = "floor", point = [0, 0, 0], normal = [0, 0, 1] }}]
[contact.ball_ball]
model = "linear"
kn = 1.0e5
[contact.ball_wall]
model = "linear"
kn = 1.0e5
[motion]
rotation = "off"
gravity = [0, 0, -9.81]
local_damping = 0.7
density_scaling = {density_scaling}
[[stage]]
name = "settle"
until = {{ steps = 20000 }}
"#
    );
    let (mut sim, _) = run_text(&text);
    let mut q = sim.world.query::<(&WallName, &WallForce)>();
    let (_, f) = q
        .iter(&sim.world)
        .find(|(n, _)| n.0 == "floor")
        .expect("the floor");
    -f.0.z
}

/// Density scaling changes inertia only: a ball resting on a floor presses with its
/// material weight `m g` at any scaling (it pressed with `scaling x m g`).
#[test]
fn gravity_weighs_the_material_mass_under_density_scaling() {
    let weight = 1000.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.1_f64.powi(3) * 9.81;
    for scaling in [1.0, 16.0] {
        let f = settled_floor_force(scaling);
        assert!(
            (f - weight).abs() < 1e-6 * weight,
            "scaling {scaling}: floor force {f} N against the weight {weight} N"
        );
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("stage-checks-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Ball ids of balls read from an `x y z r` file are known only when the file is read: a
/// velocity for one of them is set (validation used to refuse every id, counting only the
/// listed balls), and an id that the file does not hold is refused when the stage starts,
/// naming the key.
#[test]
fn a_ball_velocity_reaches_balls_from_a_file_and_names_an_absent_one() {
    let dir = scratch("xyzr");
    std::fs::write(dir.join("two.xyzr"), "0 0 0 0.1\n1 0 0 0.1\n").expect("xyzr file");
    let text = |ball: u32| {
        format!(
            r#"version = 1
[bodies]
density = 1000.0
xyzr = "two.xyzr"
[contact.ball_ball]
model = "linear"
kn = 10.0
[motion]
time_step = 1e-3
[[stage]]
name = "push"
ball_velocity = [{{ ball = {ball}, velocity = [0, 0, 0.5] }}]
until = {{ steps = 1 }}
"#
        )
    };
    let file = dir.join("push.toml");
    std::fs::write(&file, text(1)).expect("scenario");
    let loaded = scenario::load(&file, &[]).expect("ball 1 is accepted");
    let mut sim = build::simulation_for(&loaded).expect("built");
    let (_, failure) = run_protocol(&mut sim, &loaded.scenario, "push.toml", true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    let mut q = sim.world.query::<(&BallId, &Velocity)>();
    let moving: Vec<u32> = q
        .iter(&sim.world)
        .filter(|(_, v)| v.0.z == 0.5)
        .map(|(id, _)| id.0)
        .collect();
    assert_eq!(moving, vec![1]);

    std::fs::write(&file, text(5)).expect("scenario");
    let loaded = scenario::load(&file, &[]).expect("checked when the stage starts");
    let mut sim = build::simulation_for(&loaded).expect("built");
    let (_, failure) = run_protocol(&mut sim, &loaded.scenario, "push.toml", true, |_, _| Ok(()));
    let msg = failure.expect("ball 5 is refused").to_string();
    assert!(
        msg.contains("stage[0].ball_velocity[0].ball: no ball 5: the scene holds 2 balls"),
        "{msg}"
    );
    // the summary's `stopped_stage`: the stage, stopped at its start
    let stopped = sim
        .world
        .get_resource::<csbdem::runner::StoppedStage>()
        .expect("the stage the run stopped in");
    assert_eq!((stopped.0.name.as_str(), stopped.0.steps), ("push", 0));
}

/// `max_steps` is the stage's budget whatever its condition: a step count above it is not
/// reached, an error like any condition not met (it used to end the stage early as if done).
#[test]
fn a_step_count_above_the_budget_is_not_reached() {
    let text = platens(
        0.5,
        "time_step = 1e-3",
        r#"
[[stage]]
name = "short"
until = { steps = 100 }
max_steps = 5
"#,
    );
    let (_, records, failure) = run_protocol_text(&text);
    let msg = failure.expect("the budget stops it");
    assert!(
        msg.contains("stage `short` did not reach its end condition within 5 steps"),
        "{msg}"
    );
    assert_eq!(records.len(), 1, "only the specimen stage completed");
}

/// The automatic step follows the free balls' contacts: with every ball driven there is
/// nothing to follow, and the run stops saying so (it ran 50 million steps of 0 s).
#[test]
fn the_automatic_step_without_a_free_ball_stops_with_a_diagnosis() {
    let text = platens(
        0.5,
        "",
        r#"
[[stage]]
name = "wait"
until = { steps = 10 }
"#,
    );
    let (_, _, failure) = run_protocol_text(&text);
    let msg = failure.expect("stopped");
    assert!(msg.contains("has no free ball to follow"), "{msg}");
}

/// A snapshot strain that the stage's end comes before is reported as not taken (it was
/// dropped without a word); one that was reached is not.
#[test]
fn snapshot_strains_a_stage_never_reached_are_reported() {
    let (sim, _) = run_text(&platens(
        0.9,
        "time_step = 1e-3",
        r#"
[[stage]]
name = "press"
wall_velocity = [{ wall = "roof", velocity = [0, 0, -0.01] }]
snapshots = { strains = [0.001, 0.5], vtk = false }
until = { steps = 200 }
"#,
    ));
    let report = sim
        .world
        .resource::<csbdem::systems::output::report::Report>();
    assert_eq!(
        report.values.get("snapshots_not_taken"),
        Some(&serde_json::json!([{ "stage": "press", "strain": 0.5 }]))
    );
}

/// A bond stage that comes first, before any step has listed the contacts, bonds the balls
/// that touch: it bonded none, without a word.
#[test]
fn a_bond_stage_before_any_step_bonds_the_touching_balls() {
    let text = r#"version = 1
[bodies]
density = 1000.0
balls = [
  { position = [0, 0, 0], radius = 0.1 },
  { position = [0.19, 0, 0], radius = 0.1 },
  { position = [1.0, 0, 0], radius = 0.1 },
]
[contact.ball_ball]
model = "csb"
kn = 1000.0
eps_y = 0.1
rsc = 0.1
tensile_strength = 1.0
shear_strength = 1.0
strength_unit = "force"
[motion]
time_step = 1.0e-4
rotation = "off"
[[stage]]
name = "bond"
bond = { gap_tolerance = 0.0 }
until = { steps = 1 }
"#;
    let (sim, _) = run_text(text);
    let report = sim
        .world
        .resource::<csbdem::systems::output::report::Report>();
    assert_eq!(
        report.get("bonding.bonds"),
        Some(1.0),
        "the touching pair only"
    );
}

/// A run stopped between two stages (an interruption seen before the next stage begins)
/// names that stage in `stopped_stage`, with nothing done; before, the summary named none.
#[test]
fn a_run_stopped_between_stages_names_the_stage_it_did_not_begin() {
    let text = platens(
        0.5,
        "time_step = 1e-3",
        r#"
[[stage]]
name = "first"
until = { steps = 3 }

[[stage]]
name = "second"
until = { steps = 3 }
"#,
    );
    let s = scenario::parse(&text, "stage_checks.toml", &[]).expect("scenario is valid");
    let mut sim = build::simulation(&s);
    // what `run` does on Ctrl-C, at the boundary before stage 2 ("second")
    let stop_before_second = |_: &mut csbdem::Simulation, at: RunPosition, _: &[_]| {
        if at.stage == 2 && !at.started {
            Err(RunError::Interrupted {
                dir: PathBuf::from("out"),
                step: 3,
                stage: "second".into(),
            })
        } else {
            Ok(())
        }
    };
    let (records, failure) = run_protocol_from(
        &mut sim,
        &s,
        "stage_checks.toml",
        true,
        RunPosition::default(),
        &[],
        stop_before_second,
        |_, _| Ok(()),
    );
    assert!(failure.is_some(), "the run stops");
    let names: Vec<&str> = records.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["specimen", "first"]);
    let stopped = sim
        .world
        .get_resource::<StoppedStage>()
        .expect("the stage the run stopped before");
    assert_eq!((stopped.0.name.as_str(), stopped.0.steps), ("second", 0));
    assert_eq!(
        sim.steps(),
        3,
        "the first stage's steps, none of the second's"
    );
}

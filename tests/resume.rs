//! Long runs survive interruption: a real run of the `csbdem` binary is stopped part-way by
//! SIGTERM, writes a checkpoint and its outputs, exits non-zero, and `csbdem run --resume`
//! finishes it with outputs (CSVs, charts, ParaView files, the final sample, summary.json
//! except wall times) equal bit for bit to an uninterrupted run's; a periodic checkpoint
//! resumes the same way; an output folder that holds files is refused without `--force`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const CHECKPOINT: &str = "checkpoint.csbs";

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csbdem"))
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The scene: about 300 balls packed, bonded, released and compressed, a checkpoint every
/// 500 steps.
fn scene() -> PathBuf {
    root().join("tests/good/resume_box.toml")
}

/// A fresh, absent folder for one test's outputs.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("resume-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the csbdem binary runs")
}

/// The whole scene run at 2 threads into a fresh folder `name`, with `extra` options.
fn run_scene(name: &str, extra: &[&str]) -> PathBuf {
    let dir = scratch(name);
    let s = scene();
    let mut args = vec![
        "run",
        s.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--threads",
        "2",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert!(o.status.success(), "{name}: {}", text(&o));
    dir
}

/// The uninterrupted run, made once for the tests that compare with it.
fn reference() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| run_scene("reference", &[]))
}

/// Every file below `dir` (relative name, bytes), except the checkpoint and the summary.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
                continue;
            }
            let rel = p.strip_prefix(base).unwrap().to_string_lossy().into_owned();
            if rel != CHECKPOINT && rel != "summary.json" {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// summary.json without what may differ between equal runs: wall times and thread counts.
fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let m = v.as_object_mut().unwrap();
    m.remove("wall_seconds");
    m.remove("threads");
    // what `--timing` adds: the steps of one process, timed
    m.remove("step_seconds");
    m.remove("timed_steps");
    m.remove("kernel_run_seconds");
    m.remove("kernel_run_wait_seconds");
    if let Some(plugins) = m.get_mut("plugins").and_then(|p| p.as_array_mut()) {
        plugins.retain(|p| p != "step_timing");
    }
    for st in m["stages"].as_array_mut().unwrap() {
        st.as_object_mut().unwrap().remove("wall_seconds");
    }
    v
}

fn assert_same_outputs(got: &Path, want: &Path) {
    let (g, w) = (files(got), files(want));
    assert_eq!(
        g.keys().collect::<Vec<_>>(),
        w.keys().collect::<Vec<_>>(),
        "the same files"
    );
    for (name, bytes) in &w {
        assert!(
            g[name] == *bytes,
            "{name} differs from the uninterrupted run's"
        );
    }
    assert_eq!(summary(got), summary(want));
    assert_eq!(summary(got)["completed"], true);
}

#[test]
fn sigterm_part_way_then_resume_equals_the_uninterrupted_run() {
    let want = reference();
    let total = summary(want)["steps"].as_u64().unwrap();
    // every file the summary lists is there, the strain-ended stage's chart among them (the
    // charts written at stage ends were left out of the list)
    let files = summary(want)["files"].as_array().unwrap().clone();
    assert!(files.iter().any(|f| f == "stress_strain.png"), "{files:?}");
    for f in &files {
        assert!(want.join(f.as_str().unwrap()).exists(), "{f}");
    }
    let dir = scratch("interrupted");
    let s = scene();
    let mut child = bin()
        .args(["run", s.to_str().unwrap(), "--out", dir.to_str().unwrap()])
        .args(["--threads", "1", "--quiet"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // the first periodic checkpoint shows the run is under way (and its handler installed)
    let t0 = Instant::now();
    while !dir.join(CHECKPOINT).exists() {
        assert!(t0.elapsed() < Duration::from_secs(120), "no checkpoint");
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended before its first checkpoint: {status:?}");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("interrupted at step"), "{err}");
    assert!(
        err.contains(&format!("csbdem run --resume {}", dir.display())),
        "{err}"
    );
    let partial = summary(&dir);
    assert_eq!(partial["completed"], false);
    let stopped = partial["steps"].as_u64().unwrap();
    assert!(stopped < total, "stopped at {stopped} of {total} steps");
    assert!(dir.join(CHECKPOINT).exists());
    assert!(
        dir.join("energy.csv").exists(),
        "outputs so far are written"
    );

    let o = run(&[
        "run",
        "--resume",
        dir.to_str().unwrap(),
        "--threads",
        "2",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_same_outputs(&dir, want);
}

/// A folder as a crash after `from`'s last periodic checkpoint could leave it: the
/// checkpoint and the ParaView frames, no tables, charts, sample or summary.
fn crashed_copy(from: &Path, name: &str) -> PathBuf {
    let dir = scratch(name);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(from.join(CHECKPOINT), dir.join(CHECKPOINT)).unwrap();
    let vtk = dir.join("vtk");
    std::fs::create_dir_all(&vtk).unwrap();
    for e in std::fs::read_dir(from.join("vtk")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, vtk.join(p.file_name().unwrap())).unwrap();
    }
    dir
}

/// `--timing` only measures: a checkpoint of a timed run resumes with or without it (it was
/// refused for the plugin list), and either way ends as the untimed uninterrupted run.
#[test]
fn a_timed_run_resumes_timed_or_not() {
    let want = reference();
    let timed = run_scene("timed", &["--timing"]);
    assert!(
        timed.join(CHECKPOINT).exists(),
        "a periodic checkpoint is left"
    );
    for (name, timing) in [("timed-resumed-timed", true), ("timed-resumed", false)] {
        let dir = crashed_copy(&timed, name);
        let mut args = vec!["run", "--resume", dir.to_str().unwrap(), "--quiet"];
        if timing {
            args.push("--timing");
        }
        let o = run(&args);
        assert!(o.status.success(), "{name}: {}", text(&o));
        assert_eq!(
            std::fs::read_to_string(dir.join("summary.json"))
                .unwrap()
                .contains("\"step_seconds\""),
            timing,
            "{name}: step_seconds only when asked for"
        );
        assert_same_outputs(&dir, want);
    }
}

#[test]
fn a_periodic_checkpoint_resumes_to_the_same_end() {
    let want = reference();
    let dir = crashed_copy(want, "periodic");
    let o = run(&[
        "run",
        "--resume",
        dir.to_str().unwrap(),
        "--threads",
        "1",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_same_outputs(&dir, want);
}

#[test]
fn an_occupied_output_folder_needs_force() {
    let dir = scratch("force");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("notes.txt"), "keep me").unwrap();
    let s = root().join("scenarios/two_ball_elastic.toml");
    let args = [
        "run",
        s.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--quiet",
    ];
    let o = run(&args);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&dir.display().to_string()), "{err}");
    assert!(err.contains("--force"), "{err}");
    assert!(!dir.join("summary.json").exists(), "nothing written");

    let o = bin().args(args).arg("--force").output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(dir.join("summary.json").exists());
    assert_eq!(
        std::fs::read_to_string(dir.join("notes.txt")).unwrap(),
        "keep me"
    );

    // an empty folder is fine without --force
    let empty = scratch("force-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = run(&[
        "run",
        s.to_str().unwrap(),
        "--out",
        empty.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn resume_refuses_a_missing_or_damaged_checkpoint_by_name() {
    let dir = scratch("no-checkpoint");
    std::fs::create_dir_all(&dir).unwrap();
    let o = run(&["run", "--resume", dir.to_str().unwrap(), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    let path = dir.join(CHECKPOINT).display().to_string();
    assert!(
        err.contains(&format!("{path}: cannot read the checkpoint")),
        "{err}"
    );

    let version = csbdem::checkpoint::FORMAT_VERSION;
    let damaged = |v: u32| {
        let mut b = b"CSBDEMC\0".to_vec();
        b.extend_from_slice(&v.to_le_bytes());
        b.extend_from_slice(b"garbage-garbage-garbage");
        b
    };
    std::fs::write(dir.join(CHECKPOINT), damaged(version)).unwrap();
    let o = run(&["run", "--resume", dir.to_str().unwrap(), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&path), "{err}");
    assert!(err.contains("damaged") || err.contains("corrupt"), "{err}");

    // a checkpoint of an older layout is refused with both versions named
    std::fs::write(dir.join(CHECKPOINT), damaged(version - 1)).unwrap();
    let o = run(&["run", "--resume", dir.to_str().unwrap(), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!(
            "{path}: checkpoint format version {}, this build reads version {version}",
            version - 1
        )),
        "{err}"
    );

    let s = root().join("scenarios/two_ball_elastic.toml");
    let o = run(&[
        "run",
        s.to_str().unwrap(),
        "--resume",
        dir.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success(),
        "a scenario and --resume together are refused"
    );
}

/// The library path: a run stopped by its `between` hook (between two stages, and part-way
/// through a stage at a step no periodic checkpoint would pick), checkpointed through the
/// file bytes and continued in a new simulation, ends in the uninterrupted run's state,
/// tables, report and snapshots.
#[test]
fn a_run_stopped_by_its_hook_anywhere_continues_exactly() {
    use csbdem::Simulation;
    use csbdem::checkpoint::Checkpoint;
    use csbdem::runner::{RunError, RunPosition, run_protocol, run_protocol_from};
    use csbdem::sample::SampleState;
    use csbdem::scenario::{self, build};
    use csbdem::systems::microstructure::Snapshots;
    use csbdem::systems::output::recorders::Recorders;
    use csbdem::systems::output::report::Report;

    type Ending = (SampleState, String, Report, Snapshots);
    fn ending(sim: &mut Simulation) -> Ending {
        let rec = sim.world.resource::<Recorders>();
        let tables = format!("{:?}", (&rec.tables, &rec.active));
        (
            SampleState::from_simulation(sim),
            tables,
            sim.world.resource::<Report>().clone(),
            sim.world.resource::<Snapshots>().clone(),
        )
    }
    let loaded = scenario::load(&scene(), &[]).unwrap();
    let s = &loaded.scenario;
    let file = "resume_box.toml";
    let mut sim = build::simulation_for(&loaded).unwrap();
    let (want_stages, failure) = run_protocol(&mut sim, s, file, true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    let want = ending(&mut sim);
    // each stage reports its own rebuilds, and together they are every rebuild of the run
    let rebuilds = |v: &[csbdem::runner::StageRecord]| -> Vec<u64> {
        v.iter().map(|r| r.neighbour_rebuilds).collect()
    };
    let total = sim
        .world
        .resource::<csbdem::systems::broadphase::NeighborList>()
        .rebuilds;
    assert_eq!(rebuilds(&want_stages).iter().sum::<u64>(), total);
    assert!(
        rebuilds(&want_stages)[0] > 10,
        "the packing rebuilds as the radii grow: {:?}",
        rebuilds(&want_stages)
    );

    type Stop = fn(RunPosition) -> bool;
    let stops: [(&str, Stop); 2] = [
        ("before the release stage", |p| p.stage == 2 && !p.started),
        ("part-way through loading", |p| {
            p.stage == 3 && p.steps == 123
        }),
    ];
    for (label, stop_here) in stops {
        let mut sim = build::simulation_for(&loaded).unwrap();
        let mut saved = None;
        let (_, failure) = run_protocol_from(
            &mut sim,
            s,
            file,
            true,
            RunPosition::default(),
            &[],
            |sim, at, stages| {
                if stop_here(at) {
                    let ck = Checkpoint::capture(sim, &loaded, at, stages).unwrap();
                    saved = Some(ck.to_bytes().unwrap());
                    return Err(RunError::Io("stopped by the test".into()));
                }
                Ok(())
            },
            |_, _| Ok(()),
        );
        assert!(failure.is_some(), "{label}: the hook stopped the run");
        let bytes = saved.unwrap_or_else(|| panic!("{label}: never stopped"));
        let ck = Checkpoint::from_bytes(&bytes, Path::new("mem")).unwrap();
        let resumed = ck.scenario().unwrap();
        let mut empty = resumed.scenario.clone();
        empty.bodies.balls.clear();
        let mut sim = build::simulation(&empty);
        ck.restore_into(&mut sim).unwrap();
        let (stages, failure) = run_protocol_from(
            &mut sim,
            &resumed.scenario,
            file,
            true,
            ck.position,
            &ck.stages,
            |_, _, _| Ok(()),
            |_, _| Ok(()),
        );
        assert!(failure.is_none(), "{label}: {failure:?}");
        let names = |v: &[csbdem::runner::StageRecord]| {
            v.iter()
                .map(|r| {
                    (
                        r.name.clone(),
                        r.steps,
                        r.simulated_time_s,
                        r.neighbour_rebuilds,
                    )
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(names(&stages), names(&want_stages), "{label}");
        let got = ending(&mut sim);
        assert!(got.0 == want.0, "{label}: the final state differs");
        assert!(got.1 == want.1, "{label}: the recorded tables differ");
        assert_eq!(got.2, want.2, "{label}: the report differs");
        assert!(got.3 == want.3, "{label}: the snapshots differ");
    }
}

/// A scenario without rotation of its own that starts from a sample of a rotating run: the
/// restored sample switches rotation on, and its checkpoints resume (they were refused for
/// the plugin list, though the interruption message said to resume).
#[test]
fn a_run_from_a_rotating_sample_resumes() {
    let sample = reference().join("final.csbs");
    let dir = scratch("from-sample");
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("from_sample.toml");
    std::fs::write(
        &scenario,
        format!(
            r#"version = 1
[bodies]
sample = "{}"
[contact.ball_ball]
model = "linear"
kn = 1.0e4
[contact.ball_wall]
model = "linear"
kn = 1.0e4
[motion]
rotation = "off"
[output]
checkpoint_every = 400
[[stage]]
name = "load"
until = {{ steps = 1000 }}
"#,
            sample.display()
        ),
    )
    .unwrap();
    let full = dir.join("full");
    let o = run(&[
        "run",
        scenario.to_str().unwrap(),
        "--out",
        full.to_str().unwrap(),
        "--threads",
        "1",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        summary(&full)["plugins"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p == "rotation"),
        "the sample switched rotation on"
    );
    // the last periodic checkpoint (step 800 of the run's clock) resumes to the same end
    let resumed = dir.join("resumed");
    std::fs::create_dir_all(&resumed).unwrap();
    std::fs::copy(full.join(CHECKPOINT), resumed.join(CHECKPOINT)).unwrap();
    let o = run(&[
        "run",
        "--resume",
        resumed.to_str().unwrap(),
        "--threads",
        "1",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_same_outputs(&resumed, &full);
}

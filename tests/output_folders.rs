//! Output folders lose nothing by accident: `--out` naming a file is refused as bad input, a
//! batch command (sweep, calibrate, study) refuses a folder that holds files unless given
//! `--force`, and a run that cannot start leaves an earlier run's checkpoint in place. Bad
//! input to a batch command exits with status 2, as for `run`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csbdem"))
}

fn scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/two_ball_csb.toml")
}

/// `csbdem sweep` of the two-ball scenario over `rsc` 0.2 and 0.3, with `extra` arguments,
/// one point at a time, forced into `dir`.
fn sweep_rsc(dir: &Path, extra: &[&str]) -> Command {
    let mut c = bin();
    c.arg("sweep")
        .arg(scenario())
        .args(["--param", "contact.ball_ball.rsc=0.2,0.3"])
        .args(extra)
        .args(["--jobs", "1", "--quiet", "--force", "--out"])
        .arg(dir);
    c
}

/// A fresh, empty folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("output-folders-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn out_naming_a_file_is_refused_as_bad_input() {
    let dir = scratch("file");
    let file = dir.join("afile");
    std::fs::write(&file, "kept").expect("a file");
    let o = bin()
        .args(["run", "--quiet", "--out"])
        .arg(&file)
        .arg(scenario())
        .output()
        .expect("csbdem runs");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("is a file, not a folder: give --out a folder"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&file).expect("still there"), "kept");
}

#[test]
fn a_sweep_into_a_folder_that_holds_files_needs_force() {
    let dir = scratch("sweep");
    std::fs::write(dir.join("earlier.txt"), "an earlier batch").expect("a file");
    let sweep = |force: bool| {
        let mut c = bin();
        c.arg("sweep")
            .arg(scenario())
            .args([
                "--param",
                "contact.ball_ball.rsc=0.2",
                "--jobs",
                "1",
                "--quiet",
            ])
            .arg("--out")
            .arg(&dir);
        if force {
            c.arg("--force");
        }
        c.output().expect("csbdem runs")
    };
    let o = sweep(false);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("already holds files; give --force to overwrite them"),
        "{}",
        stderr(&o)
    );
    assert!(!dir.join("sweep.csv").exists(), "nothing ran");
    let o = sweep(true);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.join("sweep.csv").exists());
}

/// The checkpoint of a stopped run is removed by a fresh run into its folder, but only once
/// the fresh run has been built: a scenario that cannot start keeps it.
#[test]
fn a_run_that_cannot_start_keeps_the_folder_s_checkpoint() {
    let dir = scratch("checkpoint");
    let checkpoint = dir.join("checkpoint.csbs");
    std::fs::write(&checkpoint, "an earlier run's checkpoint").expect("a file");
    let o = bin()
        .args(["run", "--quiet", "--force", "--out"])
        .arg(&dir)
        .arg(scenario())
        .args([
            "--set",
            "bodies.balls=[]",
            "--set",
            "bodies.sample=\"missing.csbs\"",
        ])
        .output()
        .expect("csbdem runs");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("bodies.sample"), "{}", stderr(&o));
    assert!(checkpoint.exists(), "the checkpoint is kept");
}

/// A point that its run refused before it began (its ball file has a bad line) makes no
/// folder, and `sweep.csv` names none for it, only its failure; the other point runs and is
/// named with its folder.
#[test]
fn a_sweep_point_refused_before_it_began_names_no_folder() {
    let dir = scratch("sweep-refused");
    std::fs::write(dir.join("bad.xyzr"), "0 0 0 0.5\n0 0 1\n").expect("ball file");
    let file = ball_file_scenario(&dir, "good.xyzr", "0 0 0 0.5\n0 0 1.2 0.5\n");
    let out = dir.join("out");
    let o = bin()
        .arg("sweep")
        .arg(&file)
        .args([
            "--param",
            "bodies.xyzr=\"good.xyzr\",\"bad.xyzr\"",
            "--jobs",
            "1",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("csbdem runs");
    let csv = std::fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv");
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(
        rows.len(),
        3,
        "a header and both points: {csv}\n{}",
        stderr(&o)
    );
    let folders: Vec<PathBuf> = std::fs::read_dir(&out)
        .expect("the folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(
        folders.len(),
        1,
        "only the point that ran has a folder: {folders:?}"
    );
    let ran = folders[0].display().to_string();
    assert!(
        rows[1].contains(",true,,") && rows[1].ends_with(&ran),
        "the point that ran names its folder: {csv}"
    );
    assert!(
        rows[2].contains(",false,") && rows[2].contains("line 2") && rows[2].ends_with(','),
        "the refused point gives its failure and no folder: {csv}"
    );
}

/// A point whose folder cannot be made (a file holds its name) is not started, and
/// `sweep.csv` names no folder for it.
#[test]
fn a_sweep_point_whose_folder_cannot_be_made_names_none() {
    let dir = scratch("sweep-no-folder");
    let blocked = dir.join("point_01_rsc=0.3");
    std::fs::write(&blocked, "a file where the point's folder would be").expect("a file");
    let o = sweep_rsc(&dir, &[]).output().expect("csbdem runs");
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).expect("sweep.csv");
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 3, "{csv}\n{}", stderr(&o));
    assert!(rows[1].ends_with("point_00_rsc=0.2"), "{csv}");
    assert!(
        rows[2].contains(",false,")
            && rows[2].contains("cannot create the output folder")
            && rows[2].ends_with(','),
        "{csv}"
    );
    assert_eq!(
        std::fs::read_to_string(&blocked).expect("still a file"),
        "a file where the point's folder would be"
    );
}

/// `--param` with a key given twice is bad input: only the last values would run, while
/// `sweep.csv` reported the first.
#[test]
fn a_sweep_key_given_twice_is_refused() {
    let dir = scratch("twice");
    // a sweep of two `--param`s into `out`, which must be refused as bad input
    let refused = |first: &str, second: &str, out: &Path| {
        let o = bin()
            .arg("sweep")
            .arg(scenario())
            .args([
                "--param", first, "--param", second, "--quiet", "--force", "--out",
            ])
            .arg(out)
            .output()
            .expect("csbdem runs");
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        stderr(&o)
    };
    let err = refused(
        "contact.ball_ball.rsc=0.2,0.3",
        "contact.ball_ball.rsc=0.4",
        &dir,
    );
    assert!(
        err.contains("--param `contact.ball_ball.rsc` is given twice"),
        "{err}"
    );
    // a stage by name and by index is one key, and nothing is made before the check
    let fresh = dir.join("fresh");
    let err = refused(
        "stage.load.until.overlap_above=0.2,0.25",
        "stage.0.until.overlap_above=0.3",
        &fresh,
    );
    assert!(
        err.contains(
            "--param `stage.0.until.overlap_above` is given twice (as `stage.load.until.overlap_above`)"
        ),
        "{err}"
    );
    assert!(!fresh.exists(), "no folder for a sweep refused");
}

/// The summary written at a stage's end, with stages still to run, says the run has not
/// completed (it said `true`, so a run killed later looked finished).
#[test]
fn a_summary_written_between_stages_is_not_completed() {
    let dir = scratch("between");
    let mut child = bin()
        .args(["run", "--quiet", "--force", "--threads", "1", "--out"])
        .arg(&dir)
        .arg(scenario())
        .args([
            "--set",
            "stage.reload.until={ steps = 1000000000 }",
            "--set",
            "stage.reload.record=[]",
        ])
        .spawn()
        .expect("csbdem starts");
    let summary = dir.join("summary.json");
    let start = std::time::Instant::now();
    let text = loop {
        if let Ok(t) = std::fs::read_to_string(&summary) {
            break t;
        }
        assert!(start.elapsed().as_secs() < 60, "no summary after a minute");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let _ = child.kill();
    let _ = child.wait();
    let v: serde_json::Value = serde_json::from_str(&text).expect("summary.json");
    assert_eq!(v["completed"], serde_json::json!(false), "{text}");
    assert!(
        v["stages"].as_array().is_some_and(|s| s.len() < 3),
        "{text}"
    );
}

/// Bad input to `calibrate` and `study` (a setting out of range, a scenario the command
/// cannot use) exits 2 before anything runs, as bad input to `run` does (it exited 1).
#[test]
fn bad_input_to_calibrate_and_study_exits_2() {
    let dir = scratch("batch-input");
    let target = ["--target", "elastic_modulus_pa=83.2e6", "--free", "emod"];
    let cases: [(&[&str], &[&str], &str); 6] = [
        (
            &["calibrate"],
            &["--budget", "0"],
            "--budget 0 is too small",
        ),
        (&["calibrate"], &[], "contact.ball_ball.model = \"csb\""),
        (&["study", "speed-error"], &[], "no stage packs a sample"),
        // a second value would have replaced the first without a word
        (
            &["calibrate"],
            &["--target", "elastic_modulus_pa=90e6"],
            "--target `elastic_modulus_pa` is given twice",
        ),
        (
            &["study", "speed-error"],
            &["--jobs", "0"],
            "0 is outside the allowed range [1, inf)",
        ),
        (
            &["study", "speed-error"],
            &["--scale", "0"],
            "0 is outside the allowed range (0, inf)",
        ),
    ];
    for (command, extra, message) in cases {
        let mut c = bin();
        c.args(command).arg(scenario());
        if command[0] == "calibrate" {
            c.args(target);
        }
        let o = c
            .args(extra)
            .args(["--quiet", "--force", "--out"])
            .arg(&dir)
            .output()
            .expect("csbdem runs");
        assert_eq!(o.status.code(), Some(2), "{command:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(message), "{command:?}: {}", stderr(&o));
    }
    // a target curve that cannot be measured is named
    let straight = dir.with_extension("straight.csv");
    let rows: String = (0..50)
        .map(|i| format!("{},{}\n", i as f64 * 0.002, i as f64 * 0.002 * 1e8))
        .collect();
    std::fs::write(&straight, format!("strain,stress_pa\n{rows}")).expect("a curve");
    let o = bin()
        .arg("calibrate")
        .arg(scenario())
        .arg("--target-curve")
        .arg(&straight)
        .args(["--quiet", "--force", "--out"])
        .arg(&dir)
        .output()
        .expect("csbdem runs");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!(
            "{}: --target-curve: the curve has no linear stage",
            straight.display()
        )),
        "{}",
        stderr(&o)
    );
    // an output folder that cannot be made is found before the work, not after it
    let file = dir.join("afile");
    std::fs::write(&file, "kept").expect("a file");
    let o = bin()
        .args(["study", "speed-error"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/uniaxial_small.toml"))
        .args(["--quiet", "--out"])
        .arg(file.join("sub"))
        .output()
        .expect("csbdem runs");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("cannot create the output folder"),
        "{}",
        stderr(&o)
    );
}

/// SIGTERM stops a sweep as it stops a run: the running point writes its checkpoint, the
/// points not started are not started, `sweep.csv` lists every point with what became of
/// it, and the exit status is 130 (the sweep died with 143 and wrote no `sweep.csv`).
#[test]
fn an_interrupted_sweep_writes_its_table_and_checkpoints() {
    let dir = scratch("sweep-interrupted");
    let child = sweep_rsc(
        &dir,
        &[
            "--set",
            "stage.reload.until={ steps = 1000000000 }",
            "--set",
            "stage.reload.record=[]",
        ],
    )
    .stderr(std::process::Stdio::piped())
    .spawn()
    .expect("csbdem starts");
    // the first point's first stage has ended: it is running its long stage
    let start = std::time::Instant::now();
    while !std::fs::read_dir(&dir)
        .is_ok_and(|mut d| d.any(|e| e.is_ok_and(|e| e.path().join("summary.json").exists())))
    {
        assert!(
            start.elapsed().as_secs() < 60,
            "the first point never got going"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(kill.success());
    let o = child.wait_with_output().expect("the sweep ends");
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("interrupted: sweep.csv"),
        "{}",
        stderr(&o)
    );
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).expect("sweep.csv");
    assert_eq!(csv.lines().count(), 3, "a header and both points: {csv}");
    assert!(
        csv.lines()
            .next()
            .is_some_and(|h| h.contains(",completed,failure,folder")),
        "{csv}"
    );
    assert!(
        csv.contains("interrupted"),
        "the points' rows say what became of them: {csv}"
    );
    // the running point names the folder it wrote its checkpoint in, the one not started none
    let rows: Vec<&str> = csv.lines().collect();
    assert!(rows[1].ends_with("point_00_rsc=0.2"), "{csv}");
    assert!(
        rows[2].contains("not run: the sweep was interrupted") && rows[2].ends_with(','),
        "{csv}"
    );
    let checkpoints = std::fs::read_dir(&dir)
        .expect("the folder")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().join("checkpoint.csbs").exists())
        })
        .count();
    assert_eq!(
        checkpoints, 1,
        "the running point's checkpoint, and only its"
    );
}

/// `run --force` into a folder of an earlier, different run removes the files that run's
/// summary lists, so that none of its tables passes for the new run's; a file the summary
/// does not list stays.
#[test]
fn a_forced_run_removes_the_earlier_run_s_outputs_and_nothing_else() {
    let dir = scratch("forced");
    let elastic = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/two_ball_elastic.toml");
    let first = bin()
        .args(["run", "--quiet", "--out"])
        .arg(&dir)
        .arg(&elastic)
        .output()
        .expect("csbdem runs");
    assert!(first.status.success(), "{}", stderr(&first));
    assert!(
        dir.join("energy.csv").exists(),
        "the elastic run records energy"
    );
    std::fs::write(dir.join("notes.txt"), "mine").expect("a user's file");
    let second = bin()
        .args(["run", "--force", "--out"])
        .arg(&dir)
        .arg(scenario())
        .output()
        .expect("csbdem runs");
    assert!(second.status.success(), "{}", stderr(&second));
    assert!(
        stderr(&second).contains("files of the earlier run"),
        "{}",
        stderr(&second)
    );
    assert!(
        !dir.join("energy.csv").exists(),
        "the earlier run's energy table is gone"
    );
    assert!(
        dir.join("contact_force.csv").exists(),
        "the new run's table"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("notes.txt")).expect("kept"),
        "mine"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["scenario"], "two_ball_csb", "the new run's summary");
}

/// A run that stops inside a stage (here its step budget) says in `summary.json` how far
/// that stage got (`stopped_stage`), beside the stages that ended.
#[test]
fn the_summary_names_the_stage_a_run_stopped_in() {
    let dir = scratch("stopped");
    let o = bin()
        .args(["run", "--quiet", "--threads", "1", "--out"])
        .arg(&dir)
        .arg(scenario())
        .args(["--set", "stage.unload.max_steps=7"])
        .output()
        .expect("csbdem runs");
    assert!(!o.status.success(), "the budget stops the run");
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary");
    let v: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(v["completed"], serde_json::json!(false), "{text}");
    assert_eq!(v["stages"].as_array().map(Vec::len), Some(1), "{text}");
    assert_eq!(v["stopped_stage"]["name"], "unload", "{text}");
    assert_eq!(v["stopped_stage"]["steps"], 7, "{text}");
    let load_steps = v["stages"][0]["steps"].as_u64().expect("steps");
    assert_eq!(v["steps"].as_u64(), Some(load_steps + 7), "{text}");
}

/// The short uniaxial protocol the batch commands' interruption tests run: a few seconds a
/// run at scale 3.0.
fn short_uniaxial() -> Vec<String> {
    [
        "stage.pack.until={ steps = 600 }",
        "stage.pack.pack.grow_steps=300",
        "stage.release.until={ steps = 100 }",
        "stage.load.wall_velocity.0.velocity=[0.0, 0.0, -2.0]",
        "stage.load.snapshots.vtk=false",
    ]
    .iter()
    .flat_map(|s| ["--set".to_string(), s.to_string()])
    .collect()
}

/// Starts a batch command, sends SIGTERM once `ready` holds for a line of its stderr, and
/// returns its exit status and whole stderr.
fn terminate_when(mut command: Command, ready: impl Fn(&str) -> bool) -> (Option<i32>, String) {
    use std::io::BufRead;
    let mut child = command
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("csbdem starts");
    let lines = std::io::BufReader::new(child.stderr.take().expect("stderr"));
    let mut seen = String::new();
    let mut sent = false;
    for line in lines.lines().map_while(Result::ok) {
        seen.push_str(&line);
        seen.push('\n');
        if !sent && ready(&line) {
            let kill = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status()
                .expect("kill runs");
            assert!(kill.success());
            sent = true;
        }
    }
    let status = child.wait().expect("the command ends");
    assert!(sent, "never ready: {seen}");
    (status.code(), seen)
}

/// SIGTERM stops `study` after the step of its running run: the finished runs are written
/// and reported, the others listed as not run, and the exit status is 130. It died at once
/// and wrote nothing, whatever had finished.
#[test]
fn an_interrupted_study_keeps_the_runs_it_finished() {
    let dir = scratch("study-interrupted");
    let mut c = bin();
    c.args(["study", "speed-error"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/uniaxial_small.toml"))
        .args(short_uniaxial())
        .args([
            "--platen-speeds",
            "2",
            "--safeties",
            "0.5,0.65,0.8",
            "--local-dampings",
            "0.7",
            "--density-scalings",
            "1",
            "--scales",
            "none",
            "--no-reference-check",
            "--jobs",
            "1",
            "--force",
            "--out",
        ])
        .arg(&dir);
    // with one job, a run's start means the one before it has finished
    let (code, err) = terminate_when(c, |l| l.starts_with("study: run 2"));
    assert_eq!(code, Some(130), "{err}");
    let csv = std::fs::read_to_string(dir.join("speed_error.csv")).expect("speed_error.csv");
    assert_eq!(csv.lines().count(), 4, "a header and three runs: {csv}");
    assert!(csv.contains("interrupted"), "{csv}");
    let finished = csv
        .lines()
        .skip(1)
        .filter(|l| !l.contains("interrupted"))
        .count();
    assert!(finished >= 1, "the runs finished before it: {csv}");
}

/// SIGTERM stops `calibrate` after the step of its running evaluation: the finished ones
/// are written, the best as `calibrated.toml`, and the exit status is 130.
#[test]
fn an_interrupted_calibration_keeps_its_evaluations() {
    let dir = scratch("calibrate-interrupted");
    let mut c = bin();
    c.arg("calibrate")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/uniaxial_small.toml"))
        .args(short_uniaxial())
        .args([
            // one free parameter cannot meet both: the budget would run out
            "--target",
            "elastic_modulus_pa=1.0e8",
            "--target",
            "yield_strength_pa=9.0e6",
            "--free",
            "emod",
            "--budget",
            "8",
            "--jobs",
            "1",
            "--force",
            "--out",
        ])
        .arg(&dir);
    let (code, err) = terminate_when(c, |l| l.starts_with("[ 1]"));
    assert_eq!(code, Some(130), "{err}");
    let csv = std::fs::read_to_string(dir.join("calibration.csv")).expect("calibration.csv");
    assert!(csv.lines().count() >= 3, "the evaluations so far: {csv}");
    assert!(csv.lines().count() < 9, "not the whole budget: {csv}");
    assert!(dir.join("calibrated.toml").exists());
}

/// A forced run whose scenario cannot begin (its first stage names a ball the scene does not
/// hold) is bad input: exit status 2, and the earlier run's outputs stay, byte for byte.
/// Before, `--force` removed them first and the run then stopped with status 1.
#[test]
fn a_forced_run_that_cannot_begin_keeps_the_earlier_outputs() {
    let dir = scratch("cannot-begin");
    let first = bin()
        .args(["run", "--quiet", "--threads", "1", "--out"])
        .arg(&dir)
        .arg(scenario())
        .output()
        .expect("csbdem runs");
    assert!(first.status.success(), "{}", stderr(&first));
    let before: Vec<(String, Vec<u8>)> = folder_files(&dir);
    assert!(before.len() >= 2, "{before:?}");
    let o = bin()
        .args(["run", "--quiet", "--threads", "1", "--force", "--out"])
        .arg(&dir)
        .arg(scenario())
        .args([
            "--set",
            "stage.load.ball_velocity=[{ ball = 7, velocity = [0, 0, 0] }]",
        ])
        .output()
        .expect("csbdem runs");
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("stage[0].ball_velocity[0].ball: no ball 7"),
        "{err}"
    );
    assert!(!err.contains("outputs written so far"), "{err}");
    assert_eq!(
        folder_files(&dir),
        before,
        "the earlier outputs are as they were"
    );
}

/// A ball file that cannot be read is bad input found before the run begins: exit status 2,
/// and no output folder is made.
#[test]
fn a_bad_ball_file_is_refused_before_the_folder_is_made() {
    let dir = scratch("bad-xyzr");
    let file = ball_file_scenario(&dir, "b.xyzr", "0 0 0 0.5\n0 0 1\n");
    let out = dir.join("out");
    let o = bin()
        .args(["run", "--quiet", "--out"])
        .arg(&out)
        .arg(&file)
        .output()
        .expect("csbdem runs");
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("bodies.xyzr") && err.contains("line 2"),
        "{err}"
    );
    assert!(
        !out.exists(),
        "no folder is made for a run that cannot begin"
    );
}

/// A scenario `xy.toml` in `dir` whose balls are read from the `x y z r` file `name`, written
/// there with `lines`: one stage of 20 steps.
fn ball_file_scenario(dir: &Path, name: &str, lines: &str) -> PathBuf {
    std::fs::write(dir.join(name), lines).expect("ball file");
    let file = dir.join("xy.toml");
    let text = format!(
        "version = 1\nname = \"xy\"\n[bodies]\ndensity = 1000.0\nxyzr = \"{name}\"\n\
         [contact.ball_ball]\nmodel = \"linear\"\nkn = 20.0\n[motion]\ntime_step = 0.01\n\
         [[stage]]\nname = \"a\"\nuntil = {{ steps = 20 }}\n"
    );
    std::fs::write(&file, text).expect("scenario");
    file
}

/// The files of a folder with their bytes, sorted by name.
fn folder_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .expect("folder")
        .map(|e| {
            let e = e.expect("entry");
            let bytes = std::fs::read(e.path()).expect("file");
            (e.file_name().to_string_lossy().into_owned(), bytes)
        })
        .collect();
    files.sort();
    files
}

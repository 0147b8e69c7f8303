//! Scenario files: every good file (the shipped `scenarios/` and `tests/good/`) loads; every
//! bad file under `tests/bad/` is refused with the message fragment on its first line
//! (`# expect: ...`, parts separated by ` ... ` appear in that order), which names the key
//! or the file. A file that validates is also built
//! into a simulation, which reads the sample or `x y z r` file it names: a missing or
//! corrupt file is refused there, with the key and that file's name.

use std::path::{Path, PathBuf};

use csbdem::scenario::{self, ScenarioError, build};

/// Loads and builds: every error a scenario can produce before its first step.
fn load_and_build(f: &Path) -> Result<(), ScenarioError> {
    let loaded = scenario::load(f, &[])?;
    build::simulation_for(&loaded).map(|_| ())
}

fn toml_files(dir: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

/// Whether `msg` contains the parts of `expect` split at ` ... `, in that order.
fn in_order(msg: &str, expect: &str) -> bool {
    let mut rest = msg;
    for part in expect.split(" ... ") {
        match rest.find(part) {
            Some(i) => rest = &rest[i + part.len()..],
            None => return false,
        }
    }
    true
}

#[test]
fn good_files_load() {
    let mut n = 0;
    for dir in ["scenarios", "tests/good"] {
        for f in toml_files(dir) {
            if let Err(e) = scenario::load(&f, &[]) {
                panic!("{} should load: {e}", f.display());
            }
            n += 1;
        }
    }
    assert!(n >= 3);
}

#[test]
fn bad_files_are_refused_with_their_message() {
    let files = toml_files("tests/bad");
    assert!(
        files.len() >= 20,
        "at least 20 malformed files, found {}",
        files.len()
    );
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let expect = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("# expect: "))
            .unwrap_or_else(|| panic!("{} lacks its `# expect:` line", f.display()))
            .trim();
        match load_and_build(&f) {
            Ok(_) => panic!("{} was accepted", f.display()),
            Err(e) => {
                let msg = e.to_string();
                assert!(
                    in_order(&msg, expect),
                    "{}:\n  got:      {msg}\n  expected: {expect}",
                    f.display()
                );
                assert!(
                    msg.starts_with(&f.display().to_string()),
                    "the message names the file: {msg}"
                );
            }
        }
    }
}

#[test]
fn overrides_get_the_same_validation_as_the_file() {
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/two_ball_csb.toml");
    let ok = scenario::load(&f, &["contact.ball_ball.rsc=0.2".into()]).unwrap();
    assert_eq!(ok.scenario.contact.ball_ball.unwrap().rsc, Some(0.2));
    let e = scenario::load(&f, &["contact.ball_ball.rsc=-1".into()]).unwrap_err();
    assert!(
        e.to_string()
            .contains("contact.ball_ball.rsc: -1 is outside the allowed range [0, 1]"),
        "{e}"
    );
    let e = scenario::load(&f, &["contact.ball_ball.rcs=0.1".into()]).unwrap_err();
    assert!(e.to_string().contains("unknown field `rcs`"), "{e}");
    let e = scenario::load(&f, &["stage.load.until.overlap_above=high".into()]).unwrap_err();
    assert!(
        e.to_string().contains("stage[0].until.overlap_above"),
        "{e}"
    );
    // the error names the override that set its key, and only that one
    let e = scenario::load(
        &f,
        &[
            "motion.safety=0.5".into(),
            "contact.ball_ball.rsc=-1".into(),
        ],
    )
    .unwrap_err();
    assert_eq!(e.set_by.as_deref(), Some("contact.ball_ball.rsc=-1"));
    assert!(
        e.to_string().starts_with(&format!(
            "{} with `contact.ball_ball.rsc=-1`: contact.ball_ball.rsc: -1 is outside",
            f.display()
        )),
        "{e}"
    );
    let e = scenario::load(&f, &["stage.load.until.overlap_above=high".into()]).unwrap_err();
    assert_eq!(
        e.set_by.as_deref(),
        Some("stage.load.until.overlap_above=high"),
        "a stage named in the override, indexed in the error: {e}"
    );
    let e = scenario::load(&f, &["stage.nosuch.until.steps=3".into()]).unwrap_err();
    assert_eq!(
        e.set_by.as_deref(),
        Some("stage.nosuch.until.steps=3"),
        "{e}"
    );
    // an override that renames a stage is found by the index the stage had
    let e = scenario::load(&f, &["stage.load.name= ".into()]).unwrap_err();
    assert_eq!(e.key, "stage[0].name", "{e}");
    assert_eq!(e.set_by.as_deref(), Some("stage.load.name= "), "{e}");
    // a table the override only wrote into may be at fault without it
    let nameless = std::fs::read_to_string(&f)
        .unwrap()
        .replacen("name = \"load\"\n", "", 1);
    let e = scenario::parse(&nameless, "x.toml", &["stage.0.until.steps=3".into()]).unwrap_err();
    assert!(e.message.contains("missing field `name`"), "{e}");
    assert_eq!(e.set_by, None, "{e}");
    // a value at fault in the file is the file's, whatever else is overridden
    let text = std::fs::read_to_string(&f)
        .unwrap()
        .replace("rsc = 0.3", "rsc = 3.0");
    let e = scenario::parse(&text, "bad.toml", &["stage.load.until.steps=3".into()]).unwrap_err();
    assert_eq!(e.set_by, None, "{e}");
    assert!(
        e.to_string()
            .starts_with("bad.toml: contact.ball_ball.rsc: 3 is outside"),
        "{e}"
    );
    let e = scenario::load(Path::new("no/such/file.toml"), &[]).unwrap_err();
    assert!(
        e.to_string()
            .contains("no/such/file.toml: cannot read the file"),
        "{e}"
    );
}

/// The README's example scenario is valid and runs to its end condition.
#[test]
fn the_readme_example_runs() {
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md"))
        .expect("README.md");
    let start = readme.find("```toml\nversion = 1").expect("the example") + "```toml\n".len();
    let end = start + readme[start..].find("```").expect("its end");
    let s = scenario::parse(&readme[start..end], "README.md", &[]).expect("the example is valid");
    let mut sim = csbdem::scenario::build::simulation(&s);
    let (stages, failure) =
        csbdem::runner::run_protocol(&mut sim, &s, "README.md", true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    assert_eq!(stages.len(), s.stages.len());
}

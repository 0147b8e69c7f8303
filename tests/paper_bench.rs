//! The paper bench's timing runs: repeated from one restored state, they must end in the same
//! state at every repeat and thread count (the bench keeps the fastest run's figures).

use std::path::Path;
use std::process::{Command, Output};

/// `csbdem bench` with `args`, run to its end.
fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_csbdem"))
        .arg("bench")
        .args(args)
        .output()
        .expect("csbdem runs")
}

/// `csbdem bench --scene peer` with `args` and a fresh `--out` folder (named by `tag`,
/// removed after): its standard output, once it has succeeded.
fn peer_bench(tag: &str, args: &[&str]) -> String {
    let dir = std::env::temp_dir().join(format!("csbdem_{tag}_{}", std::process::id()));
    let dir_arg = dir.to_string_lossy();
    let mut all = vec!["--scene", "peer"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--out", &dir_arg]);
    let out = bench(&all);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn repeated_timed_runs_end_in_the_same_state_on_any_thread_count() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // a short packing and 20 loading steps: the point is the repeat logic, not the figure
    let timings = csbdem::bench::paper_timings(root, 3.0, 200, 20, &[1, 2], 0.0)
        .expect("paper bench at scale 3.0");
    assert_eq!(timings.len(), 2);
    for t in &timings {
        assert_eq!(t.repeats, 3, "at least three runs");
        assert_eq!(t.steps, 20);
        assert!(t.balls > 4_000, "{} balls", t.balls);
        assert!(t.ns_per_particle_step > 0.0 && t.ns_per_particle_step.is_finite());
    }
    assert_eq!(timings[0].checksum, timings[1].checksum, "1 and 2 threads");
    assert_eq!(timings[0].rebuilds, timings[1].rebuilds, "1 and 2 threads");
    // enough ball-steps asked for: more runs
    let more = csbdem::bench::paper_timings(root, 3.0, 200, 20, &[1], 4.0e5)
        .expect("paper bench at scale 3.0");
    assert_eq!(
        more[0].repeats as usize,
        (4.0e5_f64 / (more[0].balls as f64 * 20.0)).ceil() as usize
    );
    assert_eq!(more[0].checksum, timings[0].checksum);
}

/// In rounds, each scale and thread count gets its share of the repeats in every round, the
/// remainder in the first rounds (`round_share`), the shares add up to the repeats, and every
/// run ends in the state one round gives.
#[test]
fn rounds_share_the_repeats_and_end_in_the_same_state() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let once = csbdem::bench::paper_timings(root, 3.0, 200, 20, &[1], 0.0)
        .expect("paper bench at scale 3.0");
    // four runs' worth of ball-steps in three rounds: two runs in the first, one in each other
    let shares: Vec<u32> = (0..3)
        .map(|k| csbdem::bench::round_share(4, 3, k))
        .collect();
    assert_eq!(shares, [2, 1, 1]);
    assert_eq!(
        (0..4)
            .map(|k| csbdem::bench::round_share(24, 4, k))
            .sum::<u32>(),
        24
    );
    assert_eq!(csbdem::bench::round_share(3, 3, 2), 1, "every round runs");
    let run = once[0].balls as f64 * 20.0;
    let plan = csbdem::bench::PaperPlan {
        pack_steps: 200,
        steps: 20,
        ball_steps: 4.0 * run - 1.0,
        rounds: 3,
    };
    // the same scale twice: two samples packed apart, timed in turn
    let rounds = csbdem::bench::paper_timings_in_rounds(root, &[3.0, 3.0], &[1, 2], &plan)
        .expect("paper bench in rounds");
    assert_eq!(rounds.len(), 2, "one list a scale");
    for timings in &rounds {
        assert_eq!(timings.len(), 2, "one timing a thread count");
        for (t, n) in timings.iter().zip([1, 2]) {
            assert_eq!(t.threads, n);
            assert_eq!(t.repeats, 4, "runs at {n} threads");
            assert_eq!(t.checksum, once[0].checksum, "{n} threads");
            assert_eq!(t.rebuilds, once[0].rebuilds, "{n} threads");
            assert!(t.ns_per_particle_step > 0.0 && t.ns_per_particle_step.is_finite());
        }
    }
    // each scale's breakdown, from its last round's run: as one round's
    assert_eq!(rounds[1][0].pairs, once[0].pairs);
    assert_eq!(rounds[1][0].systems.len(), once[0].systems.len());
    assert!(rounds[1][0].core > 0.0);
}

/// `--scales` takes only the bench's scales, and only for the paper scene; a bad value is
/// named with the allowed ones, before any work starts.
#[test]
fn bench_scales_outside_the_paper_scales_are_refused() {
    let odd = bench(&["--scene", "paper", "--scales", "3.0,2.0"]);
    assert_eq!(odd.status.code(), Some(2));
    let err = String::from_utf8_lossy(&odd.stderr);
    assert!(
        err.contains("--scales") && err.contains("2 is not") && err.contains("3.0, 1.5, 1.0"),
        "{err}"
    );
    assert!(odd.stdout.is_empty(), "nothing timed");
    let peer = bench(&["--scene", "peer", "--scales", "1.0"]);
    assert_eq!(peer.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&peer.stderr).contains(
            "--scales does not apply to the peer scene (`--scene peer`); it applies to: paper"
        ),
        "{}",
        String::from_utf8_lossy(&peer.stderr)
    );
}

/// A flag the chosen scene would ignore is refused before any work, naming the scenes that
/// read it, so that no figure is printed for a knob that was not turned.
#[test]
fn bench_flags_a_scene_ignores_are_refused() {
    for (args, flag, scenes) in [
        (
            &["--scene", "memory", "--warmup", "5"][..],
            "--warmup",
            "core, peer",
        ),
        (&["--scene", "memory", "--out", "x"][..], "--out", "peer"),
        (
            &["--scene", "paper", "--warmup", "5"][..],
            "--warmup",
            "core, peer",
        ),
        (&["--scene", "paper", "--out", "x"][..], "--out", "peer"),
        (&["--scene", "core", "--skin", "1e-5"][..], "--skin", "peer"),
        (&["--scene", "core", "--out", "x"][..], "--out", "peer"),
        (
            &["--scene", "paper", "--repeats", "2"][..],
            "--repeats",
            "peer",
        ),
        (
            &["--scene", "core", "--copies", "2"][..],
            "--copies",
            "peer",
        ),
    ] {
        let run = bench(args);
        let err = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains(&format!("{flag} does not apply to the {} scene", args[1]))
                && err.contains(&format!("it applies to: {scenes}")),
            "{args:?}: {err}"
        );
        assert!(run.stdout.is_empty(), "{args:?}: nothing timed");
    }
    let unknown = bench(&["--scene", "pear", "--out", "x"]);
    assert_eq!(unknown.status.code(), Some(2));
    let err = String::from_utf8_lossy(&unknown.stderr);
    assert!(
        err.contains("invalid value 'pear'")
            && err.contains("[possible values: core, peer, paper, memory]"),
        "{err}"
    );
}

/// `--repeats` runs the peer scene in rounds over the thread counts and prints the fastest
/// run of each, with the repeat count and the speed-up over one thread; every run ends in
/// the same state, whose checksum both thread counts print.
#[test]
fn peer_bench_repeats_print_the_fastest_run_and_the_speed_up() {
    let text = peer_bench(
        "peer_repeats",
        &[
            "--threads",
            "1",
            "--threads",
            "2",
            "--steps",
            "20",
            "--warmup",
            "5",
            "--repeats",
            "2",
        ],
    );
    let value = |key: &str| -> String {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{key}=")))
            .and_then(|v| v.split_whitespace().next())
            .unwrap_or_else(|| panic!("no {key} in {text}"))
            .to_string()
    };
    #[cfg(target_arch = "x86_64")]
    let lanes = match std::arch::is_x86_feature_detected!("avx2") {
        true => "avx2",
        false => "arrays",
    };
    #[cfg(not(target_arch = "x86_64"))]
    let lanes = "arrays";
    for n in [1, 2] {
        assert_eq!(value(&format!("csbdem_peer_t{n}_kernel_lanes")), lanes);
        assert_eq!(value(&format!("csbdem_peer_t{n}_repeats")), "2");
        assert_eq!(value(&format!("csbdem_peer_t{n}_steps")), "20");
    }
    assert_eq!(
        value("csbdem_peer_t1_checksum"),
        value("csbdem_peer_t2_checksum")
    );
    let speed_up: f64 = value("csbdem_peer_speedup_t2_over_t1")
        .parse()
        .expect("a figure");
    let t1: f64 = value("csbdem_peer_t1_ns_per_particle_step")
        .parse()
        .expect("a figure");
    let t2: f64 = value("csbdem_peer_t2_ns_per_particle_step")
        .parse()
        .expect("a figure");
    assert!(
        // both printed to a few digits: the ratio of the rounded figures within their rounding
        (speed_up - t1 / t2).abs() <= 2e-3 * speed_up + 1e-3,
        "{speed_up} against {t1} / {t2}"
    );
    assert!(!text.contains("csbdem_peer_speedup_t1_over_t1"), "{text}");
    let zero = bench(&["--scene", "peer", "--repeats", "0"]);
    assert_eq!(zero.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&zero.stderr).contains("--repeats must be at least 1"));
}

/// Without `--repeats` the peer scene runs three times at each thread count and prints the
/// fastest, as the paper scene does: one busy spell of a shared machine must not set the
/// printed speed-up.
#[test]
fn peer_bench_takes_the_fastest_of_three_runs_by_default() {
    let text = peer_bench(
        "peer_default_repeats",
        &["--threads", "1", "--steps", "2", "--warmup", "1"],
    );
    assert!(text.contains("csbdem_peer_t1_repeats=3 ("), "{text}");
}

/// `--copies 2` times the peer scene on eight copies of its packing in a box twice as wide,
/// and says so; a count outside 1 to 3 is refused before any work, naming the range.
#[test]
fn peer_bench_copies_time_the_repeated_packing() {
    let text = peer_bench(
        "peer_copies",
        &[
            "--copies",
            "2",
            "--threads",
            "1",
            "--steps",
            "2",
            "--warmup",
            "1",
            "--repeats",
            "1",
        ],
    );
    assert!(text.contains("csbdem_peer_t1_balls=264000\n"), "{text}");
    assert!(
        text.contains("csbdem_peer_t1_history=") && text.contains("peer_x2_t1_history.csv\n"),
        "{text}"
    );
    assert!(
        text.contains(
            "csbdem_peer_t1_copies=2 (the shipped packing 2 times along each axis, box edge 0.02 m)"
        ),
        "{text}"
    );
    for bad in ["0", "4"] {
        let run = bench(&["--scene", "peer", "--copies", bad]);
        let err = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(2), "{bad}: {err}");
        assert!(
            err.contains(&format!(
                "--copies: {bad} is outside the allowed range 1 to 3"
            )),
            "{err}"
        );
        assert!(run.stdout.is_empty(), "nothing timed");
    }
}

/// A reader that stops early (`csbdem bench | head -1`) ends the bench quietly, with the
/// shell's status for a pipe's writer stopped by SIGPIPE, not with a panic and its backtrace.
#[test]
fn a_reader_that_leaves_early_ends_the_bench_quietly() {
    use std::io::BufRead;
    // three rounds of the triad: seconds of work left after the first line
    let mut child = Command::new(env!("CARGO_BIN_EXE_csbdem"))
        .args([
            "bench",
            "--scene",
            "memory",
            "--threads",
            "1",
            "--threads",
            "1",
        ])
        .args(["--threads", "1"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("csbdem runs");
    let stdout = child.stdout.take().expect("piped stdout");
    let mut first = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut first)
        .expect("first line");
    assert!(
        first.starts_with("csbdem_memory_t1_triad_1mb_gb_per_s="),
        "{first}"
    );
    // the reader is dropped here: the pipe's read end is closed
    let out = child.wait_with_output().expect("csbdem ends");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(i32::from(csbdem::cli::BROKEN_PIPE_EXIT)),
        "{err}"
    );
    assert!(
        !err.contains("panicked") && !err.contains("backtrace"),
        "{err}"
    );
}

/// The memory scene prints the triad at every working set and thread count, each a finite
/// positive figure; it has no steps to take, so `--steps` is refused.
#[test]
fn memory_bench_prints_the_triad_at_each_working_set() {
    let out = bench(&["--scene", "memory", "--threads", "1"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for mb in csbdem::memory_stream::TRIAD_WORKING_SETS_MB {
        let key = format!("csbdem_memory_t1_triad_{mb}mb_gb_per_s=");
        let line = text
            .lines()
            .find(|l| l.starts_with(&key))
            .unwrap_or_else(|| panic!("no {key} in {text}"));
        let value: f64 = line[key.len()..]
            .split_whitespace()
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no figure in {line}"));
        assert!(value.is_finite() && value > 0.0, "{line}");
    }
    let steps = bench(&["--scene", "memory", "--steps", "5"]);
    assert_eq!(steps.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&steps.stderr)
            .contains("--steps does not apply to the memory scene (`--scene memory`)")
    );
    assert!(steps.stdout.is_empty(), "nothing timed");
}

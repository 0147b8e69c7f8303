//! Property tests (proptest): scenario parsing never panics, whatever the text or the
//! `--set` overrides; for random states and increments every contact law returns finite
//! forces; CSB never exceeds its residual cap after yield nor the elastic trial force; and a
//! closed load-unload loop (overlap 0 -> max -> 0) never creates energy.
//!
//! The generator seed is fixed so every run checks the same cases; set
//! `PROPTEST_RNG_SEED=<n>` (or `PROPTEST_CASES`) to explore others.

use glam::DVec3;
use proptest::prelude::*;
use proptest::test_runner::RngSeed;

use csbdem::components::{ContactState, flags};
use csbdem::scenario;
use csbdem::systems::contact::model::{
    BondStrength, CsbParams, LinearContactBondParams, StrengthUnit,
};
use csbdem::systems::contact::stiffness::{PairSize, StiffnessRule};
use csbdem::systems::contact::{
    compression_softening_bond as csb, linear, linear_contact_bond as lcb, shear,
};

/// `cases` cases from a fixed seed, unless the environment asks for another.
fn config(cases: u32) -> ProptestConfig {
    let mut c = ProptestConfig::default();
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = cases;
    }
    if matches!(c.rng_seed, RngSeed::Random) {
        c.rng_seed = RngSeed::Fixed(0x00c5_bde3);
    }
    c
}

/// The shipped scenario files and the test ones, as text.
fn shipped() -> Vec<String> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    for dir in ["scenarios", "tests/good", "tests/bad"] {
        let mut files: Vec<_> = std::fs::read_dir(root.join(dir))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .collect();
        files.sort();
        out.extend(files.iter().map(|f| std::fs::read_to_string(f).unwrap()));
    }
    out
}

/// One edit of a text.
#[derive(Clone, Debug)]
enum Edit {
    /// Delete `len` chars at a fraction of the text.
    Delete(f64, usize),
    /// Insert a string at a fraction of the text.
    Insert(f64, String),
    /// Duplicate the line at a fraction of the lines.
    DuplicateLine(f64),
    /// Swap two lines.
    SwapLines(f64, f64),
    /// Replace a number-looking token at a fraction with this text.
    ReplaceToken(f64, String),
}

fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("-1".to_string()),
        Just("0".to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("1e400".to_string()),
        Just("18446744073709551616".to_string()),
        Just("\"x\"".to_string()),
        Just("[]".to_string()),
        Just("{}".to_string()),
        Just("true".to_string()),
        Just("[[stage]]".to_string()),
        Just("\n[output]\ncheckpoint_every = 0\n".to_string()),
        any::<f64>().prop_map(|x| format!("{x:?}")),
        any::<i64>().prop_map(|x| x.to_string()),
        "[a-z_.=\\[\\]{}\" 0-9\n-]{0,12}",
    ]
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (0.0..1.0, 0usize..40).prop_map(|(a, n)| Edit::Delete(a, n)),
        (0.0..1.0, token()).prop_map(|(a, s)| Edit::Insert(a, s)),
        (0.0..1.0).prop_map(Edit::DuplicateLine),
        (0.0..1.0, 0.0..1.0).prop_map(|(a, b)| Edit::SwapLines(a, b)),
        (0.0..1.0, token()).prop_map(|(a, s)| Edit::ReplaceToken(a, s)),
    ]
}

fn char_at(text: &str, f: f64) -> usize {
    let n = text.chars().count();
    let i = ((n as f64) * f) as usize;
    text.char_indices()
        .nth(i)
        .map(|(b, _)| b)
        .unwrap_or(text.len())
}

fn apply(text: &str, e: &Edit) -> String {
    match e {
        Edit::Delete(a, n) => {
            let start = char_at(text, *a);
            let end = text[start..]
                .char_indices()
                .nth(*n)
                .map(|(b, _)| start + b)
                .unwrap_or(text.len());
            format!("{}{}", &text[..start], &text[end..])
        }
        Edit::Insert(a, s) => {
            let at = char_at(text, *a);
            format!("{}{s}{}", &text[..at], &text[at..])
        }
        Edit::DuplicateLine(a) => {
            let mut lines: Vec<&str> = text.lines().collect();
            if !lines.is_empty() {
                let i = ((lines.len() as f64 * a) as usize).min(lines.len() - 1);
                lines.insert(i, lines[i]);
            }
            lines.join("\n")
        }
        Edit::SwapLines(a, b) => {
            let mut lines: Vec<&str> = text.lines().collect();
            if !lines.is_empty() {
                let n = lines.len();
                let (i, j) = (
                    ((n as f64 * a) as usize).min(n - 1),
                    ((n as f64 * b) as usize).min(n - 1),
                );
                lines.swap(i, j);
            }
            lines.join("\n")
        }
        Edit::ReplaceToken(a, s) => {
            // the next number after the position
            let at = char_at(text, *a);
            let rest = &text[at..];
            match rest.find(|c: char| c.is_ascii_digit()) {
                Some(i) => {
                    let start = at + i;
                    let len = text[start..]
                        .find(|c: char| {
                            !(c.is_ascii_alphanumeric() || c == '.' || c == '-' || c == '+')
                        })
                        .unwrap_or(text.len() - start);
                    format!("{}{s}{}", &text[..start], &text[start + len..])
                }
                None => text.to_string(),
            }
        }
    }
}

proptest! {
    #![proptest_config(config(512))]

    #[test]
    fn parsing_arbitrary_text_never_panics(text in "\\PC{0,300}") {
        let _ = scenario::parse(&text, "fuzz.toml", &[]);
    }

    #[test]
    fn parsing_mutated_scenarios_never_panics(
        file in any::<prop::sample::Index>(),
        edits in prop::collection::vec(edit(), 1..6),
    ) {
        let files = shipped();
        let mut text = files[file.index(files.len())].clone();
        for e in &edits {
            text = apply(&text, e);
        }
        if let Err(e) = scenario::parse(&text, "fuzz.toml", &[]) {
            prop_assert!(e.to_string().starts_with("fuzz.toml: "), "{}", e);
        }
    }

    #[test]
    fn random_overrides_never_panic(
        file in any::<prop::sample::Index>(),
        key in "(stage|bodies|contact|motion|output|version|seed|name)(\\.(0|1|9|load|pack|ball_ball|balls|until|steps|rsc|kn|radius|position|checkpoint_every|x)){0,4}",
        value in token(),
    ) {
        let files = shipped();
        let text = &files[file.index(files.len())];
        let _ = scenario::parse(text, "fuzz.toml", &[format!("{key}={value}")]);
        let _ = scenario::parse(text, "fuzz.toml", std::slice::from_ref(&key));
    }
}

/// A random CSB parameter set and contact size.
fn csb_params() -> impl Strategy<Value = (CsbParams, PairSize)> {
    (
        0.0..=1.0f64,
        0.0..=0.5f64,
        0.0..1e4f64,
        0.0..1e4f64,
        any::<bool>(),
        1e-5..1.0f64,
        1e-5..1.0f64,
    )
        .prop_map(|(rsc, eps_y, t, s, force_unit, r1, r2)| {
            (
                CsbParams {
                    stiffness: StiffnessRule::Direct { kn: 1.0, ks: 1.0 },
                    friction: 0.5,
                    strength: BondStrength {
                        tensile: t,
                        shear: s,
                        unit: if force_unit {
                            StrengthUnit::Force
                        } else {
                            StrengthUnit::Stress
                        },
                    },
                    yield_strain: eps_y,
                    rsc,
                },
                PairSize::balls(r1, r2),
            )
        })
}

/// log-uniform stiffness, 1e-3 .. 1e12 N/m.
fn stiffness() -> impl Strategy<Value = f64> {
    (-3.0..12.0f64).prop_map(|e| 10f64.powf(e))
}

/// A random (possibly already loaded) contact history.
fn history() -> impl Strategy<Value = ContactState> {
    (0.0..1e-2f64, 0.0..1e6f64, 0.0..1e-2f64, 0u8..16).prop_map(|(dp, fy, dref, f)| ContactState {
        plastic_overlap: dp,
        yield_force: fy,
        reference_overlap: dref,
        flags: f,
    })
}

fn overlaps() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-2e-2..2e-2f64, 1..40)
}

proptest! {
    #![proptest_config(config(1024))]

    #[test]
    fn every_law_returns_finite_forces(
        kn in stiffness(),
        ks in stiffness(),
        (p, size) in csb_params(),
        start in history(),
        path in overlaps(),
        increments in prop::collection::vec((-1e-3..1e-3f64, -1e-3..1e-3f64, -1e-3..1e-3f64), 1..40),
        normal in (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64),
        friction in 0.0..2.0f64,
    ) {
        let n = DVec3::new(normal.0, normal.1, normal.2 + 2.0).normalize();
        let lcb_p = LinearContactBondParams { stiffness: p.stiffness, friction, strength: p.strength };
        let (mut s_csb, mut s_lcb) = (start, start);
        let mut fs = DVec3::ZERO;
        for (i, &d) in path.iter().enumerate() {
            let f_lin = linear::normal_force(kn, d);
            let (f_lcb, _) = lcb::normal_force(&lcb_p, kn, &mut s_lcb, d, size);
            let (mut f_csb, _) = csb::normal_force(&p, kn, &mut s_csb, d, size);
            prop_assert!(f_lin.is_finite() && f_lcb.is_finite() && f_csb.is_finite(),
                "{f_lin} {f_lcb} {f_csb} at overlap {d}");
            prop_assert!(s_csb.plastic_overlap.is_finite() && s_csb.yield_force.is_finite());
            let (x, y, z) = increments[i % increments.len()];
            let (_, sf) = p.strength.forces(size);
            shear::update(&mut fs, &mut f_csb, &mut s_csb, ks, n, DVec3::new(x, y, z), friction, sf);
            prop_assert!(fs.is_finite() && f_csb.is_finite());
            if !s_csb.has(flags::BONDED) {
                let limit = friction * f_csb.max(0.0);
                prop_assert!(fs.length() <= limit * (1.0 + 1e-12) + 1e-300,
                    "shear {} above the friction limit {limit}", fs.length());
            }
        }
    }

    #[test]
    fn csb_stays_under_its_residual_cap_and_the_elastic_trial(
        kn in stiffness(),
        (p, size) in csb_params(),
        bonded in any::<bool>(),
        path in overlaps(),
    ) {
        let mut s = ContactState { flags: if bonded { flags::BONDED } else { 0 }, ..Default::default() };
        for &d in &path {
            let trial = kn * (d - s.plastic_overlap);
            let (f, _) = csb::normal_force(&p, kn, &mut s, d, size);
            let tol = 1e-12 * trial.abs().max(f.abs());
            prop_assert!(f <= trial.max(0.0) + tol, "force {f} above the elastic trial {trial}");
            if s.has(flags::YIELDED) {
                let cap = p.rsc * s.yield_force;
                prop_assert!(f <= cap * (1.0 + 1e-12) + 1e-300,
                    "force {f} above the residual cap {cap} (rsc {}, F_y {})", p.rsc, s.yield_force);
            }
        }
    }

    #[test]
    fn a_closed_load_unload_loop_creates_no_energy(
        kn in stiffness(),
        (p, size) in csb_params(),
        bonded in any::<bool>(),
        max in 1e-6..0.5f64,
        mut grid in prop::collection::vec(0.0..1.0f64, 1..60),
    ) {
        // 0 -> max on a random grid, then back to 0 on the same points
        grid.push(1.0);
        grid.sort_by(f64::total_cmp);
        let max_overlap = max * size.length;
        let up: Vec<f64> = std::iter::once(0.0).chain(grid.iter().map(|g| g * max_overlap)).collect();
        let path: Vec<f64> = up.iter().chain(up.iter().rev().skip(1)).copied().collect();
        let lcb_p = LinearContactBondParams { stiffness: p.stiffness, friction: 0.0, strength: p.strength };
        let start = ContactState { flags: if bonded { flags::BONDED } else { 0 }, ..Default::default() };
        let (mut s_csb, mut s_lcb) = (start, start);
        let forces = |law: &mut dyn FnMut(f64) -> f64| -> Vec<f64> { path.iter().map(|&d| law(d)).collect() };
        let f_csb = forces(&mut |d| csb::normal_force(&p, kn, &mut s_csb, d, size).0);
        let f_lcb = forces(&mut |d| lcb::normal_force(&lcb_p, kn, &mut s_lcb, d, size).0);
        let f_lin = forces(&mut |d| linear::normal_force(kn, d));
        for (name, f) in [("csb", &f_csb), ("lcb", &f_lcb), ("linear", &f_lin)] {
            let (mut work, mut scale) = (0.0, 0.0);
            for i in 1..path.len() {
                let dd = path[i] - path[i - 1];
                work += 0.5 * (f[i] + f[i - 1]) * dd;
                scale += 0.5 * (f[i].abs() + f[i - 1].abs()) * dd.abs();
            }
            prop_assert!(work >= -1e-9 * scale - 1e-300,
                "{name}: the loop did {work} J of negative work (scale {scale})");
        }
    }
}

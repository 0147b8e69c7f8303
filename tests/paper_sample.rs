//! The paper's sample (spec Section 6): radius-expansion packing, porosity, ball count,
//! isotropy of contact normals, bonding, and seeded determinism; and the uniaxial test on it
//! (spec Section 7): a linear stage without yielded contacts, then a plateau; RSC ordering.
//!
//! The scale-3.0 sample (about 4,200 balls) is packed once and shared by the tests.

use std::path::Path;
use std::sync::OnceLock;

use bevy_ecs::prelude::*;
use csbdem::analysis::fabric::six_bin_histogram;
use csbdem::components::*;
use csbdem::runner::run_protocol;
use csbdem::sample::SampleState;
use csbdem::scenario::{self, Scenario, TableKind, build};
use csbdem::systems::output::recorders::Recorders;
use csbdem::systems::output::report::Report;
use csbdem::systems::packing::{PackSpec, expected_ball_count, porosity};

fn scenario_file(name: &str, overrides: &[&str]) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name);
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    scenario::load(&path, &o).expect("scenario loads").scenario
}

struct Packed {
    state: SampleState,
    report: Report,
    normals: Vec<[f64; 3]>,
    interior: Vec<[f64; 3]>,
}

/// pack_small.toml's pack and bond stages, once.
fn packed() -> &'static Packed {
    static PACKED: OnceLock<Packed> = OnceLock::new();
    PACKED.get_or_init(|| {
        let s = scenario_file("pack_small.toml", &[]);
        let mut sim = build::simulation(&s);
        let (_, failure) = run_protocol(&mut sim, &s, "pack_small.toml", true, |_, _| Ok(()));
        assert!(failure.is_none(), "{failure:?}");
        let normals = touching_normals(&mut sim.world, 0.0);
        let interior = touching_normals(&mut sim.world, 1.5e-3);
        Packed {
            state: SampleState::from_simulation(&mut sim),
            report: sim.world.resource::<Report>().clone(),
            normals,
            interior,
        }
    })
}

/// Normals of touching ball-ball contacts whose midpoint lies at least `margin` from every
/// face of the 10 mm box (walls order the balls next to them in layers).
fn touching_normals(world: &mut World, margin: f64) -> Vec<[f64; 3]> {
    let mut balls = world.query_filtered::<&Position, With<Ball>>();
    let pos: Vec<_> = balls.iter(world).map(|p| p.0).collect();
    let mut q = world.query::<(&ContactEnds, &ContactReading)>();
    q.iter(world)
        .filter(|(e, s)| !e.is_wall() && s.overlap >= 0.0)
        .filter(|(e, _)| {
            let m = 0.5 * (pos[e.a as usize] + pos[e.b as usize]);
            m.min_element() >= margin && m.max_element() <= 0.01 - margin
        })
        .map(|(e, _)| {
            (pos[e.b as usize] - pos[e.a as usize])
                .normalize()
                .to_array()
        })
        .collect()
}

#[test]
fn packing_reaches_porosity_count_equilibrium_and_isotropy() {
    let p = packed();
    let r = &p.report;
    let porosity = r.get("packing.porosity").unwrap();
    assert!((porosity - 0.32).abs() < 0.005, "porosity {porosity}");
    let n = p.state.ball_count() as f64;
    let expected = r.get("packing.expected_balls").unwrap();
    assert!(
        ((n - expected) / expected).abs() < 0.03,
        "{n} balls, expected {expected}"
    );
    let ratio = r.get("packing.unbalanced_force_ratio").unwrap();
    assert!(ratio < 1e-4, "unbalanced-force ratio {ratio}");
    assert!(
        r.get("bonding.bonds").unwrap() > 2.0 * n,
        "bonds {:?}",
        r.get("bonding.bonds")
    );
    let z = r.get("bonding.coordination_number").unwrap();
    assert!((4.0..12.0).contains(&z), "coordination {z}");
    // contact normals: each of the six equal-area bins within 15% of the mean
    let all = six_bin_histogram(p.normals.iter().copied());
    let bins = six_bin_histogram(p.interior.iter().copied());
    eprintln!(
        "six bins after packing: all {all:?}, interior {bins:?}; fabric tensor {:?}",
        csbdem::analysis::fabric::fabric_tensor(p.normals.iter().copied())
    );
    let mean = bins.iter().sum::<u64>() as f64 / 6.0;
    for (i, b) in bins.iter().enumerate() {
        assert!(
            ((*b as f64 - mean) / mean).abs() < 0.15,
            "bin {i}: {b} vs mean {mean}: {bins:?}"
        );
    }
}

#[test]
fn porosity_at_scale_two_and_counts_follow_the_radius_cube() {
    // porosity is fixed by the drawn radii once they have grown: generate and grow only
    let s = scenario_file(
        "pack_small.toml",
        &[
            "stage.pack.pack.scale=2.0",
            "stage.pack.until={ steps = 400 }",
            "stage.pack.pack.grow_steps=300",
        ],
    );
    let mut sim = build::simulation(&s);
    let (_, failure) = run_protocol(&mut sim, &s, "pack_small.toml", true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    let n = porosity(&mut sim.world, 1e-6);
    assert!((n - 0.32).abs() < 0.005, "porosity {n}");
    let balls = sim.ball_count() as f64;
    let spec = PackSpec {
        box_edge: 0.01,
        radius_min: 100e-6,
        radius_max: 125e-6,
        scale: 2.0,
        porosity: 0.32,
        insertion_fraction: 0.95,
        candidates: 8,
        grow_steps: 300,
        grow_increments: 20,
        density: 1.0,
    };
    let expected = expected_ball_count(&spec);
    assert!(
        ((balls - expected) / expected).abs() < 0.03,
        "{balls} vs {expected}"
    );
    // the spec's figures: 113,000 at scale 1.0 and 33,000 at 1.5
    let at = |scale: f64| expected_ball_count(&PackSpec { scale, ..spec });
    assert!(
        (at(1.0) - 113_000.0).abs() / 113_000.0 < 0.03,
        "{}",
        at(1.0)
    );
    assert!((at(1.5) - 33_000.0).abs() / 33_000.0 < 0.03, "{}", at(1.5));
}

#[test]
fn packing_is_seeded_and_thread_count_independent() {
    let run = |threads: usize, seed: u64| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let seed = format!("seed={seed}");
            let s = scenario_file(
                "pack_small.toml",
                &[
                    &seed,
                    "stage.pack.until={ steps = 1500 }",
                    "stage.pack.pack.grow_steps=1000",
                ],
            );
            let mut sim = build::simulation(&s);
            let (_, failure) = run_protocol(&mut sim, &s, "pack_small.toml", true, |_, _| Ok(()));
            assert!(failure.is_none());
            let st = SampleState::from_simulation(&mut sim);
            st.centres_and_radii()
                .iter()
                .map(|(p, r)| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits(), r.to_bits()])
                .collect::<Vec<_>>()
        })
    };
    let a = run(1, 5);
    let b = run(2, 5);
    let c = run(2, 6);
    assert_eq!(a, b, "same seed, 1 and 2 threads");
    assert_ne!(a, c, "another seed, another sample");
}

/// uniaxial_small.toml from the `release` stage on, started from the shared packed sample:
/// its curve, yielded contacts and report, and the inertial number the uniaxial figures give
/// when the scenario states no density, as one that starts from a sample file does.
fn uniaxial(overrides: &[&str]) -> (Vec<f64>, Vec<f64>, Vec<f64>, Report, Option<f64>) {
    let mut s = scenario_file("uniaxial_small.toml", overrides);
    let from = s.stages.iter().position(|st| st.name == "release").unwrap();
    let bond = s.stages[from - 1].contact.clone();
    s.stages.drain(0..from);
    let mut sim = build::simulation(&s);
    csbdem::sample::restore(&mut sim, &packed().state);
    // overrides of the bond stage's contact models apply to the restored sample too
    if let Some(c) = bond {
        let mut models = *sim
            .world
            .resource::<csbdem::systems::contact::model::ContactModels>();
        build::apply_contact_section(&c, &mut models);
        sim.world.insert_resource(models);
        sim.world
            .insert_resource(build::features(&models, s.motion.rotation));
        csbdem::systems::schedule_features(&mut sim);
    }
    // friction from the bond stage: the loading rotates the balls
    assert!(sim.has_plugin("rotation"));
    let (_, failure) = run_protocol(&mut sim, &s, "uniaxial_small.toml", true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    let t = sim.world.resource::<Recorders>().tables[&TableKind::StressStrain].clone();
    let report = sim.world.resource::<Report>().clone();
    let mut unstated = s.clone();
    unstated.bodies.density = None;
    sim.world
        .resource_mut::<Report>()
        .values
        .remove("inertial_number");
    build::analyse_uniaxial(&mut sim, &unstated);
    let from_masses = sim.world.resource::<Report>().get("inertial_number");
    (
        t.column("strain").unwrap(),
        t.column("stress_pa").unwrap(),
        t.column("yielded_contacts").unwrap(),
        report,
        from_masses,
    )
}

#[test]
fn uniaxial_has_a_linear_stage_without_yield_then_a_plateau() {
    let (strain, stress, yielded, report, from_masses) =
        uniaxial(&["stage.load.until.strain=0.14"]);
    let e = report.get("elastic_modulus_pa").expect("E measured");
    let ys = report.get("yield_strength_pa").expect("yield measured");
    let ye = report.get("yield_strain").unwrap();
    assert!(e > 3e7 && e < 3e8, "E {e}");
    assert!(ys > 1e6 && ys < 2e7, "yield {ys}");
    // the loading's inertial number, also when the density comes from the balls' masses (a
    // scenario started from a sample states none): the masses were made with that density
    let inertial = report.get("inertial_number").expect("inertial number");
    assert!(
        inertial > 0.0 && inertial < 1e-2,
        "inertial number {inertial}"
    );
    let from_masses = from_masses.expect("an inertial number without a stated density");
    assert!(
        ((from_masses - inertial) / inertial).abs() < 1e-12,
        "{from_masses} from the masses, {inertial} from the density"
    );
    // no yielded contacts in the linear stage: none while the stress is below half the
    // yield strength, and under 1% of the bonds up to the end of linearity
    let contacts = report
        .get("bonding.bonds")
        .unwrap_or(1.0)
        .max(packed().report.get("bonding.bonds").unwrap_or(1.0));
    let eol = report.get("end_of_linearity_strain").unwrap_or(ye);
    for i in 0..strain.len() {
        if stress[i] < 0.5 * ys {
            assert_eq!(
                yielded[i], 0.0,
                "yielded contacts at strain {} (stress {})",
                strain[i], stress[i]
            );
        }
        if strain[i] <= eol {
            assert!(
                yielded[i] <= 1e-2 * contacts,
                "{} yielded at strain {}",
                yielded[i],
                strain[i]
            );
        }
    }
    assert!(
        yielded.last().unwrap() > &100.0,
        "contacts yield after the linear stage"
    );
    // plateau: past yield the curve rises far slower than in the linear stage
    let at = |x: f64| {
        let i = strain.iter().position(|e| *e >= x).unwrap();
        stress[i]
    };
    let slope = (at(ye + 0.05) - at(ye + 0.01)) / 0.04;
    assert!(slope < 0.3 * e, "post-yield slope {slope} vs E {e}");
}

#[test]
fn rsc_orders_the_post_yield_slope() {
    let slope = |rsc: &str| {
        let over = format!("stage.bond.contact.ball_ball.rsc={rsc}");
        let (strain, stress, _, report, _) = uniaxial(&[&over, "stage.load.until.strain=0.13"]);
        let ye = report.get("yield_strain").unwrap_or(0.06);
        let at = |x: f64| stress[strain.iter().position(|e| *e >= x).unwrap()];
        (at(ye + 0.06) - at(ye + 0.01)) / 0.05
    };
    let s0 = slope("0.0");
    let s3 = slope("0.3");
    // the paper: the larger RSC, the steeper the post-yield curve (Fig. 15c)
    eprintln!("post-yield slope: RSC 0 {s0:.4e} Pa, RSC 0.3 {s3:.4e} Pa");
    assert!(s3 > s0, "post-yield slope RSC 0.3 {s3} > RSC 0 {s0}");
    assert!(s3 > 0.0, "RSC 0.3 hardens after yield: {s3}");
}

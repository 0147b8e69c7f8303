//! Sample files: a run continued from a saved file equals the uninterrupted run bit for
//! bit; damaged files are refused by name and reason; `x y z r` lists import and round-trip.

use std::path::{Path, PathBuf};
use std::time::Instant;

use bevy_ecs::prelude::*;
use glam::DVec3;

use csbdem::components::*;
use csbdem::resources::{Gravity, LocalDamping, ModelFeatures, SimClock, TimeStep, TimeStepRule};
use csbdem::sample::{self, SampleState};
use csbdem::systems::DemPlugins;
use csbdem::systems::broadphase::{ContactAdjacency, NeighborList};
use csbdem::systems::contact::model::{ContactModel, ContactModels, LinearParams};
use csbdem::systems::contact::stiffness::StiffnessRule;
use csbdem::systems::statistics::Measurements;
use csbdem::{BallSpec, Simulation, WallSpec};

/// A fresh folder for one test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("sample_files-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The plugins and resources of the test scene, no bodies (what a scenario build gives).
fn empty_scene() -> Simulation {
    let m = ContactModel::Linear(LinearParams {
        stiffness: StiffnessRule::Deformability {
            emod: 1e7,
            kratio: 2.0,
        },
        friction: 0.5,
    });
    let models = ContactModels {
        ball_ball: m,
        ball_wall: m,
        viscous: None,
    };
    let mut sim = Simulation::new();
    sim.world.insert_resource(TimeStep {
        dt: 0.0,
        rule: TimeStepRule::Auto { safety: 0.5 },
        critical: f64::INFINITY,
    });
    sim.world.insert_resource(ModelFeatures {
        shear: true,
        rotation: true,
    });
    sim.world
        .insert_resource(Gravity(DVec3::new(0.0, 0.0, -9.81)));
    sim.world.insert_resource(LocalDamping(0.3));
    sim.add_plugin(DemPlugins {
        models,
        skin: 1e-4,
        rotation: true,
        measure_every: 10,
    });
    sim
}

/// A jittered lattice of 343 balls in a box of six walls, to settle under gravity with
/// friction and rotation.
fn settling_box() -> Simulation {
    let mut sim = empty_scene();
    let n = 7;
    let r = 1.0e-3;
    let edge = n as f64 * 2.0 * r;
    for (i, (p, nrm)) in [
        (DVec3::ZERO, DVec3::X),
        (DVec3::splat(edge), -DVec3::X),
        (DVec3::ZERO, DVec3::Y),
        (DVec3::splat(edge), -DVec3::Y),
        (DVec3::ZERO, DVec3::Z),
        (DVec3::splat(edge), -DVec3::Z),
    ]
    .into_iter()
    .enumerate()
    {
        sim.spawn_wall(WallSpec {
            name: format!("w{i}"),
            plane: WallPlane {
                point: p,
                normal: nrm,
            },
            velocity: DVec3::ZERO,
        });
    }
    let mut seed = 12345u64;
    let mut rnd = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut balls = Vec::new();
    for iz in 0..n {
        for iy in 0..n {
            for ix in 0..n {
                let c = DVec3::new(ix as f64, iy as f64, iz as f64) * 2.0 * r + DVec3::splat(r);
                let jitter = DVec3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5) * 0.2 * r;
                balls.push(BallSpec {
                    position: c + jitter,
                    radius: r * (0.85 + 0.15 * rnd()),
                    density: 2500.0,
                    velocity: DVec3::ZERO,
                    motion: BallMotion::Free,
                });
            }
        }
    }
    sim.spawn_balls(balls);
    sim
}

fn bits(v: DVec3) -> [u64; 3] {
    [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()]
}

/// Id, position, velocity and angular velocity bits of one ball.
type BallBits = (u32, [u64; 3], [u64; 3], [u64; 3]);

/// Bits of everything that evolves: ball kinematics in row order, contact table in row
/// order, clock, time step, rebuild count, measurements.
#[derive(Debug, PartialEq)]
struct Fingerprint {
    balls: Vec<BallBits>,
    contacts: Vec<(ContactEnds, [u64; 7], u8, [u64; 3])>,
    step: u64,
    time: u64,
    dt: u64,
    rebuilds: u64,
    measurements: String,
}

fn fingerprint(sim: &mut Simulation) -> Fingerprint {
    let balls = sim
        .world
        .query::<(&BallId, &Position, &Velocity, &AngularVelocity)>()
        .iter(&sim.world)
        .map(|(id, p, v, w)| (id.0, bits(p.0), bits(v.0), bits(w.0)))
        .collect();
    let contacts = sim
        .world
        .query::<(
            &ContactEnds,
            &ContactStiffness,
            &ContactState,
            &ContactReading,
            &ShearForce,
        )>()
        .iter(&sim.world)
        .map(|(e, k, s, r, f)| {
            let numbers = [
                k.kn,
                k.ks,
                r.normal_force,
                s.plastic_overlap,
                s.yield_force,
                s.reference_overlap,
                r.overlap,
            ]
            .map(f64::to_bits);
            (*e, numbers, s.flags, bits(f.0))
        })
        .collect();
    let clock = *sim.world.resource::<SimClock>();
    Fingerprint {
        balls,
        contacts,
        step: clock.step,
        time: clock.time.to_bits(),
        dt: sim.world.resource::<TimeStep>().dt.to_bits(),
        rebuilds: sim.world.resource::<NeighborList>().rebuilds,
        measurements: format!("{:?}", sim.world.resource::<Measurements>()),
    }
}

#[test]
fn a_run_continued_from_a_sample_file_is_bit_identical() {
    let dir = scratch("continue");
    let file = dir.join("settling.csbs");
    let (n_steps, m_steps) = (300, 300);

    let mut original = settling_box();
    original.step_n(n_steps).unwrap();
    sample::save(&mut original, &file).unwrap();
    let saved_bytes = std::fs::read(&file).unwrap();
    let rebuilds_at_save = original.world.resource::<NeighborList>().rebuilds;
    let contacts_at_save = original.contact_count();
    assert!(contacts_at_save > 0, "the saved scene has contacts");
    original.step_n(m_steps).unwrap();
    let expected = fingerprint(&mut original);
    assert!(
        expected.rebuilds > rebuilds_at_save,
        "a neighbour-list rebuild happens after the save ({} at the save, {} at the end)",
        rebuilds_at_save,
        expected.rebuilds
    );
    assert!(
        expected.balls.iter().any(|b| b.3 != [0, 0, 0]),
        "the scene rotates balls"
    );

    let state = sample::load(&file).unwrap();
    assert_eq!(state.ball_count(), 343);
    assert_eq!(state.walls.len(), 6);
    assert_eq!(state.contacts.ends.len(), contacts_at_save);
    let mut resumed = empty_scene();
    sample::restore(&mut resumed, &state);
    assert_eq!(resumed.next_wall_id(), 6);
    {
        // the pool lists the contacts in row order and the adjacency covers every contact
        let rows: Vec<Entity> = resumed
            .world
            .query_filtered::<Entity, With<Contact>>()
            .iter(&resumed.world)
            .collect();
        assert_eq!(rows, resumed.world.resource::<NeighborList>().entities);
        let adj = resumed.world.resource::<ContactAdjacency>();
        assert_eq!(adj.offsets.len(), 344);
        let ball_ball = state.contacts.ends.iter().filter(|e| !e.is_wall()).count();
        assert_eq!(adj.entries.len(), 2 * ball_ball + (rows.len() - ball_ball));
    }
    // saving the restored simulation gives the same file: nothing was lost on the way
    let again = dir.join("again.csbs");
    sample::save(&mut resumed, &again).unwrap();
    assert_eq!(std::fs::read(&again).unwrap(), saved_bytes);

    resumed.step_n(m_steps).unwrap();
    let got = fingerprint(&mut resumed);
    assert_eq!(got.step, n_steps + m_steps);
    assert_eq!(got.balls.len(), expected.balls.len());
    assert_eq!(got.contacts.len(), expected.contacts.len());
    assert!(got.balls == expected.balls, "ball bits differ");
    assert!(got.contacts == expected.contacts, "contact bits differ");
    assert_eq!(got, expected);
}

/// Writes `bytes` as `name` in `dir` and returns the load error message.
fn load_error(dir: &Path, name: &str, bytes: &[u8]) -> String {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    match sample::load(&path) {
        Ok(_) => panic!("{name} was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn damaged_sample_files_are_refused_with_name_and_reason() {
    let dir = scratch("damaged");
    let mut sim = settling_box();
    sim.step_n(20).unwrap();
    let good = dir.join("good.csbs");
    sample::save(&mut sim, &good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    assert_eq!(&bytes[..8], b"CSBDEMS\0");
    assert!(sample::load(&good).is_ok());
    let header = sample::state::HEADER_LEN;

    let msg = load_error(&dir, "half.csbs", &bytes[..bytes.len() / 2]);
    assert!(
        msg.contains("half.csbs") && msg.contains("truncated"),
        "{msg}"
    );
    let msg = load_error(&dir, "header_only.csbs", &bytes[..10]);
    assert!(
        msg.contains("header_only.csbs") && msg.contains("truncated"),
        "{msg}"
    );

    let mut flipped = bytes.clone();
    let k = header + (bytes.len() - header) / 2;
    flipped[k] ^= 0x10;
    let msg = load_error(&dir, "flipped.csbs", &flipped);
    assert!(
        msg.contains("flipped.csbs") && msg.contains("checksum mismatch"),
        "{msg}"
    );

    let mut magic = bytes.clone();
    magic[..8].copy_from_slice(b"XYZRDATA");
    let msg = load_error(&dir, "magic.csbs", &magic);
    assert!(
        msg.contains("magic.csbs") && msg.contains("not a csbdem sample file"),
        "{msg}"
    );

    let mut version = bytes.clone();
    version[8..12].copy_from_slice(&2u32.to_le_bytes());
    let msg = load_error(&dir, "v2.csbs", &version);
    assert!(
        msg.contains("v2.csbs: format version 2, this build reads version 1"),
        "{msg}"
    );

    let mut longer = bytes.clone();
    longer.extend_from_slice(b"junk");
    let msg = load_error(&dir, "longer.csbs", &longer);
    assert!(
        msg.contains("longer.csbs") && msg.contains("4 unexpected bytes"),
        "{msg}"
    );

    let missing = dir.join("missing.csbs");
    let e = sample::load(&missing).unwrap_err();
    assert!(e.to_string().contains("missing.csbs"), "{e}");
    assert!(std::error::Error::source(&e).is_some());
}

fn packing_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/lammps_packing_33k.xyzr")
}

#[test]
fn the_lammps_packing_imports_and_round_trips_exactly() {
    let balls = sample::read_xyzr(&packing_path()).unwrap();
    assert_eq!(balls.len(), 33_000);
    // the bench README gives 150-180 um; the final growth step of the LAMMPS preparation
    // scaled them to 148.4-178.0 um
    for (i, (c, r)) in balls.iter().enumerate() {
        assert!((148e-6..=180e-6).contains(r), "ball {i}: radius {r}");
        assert!(
            c.cmpge(DVec3::ZERO).all() && c.cmple(DVec3::splat(0.01)).all(),
            "ball {i}: centre {c}"
        );
    }
    let dir = scratch("xyzr");
    let copy = dir.join("copy.xyzr");
    sample::write_xyzr(&copy, &balls, "round trip\nof the LAMMPS packing").unwrap();
    let text = std::fs::read_to_string(&copy).unwrap();
    assert!(text.starts_with("# round trip\n# of the LAMMPS packing\n"));
    let back = sample::read_xyzr(&copy).unwrap();
    assert_eq!(back.len(), balls.len());
    for (a, b) in balls.iter().zip(&back) {
        assert_eq!((bits(a.0), a.1.to_bits()), (bits(b.0), b.1.to_bits()));
    }
}

#[test]
fn bad_xyzr_lines_are_named_by_number() {
    let dir = scratch("bad_xyzr");
    let cases = [
        ("fields.xyzr", "1 2 3", "line 4: 3 fields, expected 4"),
        (
            "word.xyzr",
            "1 2 abc 0.1",
            "line 4: z = \"abc\" is not a number",
        ),
        (
            "radius.xyzr",
            "1 2 3 -0.1",
            "line 4: radius -0.1 is not positive",
        ),
        ("zero.xyzr", "1 2 3 0", "line 4: radius 0 is not positive"),
        (
            "nan.xyzr",
            "NaN 2 3 0.1",
            "line 4: x = \"NaN\" is not finite",
        ),
        (
            "inf.xyzr",
            "1 inf 3 0.1",
            "line 4: y = \"inf\" is not finite",
        ),
    ];
    for (name, bad, reason) in cases {
        let path = dir.join(name);
        std::fs::write(
            &path,
            format!("# comment\n0 0 0 1e-4\n\n{bad}\n1 1 1 1e-4\n"),
        )
        .unwrap();
        let e = sample::read_xyzr(&path).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains(name) && msg.contains(reason), "{msg}");
    }
    let ok = dir.join("ok.xyzr");
    std::fs::write(&ok, "  # indented comment\n\t1e-3\t2e-3  3e-3 1e-4  \n\n").unwrap();
    assert_eq!(
        sample::read_xyzr(&ok).unwrap(),
        vec![(DVec3::new(1e-3, 2e-3, 3e-3), 1e-4)]
    );
}

#[test]
fn the_33k_packing_saves_loads_and_restores() {
    let balls = sample::read_xyzr(&packing_path()).unwrap();
    let mut sim = empty_scene();
    sim.world.insert_resource(Gravity(DVec3::ZERO));
    let edge = 0.01;
    for (i, (p, nrm)) in [
        (DVec3::ZERO, DVec3::X),
        (DVec3::splat(edge), -DVec3::X),
        (DVec3::ZERO, DVec3::Y),
        (DVec3::splat(edge), -DVec3::Y),
        (DVec3::ZERO, DVec3::Z),
        (DVec3::splat(edge), -DVec3::Z),
    ]
    .into_iter()
    .enumerate()
    {
        sim.spawn_wall(WallSpec {
            name: format!("w{i}"),
            plane: WallPlane {
                point: p,
                normal: nrm,
            },
            velocity: DVec3::ZERO,
        });
    }
    sim.spawn_balls(balls.iter().map(|&(position, radius)| BallSpec {
        position,
        radius,
        density: 2500.0,
        velocity: DVec3::ZERO,
        motion: BallMotion::Free,
    }));
    sim.step_n(2).unwrap();
    let dir = scratch("packing");
    let file = dir.join("packing.csbs");
    let t0 = Instant::now();
    sample::save(&mut sim, &file).unwrap();
    let t_save = t0.elapsed();
    let size = std::fs::metadata(&file).unwrap().len();
    let t0 = Instant::now();
    let state = sample::load(&file).unwrap();
    let t_load = t0.elapsed();
    let mut resumed = empty_scene();
    let t0 = Instant::now();
    sample::restore(&mut resumed, &state);
    let t_restore = t0.elapsed();
    eprintln!(
        "33k packing: {} balls, {} contacts, file {size} bytes ({:.1} MB), save {:.1} ms, \
         load {:.1} ms, restore {:.1} ms",
        state.ball_count(),
        state.contacts.ends.len(),
        size as f64 / 1e6,
        t_save.as_secs_f64() * 1e3,
        t_load.as_secs_f64() * 1e3,
        t_restore.as_secs_f64() * 1e3
    );
    assert_eq!(state.ball_count(), 33_000);
    let read = state.centres_and_radii();
    assert_eq!(read.len(), balls.len());
    for ((c, r), (c0, r0)) in read.iter().zip(&balls) {
        assert_eq!(r, r0, "radii are kept");
        assert!(c.distance(*c0) < 1e-6, "two steps move balls little");
    }
    assert_eq!(SampleState::from_simulation(&mut resumed), state);
    sim.step_n(3).unwrap();
    resumed.step_n(3).unwrap();
    assert_eq!(fingerprint(&mut resumed), fingerprint(&mut sim));
}

/// The settling box after `steps` steps, saved as `settling.csbs` in a fresh folder `name`,
/// and a scenario `from_sample.toml` there that starts from it with `motion` (TOML text) and
/// one short stage.
fn sample_and_scenario(name: &str, steps: u64, motion: &str) -> (Simulation, PathBuf) {
    let dir = scratch(name);
    let mut original = settling_box();
    original.step_n(steps).unwrap();
    sample::save(&mut original, &dir.join("settling.csbs")).unwrap();
    let text = format!(
        "version = 1\n[bodies]\nsample = \"settling.csbs\"\n\
         [contact.ball_ball]\nmodel = \"linear\"\nkn = 1.0e4\n\
         [contact.ball_wall]\nmodel = \"linear\"\nkn = 1.0e4\n{motion}\
         [[stage]]\nname = \"go\"\nuntil = {{ steps = 10 }}\n"
    );
    let file = dir.join("from_sample.toml");
    std::fs::write(&file, text).unwrap();
    (original, file)
}

#[test]
fn a_scenario_started_from_a_sample_keeps_its_own_step_rule_and_damping() {
    let (original, file) = sample_and_scenario(
        "scenario_motion",
        50,
        "[motion]\nlocal_damping = 0.45\nsafety = 0.5\n",
    );
    let saved = *original.world.resource::<TimeStep>();
    let saved_damping = original.world.resource::<LocalDamping>().0;
    let loaded = csbdem::scenario::load(&file, &[]).unwrap();
    let sim = csbdem::scenario::build::simulation_for(&loaded).unwrap();
    assert_ne!(saved_damping, 0.45);
    assert_eq!(sim.world.resource::<LocalDamping>().0, 0.45);
    let ts = *sim.world.resource::<TimeStep>();
    assert_eq!(ts.rule, TimeStepRule::Auto { safety: 0.5 });
    assert!(saved.critical.is_finite());
    assert_eq!(ts.critical, saved.critical);
    assert_eq!(ts.dt, 0.5 * saved.critical);
}

/// A scenario started from a sample keeps the sample's Verlet skin unless it states one.
/// Before, it took the skin from the sample's grown radii, where the packing that saved it
/// had taken the radii it began with: the continuation listed other pairs, and the automatic
/// step that follows them took another path (E 103.66 against 103.72 MPa in a review's run).
#[test]
fn a_scenario_from_a_sample_keeps_its_skin_unless_it_states_one() {
    use csbdem::scenario::{self, build};
    use csbdem::systems::broadphase::NeighborSettings;
    let (mut original, file) = sample_and_scenario("skin", 20, "");
    let saved = original.world.resource::<NeighborSettings>().skin;
    let skin_of = |overrides: &[String]| {
        let loaded = scenario::load(&file, overrides).expect("the scenario is valid");
        let sim = build::simulation_for(&loaded).expect("built");
        sim.world.resource::<NeighborSettings>().skin
    };
    assert_eq!(skin_of(&[]).to_bits(), saved.to_bits(), "the sample's skin");
    // stated: that many mean radii of the sample's balls
    let radii: Vec<f64> = original
        .world
        .query::<&Radius>()
        .iter(&original.world)
        .map(|r| r.0)
        .collect();
    let mean = radii.iter().sum::<f64>() / radii.len() as f64;
    let stated = skin_of(&["motion.skin=0.3".to_string()]);
    assert!((stated - 0.3 * mean).abs() < 1e-12 * mean, "{stated}");
    assert!(
        (saved - 0.3 * mean).abs() > 0.1 * mean,
        "the scene's own skin ({saved}) is another"
    );
}

//! Hard cases for numerical stability (issue: speed against error, hard cases): each one
//! either runs sanely or is refused with a clear message.

use glam::DVec3;

use csbdem::components::*;
use csbdem::resources::{Gravity, LocalDamping, ModelFeatures, TimeStep, TimeStepRule};
use csbdem::systems::DemPlugins;
use csbdem::systems::contact::model::*;
use csbdem::systems::contact::stiffness::StiffnessRule;
use csbdem::systems::packing::box_walls;
use csbdem::{BallSpec, Simulation, WallSpec};

fn models(ball_ball: ContactModel, ball_wall: ContactModel) -> ContactModels {
    ContactModels {
        ball_ball,
        ball_wall,
        viscous: None,
    }
}

fn linear(kn: f64, kratio: f64, friction: f64) -> ContactModel {
    ContactModel::Linear(LinearParams {
        stiffness: StiffnessRule::Direct {
            kn,
            ks: kn / kratio,
        },
        friction,
    })
}

fn sim(models: ContactModels, rule: TimeStepRule, rotation: bool, skin: f64) -> Simulation {
    let mut sim = Simulation::new();
    sim.world.insert_resource(TimeStep {
        dt: match rule {
            TimeStepRule::Fixed(d) => d,
            TimeStepRule::Auto { .. } => 0.0,
        },
        rule,
        critical: f64::INFINITY,
    });
    sim.world.insert_resource(ModelFeatures {
        shear: models.needs_shear(),
        rotation,
    });
    sim.add_plugin(DemPlugins {
        models,
        skin,
        rotation,
        measure_every: 10,
    });
    sim
}

fn ball(p: DVec3, r: f64, v: DVec3) -> BallSpec {
    BallSpec {
        position: p,
        radius: r,
        density: 2500.0,
        velocity: v,
        motion: BallMotion::Free,
    }
}

fn all_finite(sim: &mut Simulation) -> bool {
    let mut q = sim
        .world
        .query::<(&Position, &Velocity, &AngularVelocity)>();
    q.iter(&sim.world)
        .all(|(p, v, w)| p.0.is_finite() && v.0.is_finite() && w.0.is_finite())
}

/// A small cloud of balls in a closed box.
fn cloud(sim: &mut Simulation, n: usize, r: f64, edge: f64, seed: u64) {
    for w in box_walls(edge) {
        sim.spawn_wall(w);
    }
    let mut rng = csbdem::rng::SimRng::seeded(seed);
    let balls: Vec<BallSpec> = (0..n)
        .map(|_| {
            let p = DVec3::new(
                rng.range(r, edge - r),
                rng.range(r, edge - r),
                rng.range(r, edge - r),
            );
            ball(p, r * rng.range(0.8, 1.0), DVec3::ZERO)
        })
        .collect();
    sim.spawn_balls(balls);
}

#[test]
fn a_fixed_step_above_critical_is_refused_with_the_critical_value() {
    let mut s = sim(
        models(linear(1e4, 2.0, 0.0), linear(1e4, 2.0, 0.0)),
        TimeStepRule::Fixed(1e-3),
        false,
        1e-4,
    );
    s.spawn_balls([
        ball(DVec3::ZERO, 1e-3, DVec3::ZERO),
        ball(DVec3::new(1.9e-3, 0.0, 0.0), 1e-3, DVec3::ZERO),
    ]);
    let err = s.step().expect_err("refused");
    assert!(err.message.contains("above the critical step"), "{err}");
    assert!(err.suggestion.contains("time_step <="), "{err}");
}

#[test]
fn ten_to_one_size_ratio_settles_without_blowing_up() {
    let mut s = sim(
        models(linear(1e4, 2.0, 0.3), linear(1e4, 2.0, 0.3)),
        TimeStepRule::Auto { safety: 0.8 },
        true,
        2e-4,
    );
    s.world
        .insert_resource(Gravity(DVec3::new(0.0, 0.0, -9.81)));
    s.world.insert_resource(LocalDamping(0.7));
    for w in box_walls(0.02) {
        s.spawn_wall(w);
    }
    let mut balls = vec![ball(DVec3::new(0.01, 0.01, 0.006), 5e-3, DVec3::ZERO)];
    for i in 0..200 {
        let (x, y, z) = ((i % 10) as f64, ((i / 10) % 10) as f64, (i / 100) as f64);
        balls.push(ball(
            DVec3::new(
                1.5e-3 + 1.8e-3 * x,
                1.5e-3 + 1.8e-3 * y,
                0.0135 + 1.6e-3 * z,
            ),
            5e-4,
            DVec3::ZERO,
        ));
    }
    s.spawn_balls(balls);
    s.step_n(4000).expect("stable");
    assert!(all_finite(&mut s));
    let mut q = s.world.query::<&Position>();
    assert!(
        q.iter(&s.world)
            .all(|p| p.0.min_element() > -1e-4 && p.0.max_element() < 0.0201)
    );
}

#[test]
fn stiffness_ratios_half_and_ten_are_stable() {
    for kratio in [0.5, 10.0] {
        let mut s = sim(
            models(linear(1e4, kratio, 0.5), linear(1e4, kratio, 0.5)),
            TimeStepRule::Auto { safety: 0.8 },
            true,
            2e-4,
        );
        s.world
            .insert_resource(Gravity(DVec3::new(0.0, 0.0, -9.81)));
        s.world.insert_resource(LocalDamping(0.3));
        cloud(&mut s, 300, 1e-3, 0.012, 3);
        s.step_n(3000)
            .unwrap_or_else(|d| panic!("kratio {kratio}: {d}"));
        assert!(all_finite(&mut s), "kratio {kratio}");
    }
}

fn csb(eps_y: f64, rsc: f64) -> ContactModel {
    ContactModel::CompressionSofteningBond(CsbParams {
        stiffness: StiffnessRule::Direct { kn: 1e4, ks: 5e3 },
        friction: 0.5,
        strength: BondStrength {
            tensile: 1e3,
            shear: 1e3,
            unit: StrengthUnit::Force,
        },
        yield_strain: eps_y,
        rsc,
    })
}

/// A bonded column of balls crushed by a fast platen: returns max |contact force| / F_y
/// bound checks and the final kinetic energy.
fn crush(eps_y: f64, rsc: f64, platen_speed: f64, steps: u64) -> Simulation {
    let mut s = sim(
        models(csb(eps_y, rsc), linear(1e4, 2.0, 0.5)),
        TimeStepRule::Auto { safety: 0.8 },
        true,
        2e-4,
    );
    s.world.insert_resource(LocalDamping(0.7));
    let r = 1e-3;
    let mut balls = Vec::new();
    for iz in 0..6 {
        for iy in 0..3 {
            for ix in 0..3 {
                balls.push(ball(
                    DVec3::new(
                        r + 2.0 * r * ix as f64,
                        r + 2.0 * r * iy as f64,
                        r + 2.0 * r * iz as f64,
                    ) * 0.999,
                    r,
                    DVec3::ZERO,
                ));
            }
        }
    }
    s.spawn_balls(balls);
    s.spawn_wall(WallSpec {
        name: "floor".into(),
        plane: WallPlane {
            point: DVec3::ZERO,
            normal: DVec3::Z,
        },
        velocity: DVec3::ZERO,
    });
    s.spawn_wall(WallSpec {
        name: "platen".into(),
        plane: WallPlane {
            point: DVec3::new(0.0, 0.0, 12.0 * r * 0.999),
            normal: -DVec3::Z,
        },
        velocity: DVec3::new(0.0, 0.0, -platen_speed),
    });
    s.step().unwrap();
    csbdem::systems::packing::bond_contacts(&mut s.world, 1e-5, false);
    s.step_n(steps)
        .unwrap_or_else(|d| panic!("eps_y {eps_y} rsc {rsc} v {platen_speed}: {d}"));
    assert!(all_finite(&mut s));
    s
}

#[test]
fn rsc_zero_and_one_and_a_tiny_yield_overlap_stay_finite_and_capped() {
    for (eps_y, rsc) in [(0.01, 0.0), (0.01, 1.0), (1e-7, 0.3)] {
        let mut s = crush(eps_y, rsc, 0.05, 1500);
        let mut q = s
            .world
            .query::<(&ContactEnds, &ContactState, &ContactReading)>();
        let mut yielded = 0;
        for (e, st, rd) in q.iter(&s.world) {
            if e.is_wall() || !st.has(flags::YIELDED) {
                continue;
            }
            yielded += 1;
            assert!(
                rd.normal_force <= rsc * st.yield_force * (1.0 + 1e-12) + 1e-15,
                "eps_y {eps_y} rsc {rsc}: force {} above the residual cap {}",
                rd.normal_force,
                rsc * st.yield_force
            );
        }
        assert!(
            yielded > 0,
            "eps_y {eps_y} rsc {rsc}: the platen crushes contacts"
        );
    }
}

#[test]
fn a_platen_that_hits_the_sample_dynamically_stays_finite_with_bounded_energy() {
    let mut s = crush(0.05, 0.1, 20.0, 400);
    let mut q = s.world.query::<(&Mass, &Velocity)>();
    let ke: f64 = q
        .iter(&s.world)
        .map(|(m, v)| 0.5 * m.0 * v.0.length_squared())
        .sum();
    let m_total: f64 = s.world.query::<&Mass>().iter(&s.world).map(|m| m.0).sum();
    // the balls cannot move much faster than the platen pushes them
    assert!(
        ke < 0.5 * m_total * (3.0 * 20.0_f64).powi(2),
        "kinetic energy {ke}"
    );
}

fn fire_at_wall(safety: f64) -> (f64, f64) {
    let mut s = sim(
        models(linear(1e4, 2.0, 0.0), linear(1e4, 2.0, 0.0)),
        TimeStepRule::Auto { safety },
        false,
        2e-4,
    );
    s.spawn_wall(WallSpec {
        name: "floor".into(),
        plane: WallPlane {
            point: DVec3::ZERO,
            normal: DVec3::Z,
        },
        velocity: DVec3::ZERO,
    });
    s.spawn_balls([ball(
        DVec3::new(0.0, 0.0, 0.01),
        1e-3,
        DVec3::new(0.0, 0.0, -50.0),
    )]);
    let dt = 1e-6;
    let steps = (0.0005 / dt) as u64;
    for _ in 0..steps {
        s.step().expect("stable");
    }
    let mut q = s.world.query::<(&Position, &Velocity)>();
    let (p, v) = q.single(&s.world).unwrap();
    (p.0.z, v.0.z)
}

#[test]
fn a_fast_ball_does_not_tunnel_through_a_wall() {
    // 50 m/s: the ball crosses the skin in a fraction of a step
    for safety in [0.8, 0.1] {
        let (z, vz) = fire_at_wall(safety);
        assert!(
            z > 0.0,
            "safety {safety}: the ball stays above the wall: z = {z}"
        );
        assert!(vz > 0.0, "safety {safety}: it bounces back: vz = {vz}");
        assert!(
            vz < 1.2 * 50.0,
            "safety {safety}: energy stays bounded: vz = {vz}"
        );
        if safety <= 0.1 {
            // resolved with enough steps per contact, the bounce is elastic
            assert!((vz / 50.0 - 1.0).abs() < 0.01, "restitution {}", vz / 50.0);
        }
    }
}

#[test]
fn a_single_ball_and_an_empty_scene_just_run() {
    let mut s = sim(
        models(linear(1e4, 2.0, 0.0), linear(1e4, 2.0, 0.0)),
        TimeStepRule::Auto { safety: 0.8 },
        false,
        1e-4,
    );
    s.spawn_balls([ball(DVec3::ZERO, 1e-3, DVec3::new(0.1, 0.0, 0.0))]);
    s.step_n(100).expect("single ball");
    let mut q = s.world.query::<&Position>();
    let x = q.single(&s.world).unwrap().0.x;
    assert!(x > 0.0 && x.is_finite());
    let mut empty = sim(
        models(linear(1e4, 2.0, 0.0), linear(1e4, 2.0, 0.0)),
        TimeStepRule::Fixed(1e-6),
        false,
        1e-4,
    );
    empty.step_n(100).expect("empty scene");
    assert_eq!(empty.steps(), 100);
}

#[test]
fn a_million_steps_of_a_bonded_two_ball_oscillator_keep_their_energy() {
    let bond = ContactModel::LinearContactBond(LinearContactBondParams {
        stiffness: StiffnessRule::Direct { kn: 1e4, ks: 5e3 },
        friction: 0.0,
        strength: BondStrength {
            tensile: 1e9,
            shear: 1e9,
            unit: StrengthUnit::Force,
        },
    });
    let mut s = sim(
        models(bond, bond),
        TimeStepRule::Auto { safety: 0.5 },
        false,
        1e-4,
    );
    let r = 1e-3;
    s.spawn_balls([
        ball(DVec3::ZERO, r, DVec3::new(-0.01, 0.0, 0.0)),
        ball(DVec3::new(2.0 * r, 0.0, 0.0), r, DVec3::new(0.01, 0.0, 0.0)),
    ]);
    s.step().unwrap();
    csbdem::systems::packing::bond_contacts(&mut s.world, 1e-6, false);
    let energy = |s: &mut Simulation| {
        let mut q = s.world.query::<(&Mass, &Velocity)>();
        let ke: f64 = q
            .iter(&s.world)
            .map(|(m, v)| 0.5 * m.0 * v.0.length_squared())
            .sum();
        ke + csbdem::systems::watchdog::elastic_energy(&mut s.world)
    };
    // leapfrog energy oscillates within a band; sample it over a period early and late
    let band = |s: &mut Simulation| {
        let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
        for _ in 0..2000 {
            s.step().unwrap();
            let e = energy(s);
            lo = lo.min(e);
            hi = hi.max(e);
        }
        (lo, hi)
    };
    let (lo0, hi0) = band(&mut s);
    s.step_n(1_000_000).unwrap();
    let (lo1, hi1) = band(&mut s);
    let mid0 = 0.5 * (lo0 + hi0);
    let mid1 = 0.5 * (lo1 + hi1);
    assert!(
        ((mid1 - mid0) / mid0).abs() < 1e-6,
        "energy drift: {mid0} -> {mid1}"
    );
    assert!(
        (hi1 - lo1) <= (hi0 - lo0) * 1.01 + 1e-18,
        "the oscillation band does not widen"
    );
}

#[test]
fn the_watchdog_stops_energy_growth_without_work_input() {
    // a fixed step just below the two-ball critical value from a bad (too small) estimate of
    // the stiffness: the real contact is 100x stiffer than the scene's model says at listing
    let mut s = sim(
        models(linear(1e4, 2.0, 0.0), linear(1e4, 2.0, 0.0)),
        TimeStepRule::Auto { safety: 0.8 },
        false,
        1e-4,
    );
    s.spawn_balls([
        ball(DVec3::ZERO, 1e-3, DVec3::new(0.05, 0.0, 0.0)),
        ball(
            DVec3::new(2.05e-3, 0.0, 0.0),
            1e-3,
            DVec3::new(-0.05, 0.0, 0.0),
        ),
    ]);
    s.step().unwrap();
    // make the contact far stiffer than the time step was chosen for
    let mut q = s.world.query::<&mut ContactStiffness>();
    for mut k in q.iter_mut(&mut s.world) {
        k.kn *= 1e4;
    }
    let err = s.step_n(20_000).expect_err("the watchdog stops it");
    assert!(
        err.message.contains("energy grew") || err.message.contains("non-finite"),
        "{err}"
    );
    assert!(err.suggestion.contains("time step"), "{err}");
}

#[test]
fn a_non_finite_ball_stops_the_run_naming_the_first_one() {
    // 1,500 balls far apart (three integration tasks), three of them with an infinite
    // velocity, two in one task: the run stops at once and names the first in row order
    let mut s = sim(
        models(linear(1e4, 2.0, 0.0), linear(1e4, 2.0, 0.0)),
        TimeStepRule::Fixed(1e-7),
        false,
        1e-4,
    );
    s.spawn_balls(
        (0..1500).map(|i| ball(DVec3::new(i as f64 * 3e-3, 0.0, 0.0), 1e-3, DVec3::ZERO)),
    );
    s.step().expect("a quiet first step");
    let ids: Vec<u32> = {
        let mut q = s.world.query::<(&BallId, &mut Velocity)>();
        let mut ids = Vec::new();
        for (row, (id, mut v)) in q.iter_mut(&mut s.world).enumerate() {
            if [600, 900, 1100].contains(&row) {
                v.0 = DVec3::new(f64::INFINITY, 0.0, 0.0);
                ids.push(id.0);
            }
        }
        ids
    };
    assert_eq!(ids.len(), 3);
    let err = s.step().expect_err("a non-finite velocity stops the run");
    assert!(err.message.contains("non-finite"), "{err}");
    assert!(
        err.message.contains(&format!("ball {} ", ids[0])),
        "names ball {} (row 600): {err}",
        ids[0]
    );
    assert!(err.suggestion.contains("time step"), "{err}");
}

/// A ball pressed between two walls by critically damped contacts (viscous ratio 1), from
/// a scenario with `extra` motion keys, 400 steps.
fn damped_box(extra: &str) -> (Simulation, Option<String>) {
    let text = format!(
        r#"version = 1
[bodies]
density = 1000.0
balls = [{{ position = [0, 0, 0.46], radius = 0.5 }}]
walls = [{{ name = "floor", point = [0, 0, 0], normal = [0, 0, 1] }}, {{ name = "top", point = [0, 0, 0.95], normal = [0, 0, -1] }}]
[contact.ball_ball]
model = "linear"
kn = 1000.0
[contact.ball_wall]
model = "linear"
kn = 1000.0
[contact.viscous]
normal = 1.0
[motion]
rotation = "off"
{extra}
[[stage]]
name = "settle"
until = {{ steps = 400 }}
"#
    );
    run_toml(&text)
}

/// Runs a scenario's text; the failure's message, if it stopped.
fn run_toml(text: &str) -> (Simulation, Option<String>) {
    let s = csbdem::scenario::parse(text, "hard_case.toml", &[]).expect("valid");
    let mut sim = csbdem::scenario::build::simulation(&s);
    let (_, failure) =
        csbdem::runner::run_protocol(&mut sim, &s, "hard_case.toml", true, |_, _| Ok(()));
    (sim, failure.map(|e| e.to_string()))
}

/// One free ball (at `x2`, 0.7071, 0; radius `r2`, velocity `v`) beside a fixed one of radius 1 at the origin and a wall moving
/// at `wall_v`, energy recorded every step for 100 steps; `motion` is appended to `[motion]`.
fn lone_ball(x2: f64, r2: f64, v: f64, wall_v: f64, motion: &str) -> (Simulation, Option<String>) {
    run_toml(&format!(
        r#"version = 1
[bodies]
density = 1000.0
balls = [{{ position = [0, 0, 0], radius = 1.0, motion = "prescribed" }}, {{ position = [{x2:e}, 0.7071, 0], radius = {r2:e}, velocity = [{v:e}, 0, 0] }}]
walls = [{{ name = "top", point = [0, 0, 5], normal = [0, 0, -1], velocity = [0, 0, {wall_v:e}] }}]
[contact.ball_ball]
model = "linear"
kn = 1000.0
ks = 500.0
friction = 0.5
[contact.ball_wall]
model = "linear"
kn = 1000.0
[motion]
rotation = "on"
{motion}
[[stage]]
name = "go"
record = [{{ table = "energy", every = 1 }}]
until = {{ steps = 100 }}
"#
    ))
}

/// What no step can integrate stops with a diagnosis that names it, before a number that is
/// not finite reaches a table: a ball too small for its stiffness (its moment of inertia
/// underflows to 0, so the critical step was 0 and the spin NaN, blamed on another ball), a
/// wall moved to infinity (blamed on a ball), and a kinetic energy that overflows while the
/// velocities stay finite (written as `inf`).
#[test]
fn what_cannot_be_integrated_is_named_before_it_reaches_a_table() {
    let (_, failure) = lone_ball(std::f64::consts::FRAC_1_SQRT_2, 1e-80, 1.0, 0.0, "");
    let msg = failure.expect("a ball of radius 1e-80 is refused");
    assert!(msg.contains("the critical time step is 0.000e0 s"), "{msg}");
    // moving away from the balls, so that only its position goes out of range
    let (_, failure) = lone_ball(10.0, 0.1, 0.0, 1.7e308, "time_step = 0.02");
    let msg = failure.expect("the wall stops the run");
    assert!(
        msg.contains("wall `top` has a non-finite position"),
        "{msg}"
    );
    // apart from the other ball: nothing but the energy is out of range
    let (sim, failure) = lone_ball(10.0, 0.1, 1e200, 0.0, "time_step = 1e-3");
    let msg = failure.expect("the energy stops the run");
    assert!(
        msg.contains("the energy is not finite (kinetic_energy = inf)"),
        "{msg}"
    );
    let tables = &sim
        .world
        .resource::<csbdem::systems::output::recorders::Recorders>()
        .tables;
    assert!(
        tables
            .values()
            .all(|t| t.rows.iter().flatten().all(|v| v.is_finite())),
        "no row that is not finite"
    );
}

/// Dashpots lower the stable step of the central-difference scheme (by `sqrt(1 + z^2) - z`
/// at damping ratio `z`). The undamped estimate `sqrt(m / k)` was above it here: at
/// safety 1 the energy grew from 1 J to 8e40 J in 100 steps, and a fixed step of 0.51 s,
/// under the old critical 0.5117 s, was accepted and gained energy with nothing driving it.
#[test]
fn dashpots_shrink_the_critical_step_so_a_damped_scene_settles() {
    let (mut sim, failure) = damped_box("safety = 1.0");
    assert!(failure.is_none(), "{failure:?}");
    let critical = sim.world.resource::<TimeStep>().critical;
    // undamped sqrt(523.6 / 2000) = 0.5117 s; the bound of the ratio is sqrt(2), factor 0.318
    assert!(critical < 0.17 && critical > 0.15, "critical {critical}");
    let m = csbdem::systems::statistics::measure(&mut sim.world);
    assert!(all_finite(&mut sim));
    assert!(m.kinetic_energy < 1e-9, "settled: {} J", m.kinetic_energy);
    let (_, failure) = damped_box("time_step = 0.51");
    let msg = failure.expect("refused");
    assert!(msg.contains("above the critical step"), "{msg}");
}

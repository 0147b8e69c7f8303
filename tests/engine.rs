//! Engine checks through the headless API: a test builds a world by hand, adds plugins,
//! steps it and reads components.

use bevy_ecs::prelude::*;
use glam::DVec3;

use csbdem::components::*;
use csbdem::resources::{Gravity, LocalDamping, ModelFeatures, TimeStep, TimeStepRule};
use csbdem::systems::DemPlugins;
use csbdem::systems::accumulate::{ForcesScattered, accumulate_forces};
use csbdem::systems::broadphase::{
    ContactAdjacency, NeighborList, NeighborSettings, check_displacements,
};
use csbdem::systems::contact::model::{ContactModel, ContactModels, LinearParams};
use csbdem::systems::contact::stiffness::StiffnessRule;
use csbdem::systems::step_timing::{RunTiming, StepTiming, StepTimingPlugin};
use csbdem::{BallSpec, Plugin, Simulation, StepSystems, WallSpec};

fn linear(stiffness: StiffnessRule, friction: f64) -> ContactModels {
    let m = ContactModel::Linear(LinearParams {
        stiffness,
        friction,
    });
    ContactModels {
        ball_ball: m,
        ball_wall: m,
        viscous: None,
    }
}

fn floor() -> WallSpec {
    WallSpec {
        name: "floor".into(),
        plane: WallPlane {
            point: DVec3::ZERO,
            normal: DVec3::Z,
        },
        velocity: DVec3::ZERO,
    }
}

fn ball(position: DVec3, radius: f64) -> BallSpec {
    BallSpec {
        position,
        radius,
        density: 2500.0,
        velocity: DVec3::ZERO,
        motion: BallMotion::Free,
    }
}

fn sim_with(models: ContactModels, rotation: bool, dt: TimeStepRule) -> Simulation {
    let mut sim = Simulation::new();
    sim.world.insert_resource(TimeStep {
        dt: match dt {
            TimeStepRule::Fixed(d) => d,
            _ => 0.0,
        },
        rule: dt,
        critical: f64::INFINITY,
    });
    sim.world.insert_resource(ModelFeatures {
        shear: models.needs_shear(),
        rotation,
    });
    sim.add_plugin(DemPlugins {
        models,
        skin: 1e-4,
        rotation,
        measure_every: 10,
    });
    sim
}

/// Frictionless, rotation-free soft linear contacts (kn = ks = 1e4 N/m) at a 1 us step: a
/// scene for what the engine does around the law, not for the law.
fn soft_scene() -> Simulation {
    sim_with(
        linear(StiffnessRule::Direct { kn: 1e4, ks: 1e4 }, 0.0),
        false,
        TimeStepRule::Fixed(1e-6),
    )
}

#[test]
fn local_damping_shrinks_each_half_cycle_by_the_theoretical_factor() {
    let kn = 1.0e3;
    let alpha = 0.3;
    let r: f64 = 1.0e-3;
    let m = 2500.0 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    let g = 9.81;
    let delta0 = m * g / kn; // equilibrium overlap on the floor
    let period = 2.0 * std::f64::consts::PI * (m / kn).sqrt();
    let mut sim = sim_with(
        linear(StiffnessRule::Direct { kn, ks: kn }, 0.0),
        false,
        TimeStepRule::Fixed(period / 4000.0),
    );
    sim.world.insert_resource(Gravity(DVec3::new(0.0, 0.0, -g)));
    sim.world.insert_resource(LocalDamping(alpha));
    sim.spawn_wall(floor());
    // start 0.5 delta0 above equilibrium (still pressed, so the spring never lets go)
    sim.spawn_balls([ball(DVec3::new(0.0, 0.0, r - 0.5 * delta0), r)]);
    let mut z = Vec::new();
    for _ in 0..12000 {
        sim.step().unwrap();
        let mut q = sim.world.query::<&Position>();
        z.push(q.single(&sim.world).unwrap().0.z);
    }
    let eq = r - delta0;
    let extremes: Vec<f64> = (1..z.len() - 1)
        .filter(|&i| (z[i] - z[i - 1]) * (z[i + 1] - z[i]) < 0.0)
        .map(|i| (z[i] - eq).abs())
        .collect();
    assert!(extremes.len() >= 4, "found {} extremes", extremes.len());
    let expected = ((1.0 - alpha) / (1.0 + alpha)).sqrt();
    for w in extremes.windows(2).take(4) {
        let ratio = w[1] / w[0];
        assert!(
            (ratio - expected).abs() < 0.005 * expected,
            "half-cycle amplitude ratio {ratio}, theory {expected}"
        );
    }
}

#[test]
fn broadphase_contacts_get_deformability_stiffness() {
    let emod = 1.2e8;
    let mut sim = sim_with(
        linear(StiffnessRule::Deformability { emod, kratio: 2.0 }, 0.0),
        false,
        TimeStepRule::Auto { safety: 0.5 },
    );
    sim.spawn_wall(floor());
    let (r1, r2) = (1.0e-4, 1.5e-4);
    sim.spawn_balls([
        ball(DVec3::new(0.0, 0.0, r1), r1),
        ball(DVec3::new(0.0, 0.0, 2.0 * r1 + r2), r2),
    ]);
    sim.step().unwrap();
    let mut q = sim.world.query::<(&ContactEnds, &ContactStiffness)>();
    let mut seen = 0;
    for (e, s) in q.iter(&sim.world) {
        let pi = std::f64::consts::PI;
        let expected = if e.is_wall() {
            pi * r1 * emod
        } else {
            pi * r1 * r1 * emod / (r1 + r2)
        };
        assert!(
            (s.kn - expected).abs() < 1e-12 * expected,
            "{e:?}: {} vs {expected}",
            s.kn
        );
        assert!((s.ks - expected / 2.0).abs() < 1e-12 * expected);
        seen += 1;
    }
    assert_eq!(
        seen, 2,
        "one ball-ball and one ball-wall contact (the upper ball is beyond reach of the floor)"
    );
}

/// A jittered lattice of balls in a box of six walls, settling under gravity with friction.
fn settling_box(threads: usize) -> Vec<(u32, [u64; 3], [u64; 3])> {
    settling_box_with(threads, false, true)
}

/// The settling box, with the step-set probes of `StepTimingPlugin` when `timed`. Unless
/// `kernel_adds`, the world has no `ForcesScattered`, so the force kernel only computes the
/// rows and accumulation makes its own pass over each run. With it, the kernel's tasks add
/// the rows, one run per thread, and the runs after the first have heads to gather (checked).
fn settling_box_with(
    threads: usize,
    timed: bool,
    kernel_adds: bool,
) -> Vec<(u32, [u64; 3], [u64; 3])> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut sim = sim_with(
            linear(
                StiffnessRule::Deformability {
                    emod: 1e7,
                    kratio: 2.0,
                },
                0.5,
            ),
            true,
            TimeStepRule::Auto { safety: 0.5 },
        );
        sim.world
            .insert_resource(Gravity(DVec3::new(0.0, 0.0, -9.81)));
        sim.world.insert_resource(LocalDamping(0.3));
        let n = 12;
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
                    balls.push(ball(c + jitter, r * (0.85 + 0.15 * rnd())));
                }
            }
        }
        sim.spawn_balls(balls);
        if timed {
            sim.add_plugin(StepTimingPlugin);
        }
        if !kernel_adds {
            sim.world.remove_resource::<ForcesScattered>();
        }
        sim.world.init_resource::<KernelAdds>();
        sim.add_systems(
            StepSystems::Accumulate,
            count_kernel_adds.before(accumulate_forces),
        );
        sim.step_n(600).unwrap();
        let adds = sim.world.resource::<KernelAdds>().0;
        assert_eq!(
            adds,
            if kernel_adds { 600 } else { 0 },
            "steps the kernel added"
        );
        let runs = &sim.world.resource::<ContactAdjacency>().runs;
        assert_eq!(runs.len(), threads, "one run of balls a thread");
        assert!(
            runs.iter().skip(1).all(|r| r.interior > r.balls_start),
            "runs after the first have heads: {runs:?}"
        );
        if timed {
            assert_eq!(sim.world.resource::<StepTiming>().steps, 600);
            // the kernel times each run's task, one a thread, when it adds the rows
            let runs = sim.world.resource::<RunTiming>().totals();
            if kernel_adds {
                assert_eq!(runs.busy.len(), threads, "{runs:?}");
                assert!(runs.busy.iter().all(|&s| s > 0.0), "{runs:?}");
                // in each step one run ends last and waits for none
                assert_eq!(runs.waited.len(), threads, "{runs:?}");
                let waited: f64 = runs.waited.iter().sum();
                let busy: f64 = runs.busy.iter().sum();
                assert!(waited < busy, "{runs:?}");
            } else {
                assert!(runs.busy.is_empty() && runs.waited.is_empty(), "{runs:?}");
            }
        }
        let mut q = sim.world.query::<(&BallId, &Position, &AngularVelocity)>();
        let mut out: Vec<_> = q
            .iter(&sim.world)
            .map(|(id, p, w)| {
                (
                    id.0,
                    [p.0.x.to_bits(), p.0.y.to_bits(), p.0.z.to_bits()],
                    [w.0.x.to_bits(), w.0.y.to_bits(), w.0.z.to_bits()],
                )
            })
            .collect();
        out.sort();
        out
    })
}

/// Steps in which the force kernel added the rows onto the balls.
#[derive(Resource, Default)]
struct KernelAdds(u64);

/// Counts the steps whose kernel set `ForcesScattered`, before accumulation takes it.
fn count_kernel_adds(flag: Option<Res<ForcesScattered>>, mut adds: ResMut<KernelAdds>) {
    if flag.is_some_and(|f| f.0) {
        adds.0 += 1;
    }
}

#[test]
fn same_bits_on_repeat_and_on_one_or_two_threads() {
    let a = settling_box(1);
    let b = settling_box(2);
    let c = settling_box(2);
    assert_eq!(a.len(), 1728);
    assert!(
        a.iter().any(|x| x.2 != [0, 0, 0]),
        "the scene rotates balls"
    );
    assert_eq!(b, c, "two runs on two threads");
    assert_eq!(a, b, "one thread against two");
    assert_eq!(a, settling_box(3), "one thread against three runs");
    assert_eq!(
        a,
        settling_box_with(2, false, false),
        "the kernel's pass against accumulation's"
    );
}

/// A plugin from outside the crate: the largest speed, measured every step.
#[derive(Resource, Default)]
struct MaxSpeed(f64);

struct MaxSpeedPlugin;

fn measure_max_speed(balls: Query<&Velocity, With<Ball>>, mut out: ResMut<MaxSpeed>) {
    out.0 = balls.iter().map(|v| v.0.length()).fold(0.0, f64::max);
}

impl Plugin for MaxSpeedPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.init_resource::<MaxSpeed>();
        sim.add_systems(StepSystems::Statistics, measure_max_speed);
    }
    fn name(&self) -> &'static str {
        "max_speed"
    }
}

/// The scene of `scenarios/two_ball_elastic.toml` with extra plugins, at its first stage.
fn two_ball_scene(add_plugins: impl FnOnce(&mut Simulation)) -> Simulation {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/two_ball_elastic.toml");
    let loaded = csbdem::scenario::load(&path, &[]).unwrap();
    let mut sim = csbdem::scenario::build::simulation(&loaded.scenario);
    add_plugins(&mut sim);
    csbdem::scenario::build::apply_stage_start(&mut sim, &loaded.scenario, 0).unwrap();
    sim
}

#[test]
fn a_custom_statistic_plugin_runs_in_a_scenario_scene() {
    let mut sim = two_ball_scene(|sim| {
        sim.add_plugin(MaxSpeedPlugin);
    });
    sim.step_n(10).unwrap();
    let v = sim.world.resource::<MaxSpeed>().0;
    assert!(
        (v - 0.1).abs() < 1e-12,
        "before the collision both balls move at 0.1 m/s: {v}"
    );
    assert!(sim.has_plugin("max_speed"));
}

#[test]
fn step_timing_keeps_the_bits() {
    assert_eq!(settling_box_with(2, true, true), settling_box(2));
    assert_eq!(settling_box_with(2, true, false), settling_box(2));
}

/// A plugin that spends 20 ms in the `Loading` set of every step: long beside any pause of a
/// busy machine, so that the other sets' time stays below it.
struct SlowLoadingPlugin;

impl Plugin for SlowLoadingPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.add_systems(StepSystems::Loading, || {
            std::thread::sleep(std::time::Duration::from_millis(20))
        });
    }
    fn name(&self) -> &'static str {
        "slow_loading"
    }
}

#[test]
fn step_timing_charges_each_set_its_own_time() {
    let mut sim = two_ball_scene(|sim| {
        sim.add_plugin(SlowLoadingPlugin)
            .add_plugin(StepTimingPlugin);
    });
    let start = std::time::Instant::now();
    sim.step_n(5).unwrap();
    let elapsed = start.elapsed().as_secs_f64();
    let t = sim.world.resource::<StepTiming>().clone();
    assert_eq!(t.steps, 5);
    let loading = StepSystems::ORDER
        .iter()
        .position(|s| *s == StepSystems::Loading)
        .unwrap();
    let others: f64 = (t.seconds.iter().sum::<f64>()) - t.seconds[loading];
    assert!(
        t.seconds[loading] >= 0.100,
        "5 sleeps of 20 ms: {:?}",
        t.seconds
    );
    assert!(
        others < t.seconds[loading],
        "two balls cost less: {:?}",
        t.seconds
    );
    assert!(
        t.seconds.iter().sum::<f64>() <= elapsed,
        "{:?} > {elapsed}",
        t.seconds
    );
    let per = t.ns_per_ball_step(2);
    assert_eq!(per.len(), StepSystems::ORDER.len());
    assert_eq!(per[loading].0, "loading");
    assert!((per[loading].1 - t.seconds[loading] * 1e9 / 10.0).abs() < 1e-6 * per[loading].1);
    sim.world.resource_mut::<StepTiming>().reset();
    assert!(
        sim.world
            .resource::<StepTiming>()
            .ns_per_ball_step(2)
            .is_empty()
    );
    sim.step_n(1).unwrap();
    assert_eq!(sim.world.resource::<StepTiming>().steps, 1);
}

/// Rebuilds after each step, displacement passes and the balls' final bits of a lattice of
/// balls falling onto a floor; with `pass_every_step` the travel bound is forgotten before
/// each check, so the check reads every ball every step, as it did before it had the bound.
fn falling_lattice(pass_every_step: bool) -> (Vec<u64>, u64, Vec<[u64; 3]>) {
    fn forget_travel(mut list: ResMut<NeighborList>) {
        list.travel = None;
    }
    let mut sim = sim_with(
        linear(StiffnessRule::Direct { kn: 1e4, ks: 0.0 }, 0.0),
        false,
        TimeStepRule::Fixed(2e-6),
    );
    sim.world
        .insert_resource(Gravity(DVec3::new(0.0, 0.0, -9.81)));
    sim.spawn_wall(floor());
    let r = 1.0e-3;
    let mut balls = Vec::new();
    for iz in 0..6 {
        for iy in 0..5 {
            for ix in 0..5 {
                let c = DVec3::new(ix as f64, iy as f64, iz as f64) * 2.2 * r;
                // each layer a little apart and shifted, so that layers land on each other
                let shift = DVec3::new(0.3 * r * (iz % 2) as f64, 0.0, r + 0.5 * r * iz as f64);
                balls.push(ball(c + shift, r));
            }
        }
    }
    sim.spawn_balls(balls);
    if pass_every_step {
        sim.add_systems(
            StepSystems::BroadPhase,
            forget_travel.before(check_displacements),
        );
    }
    let mut history = Vec::new();
    for _ in 0..3000 {
        sim.step().unwrap();
        history.push(sim.world.resource::<NeighborList>().rebuilds);
    }
    let passes = sim.world.resource::<NeighborList>().displacement_passes;
    let mut q = sim.world.query::<(&BallId, &Position)>();
    let mut bits: Vec<_> = q
        .iter(&sim.world)
        .map(|(id, p)| (id.0, p.0.to_array().map(f64::to_bits)))
        .collect();
    bits.sort();
    (history, passes, bits.into_iter().map(|(_, b)| b).collect())
}

/// The check skips its pass over the balls while their travel is well inside the skin, and
/// asks for the rebuilds on the same steps as a pass every step: the same bits.
#[test]
fn the_travel_bound_skips_passes_but_not_rebuilds() {
    let (skipping, passes, bits) = falling_lattice(false);
    let (every, every_passes, every_bits) = falling_lattice(true);
    // every check but the first (it finds no reference yet) and those after a rebuild request
    assert!(every_passes > 2900, "{every_passes} passes");
    assert!(
        *every.last().unwrap() > 3,
        "the balls fall through several skins: {} rebuilds",
        every.last().unwrap()
    );
    let first_apart = skipping.iter().zip(&every).position(|(a, b)| a != b);
    assert_eq!(
        first_apart, None,
        "the first step whose rebuild count differs"
    );
    assert_eq!(bits, every_bits, "the balls' positions");
    assert!(
        passes < every_passes / 2,
        "passes: {passes} with the bound, {every_passes} without"
    );
}

/// A ball moved outside integration (a write change detection sees) is not covered by the
/// travel bound: the next check reads every ball and asks for the rebuild.
#[test]
fn a_ball_moved_outside_integration_is_checked() {
    let mut sim = sim_with(
        linear(StiffnessRule::Direct { kn: 1e4, ks: 0.0 }, 0.0),
        false,
        TimeStepRule::Fixed(1e-6),
    );
    sim.spawn_balls(vec![
        ball(DVec3::ZERO, 1e-3),
        ball(DVec3::new(0.01, 0.0, 0.0), 1e-3),
    ]);
    sim.step_n(3).unwrap();
    let before = sim.world.resource::<NeighborList>().rebuilds;
    assert_eq!(before, 1, "the first step's rebuild only");
    let skin = sim.world.resource::<NeighborSettings>().skin;
    let mut q = sim.world.query::<(&BallId, &mut Position)>();
    for (id, mut p) in q.iter_mut(&mut sim.world) {
        if id.0 == 0 {
            p.0.x += 0.6 * skin;
        }
    }
    sim.step().unwrap();
    assert_eq!(
        sim.world.resource::<NeighborList>().rebuilds,
        before + 1,
        "a move of 0.6 skins asks for a rebuild"
    );
}

/// `motion.neighbour_check = "pair_bound"` never misses a contact: at a fixed time step (the
/// automatic one follows the rebuilds) `uniaxial_small`'s packing, release and the start
/// of its loading end with the balls where `"half_skin"` puts them, to the bit, after
/// fewer rebuilds while the packing settles.
#[test]
fn the_pair_bound_check_keeps_the_bits_at_a_fixed_step_with_fewer_rebuilds() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/uniaxial_small.toml");
    let run = |check: &str| {
        let overrides: Vec<String> = [
            "motion.time_step=1.5e-7".to_string(),
            format!("motion.neighbour_check=\"{check}\""),
            "stage.pack.until={ steps = 3000 }".into(),
            "stage.pack.pack.grow_steps=1500".into(),
            "stage.release.until={ steps = 300 }".into(),
            "stage.load.until={ steps = 1000 }".into(),
        ]
        .into();
        let loaded = csbdem::scenario::load(&path, &overrides).expect("scenario loads");
        let mut sim = csbdem::scenario::build::simulation_for(&loaded).expect("builds");
        let (stages, failure) = csbdem::runner::run_protocol(
            &mut sim,
            &loaded.scenario,
            "uniaxial_small",
            true,
            |_, _| Ok(()),
        );
        assert!(failure.is_none(), "{check}: {failure:?}");
        let mut q = sim
            .world
            .query_filtered::<(&Position, &Velocity, &AngularVelocity), With<Ball>>();
        let balls: Vec<[u64; 9]> = q
            .iter(&sim.world)
            .map(|(p, v, w)| {
                let b = |x: DVec3| x.to_array().map(f64::to_bits);
                let ([a, b0, c], [d, e, f], [g, h, i]) = (b(p.0), b(v.0), b(w.0));
                [a, b0, c, d, e, f, g, h, i]
            })
            .collect();
        let rebuilds: Vec<u64> = stages.iter().map(|s| s.neighbour_rebuilds).collect();
        (balls, rebuilds)
    };
    let (half_skin, half_skin_rebuilds) = run("half_skin");
    let (pair_bound, pair_bound_rebuilds) = run("pair_bound");
    assert!(half_skin == pair_bound, "the balls end in the same state");
    assert!(
        pair_bound_rebuilds[0] < half_skin_rebuilds[0],
        "fewer rebuilds in the packing: {pair_bound_rebuilds:?} against {half_skin_rebuilds:?}"
    );
}

/// The plugin set, given models with friction and `rotation`, computes both without being
/// told twice: a ball sliding on a rough floor starts to roll and ends at 5/7 of its speed
/// (the spin-up of a solid sphere). Before, `ModelFeatures` stayed at its default, and the
/// ball slid on at its first speed.
#[test]
fn dem_plugins_compute_the_friction_and_rotation_their_models_ask_for() {
    let r = 1.0e-3;
    let m = 2500.0 * 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
    let kn = 1.0e4;
    let mut sim = Simulation::new();
    let dt = 0.02 * (m / kn).sqrt();
    sim.world.insert_resource(TimeStep {
        dt,
        rule: TimeStepRule::Fixed(dt),
        critical: f64::INFINITY,
    });
    sim.world
        .insert_resource(Gravity(DVec3::new(0.0, 0.0, -9.81)));
    sim.add_plugin(DemPlugins {
        models: linear(StiffnessRule::Direct { kn, ks: kn }, 0.5),
        skin: 1e-4,
        rotation: true,
        measure_every: 10,
    });
    sim.spawn_wall(floor());
    let delta = m * 9.81 / kn;
    let mut b = ball(DVec3::new(0.0, 0.0, r - delta), r);
    b.velocity = DVec3::new(0.1, 0.0, 0.0);
    sim.spawn_balls([b]);
    // sliding lasts 2 v0 / (7 mu g) = 0.058 s
    let steps = (0.15 / dt) as u64;
    sim.step_n(steps).expect("a rolling ball is stable");
    let mut q = sim.world.query::<(&Velocity, &AngularVelocity)>();
    let (v, w) = q.single(&sim.world).expect("one ball");
    assert!(
        (v.0.x - 0.1 * 5.0 / 7.0).abs() < 0.002 * 0.1,
        "rolling speed {} m/s, theory {}",
        v.0.x,
        0.1 * 5.0 / 7.0
    );
    assert!(
        (w.0.y * r - v.0.x).abs() < 0.01 * v.0.x,
        "rolls without slipping: spin {} rad/s",
        w.0.y
    );
}

/// A despawned ball would move another into its table row, under the contacts that name
/// the row: the next step stops with a diagnosis instead.
#[test]
fn a_despawned_ball_stops_the_next_step_with_a_diagnosis() {
    let mut sim = soft_scene();
    sim.spawn_balls([
        ball(DVec3::new(0.0, 0.0, 0.0), 1e-3),
        ball(DVec3::new(1.9e-3, 0.0, 0.0), 1e-3),
        ball(DVec3::new(3.8e-3, 0.0, 0.0), 1e-3),
    ]);
    sim.step().expect("three balls in a row");
    let middle = {
        let mut q = sim.world.query::<(Entity, &BallId)>();
        q.iter(&sim.world)
            .find(|(_, id)| id.0 == 1)
            .map(|(e, _)| e)
            .expect("ball 1")
    };
    sim.world.despawn(middle);
    let d = sim.step().expect_err("the step is refused");
    assert!(d.message.contains("a ball was despawned"), "{d}");
}

/// Work done by a user's system is invisible to the energy watchdog, which stops the run,
/// unless the system says so with `ExternalWork`.
#[test]
fn external_work_keeps_the_watchdog_from_stopping_a_pushed_ball() {
    fn push(mut balls: Query<&mut Force, With<Ball>>) {
        for mut f in &mut balls {
            f.0.x += 1e-4;
        }
    }
    struct Push;
    impl Plugin for Push {
        fn build(&self, sim: &mut Simulation) {
            sim.add_systems(StepSystems::Loading, push);
        }
        fn name(&self) -> &'static str {
            "push"
        }
    }
    let run = |declared: bool| {
        let mut sim = sim_with(
            linear(StiffnessRule::Direct { kn: 1e4, ks: 1e4 }, 0.0),
            false,
            TimeStepRule::Fixed(1e-5),
        );
        sim.add_plugin(Push);
        if declared {
            sim.world
                .insert_resource(csbdem::systems::watchdog::ExternalWork(true));
        }
        sim.spawn_balls([ball(DVec3::ZERO, 1e-3)]);
        sim.step_n(200)
    };
    let d = run(false).expect_err("undeclared work looks like an instability");
    assert!(d.message.contains("with no work input"), "{d}");
    run(true).expect("declared work runs");
}

/// A wall's normal is made a unit vector: a ball rests on a floor given as `2 z` at the
/// overlap its weight sets, not half inside it.
#[test]
fn a_wall_normal_of_any_length_is_a_direction() {
    let kn = 1.0e3;
    let r = 1.0e-3;
    let m = 2500.0 * 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
    let mut sim = sim_with(
        linear(StiffnessRule::Direct { kn, ks: kn }, 0.0),
        false,
        TimeStepRule::Fixed(0.02 * (m / kn).sqrt()),
    );
    sim.world
        .insert_resource(Gravity(DVec3::new(0.0, 0.0, -9.81)));
    sim.world.insert_resource(LocalDamping(0.7));
    let mut wall = floor();
    wall.plane.normal = 2.0 * DVec3::Z;
    sim.spawn_wall(wall);
    sim.spawn_balls([ball(DVec3::new(0.0, 0.0, r), r)]);
    sim.step_n(20_000).expect("settles");
    let mut q = sim.world.query::<&Position>();
    let z = q.single(&sim.world).expect("one ball").0.z;
    let rest = r - m * 9.81 / kn;
    assert!((z - rest).abs() < 1e-3 * r, "rests at {z}, expected {rest}");
}

/// A contact's ends are table rows; `ball_ids_by_row` turns them into the balls' ids.
#[test]
fn contact_ends_name_their_balls_through_the_row_table() {
    let mut sim = soft_scene();
    sim.spawn_balls([
        ball(DVec3::new(0.0, 0.0, 0.0), 1e-3),
        ball(DVec3::new(5.0e-3, 0.0, 0.0), 1e-3),
        ball(DVec3::new(1.9e-3, 0.0, 0.0), 1e-3),
    ]);
    sim.step().expect("a step");
    let ids = sim.ball_ids_by_row();
    assert_eq!(ids.len(), 3);
    let mut q = sim.world.query::<(&ContactEnds, &ContactReading)>();
    let touching: Vec<(u32, u32)> = q
        .iter(&sim.world)
        .filter(|(e, r)| !e.is_wall() && r.overlap > 0.0)
        .map(|(e, _)| (ids[e.a as usize], ids[e.b as usize]))
        .collect();
    assert_eq!(touching, vec![(0, 2)], "balls 0 and 2 overlap");
}

/// A plugin added twice is ignored, its settings too; its resource changes them.
#[test]
fn a_plugin_added_twice_keeps_its_first_settings() {
    use csbdem::systems::watchdog::{EnergyWatch, WatchdogPlugin};
    let mut sim = soft_scene();
    sim.add_plugin(WatchdogPlugin { tolerance: 5.0 });
    assert_eq!(sim.world.resource::<EnergyWatch>().tolerance, 1.0);
    assert_eq!(
        sim.plugins().iter().filter(|p| **p == "watchdog").count(),
        1
    );
    sim.world.resource_mut::<EnergyWatch>().tolerance = 5.0;
    sim.step().expect("a step");
    assert_eq!(sim.world.resource::<EnergyWatch>().tolerance, 5.0);
}

/// The displacement check watches positions: a radius grown by a system outside the
/// integrator touches a ball that is not listed only after `request_rebuild`.
#[test]
fn a_grown_radius_touches_after_a_rebuild_request() {
    use csbdem::systems::broadphase::request_rebuild;
    let mut sim = soft_scene();
    let mut far = ball(DVec3::new(2.5e-3, 0.0, 0.0), 1e-3);
    far.motion = BallMotion::Prescribed;
    let mut near = ball(DVec3::ZERO, 1e-3);
    near.motion = BallMotion::Prescribed;
    sim.spawn_balls([near, far]);
    sim.step().expect("a step");
    let touching = |sim: &mut Simulation| {
        let mut q = sim.world.query::<&ContactReading>();
        q.iter(&sim.world).filter(|r| r.normal_force > 0.0).count()
    };
    assert_eq!(touching(&mut sim), 0, "0.5 mm apart");
    let mut q = sim.world.query::<(&BallId, &mut Radius)>();
    for (id, mut r) in q.iter_mut(&mut sim.world) {
        if id.0 == 1 {
            r.0 = 1.6e-3; // 0.1 mm into its neighbour
        }
    }
    sim.step().expect("a step");
    assert_eq!(touching(&mut sim), 0, "not listed: the skin is 0.1 mm");
    request_rebuild(&mut sim.world);
    sim.step().expect("a step");
    assert_eq!(
        touching(&mut sim),
        1,
        "listed and touching after the request"
    );
}

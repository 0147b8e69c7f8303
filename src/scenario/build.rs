//! Turns a validated scenario into a [`Simulation`] and applies each stage's actions.

use bevy_ecs::prelude::With;
use glam::DVec3;

use super::*;
use crate::components::*;
use crate::resources::{LocalDamping, ModelFeatures, TimeStep, TimeStepRule};
use crate::scenario::TableKind;
use crate::simulation::{BallSpec, Simulation, WallSpec};
use crate::systems::DemPlugins;
use crate::systems::broadphase::{NeighborSettings, request_rebuild, set_skin};
use crate::systems::contact::model::*;
use crate::systems::contact::stiffness::StiffnessRule;
use crate::systems::output::recorders::{RecorderPlugin, Recorders};
use crate::systems::output::report::Report;
use crate::systems::packing::{
    bond_contacts, coordination_number, expected_ball_count, sphere_volume, start_packing,
};

/// The law a file entry describes.
pub fn contact_model(e: &ContactModelEntry) -> ContactModel {
    let stiffness = match (e.emod, e.kn) {
        (Some(emod), _) => StiffnessRule::Deformability {
            emod,
            kratio: e.kratio.unwrap_or(1.0),
        },
        (None, Some(kn)) => StiffnessRule::Direct {
            kn,
            ks: e.ks.unwrap_or(kn),
        },
        (None, None) => StiffnessRule::Direct { kn: 0.0, ks: 0.0 },
    };
    let strength = BondStrength {
        tensile: e.tensile_strength.unwrap_or(0.0),
        shear: e.shear_strength.unwrap_or(0.0),
        unit: e.strength_unit.unwrap_or_default(),
    };
    match e.model {
        ModelKind::Linear => ContactModel::Linear(LinearParams {
            stiffness,
            friction: e.friction,
        }),
        ModelKind::LinearContactBond => ContactModel::LinearContactBond(LinearContactBondParams {
            stiffness,
            friction: e.friction,
            strength,
        }),
        ModelKind::Csb => ContactModel::CompressionSofteningBond(CsbParams {
            stiffness,
            friction: e.friction,
            strength,
            yield_strain: e
                .eps_y
                .unwrap_or_else(|| e.eps_ysc.unwrap_or(0.0) * e.eps_ysc_factor.unwrap_or(1.0)),
            rsc: e.rsc.unwrap_or(0.0),
        }),
        ModelKind::HookeHistory => {
            let kn = e.kn.unwrap_or(0.0);
            let gamma_n = e.gamma_n.unwrap_or(0.0);
            ContactModel::HookeHistory(HookeHistoryParams {
                kn,
                kt: e.kt.or(e.ks).unwrap_or(2.0 / 7.0 * kn),
                gamma_n,
                gamma_t: e.gamma_t.unwrap_or(0.5 * gamma_n),
                friction: e.friction,
            })
        }
    }
}

/// Applies a contact section onto a model table (absent groups keep their model).
pub fn apply_contact_section(section: &ContactSection, models: &mut ContactModels) {
    if let Some(m) = &section.ball_ball {
        models.ball_ball = contact_model(m);
        if section.ball_wall.is_none() && models.ball_wall == ContactModels::default().ball_wall {
            // a scene without walls still gets a consistent table
            models.ball_wall = models.ball_ball;
        }
    }
    if let Some(m) = &section.ball_wall {
        models.ball_wall = contact_model(m);
    }
    if let Some(v) = &section.viscous {
        models.viscous = if v.normal > 0.0 || v.shear > 0.0 {
            Some(ViscousDamping {
                normal_ratio: v.normal,
                shear_ratio: v.shear,
            })
        } else {
            None
        };
    }
}

/// What the scene pays for, given its current models.
pub fn features(models: &ContactModels, rotation: RotationEntry) -> ModelFeatures {
    let shear = models.needs_shear();
    ModelFeatures {
        shear,
        rotation: match rotation {
            RotationEntry::Auto => shear,
            RotationEntry::On => true,
            RotationEntry::Off => false,
        },
    }
}

/// Whether any stage of the scene will need rotation (so the rotation system is scheduled).
pub fn rotation_anywhere(s: &Scenario) -> bool {
    let mut models = ContactModels::default();
    apply_contact_section(&s.contact, &mut models);
    let mut any = features(&models, s.motion.rotation).rotation;
    for st in &s.stages {
        if let Some(c) = &st.contact {
            apply_contact_section(c, &mut models);
            any |= features(&models, s.motion.rotation).rotation;
        }
    }
    any
}

/// Builds the simulation of a scenario: resources, plugins and the bodies written in it
/// (`bodies.balls`, `bodies.walls`). It reads no file: a scenario that names a `bodies.sample`
/// or `bodies.xyzr` file needs [`simulation_for`], which resolves them against the
/// scenario's folder (here they would be left out).
pub fn simulation(s: &Scenario) -> Simulation {
    let mut sim = Simulation::new();
    sim.world
        .insert_resource(crate::rng::SimRng::seeded(s.seed));
    let mut models = ContactModels::default();
    apply_contact_section(&s.contact, &mut models);
    let rule = match s.motion.time_step {
        TimeStepEntry::Fixed(dt) => TimeStepRule::Fixed(dt),
        TimeStepEntry::Keyword(_) => TimeStepRule::Auto {
            safety: s.motion.safety,
        },
    };
    let dt0 = match rule {
        TimeStepRule::Fixed(dt) => dt,
        TimeStepRule::Auto { .. } => 0.0,
    };
    sim.world.insert_resource(TimeStep {
        dt: dt0,
        rule,
        critical: f64::INFINITY,
    });
    sim.world.insert_resource(s.motion.body_force());
    sim.world
        .insert_resource(LocalDamping(s.motion.local_damping));
    let mean_radius = if s.bodies.balls.is_empty() {
        1.0
    } else {
        s.bodies.balls.iter().map(|b| b.radius).sum::<f64>() / s.bodies.balls.len() as f64
    };
    sim.add_plugin(DemPlugins {
        models,
        skin: s.motion.skin_factor() * mean_radius,
        rotation: rotation_anywhere(s),
        measure_every: s.motion.measure_every,
    });
    // the first stage's features, where DemPlugins set those of the whole scene
    sim.world
        .insert_resource(features(&models, s.motion.rotation));
    sim.world.resource_mut::<NeighborSettings>().check = s.motion.neighbour_check;
    sim.add_plugin(RecorderPlugin);
    sim.add_plugin(crate::systems::microstructure::MicrostructurePlugin);
    if s.stages.iter().any(|st| st.servo.is_some()) {
        sim.add_plugin(crate::systems::servo::ServoPlugin);
    }
    sim.world.init_resource::<Report>();
    let density = s.motion.inertial_density(s.bodies.density.unwrap_or(1.0));
    sim.spawn_balls(s.bodies.balls.iter().map(|b| BallSpec {
        position: DVec3::from_array(b.position),
        radius: b.radius,
        density,
        velocity: DVec3::from_array(b.velocity),
        motion: match b.motion {
            MotionKind::Free => BallMotion::Free,
            MotionKind::Prescribed => BallMotion::Prescribed,
        },
    }));
    for w in &s.bodies.walls {
        sim.spawn_wall(WallSpec {
            name: w.name.clone(),
            plane: WallPlane {
                point: DVec3::from_array(w.point),
                normal: DVec3::from_array(w.normal).normalize(),
            },
            velocity: DVec3::from_array(w.velocity),
        });
    }
    sim
}

/// Builds the simulation of a loaded scenario, starting from its sample or `x y z r` file if
/// it names one (relative to the scenario's folder). Errors name the key and the file.
pub fn simulation_for(loaded: &LoadedScenario) -> Result<Simulation, ScenarioError> {
    let s = &loaded.scenario;
    let file = loaded.path.display().to_string();
    let base = loaded.path.parent().unwrap_or(std::path::Path::new("."));
    let mut sim = simulation(s);
    if let Some(rel) = &s.bodies.sample {
        let path = base.join(rel);
        let state = crate::sample::load(&path)
            .map_err(|e| ScenarioError::new(&file, "bodies.sample", e.to_string()))?;
        crate::sample::restore(&mut sim, &state);
        // the scenario's own settings win over the file's for what the scenario states
        sim.world
            .insert_resource(crate::rng::SimRng::seeded(s.seed));
        let mut models = *sim.world.resource::<ContactModels>();
        apply_contact_section(&s.contact, &mut models);
        sim.world.insert_resource(models);
        sim.world
            .insert_resource(features(&models, s.motion.rotation));
        // the scenario's step rule and damping; masses are the sample's (with the density
        // scaling it was packed with), so a scaling stated here could not act
        if s.motion.density_scaling != 1.0 {
            return Err(ScenarioError::new(
                &file,
                "motion.density_scaling",
                format!(
                    "{}: balls from a sample file keep the masses they were packed with; set the density scaling in the scenario that packs the sample (allowed here: 1)",
                    s.motion.density_scaling
                ),
            ));
        }
        apply_motion(&mut sim, &s.motion, 1.0);
        // gravity stays the sample's: it was divided by the density scaling that the sample's
        // masses still carry, which the file does not record
        // the sample's skin (from the radii the packing began with) unless one is stated:
        // with the sample's, the continuation is the run that saved it, bit for bit
        if let Some(skin) = s.motion.skin {
            set_skin_from_balls(&mut sim, skin);
        }
    } else if let Some(rel) = &s.bodies.xyzr {
        let path = base.join(rel);
        let balls = crate::sample::read_xyzr(&path)
            .map_err(|e| ScenarioError::new(&file, "bodies.xyzr", e.to_string()))?;
        if balls.is_empty() {
            return Err(ScenarioError::new(
                &file,
                "bodies.xyzr",
                format!(
                    "{}: holds no balls (one `x y z r` line a ball)",
                    path.display()
                ),
            ));
        }
        let density = s.motion.inertial_density(s.bodies.density.unwrap_or(1.0));
        sim.spawn_balls(
            crate::bench::spatial_order(balls)
                .into_iter()
                .map(|(p, r)| BallSpec {
                    position: p,
                    radius: r,
                    density,
                    velocity: DVec3::ZERO,
                    motion: BallMotion::Free,
                }),
        );
        set_skin_from_balls(&mut sim, s.motion.skin_factor());
    }
    check_bodies(&mut sim, s, &file)?;
    Ok(sim)
}

/// A scene that can run: some balls (or a stage that packs them), each of a finite, positive
/// mass and moment of inertia. A density of 1e308 kg/m^3 made infinite masses that ran to
/// the end with a kinetic energy of `null`; a scene without balls ran its steps at a time
/// step of 0 s.
fn check_bodies(sim: &mut Simulation, s: &Scenario, file: &str) -> Result<(), ScenarioError> {
    let packs = s.stages.iter().any(|st| st.pack.is_some());
    if sim.ball_count() == 0 && !packs {
        return Err(ScenarioError::new(
            file,
            "bodies",
            "the scene holds no balls: give `bodies.balls`, `bodies.xyzr` or `bodies.sample`, or a stage with `pack`",
        ));
    }
    let mut q = sim
        .world
        .query_filtered::<(&BallId, &Mass, &MomentOfInertia), With<Ball>>();
    for (id, m, i) in q.iter(&sim.world) {
        let fine = |x: f64| x.is_finite() && x > 0.0;
        if !(fine(m.0) && fine(i.0)) {
            return Err(ScenarioError::new(
                file,
                "bodies.density",
                format!(
                    "ball {} would have a mass of {:e} kg and a moment of inertia of {:e} kg m^2: a density and radius whose mass is finite and > 0",
                    id.0, m.0, i.0
                ),
            ));
        }
    }
    Ok(())
}

/// Puts `motion`'s time-step rule, local damping and density scaling on a restored
/// sample whose masses carry `sample_density_scaling`. The step is set from the sample's
/// last critical step (scaled with the masses) at once, so the first step already uses the
/// new rule; the next neighbour-list rebuild re-derives it from the current stiffnesses.
pub fn apply_motion(sim: &mut Simulation, motion: &Motion, sample_density_scaling: f64) {
    let ratio = motion.density_scaling / sample_density_scaling;
    if ratio != 1.0 {
        let mut q = sim
            .world
            .query_filtered::<(&mut Mass, &mut MomentOfInertia), With<Ball>>();
        for (mut m, mut i) in q.iter_mut(&mut sim.world) {
            m.0 *= ratio;
            i.0 *= ratio;
        }
    }
    sim.world
        .insert_resource(LocalDamping(motion.local_damping));
    let mut ts = sim.world.resource_mut::<TimeStep>();
    ts.critical *= ratio.sqrt();
    match motion.time_step {
        TimeStepEntry::Fixed(dt) => {
            ts.rule = TimeStepRule::Fixed(dt);
            ts.dt = dt;
        }
        TimeStepEntry::Keyword(_) => {
            ts.rule = TimeStepRule::Auto {
                safety: motion.safety,
            };
            if ts.critical.is_finite() {
                ts.dt = motion.safety * ts.critical;
            }
        }
    }
}

/// Sets the neighbour skin from the balls present (skin factor x mean radius).
pub fn set_skin_from_balls(sim: &mut Simulation, skin_factor: f64) {
    let mut q = sim.world.query_filtered::<&Radius, With<Ball>>();
    let (sum, n) = q
        .iter(&sim.world)
        .fold((0.0, 0usize), |(s, n), r| (s + r.0, n + 1));
    if n > 0 {
        set_skin(&mut sim.world, skin_factor * sum / n as f64);
    }
}

/// Applies the actions at the start of a stage. The error is `(key, message)`.
pub fn apply_stage_start(
    sim: &mut Simulation,
    s: &Scenario,
    index: usize,
) -> Result<(), (String, String)> {
    let k = format!("stage[{index}]");
    let Some(st) = s.stages.get(index) else {
        return Err((
            k,
            format!("no such stage: the scenario has {}", s.stages.len()),
        ));
    };
    // the servo drives a wall only in stages that ask for it
    crate::systems::servo::stop_servo(&mut sim.world);
    for (i, a) in st.ball_velocity.iter().enumerate() {
        let mut q = sim.world.query::<(&BallId, &mut Velocity)>();
        let (mut found, mut balls) = (false, 0usize);
        for (id, mut v) in q.iter_mut(&mut sim.world) {
            balls += 1;
            if id.0 == a.ball {
                v.0 = DVec3::from_array(a.velocity);
                found = true;
            }
        }
        if !found {
            return Err((
                format!("{k}.ball_velocity[{i}].ball"),
                format!("no ball {}: the scene holds {balls} balls", a.ball),
            ));
        }
    }
    for (i, a) in st.wall_velocity.iter().enumerate() {
        let Some(e) = sim.wall_by_name(&a.wall) else {
            return Err((
                format!("{k}.wall_velocity[{i}].wall"),
                no_wall(sim, &a.wall),
            ));
        };
        if let Some(mut v) = sim.world.get_mut::<WallVelocity>(e) {
            v.0 = DVec3::from_array(a.velocity);
        }
    }
    for (i, name) in st.remove_walls.iter().enumerate() {
        let Some(e) = sim.wall_by_name(name) else {
            return Err((format!("{k}.remove_walls[{i}]"), no_wall(sim, name)));
        };
        sim.world.despawn(e);
        request_rebuild(&mut sim.world);
    }
    if let Some(c) = &st.contact {
        let mut models = *sim.world.resource::<ContactModels>();
        apply_contact_section(c, &mut models);
        sim.world.insert_resource(models);
        sim.world
            .insert_resource(features(&models, s.motion.rotation));
        crate::systems::schedule_features(sim);
        crate::systems::contact::refresh_stiffness(&mut sim.world);
    }
    if let Some(p) = &st.pack {
        let spec = p.spec(s.motion.inertial_density(s.bodies.density.unwrap_or(1.0)));
        let n = start_packing(sim, &spec);
        set_skin_from_balls(sim, s.motion.skin_factor());
        let mut report = sim.world.resource_mut::<Report>();
        report.set("packing.expected_balls", expected_ball_count(&spec).round());
        report.set("packing.balls", n as f64);
        report.set("packing.target_porosity", p.porosity);
        report.set("packing.box_edge_m", p.box_edge);
        report.set("packing.scale", p.scale);
    }
    if let Some(b) = &st.bond {
        // a bond stage before any step would find no contacts listed: list them first
        if sim
            .world
            .get_resource::<crate::systems::broadphase::NeighborList>()
            .is_some_and(|l| l.rebuilds == 0)
        {
            crate::systems::broadphase::rebuild_contacts(&mut sim.world);
        }
        let n = bond_contacts(
            &mut sim.world,
            b.gap_tolerance,
            b.reference == BondReference::Current,
        );
        let z = coordination_number(&mut sim.world);
        let mut report = sim.world.resource_mut::<Report>();
        report.set("bonding.bonds", n as f64);
        report.set("bonding.coordination_number", z);
        report.set("bonding.gap_tolerance_m", b.gap_tolerance);
    }
    if let Some(sp) = &st.specimen {
        // a new strain origin: the curve starts again
        sim.world
            .resource_mut::<Recorders>()
            .tables
            .remove(&TableKind::StressStrain);
        crate::systems::loading::define_specimen(&mut sim.world, &sp.top, &sp.bottom, sp.area)
            .map_err(|m| (format!("{k}.specimen"), m))?;
        crate::systems::loading::set_reference_positions(&mut sim.world);
    }
    if let Some(d) = st.local_damping {
        sim.world.insert_resource(LocalDamping(d));
    }
    if let Some(sv) = &st.servo {
        crate::systems::servo::start_from_entry(&mut sim.world, sv)
            .map_err(|m| (format!("{k}.servo"), m))?;
    }
    let mut rec = sim.world.resource_mut::<Recorders>();
    rec.active.clear();
    for r in &st.record {
        rec.active.insert(r.table, r.every);
    }
    crate::systems::microstructure::begin_stage(&mut sim.world, &st.name, st.snapshots.as_ref());
    Ok(())
}

fn no_wall(sim: &mut Simulation, name: &str) -> String {
    let mut q = sim.world.query::<&WallName>();
    let names: Vec<String> = q.iter(&sim.world).map(|n| n.0.clone()).collect();
    format!(
        "no wall named `{name}`; walls present: [{}]",
        names.join(", ")
    )
}

/// Records what a stage measured when it ends (packing: porosity, locked-in stress).
pub fn finish_stage(sim: &mut Simulation, s: &Scenario, index: usize) {
    let st = &s.stages[index];
    note_snapshots_not_taken(sim, &st.name);
    if st.until.as_ref().is_some_and(|u| u.strain.is_some()) {
        analyse_uniaxial(sim, s);
    }
    if st.until.as_ref().is_some_and(|u| u.cycles.is_some()) {
        crate::systems::output::cycles::analyse_cycles(&mut sim.world);
    }
    if let Some(p) = &st.pack {
        let edge = p.box_edge;
        let porosity = crate::systems::packing::porosity(&mut sim.world, edge.powi(3));
        let m = crate::systems::statistics::measure(&mut sim.world);
        let stress = crate::systems::packing::mean_wall_stress(&mut sim.world, edge * edge);
        let z = coordination_number(&mut sim.world);
        let mut report = sim.world.resource_mut::<Report>();
        report.set("packing.porosity", porosity);
        report.set("packing.locked_in_mean_stress_pa", stress);
        report.set("packing.coordination_number", z);
        report.set("packing.unbalanced_force_ratio", m.unbalanced_force_ratio);
        if let Some(r) = st.until.as_ref().and_then(|u| u.unbalanced_force_ratio) {
            report.set("packing.unbalanced_force_ratio_threshold", r);
        }
    }
}

/// Snapshot strains the stage asked for and never reached (its end came first): listed in
/// `summary.json` as `snapshots_not_taken`, so that a missing fabric or VTK frame is seen.
fn note_snapshots_not_taken(sim: &mut Simulation, stage: &str) {
    let Some(plan) = sim
        .world
        .get_resource::<crate::systems::microstructure::Snapshots>()
        .and_then(|s| s.plan.clone())
        .filter(|p| p.stage == stage && p.next < p.targets.len())
    else {
        return;
    };
    let mut report = sim.world.resource_mut::<Report>();
    let mut list = match report.values.get("snapshots_not_taken") {
        Some(serde_json::Value::Array(v)) => v.clone(),
        _ => Vec::new(),
    };
    list.extend(
        plan.targets[plan.next..]
            .iter()
            .map(|e| serde_json::json!({"stage": stage, "strain": e})),
    );
    report.set_value("snapshots_not_taken", serde_json::Value::Array(list));
}

/// After a strain-controlled stage that recorded the stress-strain curve: E, yield strength
/// and the rest of the uniaxial figures into the report, and the Fig. 16 chart.
pub fn analyse_uniaxial(sim: &mut Simulation, s: &Scenario) {
    let Some(curve) = sim
        .world
        .resource::<Recorders>()
        .tables
        .get(&TableKind::StressStrain)
        .and_then(|t| t.curve())
    else {
        return;
    };
    let result = crate::analysis::uniaxial::measure(&curve);
    let speed = sim
        .world
        .get_resource::<crate::systems::loading::Specimen>()
        .cloned()
        .and_then(|sp| {
            let mut q = sim.world.query::<(&WallId, &WallPlane, &WallVelocity)>();
            q.iter(&sim.world)
                .find(|(id, _, _)| **id == sp.top)
                .map(|(_, p, v)| (v.0.dot(p.normal).abs(), sp.initial_height))
        });
    let (mean_d, ball_density) = {
        let mut q = sim.world.query_filtered::<(&Radius, &Mass), With<Ball>>();
        let (sum, mass, volume, n) = q
            .iter(&sim.world)
            .fold((0.0, 0.0, 0.0, 0usize), |(a, m, v, n), (r, mass)| {
                (a + r.0, m + mass.0, v + sphere_volume(r.0), n + 1)
            });
        let mean_d = if n > 0 { 2.0 * sum / n as f64 } else { 0.0 };
        (mean_d, (volume > 0.0).then(|| mass / volume))
    };
    // the density the balls' masses were made with: for balls from a sample, their masses
    // over their volumes (the sample's density and scaling, whatever this scenario states);
    // otherwise the scenario's
    let inertial_density = match (&s.bodies.sample, s.bodies.density) {
        (None, Some(d)) => Some(s.motion.inertial_density(d)),
        _ => ball_density,
    };
    let mut report = sim.world.resource_mut::<Report>();
    if let Some(r) = &result {
        report.set("elastic_modulus_pa", r.elastic_modulus_pa);
        report.set_value(
            "elastic_modulus_rule",
            r.elastic_modulus_rule.clone().into(),
        );
        report.set("yield_strength_pa", r.yield_strength_pa);
        report.set("yield_strain", r.yield_strain);
        report.set_value("yield_strength_rule", r.yield_rule.clone().into());
        report.set("peak_stress_pa", r.peak_stress_pa);
        report.set("initial_stress_pa", r.initial_stress_pa);
        report.set_value(
            "end_of_linearity_strain",
            r.end_of_linearity_strain
                .map(serde_json::Value::from)
                .unwrap_or(serde_json::Value::Null),
        );
        if let (Some((v, h)), Some(rho)) = (speed, inertial_density) {
            let rate = v / h;
            report.set("platen_speed_m_per_s", v);
            report.set("strain_rate_per_s", rate);
            report.set(
                "inertial_number",
                rate * mean_d * (rho / r.yield_strength_pa).sqrt(),
            );
        }
    } else {
        report.set_value(
            "elastic_modulus_rule",
            "not measurable: the curve has no linear stage and plateau to fit".into(),
        );
    }
    sim.world.insert_resource(UniaxialAnalysis(result));
}

/// The last uniaxial measurement, kept so the chart shows what the summary reports.
#[derive(bevy_ecs::prelude::Resource, Clone, Debug, PartialEq)]
pub struct UniaxialAnalysis(pub Option<crate::analysis::uniaxial::UniaxialResult>);

/// The chart [`render_uniaxial_chart`] writes (the paper's Fig. 16).
pub const UNIAXIAL_CHART: &str = "stress_strain.png";

/// Renders the paper's Fig. 16 from the recorded curve and the last [`UniaxialAnalysis`].
pub fn render_uniaxial_chart(sim: &mut Simulation, dir: &std::path::Path) {
    let Some(table) = sim
        .world
        .resource::<Recorders>()
        .tables
        .get(&TableKind::StressStrain)
        .cloned()
    else {
        return;
    };
    let (Some(strain), Some(stress)) = (table.column("strain"), table.column("stress_pa")) else {
        return;
    };
    let yielded = table.column("yielded_contacts").unwrap_or_default();
    let result = sim
        .world
        .get_resource::<UniaxialAnalysis>()
        .and_then(|a| a.0.clone());
    let reference = crate::analysis::uniaxial::paper_reference();
    if let Err(e) = crate::systems::output::figures::uniaxial_chart(
        &strain,
        &stress,
        &yielded,
        result.as_ref(),
        &reference.uniaxial,
        &dir.join(UNIAXIAL_CHART),
    ) {
        sim.world
            .resource_mut::<Report>()
            .set_value("chart_error", e.to_string().into());
    }
}

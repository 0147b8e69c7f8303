//! Checks every value of a parsed scenario against what is allowed, naming the key.

use super::*;

/// A failed check: `(key path, message)`.
pub type Failure = (String, String);

fn finite(key: &str, v: f64) -> Result<f64, Failure> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err((key.into(), format!("{v} is not a finite number")))
    }
}

fn positive(key: &str, v: f64) -> Result<f64, Failure> {
    finite(key, v)?;
    if v >= f64::MIN_POSITIVE {
        Ok(v)
    } else if v > 0.0 {
        // a subnormal: a time step of 1e-320 s moves nothing and runs to the step budget
        Err((
            key.into(),
            format!(
                "{v:e} is below the smallest normal number ({:e}): give a value of physical size",
                f64::MIN_POSITIVE
            ),
        ))
    } else {
        Err((key.into(), format!("{v} must be > 0")))
    }
}

fn in_range(key: &str, v: f64, lo: f64, hi: f64, hi_open: bool) -> Result<f64, Failure> {
    finite(key, v)?;
    let ok = v >= lo && if hi_open { v < hi } else { v <= hi };
    if ok {
        Ok(v)
    } else {
        let close = if hi_open { ")" } else { "]" };
        Err((
            key.into(),
            format!("{v} is outside the allowed range [{lo}, {hi}{close}"),
        ))
    }
}

fn vector(key: &str, v: [f64; 3]) -> Result<(), Failure> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{key}[{i}]"), *x)?;
    }
    Ok(())
}

/// Validates a whole scenario.
pub fn validate(s: &Scenario) -> Result<(), Failure> {
    if s.version != VERSION {
        return Err((
            "version".into(),
            format!(
                "version {} is not supported; this build reads version {VERSION}",
                s.version
            ),
        ));
    }
    if let Some(d) = s.bodies.density {
        positive("bodies.density", d)?;
    }
    let sources = [
        !s.bodies.balls.is_empty(),
        s.bodies.sample.is_some(),
        s.bodies.xyzr.is_some(),
    ];
    if sources.iter().filter(|x| **x).count() > 1 {
        return Err((
            "bodies".into(),
            "give one source of balls: `balls`, `sample` or `xyzr`".into(),
        ));
    }
    if s.bodies.sample.is_some() && !s.bodies.walls.is_empty() {
        return Err((
            "bodies.walls".into(),
            "a sample brings its own walls: list walls only with `balls`, `xyzr` or no balls"
                .into(),
        ));
    }
    if let Some(n) = &s.name {
        plain_name("name", n, "it names the output folder `out/<name>`")?;
    }
    if s.bodies.xyzr.is_some() && s.bodies.density.is_none() {
        return Err((
            "bodies.density".into(),
            "missing: balls read from `xyzr` need a density (kg/m^3)".into(),
        ));
    }
    if !s.bodies.balls.is_empty() && s.bodies.density.is_none() {
        return Err((
            "bodies.density".into(),
            "missing: balls need a density (kg/m^3)".into(),
        ));
    }
    for (i, b) in s.bodies.balls.iter().enumerate() {
        let k = format!("bodies.balls[{i}]");
        vector(&format!("{k}.position"), b.position)?;
        vector(&format!("{k}.velocity"), b.velocity)?;
        positive(&format!("{k}.radius"), b.radius)?;
    }
    let mut names = std::collections::BTreeSet::new();
    for (i, w) in s.bodies.walls.iter().enumerate() {
        let k = format!("bodies.walls[{i}]");
        vector(&format!("{k}.point"), w.point)?;
        vector(&format!("{k}.normal"), w.normal)?;
        vector(&format!("{k}.velocity"), w.velocity)?;
        let n = glam::DVec3::from_array(w.normal).length();
        if n == 0.0 {
            return Err((
                format!("{k}.normal"),
                "has a length of 0 (or one too small to compute): give a normal of moderate size (it is normalised)".into(),
            ));
        }
        if !n.is_finite() {
            return Err((
                format!("{k}.normal"),
                "its length overflows a number: give a normal of moderate size (it is normalised)"
                    .into(),
            ));
        }
        if !names.insert(w.name.clone()) {
            return Err((
                format!("{k}.name"),
                format!("`{}` is used by two walls", w.name),
            ));
        }
    }
    match &s.contact.ball_ball {
        Some(m) => model(m, "contact.ball_ball")?,
        None => {
            return Err((
                "contact.ball_ball".into(),
                "missing section: every scene needs a ball-ball contact model".into(),
            ));
        }
    }
    if let Some(m) = &s.contact.ball_wall {
        model(m, "contact.ball_wall")?;
    } else if !s.bodies.walls.is_empty() {
        return Err((
            "contact.ball_wall".into(),
            "missing section: the scene has walls, so it needs a ball-wall contact model".into(),
        ));
    }
    if let Some(v) = &s.contact.viscous {
        in_range("contact.viscous.normal", v.normal, 0.0, 1.0, false)?;
        in_range("contact.viscous.shear", v.shear, 0.0, 1.0, false)?;
    }
    motion(&s.motion)?;
    output(&s.output)?;
    if s.stages.is_empty() {
        return Err((
            "stage".into(),
            "missing: a scenario needs at least one [[stage]]".into(),
        ));
    }
    let mut stage_names = std::collections::BTreeSet::new();
    for (i, st) in s.stages.iter().enumerate() {
        let k = format!("stage[{i}]");
        if st.name.trim().is_empty() {
            return Err((
                format!("{k}.name"),
                "is empty: `--set stage.<name>...`, messages and summary.json refer to a stage by its name".into(),
            ));
        }
        if let Some(j) = s.stages[..i]
            .iter()
            .position(|o| o.save_sample.is_some() && o.save_sample == st.save_sample)
        {
            return Err((
                format!("{k}.save_sample"),
                format!(
                    "stage[{j}] saves its sample to this file too, and the later would overwrite it: give another name"
                ),
            ));
        }
        if !stage_names.insert(st.name.clone()) {
            return Err((
                format!("{k}.name"),
                format!("`{}` names two stages", st.name),
            ));
        }
        stage(st, i, &k, s)?;
    }
    one_packing(s)?;
    if s.bodies.sample.is_none() {
        walls_by_stage(s)?;
    }
    Ok(())
}

/// A name used as one path component: not empty, no separator, not `.` or `..`.
fn plain_name(key: &str, v: &str, why: &str) -> Result<(), Failure> {
    if v.is_empty() || v == "." || v == ".." || v.contains('/') || v.contains('\\') {
        return Err((
            key.into(),
            format!("`{v}`: give a plain name (not empty, no `/` or `\\`, not `.` or `..`); {why}"),
        ));
    }
    Ok(())
}

/// The packing box's walls, in the order `box_walls` makes them.
const BOX_WALLS: [&str; 6] = ["x-", "x+", "y-", "y+", "z-", "z+"];

/// At most one stage packs, and the box's walls do not share a name with a listed wall:
/// a second box would hold walls with the names of the first.
fn one_packing(s: &Scenario) -> Result<(), Failure> {
    let mut packs = s
        .stages
        .iter()
        .enumerate()
        .filter(|(_, st)| st.pack.is_some());
    let Some((first, _)) = packs.next() else {
        return Ok(());
    };
    if let Some((second, _)) = packs.next() {
        return Err((
            format!("stage[{second}].pack"),
            format!(
                "stage[{first}] packs already: one stage may pack (a second box of walls would repeat the first's names)"
            ),
        ));
    }
    for (i, w) in s.bodies.walls.iter().enumerate() {
        if BOX_WALLS.contains(&w.name.as_str()) {
            return Err((
                format!("bodies.walls[{i}].name"),
                format!(
                    "`{}` names a wall of the packing box of stage[{first}] (x-, x+, y-, y+, z-, z+): give another name",
                    w.name
                ),
            ));
        }
    }
    Ok(())
}

/// Follows the walls through the stages, in the order a stage applies its actions (wall
/// velocities and removals, then packing, then the specimen and the servo), so that a wall
/// name that will not exist is refused before any stage runs, not minutes into the run.
/// Only for scenes whose walls are all known here (not from a sample file).
fn walls_by_stage(s: &Scenario) -> Result<(), Failure> {
    let mut present: Vec<String> = s.bodies.walls.iter().map(|w| w.name.clone()).collect();
    let unknown = |present: &[String], name: &str| -> String {
        format!(
            "no wall named `{name}` at this stage; walls present: [{}]",
            present.join(", ")
        )
    };
    // the platens of the specimen in force, and whether one of them has been removed since
    let mut specimen: Option<(&SpecimenEntry, Option<String>)> = None;
    for (i, st) in s.stages.iter().enumerate() {
        let k = format!("stage[{i}]");
        for (j, a) in st.wall_velocity.iter().enumerate() {
            if !present.contains(&a.wall) {
                return Err((
                    format!("{k}.wall_velocity[{j}].wall"),
                    unknown(&present, &a.wall),
                ));
            }
        }
        for (j, name) in st.remove_walls.iter().enumerate() {
            let Some(at) = present.iter().position(|w| w == name) else {
                if st.remove_walls[..j].contains(name) {
                    return Err((
                        format!("{k}.remove_walls[{j}]"),
                        format!("`{name}` is listed twice: remove a wall once"),
                    ));
                }
                return Err((format!("{k}.remove_walls[{j}]"), unknown(&present, name)));
            };
            present.remove(at);
            if let Some((sp, gone)) = &mut specimen
                && (sp.top == *name || sp.bottom == *name)
                && gone.is_none()
            {
                *gone = Some(name.clone());
            }
        }
        if st.pack.is_some() {
            present.extend(BOX_WALLS.iter().map(|w| w.to_string()));
        }
        if let Some(sp) = &st.specimen {
            for (key, name) in [("top", &sp.top), ("bottom", &sp.bottom)] {
                if !present.contains(name) {
                    return Err((format!("{k}.specimen.{key}"), unknown(&present, name)));
                }
            }
            specimen = Some((sp, None));
        }
        if let Some(sv) = &st.servo {
            if !present.contains(&sv.wall) {
                return Err((format!("{k}.servo.wall"), unknown(&present, &sv.wall)));
            }
            if let Some((sp, _)) = &specimen
                && sv.wall != sp.top
                && sv.wall != sp.bottom
            {
                return Err((
                    format!("{k}.servo.wall"),
                    format!(
                        "`{}` is not a platen of the specimen (top `{}`, bottom `{}`): the servo drives a platen by the specimen's stress",
                        sv.wall, sp.top, sp.bottom
                    ),
                ));
            }
        }
        if let Some((_, Some(gone))) = &specimen
            && let Some(key) = specimen_use(st)
        {
            return Err((
                format!("{k}.{key}"),
                format!(
                    "needs the specimen, but its platen `{gone}` was removed in an earlier stage or this one: define a new `specimen` in this stage"
                ),
            ));
        }
    }
    Ok(())
}

/// The first key of a stage that reads the specimen, if any.
fn specimen_use(st: &Stage) -> Option<&'static str> {
    if st.until.as_ref().is_some_and(|u| u.strain.is_some()) {
        Some("until.strain")
    } else if st.servo.is_some() {
        Some("servo")
    } else if st.record.iter().any(|r| r.table == TableKind::StressStrain) {
        Some("record")
    } else if st.snapshots.is_some() {
        Some("snapshots")
    } else {
        None
    }
}

fn hooke_history(m: &ContactModelEntry, k: &str) -> Result<(), Failure> {
    if m.model != ModelKind::HookeHistory {
        for (name, v) in [("kt", m.kt), ("gamma_n", m.gamma_n), ("gamma_t", m.gamma_t)] {
            if v.is_some() {
                return Err((
                    format!("{k}.{name}"),
                    format!(
                        "is a hooke_history parameter; the {:?} model has none",
                        m.model
                    ),
                ));
            }
        }
        return Ok(());
    }
    if m.emod.is_some() {
        return Err((
            format!("{k}.emod"),
            "hooke_history takes `kn` and `kt` (N/m), not `emod`".into(),
        ));
    }
    if m.kt.is_some() && m.ks.is_some() {
        return Err((
            format!("{k}.kt"),
            "give `kt` or `ks` (the same spring), not both".into(),
        ));
    }
    if let Some(kt) = m.kt {
        finite(&format!("{k}.kt"), kt)?;
        if kt < 0.0 {
            return Err((format!("{k}.kt"), format!("{kt} must be >= 0")));
        }
    }
    let gn = m.gamma_n.ok_or_else(|| {
        (
            format!("{k}.gamma_n"),
            "missing: hooke_history needs `gamma_n` (1/s, >= 0)".to_string(),
        )
    })?;
    for (name, v) in [("gamma_n", Some(gn)), ("gamma_t", m.gamma_t)] {
        if let Some(v) = v {
            finite(&format!("{k}.{name}"), v)?;
            if v < 0.0 {
                return Err((format!("{k}.{name}"), format!("{v} must be >= 0")));
            }
        }
    }
    Ok(())
}

fn model(m: &ContactModelEntry, k: &str) -> Result<(), Failure> {
    hooke_history(m, k)?;
    match (m.emod, m.kn) {
        (Some(e), None) => {
            positive(&format!("{k}.emod"), e)?;
            let kr = m.kratio.ok_or_else(|| {
                (
                    format!("{k}.kratio"),
                    "missing: `emod` needs `kratio` (kn/ks)".to_string(),
                )
            })?;
            positive(&format!("{k}.kratio"), kr)?;
            if m.ks.is_some() {
                return Err((
                    format!("{k}.ks"),
                    "give `ks` only with `kn`, not with `emod`".into(),
                ));
            }
        }
        (None, Some(kn)) => {
            positive(&format!("{k}.kn"), kn)?;
            if let Some(ks) = m.ks {
                finite(&format!("{k}.ks"), ks)?;
                if ks < 0.0 {
                    return Err((format!("{k}.ks"), format!("{ks} must be >= 0")));
                }
            }
            if m.kratio.is_some() {
                return Err((
                    format!("{k}.kratio"),
                    "give `kratio` only with `emod`".into(),
                ));
            }
        }
        (Some(_), Some(_)) => {
            return Err((
                format!("{k}.kn"),
                "give either `emod` (with `kratio`) or `kn`, not both".into(),
            ));
        }
        (None, None) if m.model == ModelKind::HookeHistory => {
            return Err((
                format!("{k}.kn"),
                "missing: hooke_history needs `kn` (N/m)".into(),
            ));
        }
        (None, None) => {
            return Err((
                format!("{k}.emod"),
                "missing: give `emod` and `kratio`, or `kn`".into(),
            ));
        }
    }
    in_range(&format!("{k}.friction"), m.friction, 0.0, 1e6, false)?;
    let is_csb = m.model == ModelKind::Csb;
    let bonded = matches!(m.model, ModelKind::LinearContactBond | ModelKind::Csb);
    if !is_csb {
        for (name, v) in [
            ("eps_y", m.eps_y),
            ("eps_ysc", m.eps_ysc),
            ("eps_ysc_factor", m.eps_ysc_factor),
            ("rsc", m.rsc),
        ] {
            if v.is_some() {
                return Err((
                    format!("{k}.{name}"),
                    format!("is a CSB parameter; the {:?} model has none", m.model),
                ));
            }
        }
    }
    if !bonded {
        for (name, v) in [
            ("tensile_strength", m.tensile_strength),
            ("shear_strength", m.shear_strength),
        ] {
            if v.is_some() {
                return Err((
                    format!("{k}.{name}"),
                    format!("is a bond parameter; the {:?} model has no bond", m.model),
                ));
            }
        }
        if m.strength_unit.is_some() {
            return Err((
                format!("{k}.strength_unit"),
                format!("is a bond parameter; the {:?} model has no bond", m.model),
            ));
        }
    }
    if bonded {
        for (name, v) in [
            ("tensile_strength", m.tensile_strength),
            ("shear_strength", m.shear_strength),
        ] {
            let v = v.ok_or_else(|| {
                (
                    format!("{k}.{name}"),
                    "missing: bonded models need both strengths (>= 0)".to_string(),
                )
            })?;
            finite(&format!("{k}.{name}"), v)?;
            if v < 0.0 {
                return Err((format!("{k}.{name}"), format!("{v} must be >= 0")));
            }
        }
    }
    if is_csb {
        match (m.eps_y, m.eps_ysc, m.eps_ysc_factor) {
            (Some(e), None, None) => {
                in_range(&format!("{k}.eps_y"), e, 0.0, 1.0, false)?;
            }
            (None, Some(e), Some(f)) => {
                positive(&format!("{k}.eps_ysc"), e)?;
                positive(&format!("{k}.eps_ysc_factor"), f)?;
                in_range(
                    &format!("{k}.eps_ysc x eps_ysc_factor"),
                    e * f,
                    0.0,
                    1.0,
                    false,
                )?;
            }
            (Some(_), None, Some(_)) => {
                return Err((
                    format!("{k}.eps_ysc_factor"),
                    "maps `eps_ysc` to eps_y; with `eps_y` given directly leave it out".into(),
                ));
            }
            (None, Some(_), None) => {
                return Err((
                    format!("{k}.eps_ysc_factor"),
                    "missing: `eps_ysc` is mapped to eps_y = eps_ysc x eps_ysc_factor (spec Section 8); state the factor".into(),
                ));
            }
            (None, None, _) => {
                return Err((
                    format!("{k}.eps_y"),
                    "missing: CSB needs `eps_y`, or `eps_ysc` with `eps_ysc_factor`".into(),
                ));
            }
            _ => {
                return Err((
                    format!("{k}.eps_y"),
                    "give either `eps_y` or `eps_ysc` with `eps_ysc_factor`, not both".into(),
                ));
            }
        }
        let rsc = m.rsc.ok_or_else(|| {
            (
                format!("{k}.rsc"),
                "missing: CSB needs `rsc` in [0, 1]".to_string(),
            )
        })?;
        in_range(&format!("{k}.rsc"), rsc, 0.0, 1.0, false)?;
    }
    Ok(())
}

fn output(o: &OutputSection) -> Result<(), Failure> {
    if o.checkpoint_every == Some(0) {
        return Err((
            "output.checkpoint_every".into(),
            "0 is not allowed: give a number of steps >= 1, or leave the key out".into(),
        ));
    }
    Ok(())
}

fn motion(m: &Motion) -> Result<(), Failure> {
    in_range("motion.local_damping", m.local_damping, 0.0, 1.0, true)?;
    in_range("motion.safety", m.safety, 1e-6, 1.0, false)?;
    if matches!(m.time_step, TimeStepEntry::Fixed(_)) && m.safety != default_safety() {
        return Err((
            "motion.safety".into(),
            "scales the automatic step; with a fixed `time_step` it does nothing: leave it out or set `time_step = \"auto\"`".into(),
        ));
    }
    vector("motion.gravity", m.gravity)?;
    let skin = m.skin_factor();
    positive("motion.skin", skin)?;
    if skin > MAX_SKIN {
        // a skin of many radii lists nearly every pair of balls: correct, and very slow
        return Err((
            "motion.skin".into(),
            format!(
                "{skin} is above the allowed {MAX_SKIN} (in mean ball radii; the default is 0.2)"
            ),
        ));
    }
    in_range("motion.density_scaling", m.density_scaling, 1.0, 1e6, false)?;
    if m.measure_every == 0 {
        return Err(("motion.measure_every".into(), "must be >= 1".into()));
    }
    match &m.time_step {
        TimeStepEntry::Fixed(dt) => {
            positive("motion.time_step", *dt)?;
        }
        TimeStepEntry::Keyword(k) if k == "auto" => {}
        TimeStepEntry::Keyword(k) => {
            return Err((
                "motion.time_step".into(),
                format!("`{k}`: allowed are \"auto\" or a step in seconds > 0"),
            ));
        }
    }
    Ok(())
}

/// Checks stage `index` (`st`, keys under `k`).
fn stage(st: &Stage, index: usize, k: &str, s: &Scenario) -> Result<(), Failure> {
    let nballs = s.bodies.balls.len() as u32;
    // ids are known here only when every ball is listed: balls from a file or a packing
    // are counted when the stage starts
    let listed_only = s.bodies.sample.is_none()
        && s.bodies.xyzr.is_none()
        && !s.stages[..index].iter().any(|o| o.pack.is_some());
    for (i, a) in st.ball_velocity.iter().enumerate() {
        let kk = format!("{k}.ball_velocity[{i}]");
        vector(&format!("{kk}.velocity"), a.velocity)?;
        if listed_only && a.ball >= nballs {
            return Err((
                format!("{kk}.ball"),
                format!("no ball {}: the scene lists {nballs} balls", a.ball),
            ));
        }
    }
    for (i, a) in st.wall_velocity.iter().enumerate() {
        vector(&format!("{k}.wall_velocity[{i}].velocity"), a.velocity)?;
    }
    if let Some(c) = &st.contact {
        if let Some(m) = &c.ball_ball {
            model(m, &format!("{k}.contact.ball_ball"))?;
        }
        if let Some(m) = &c.ball_wall {
            model(m, &format!("{k}.contact.ball_wall"))?;
        }
    }
    if let Some(d) = st.local_damping {
        in_range(&format!("{k}.local_damping"), d, 0.0, 1.0, true)?;
    }
    if let Some(p) = &st.pack {
        let kk = format!("{k}.pack");
        positive(&format!("{kk}.box_edge"), p.box_edge)?;
        positive(&format!("{kk}.radius_min"), p.radius_min)?;
        positive(&format!("{kk}.radius_max"), p.radius_max)?;
        if p.radius_max < p.radius_min {
            return Err((
                format!("{kk}.radius_max"),
                format!("{} is below radius_min {}", p.radius_max, p.radius_min),
            ));
        }
        positive(&format!("{kk}.scale"), p.scale)?;
        in_range(&format!("{kk}.porosity"), p.porosity, 0.2, 0.9, false)?;
        in_range(
            &format!("{kk}.insertion_fraction"),
            p.insertion_fraction,
            0.05,
            1.0,
            false,
        )?;
        if p.radius_max * p.scale * 4.0 > p.box_edge {
            return Err((
                format!("{kk}.scale"),
                "balls this large do not fit the box (2 diameters per edge at least)".into(),
            ));
        }
        let expected = crate::systems::packing::expected_ball_count(&p.spec(1.0));
        if expected > MAX_PACKED_BALLS {
            return Err((
                format!("{kk}.box_edge"),
                format!(
                    "the packing would make about {expected:.3e} balls, above the allowed {MAX_PACKED_BALLS:.0e}: a smaller box or a larger scale"
                ),
            ));
        }
        if p.candidates == 0 || p.grow_steps == 0 || p.grow_increments == 0 {
            return Err((
                kk.to_string(),
                "candidates, grow_steps and grow_increments must be >= 1".into(),
            ));
        }
        if p.candidates > MAX_CANDIDATES {
            // each ball's placement tries them all, before any step (and any Ctrl-C) is seen
            return Err((
                format!("{kk}.candidates"),
                format!(
                    "{} is above the allowed {MAX_CANDIDATES}: give 1 to {MAX_CANDIDATES} (default 8)",
                    p.candidates
                ),
            ));
        }
        if s.bodies.density.is_none() {
            return Err((
                "bodies.density".into(),
                "missing: packing needs the ball density (kg/m^3)".into(),
            ));
        }
        if s.contact.ball_wall.is_none() {
            return Err((
                "contact.ball_wall".into(),
                "missing section: packing makes walls, so it needs a ball-wall contact model"
                    .into(),
            ));
        }
    }
    if let Some(sp) = &st.specimen {
        positive(&format!("{k}.specimen.area"), sp.area)?;
    }
    if let Some(f) = &st.save_sample {
        plain_name(
            &format!("{k}.save_sample"),
            f,
            "it is written in the output folder",
        )?;
        // the run's own files (tables, charts, summary, checkpoint) never end in `.csbs`,
        // except the checkpoint, which `--resume` must find as it wrote it
        if !f.ends_with(".csbs") || f == crate::checkpoint::FILE_NAME {
            return Err((
                format!("{k}.save_sample"),
                format!(
                    "`{f}`: a sample file's name ends in `.csbs` and is not `{}` (the run's checkpoint)",
                    crate::checkpoint::FILE_NAME
                ),
            ));
        }
    }
    if let Some(b) = &st.bond {
        bond_model(index, k, s)?;
        finite(&format!("{k}.bond.gap_tolerance"), b.gap_tolerance)?;
        if b.gap_tolerance < 0.0 {
            return Err((
                format!("{k}.bond.gap_tolerance"),
                format!("{} must be >= 0", b.gap_tolerance),
            ));
        }
    }
    if let Some(sv) = &st.servo {
        servo(sv, &format!("{k}.servo"), specimen_defined(s, index))?;
    }
    for (i, r) in st.record.iter().enumerate() {
        if r.every == 0 {
            return Err((format!("{k}.record[{i}].every"), "must be >= 1".into()));
        }
        if let Some(j) = st.record[..i].iter().position(|o| o.table == r.table) {
            return Err((
                format!("{k}.record[{i}].table"),
                format!(
                    "`{}` is recorded already by record[{j}]: one entry a table",
                    r.table.file_stem()
                ),
            ));
        }
        // the table's rows are the specimen's readings: without one nothing would be written
        if r.table == TableKind::StressStrain && !specimen_defined(s, index) {
            return Err((
                format!("{k}.record[{i}].table"),
                "\"stress_strain\" needs a specimen: add `specimen = { top, bottom, area }` to this or an earlier stage".into(),
            ));
        }
    }
    if let Some(sn) = &st.snapshots {
        snapshots(sn, &format!("{k}.snapshots"), index, s)?;
    }
    if let Some(u) = &st.until {
        let set = [
            u.steps.is_some(),
            u.time.is_some(),
            u.overlap_above.is_some(),
            u.overlap_below.is_some(),
            u.unbalanced_force_ratio.is_some(),
            u.strain.is_some(),
            u.cycles.is_some(),
        ]
        .iter()
        .filter(|x| **x)
        .count();
        if set != 1 {
            return Err((
                format!("{k}.until"),
                format!(
                    "give exactly one condition (steps, time, overlap_above, overlap_below, unbalanced_force_ratio, strain, cycles); found {set}"
                ),
            ));
        }
        if u.steps == Some(0) {
            return Err((
                format!("{k}.until.steps"),
                "must be >= 1 (0 steps end the stage at once; leave `until` out for a stage of actions alone)".into(),
            ));
        }
        if let Some(n) = u.cycles {
            servo_cycles(st, k, n)?;
        }
        if let Some(t) = u.time {
            positive(&format!("{k}.until.time"), t)?;
        }
        if let Some(x) = u.overlap_above {
            finite(&format!("{k}.until.overlap_above"), x)?;
        }
        if let Some(x) = u.overlap_below {
            finite(&format!("{k}.until.overlap_below"), x)?;
        }
        if let Some(x) = u.strain {
            in_range(&format!("{k}.until.strain"), x, -1.0, 1.0, true)?;
            if x == 0.0 {
                return Err((
                    format!("{k}.until.strain"),
                    "0 holds at once: give a strain in [-1, 1) other than 0 (compression positive, extension negative)".into(),
                ));
            }
            if !specimen_defined(s, index) {
                return Err((format!("{k}.until.strain"), "needs a specimen: add `specimen = { top, bottom, area }` to this or an earlier stage".into()));
            }
        }
        if let Some(x) = u.unbalanced_force_ratio {
            positive(&format!("{k}.until.unbalanced_force_ratio"), x)?;
        }
    }
    if st.max_steps == Some(0) {
        return Err((format!("{k}.max_steps"), "must be >= 1".into()));
    }
    if st.until.is_none() {
        // a stage without a condition takes no steps: what acts over steps has no effect
        let idle = [
            ("max_steps", st.max_steps.is_some()),
            ("record", !st.record.is_empty()),
            ("snapshots", st.snapshots.is_some()),
            ("servo", st.servo.is_some()),
        ];
        if let Some((key, _)) = idle.iter().find(|(_, set)| *set) {
            return Err((
                format!("{k}.{key}"),
                "acts over steps, and a stage without `until` takes none: add an `until` condition"
                    .into(),
            ));
        }
    }
    Ok(())
}

/// The largest Verlet skin, in mean ball radii: over twelve times the largest that the speed
/// figures tried (0.4, docs/performance.md "Verlet skin"), where the lists already hold far
/// more pairs than touch.
const MAX_SKIN: f64 = 5.0;

/// The most placement candidates a packed ball may try: far more than a packing gains from
/// (the least overlapping of 8 is the default), so that a typo does not stall the packing.
const MAX_CANDIDATES: u32 = 1000;

/// The most balls a packing may make: far above any sample this machine holds (about 4 KB
/// a ball), so that a unit slip in `box_edge` is refused, not a memory exhaustion.
const MAX_PACKED_BALLS: f64 = 1e8;

/// A bond acts only under a bonded ball-ball model: the one in force at this stage or one
/// that a later stage switches to.
fn bond_model(index: usize, k: &str, s: &Scenario) -> Result<(), Failure> {
    let bonded =
        |m: &ContactModelEntry| matches!(m.model, ModelKind::LinearContactBond | ModelKind::Csb);
    fn switch(o: &Stage) -> Option<&ContactModelEntry> {
        o.contact.as_ref().and_then(|c| c.ball_ball.as_ref())
    }
    let in_force = s.stages[..=index]
        .iter()
        .rev()
        .find_map(switch)
        .or(s.contact.ball_ball.as_ref());
    let later = s.stages[index + 1..].iter().filter_map(switch).any(bonded);
    if in_force.is_some_and(bonded) || later {
        return Ok(());
    }
    let name = in_force.map_or("no".to_string(), |m| format!("{:?}", m.model));
    Err((
        format!("{k}.bond"),
        format!(
            "the ball-ball model in force is {name}, which carries no bond, and no later stage switches to `linear_contact_bond` or `csb`: a bond would do nothing"
        ),
    ))
}

/// Whether stage `index` or an earlier one defines the specimen.
fn specimen_defined(s: &Scenario, index: usize) -> bool {
    s.stages[..=index].iter().any(|o| o.specimen.is_some())
}

fn snapshots(sn: &SnapshotsEntry, k: &str, index: usize, s: &Scenario) -> Result<(), Failure> {
    for (i, e) in sn.strains.iter().enumerate() {
        in_range(&format!("{k}.strains[{i}]"), *e, -1.0, 1.0, true)?;
        if i > 0 && *e <= sn.strains[i - 1] {
            return Err((
                format!("{k}.strains[{i}]"),
                format!(
                    "{e} does not exceed the strain before it ({}): list strains in increasing order",
                    sn.strains[i - 1]
                ),
            ));
        }
    }
    if !(1..=10_000).contains(&sn.layers) {
        return Err((
            format!("{k}.layers"),
            format!("{} is outside the allowed range [1, 10000]", sn.layers),
        ));
    }
    if sn.vtk_every == Some(0) {
        return Err((format!("{k}.vtk_every"), "must be >= 1".into()));
    }
    if !specimen_defined(s, index) {
        return Err((
            k.to_string(),
            "needs a specimen: add `specimen = { top, bottom, area }` to this or an earlier stage"
                .into(),
        ));
    }
    Ok(())
}

fn stress_value(key: &str, v: &StressEntry) -> Result<(), Failure> {
    match v {
        StressEntry::Pa(x) => finite(key, *x).map(|_| ()),
        StressEntry::Keyword(w) if w == "current" => Ok(()),
        StressEntry::Keyword(w) => Err((
            key.into(),
            format!("`{w}`: allowed are a stress in Pa or \"current\""),
        )),
    }
}

fn servo(sv: &ServoEntry, k: &str, specimen: bool) -> Result<(), Failure> {
    if !specimen {
        return Err((
            k.into(),
            "needs a specimen (its area turns the wall force into a stress): add `specimen = { top, bottom, area }` to this or an earlier stage".into(),
        ));
    }
    finite(&format!("{k}.gain"), sv.gain)?;
    if !(sv.gain > 0.0 && sv.gain < 1.0) {
        return Err((
            format!("{k}.gain"),
            format!("{} is outside the allowed range (0, 1)", sv.gain),
        ));
    }
    positive(&format!("{k}.max_speed"), sv.max_speed)?;
    let misplaced = |name: &str, kind: &str| -> Failure {
        (
            format!("{k}.{name}"),
            format!("is not a parameter of a `{kind}` target"),
        )
    };
    match sv.target {
        ServoTargetKind::Constant => {
            let v = sv.stress.as_ref().ok_or_else(|| {
                (
                    format!("{k}.stress"),
                    "missing: a constant target needs `stress` (Pa or \"current\")".to_string(),
                )
            })?;
            stress_value(&format!("{k}.stress"), v)?;
            if sv.s_max.is_some() {
                return Err(misplaced("s_max", "constant"));
            }
            if sv.s_min_ratio.is_some() {
                return Err(misplaced("s_min_ratio", "constant"));
            }
            if sv.period.is_some() {
                return Err(misplaced("period", "constant"));
            }
        }
        ServoTargetKind::Cosine => {
            let v = sv.s_max.as_ref().ok_or_else(|| {
                (
                    format!("{k}.s_max"),
                    "missing: a cosine target needs `s_max` (Pa or \"current\")".to_string(),
                )
            })?;
            stress_value(&format!("{k}.s_max"), v)?;
            let period = sv.period.ok_or_else(|| {
                (
                    format!("{k}.period"),
                    "missing: a cosine target needs `period` (s)".to_string(),
                )
            })?;
            positive(&format!("{k}.period"), period)?;
            if let Some(r) = sv.s_min_ratio {
                in_range(&format!("{k}.s_min_ratio"), r, 0.0, 1.0, false)?;
            }
            if sv.stress.is_some() {
                return Err(misplaced("stress", "cosine"));
            }
        }
    }
    Ok(())
}

fn servo_cycles(st: &Stage, k: &str, n: f64) -> Result<(), Failure> {
    positive(&format!("{k}.until.cycles"), n)?;
    if st.servo.as_ref().map(|s| s.target) != Some(ServoTargetKind::Cosine) {
        return Err((
            format!("{k}.until.cycles"),
            "counts periods of this stage's servo target: add `servo = { ..., target = \"cosine\", period = ... }`".into(),
        ));
    }
    if !st.record.iter().any(|r| r.table == TableKind::StressStrain) {
        return Err((
            format!("{k}.until.cycles"),
            "the cycles are measured on the stress-strain record: add `record = [{ table = \"stress_strain\" }]` to this stage".into(),
        ));
    }
    Ok(())
}

//! Components of the three kinds of entity: balls, walls and contacts.
//!
//! Every ball carries the same set of table components, and so does every contact, so each
//! kind lives in exactly one bevy table: the hot systems walk those table columns as
//! slices (see [`crate::table`]). Rare per-entity tags must use sparse-set storage so that
//! they do not split the table.

use bevy_ecs::prelude::*;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Marks a ball entity; queries filter on it so that other entities never enter ball slices.
#[derive(Component, Clone, Copy, Debug, Default)]
pub struct Ball;

/// Stable identity of a ball: its index in the input (sample file, generator, scenario list).
/// Outputs are sorted by it.
#[derive(
    Component, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct BallId(pub u32);

/// Centre of a ball, m.
///
/// The column keeps a summary tick, so that the broad phase learns in one read whether any
/// position was written outside integration (which bypasses change detection).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[component(summary_tick)]
pub struct Position(pub DVec3);

/// Translational velocity, m/s (leapfrog: the value at the last half step).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Velocity(pub DVec3);

/// Angular velocity, rad/s; only integrated when the scene schedules rotation.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AngularVelocity(pub DVec3);

/// Sum of contact forces on a ball in the current step, N (before damping and gravity).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Force(pub DVec3);

/// Sum of contact moments on a ball in the current step, N m.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Torque(pub DVec3);

/// Ball radius, m.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Radius(pub f64);

/// Inertial mass, kg (density scaling changes it, the radius does not).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Mass(pub f64);

/// Moment of inertia of a solid sphere, 2/5 m R^2, kg m^2.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MomentOfInertia(pub f64);

/// How a ball moves: by Newton's law, or with a prescribed velocity (the paper's driven ball).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum BallMotion {
    /// Integrated from the forces on it.
    #[default]
    Free,
    /// Keeps its velocity whatever the forces; still moves and still loads its contacts.
    Prescribed,
}

/// Position at the start of loading, so that displacement fields can be reported.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReferencePosition(pub DVec3);

/// Marks a wall entity.
#[derive(Component, Clone, Copy, Debug, Default)]
pub struct Wall;

/// Stable identity of a wall; contacts store it, so it is never reused within a run.
#[derive(
    Component, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct WallId(pub u32);

/// An infinite plane: a point on it and the unit normal pointing into the domain (toward the balls).
#[derive(Component, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WallPlane {
    /// A point of the plane, m.
    pub point: DVec3,
    /// Unit normal pointing toward the balls.
    pub normal: DVec3,
}

/// Wall translation velocity, m/s: prescribed, or set each step by a servo.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WallVelocity(pub DVec3);

/// Force the balls exert on the wall in the current step, N.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WallForce(pub DVec3);

/// Name a scenario uses for a wall (`z+`, `top`, ...).
#[derive(Component, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct WallName(pub String);

/// Marks a contact entity.
#[derive(Component, Clone, Copy, Debug, Default)]
pub struct Contact;

/// Bit set in [`ContactEnds::b`] when body 2 is a wall; the low bits then hold its [`WallId`].
pub const WALL_BIT: u32 = 1 << 31;

/// The two bodies of a contact, as dense ball rows (and a wall id for ball-wall contacts).
///
/// Rows are resolved when the contact is made, so the force kernel indexes ball columns
/// directly instead of looking entities up every step. Contacts are kept sorted by `(a, b)`.
#[derive(
    Component,
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
)]
pub struct ContactEnds {
    /// Row of body 1, always a ball.
    pub a: u32,
    /// Row of body 2 (a ball), or `WALL_BIT | wall id`.
    pub b: u32,
}

impl ContactEnds {
    /// Whether body 2 is a wall.
    #[inline]
    pub fn is_wall(&self) -> bool {
        self.b & WALL_BIT != 0
    }
    /// The wall id of a ball-wall contact.
    #[inline]
    pub fn wall(&self) -> u32 {
        self.b & !WALL_BIT
    }
    /// The contact-model group: ball-wall when body 2 is a wall.
    #[inline]
    pub fn group(&self) -> ContactGroup {
        if self.is_wall() {
            ContactGroup::BallWall
        } else {
            ContactGroup::BallBall
        }
    }
}

/// Which contact-model slot of [`crate::systems::contact::model::ContactModels`] a contact uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum ContactGroup {
    /// Between two balls.
    #[default]
    BallBall = 0,
    /// Between a ball and a wall.
    BallWall = 1,
}

/// Bit flags of a contact's law state.
pub mod flags {
    /// The contact carries a bond (LCB or CSB): tension and unlimited shear allowed.
    pub const BONDED: u8 = 1;
    /// CSB: the contact has yielded in compression and now carries at most its residual force.
    pub const YIELDED: u8 = 2;
    /// The bond broke (never re-forms).
    pub const BROKEN: u8 = 4;
    /// The shear force sits on the Coulomb limit.
    pub const SLIDING: u8 = 8;
}

/// Contact stiffnesses, resolved when the contact is made (deformability method, spec
/// Section 3) and again when a stage switches a group's model.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactStiffness {
    /// Normal stiffness, N/m.
    pub kn: f64,
    /// Shear stiffness, N/m.
    pub ks: f64,
}

/// The law history of a contact: what a bond or a crushed contact remembers (spec
/// Section 4). Linear contacts never touch it, so frictionless linear scenes do not pay for
/// reading or writing it.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactState {
    /// CSB plastic overlap `delta_p`, m.
    pub plastic_overlap: f64,
    /// CSB elastic force reached at yield `F_y`, N (0 before yield).
    pub yield_force: f64,
    /// Overlap at which the bond was made force-free, m (0 unless bonded with
    /// `reference = "current"`); CSB yield counts the overlap beyond it.
    pub reference_overlap: f64,
    /// [`flags`] bits.
    pub flags: u8,
}

impl ContactState {
    /// Whether a flag bit is set.
    #[inline]
    pub fn has(&self, flag: u8) -> bool {
        self.flags & flag != 0
    }

    /// Sets or clears [`flags::SLIDING`]: every law with a Coulomb cap, scalar or on lanes,
    /// writes it so.
    #[inline(always)]
    pub fn set_sliding(&mut self, sliding: bool) {
        if sliding {
            self.flags |= flags::SLIDING;
        } else {
            self.flags &= !flags::SLIDING;
        }
    }
}

/// What the last force evaluation found, for statistics and outputs (never read by laws).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactReading {
    /// Normal force, N, compressive positive (the law's force, without dashpots).
    pub normal_force: f64,
    /// Overlap, m (negative: a gap).
    pub overlap: f64,
}

/// Stored shear force (the shear history), N; rotated onto the tangent plane every step.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShearForce(pub DVec3);

/// Total force body 1 exerts on body 2 in this step, N (body 1 receives its negative).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactForce(pub DVec3);

/// Moments of the contact force about the two ball centres, N m; written only with rotation.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactMoments {
    /// Moment on body 1.
    pub on_a: DVec3,
    /// Moment on body 2 (unused for walls).
    pub on_b: DVec3,
}

/// The table components every contact has; every spawn of a contact uses it, so that all
/// contacts stay in one table.
pub type ContactBundle = (
    Contact,
    ContactEnds,
    ContactStiffness,
    ContactState,
    ContactReading,
    ShearForce,
    ContactForce,
    ContactMoments,
);

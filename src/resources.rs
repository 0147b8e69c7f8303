//! Scene-wide resources that the core systems read: clock, time step, motion settings,
//! which parts of the model the scene needs, and the run's health.

use bevy_ecs::prelude::*;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Simulated time and step count.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SimClock {
    /// Steps taken.
    pub step: u64,
    /// Simulated time, s.
    pub time: f64,
}

/// How the time step is chosen (spec Section 5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum TimeStepRule {
    /// A fixed step, s; refused when above the critical step.
    Fixed(f64),
    /// `safety x min sqrt(m / k)`, re-evaluated at every neighbour-list rebuild.
    Auto {
        /// Safety factor in (0, 1].
        safety: f64,
    },
}

/// The time step in force and the rule that sets it.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimeStep {
    /// Current step, s.
    pub dt: f64,
    /// Rule.
    pub rule: TimeStepRule,
    /// Critical step `min sqrt(m / k)` at the last evaluation, s (infinite if unconstrained).
    pub critical: f64,
}

impl Default for TimeStep {
    fn default() -> Self {
        Self {
            dt: 0.0,
            rule: TimeStepRule::Auto { safety: 0.8 },
            critical: f64::INFINITY,
        }
    }
}

/// Body force per unit of the balls' inertial mass, m/s^2: gravity divided by the density
/// scaling, so that a scaled mass still weighs what the material's mass weighs (the scaling
/// changes inertia, not the load).
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Gravity(pub DVec3);

/// How far the balls moved in the integrations since the broad phase last took the figure:
/// the sum of each integration's largest `|v dt|`, m, a bound on any ball's travel but for
/// the rounding of the positions' sums, which the broad phase adds from `steps`. It adds
/// the figures up between its passes over the balls and skips them while the sum is inside
/// the skin's limits ([`crate::systems::broadphase::check_displacements`]).
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq)]
pub struct BallTravel {
    /// Metres since the last take; 0 when no integration ran since.
    pub since_taken: f64,
    /// Integrations since the last take.
    pub steps: u64,
}

/// Local non-viscous damping coefficient alpha (spec Section 5; PFC default 0.7).
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LocalDamping(pub f64);

/// Which parts of the model the scene pays for. A frictionless, bond-free scene has no
/// shear state; a scene without rotation skips moments and spin.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelFeatures {
    /// Shear springs, friction and bond shear.
    pub shear: bool,
    /// Ball rotation (moments, angular velocity).
    pub rotation: bool,
}

/// Why a run stopped early: what went wrong, where, and what to try.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// Step at which it was detected.
    pub step: u64,
    /// What happened, naming the ball or contact.
    pub message: String,
    /// A suggestion (usually a time step).
    pub suggestion: String,
}

impl std::fmt::Display for Diagnosis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "step {}: {}", self.step, self.message)?;
        if !self.suggestion.is_empty() {
            write!(f, " ({})", self.suggestion)?;
        }
        Ok(())
    }
}

impl std::error::Error for Diagnosis {}

/// The run's health: systems report the first failure here and the stepper stops.
#[derive(Resource, Clone, Debug, Default)]
pub struct Health {
    /// First failure seen, if any.
    pub failure: Option<Diagnosis>,
}

impl Health {
    /// Records a failure unless one is already recorded (the first cause is the useful one).
    pub fn fail(&mut self, step: u64, message: String, suggestion: String) {
        if self.failure.is_none() {
            self.failure = Some(Diagnosis {
                step,
                message,
                suggestion,
            });
        }
    }
}

//! Contact-model parameters and the per-group model table (PFC's contact model assignment).
//!
//! Two groups: ball-ball and ball-wall. Each has one model with its parameters; a stage can
//! switch a group's model (packing uses frictionless linear contacts, loading uses CSB).

use bevy_ecs::prelude::*;
use serde::{Deserialize, Serialize};

pub use super::hooke_history::HookeHistoryParams;
use super::stiffness::{PairSize, StiffnessRule};
use crate::components::ContactGroup;

/// How bond strengths given in a scenario are read (spec Section 8: the paper's "1.5e3 Pa").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StrengthUnit {
    /// Stresses in Pa, multiplied by the bond area `pi r^2`.
    #[default]
    Stress,
    /// Forces in N, used as given.
    Force,
}

/// Tensile and shear strength of a bond.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BondStrength {
    /// Tensile strength (Pa or N, per `unit`).
    pub tensile: f64,
    /// Shear strength (Pa or N, per `unit`).
    pub shear: f64,
    /// How the two numbers are read.
    pub unit: StrengthUnit,
}

impl BondStrength {
    /// `(T_F, S_F)` in newtons for a contact of this size.
    #[inline]
    pub fn forces(&self, size: PairSize) -> (f64, f64) {
        match self.unit {
            StrengthUnit::Stress => {
                let a = size.area();
                (self.tensile * a, self.shear * a)
            }
            StrengthUnit::Force => (self.tensile, self.shear),
        }
    }
}

/// Linear contact (spec Section 4): `Fn = kn delta`, Coulomb friction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearParams {
    /// Stiffness rule.
    pub stiffness: StiffnessRule,
    /// Coulomb friction coefficient.
    pub friction: f64,
}

/// Linear contact bond (PFC LCB): tension down to `-T_F`, shear up to `S_F`, then linear.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearContactBondParams {
    /// Stiffness rule.
    pub stiffness: StiffnessRule,
    /// Friction after the bond breaks (and on unbonded contacts).
    pub friction: f64,
    /// Bond strengths.
    pub strength: BondStrength,
}

/// Compression-softening bond (the paper's model, spec Section 4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CsbParams {
    /// Stiffness rule.
    pub stiffness: StiffnessRule,
    /// Friction of unbonded contacts.
    pub friction: f64,
    /// Bond strengths.
    pub strength: BondStrength,
    /// `eps_y`: overlap at yield over `R1 + R2` (after the scenario's eps_ysc mapping).
    pub yield_strain: f64,
    /// Residual stress coefficient RSC in [0, 1]: residual force = RSC x F_y.
    pub rsc: f64,
}

/// One contact model with its parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum ContactModel {
    /// Linear spring with Coulomb friction.
    Linear(LinearParams),
    /// Linear contact bond.
    LinearContactBond(LinearContactBondParams),
    /// Compression-softening bond.
    CompressionSofteningBond(CsbParams),
    /// LAMMPS `gran/hooke/history`: spring-dashpot with shear history (the peer scene).
    HookeHistory(HookeHistoryParams),
}

impl ContactModel {
    /// The stiffness rule of the model.
    pub fn stiffness(&self) -> StiffnessRule {
        match self {
            ContactModel::Linear(p) => p.stiffness,
            ContactModel::LinearContactBond(p) => p.stiffness,
            ContactModel::CompressionSofteningBond(p) => p.stiffness,
            ContactModel::HookeHistory(p) => StiffnessRule::Direct { kn: p.kn, ks: p.kt },
        }
    }
    /// The Coulomb friction coefficient of unbonded contacts.
    pub fn friction(&self) -> f64 {
        match self {
            ContactModel::Linear(p) => p.friction,
            ContactModel::LinearContactBond(p) => p.friction,
            ContactModel::CompressionSofteningBond(p) => p.friction,
            ContactModel::HookeHistory(p) => p.friction,
        }
    }
    /// Whether contacts of this model can carry a bond.
    pub fn bondable(&self) -> bool {
        !matches!(
            self,
            ContactModel::Linear(_) | ContactModel::HookeHistory(_)
        )
    }
    /// Whether the model needs shear state (friction, or bonds that resist shear). The
    /// Hooke-history law always does: it keeps a history and needs the velocities.
    pub fn needs_shear(&self) -> bool {
        let bond_shear = match self {
            ContactModel::HookeHistory(_) => return true,
            ContactModel::Linear(_) => 0.0,
            ContactModel::LinearContactBond(p) => p.strength.shear,
            ContactModel::CompressionSofteningBond(p) => p.strength.shear,
        };
        self.friction() > 0.0 || bond_shear > 0.0
    }
    /// Short name used in outputs.
    pub fn name(&self) -> &'static str {
        match self {
            ContactModel::Linear(_) => "linear",
            ContactModel::LinearContactBond(_) => "linear_contact_bond",
            ContactModel::CompressionSofteningBond(_) => "csb",
            ContactModel::HookeHistory(_) => "hooke_history",
        }
    }
}

/// Optional viscous contact damping (spec Section 5): `F_d = -2 beta sqrt(m_eff kn) v_n`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ViscousDamping {
    /// Critical damping ratio on the normal direction.
    pub normal_ratio: f64,
    /// Critical damping ratio on the shear direction (with `ks`).
    pub shear_ratio: f64,
}

/// The contact model of each group, read by the force kernel every step.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactModels {
    /// Ball-ball contacts.
    pub ball_ball: ContactModel,
    /// Ball-wall contacts.
    pub ball_wall: ContactModel,
    /// Viscous damping added to every contact, if any.
    pub viscous: Option<ViscousDamping>,
}

impl ContactModels {
    /// The model of a group.
    #[inline]
    pub fn get(&self, group: ContactGroup) -> &ContactModel {
        match group {
            ContactGroup::BallBall => &self.ball_ball,
            ContactGroup::BallWall => &self.ball_wall,
        }
    }
    /// Whether any group needs shear state.
    pub fn needs_shear(&self) -> bool {
        self.ball_ball.needs_shear() || self.ball_wall.needs_shear()
    }
    /// Whether any group uses the LAMMPS Hooke-history law.
    pub fn has_hooke_history(&self) -> bool {
        matches!(self.ball_ball, ContactModel::HookeHistory(_))
            || matches!(self.ball_wall, ContactModel::HookeHistory(_))
    }
}

impl Default for ContactModels {
    fn default() -> Self {
        let linear = ContactModel::Linear(LinearParams {
            stiffness: StiffnessRule::Direct { kn: 1.0, ks: 1.0 },
            friction: 0.0,
        });
        Self {
            ball_ball: linear,
            ball_wall: linear,
            viscous: None,
        }
    }
}

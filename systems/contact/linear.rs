//! Linear contact law (spec Section 4): `Fn = max(0, kn delta)`, Coulomb friction on shear.

use crate::components::ContactState;

/// Normal force of a linear contact (absolute form; no tension).
#[inline]
pub fn normal_force(state: &ContactState, overlap: f64) -> f64 {
    (state.kn * overlap).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compressive_only_and_proportional() {
        let s = ContactState {
            kn: 20.0,
            ..Default::default()
        };
        assert_eq!(normal_force(&s, 0.1), 2.0);
        assert_eq!(normal_force(&s, -0.1), 0.0);
        assert_eq!(normal_force(&s, 0.0), 0.0);
    }
}

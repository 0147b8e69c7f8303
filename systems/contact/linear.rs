//! Linear contact law (spec Section 4): `Fn = max(0, kn delta)`, Coulomb friction on shear.

/// Normal force of a linear contact (absolute form; no tension).
#[inline]
pub fn normal_force(kn: f64, overlap: f64) -> f64 {
    (kn * overlap).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compressive_only_and_proportional() {
        assert_eq!(normal_force(20.0, 0.1), 2.0);
        assert_eq!(normal_force(20.0, -0.1), 0.0);
        assert_eq!(normal_force(20.0, 0.0), 0.0);
    }
}

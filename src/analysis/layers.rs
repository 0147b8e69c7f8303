//! Per-layer counts and bulging (spec Section 7; paper Fig. 17: yielded contacts start
//! mid-height and spread in layers; the unconfined sample bulges).
//!
//! The sample height `[z_lo, z_hi]` is cut into `layers` equal horizontal slabs,
//! numbered from the bottom. Layer `i` holds `z_lo + i h <= z < z_lo + (i + 1) h`
//! (interior boundaries belong to the upper layer, up to rounding), the top layer also
//! holds `z == z_hi`, and values outside the range are counted in the nearest end layer:
//! a contact or ball that has moved slightly past a platen is still part of that end of
//! the sample. NaN values are skipped. Invalid geometry (`layers == 0`, `z_lo >= z_hi`,
//! non-finite bounds) gives empty results.

/// Radial displacement statistics of one layer, for bulge profiles.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LayerMean {
    /// Bottom of the layer.
    pub z_lo: f64,
    /// Top of the layer.
    pub z_hi: f64,
    /// Number of points that contributed (points on the axis are not counted).
    pub count: u64,
    /// Mean distance of the reference positions from the axis; `None` if `count == 0`.
    pub mean_radius: Option<f64>,
    /// Mean outward radial displacement; `None` if `count == 0`.
    pub mean_radial_displacement: Option<f64>,
}

/// True when the layer geometry can be used.
fn valid(z_lo: f64, z_hi: f64, layers: usize) -> bool {
    layers > 0 && z_lo.is_finite() && z_hi.is_finite() && z_lo < z_hi
}

/// Layer of height `z` under the rules in the module docs (out-of-range values clamp
/// to the end layers); `None` for NaN or invalid geometry.
pub fn layer_index(z: f64, z_lo: f64, z_hi: f64, layers: usize) -> Option<usize> {
    if z.is_nan() || !valid(z_lo, z_hi, layers) {
        return None;
    }
    let f = (z - z_lo) / (z_hi - z_lo) * layers as f64;
    if f <= 0.0 {
        return Some(0);
    }
    Some((f.floor() as usize).min(layers - 1))
}

/// Count of values per layer, bottom first (out-of-range values in the end layers).
pub fn layer_histogram(
    z_values: impl IntoIterator<Item = f64>,
    z_lo: f64,
    z_hi: f64,
    layers: usize,
) -> Vec<u64> {
    if !valid(z_lo, z_hi, layers) {
        return Vec::new();
    }
    let mut h = vec![0u64; layers];
    for i in z_values
        .into_iter()
        .filter_map(|z| layer_index(z, z_lo, z_hi, layers))
    {
        h[i] += 1;
    }
    h
}

/// `(bottom, top)` of each layer, bottom first; the last top is exactly `z_hi`.
pub fn layer_bounds(z_lo: f64, z_hi: f64, layers: usize) -> Vec<(f64, f64)> {
    if !valid(z_lo, z_hi, layers) {
        return Vec::new();
    }
    let edge = |i: usize| {
        if i == layers {
            z_hi
        } else {
            z_lo + (z_hi - z_lo) * (i as f64 / layers as f64)
        }
    };
    (0..layers).map(|i| (edge(i), edge(i + 1))).collect()
}

/// Bulge profile: per layer (by reference height), the mean outward radial displacement
/// of `(reference position, displacement)` pairs. The radial direction is the unit
/// vector from the vertical axis through `axis_xy` to the reference position, in the
/// horizontal plane; the displacement is projected on it, so tangential and vertical
/// motion do not count. Points exactly on the axis (no radial direction) and points
/// with non-finite values are skipped.
pub fn radial_profile(
    points: impl IntoIterator<Item = ([f64; 3], [f64; 3])>,
    axis_xy: [f64; 2],
    z_lo: f64,
    z_hi: f64,
    layers: usize,
) -> Vec<LayerMean> {
    let bounds = layer_bounds(z_lo, z_hi, layers);
    if bounds.is_empty() {
        return Vec::new();
    }
    let mut count = vec![0u64; layers];
    let mut sum_r = vec![0.0f64; layers];
    let mut sum_u = vec![0.0f64; layers];
    for (x, u) in points {
        if !x.iter().chain(&u).all(|v| v.is_finite()) {
            continue;
        }
        let (dx, dy) = (x[0] - axis_xy[0], x[1] - axis_xy[1]);
        let r = dx.hypot(dy);
        if !(r > 0.0 && r.is_finite()) {
            continue;
        }
        let Some(i) = layer_index(x[2], z_lo, z_hi, layers) else {
            continue;
        };
        count[i] += 1;
        sum_r[i] += r;
        sum_u[i] += (u[0] * dx + u[1] * dy) / r;
    }
    bounds
        .into_iter()
        .enumerate()
        .map(|(i, (lo, hi))| {
            let n = count[i];
            let mean = |s: f64| (n > 0).then(|| s / n as f64);
            LayerMean {
                z_lo: lo,
                z_hi: hi,
                count: n,
                mean_radius: mean(sum_r[i]),
                mean_radial_displacement: mean(sum_u[i]),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_known_counts() {
        let z = (0..=100).map(|i| i as f64);
        let h = layer_histogram(z, 0.0, 100.0, 10);
        // 0..9 in layer 0, ..., 90..99 and 100 (== z_hi) in the top layer.
        assert_eq!(h, vec![10, 10, 10, 10, 10, 10, 10, 10, 10, 11]);
        let h = layer_histogram(
            [-5.0, f64::NEG_INFINITY, 150.0, f64::INFINITY, f64::NAN, 0.5],
            0.0,
            1.0,
            4,
        );
        assert_eq!(h, vec![2, 0, 1, 2]);
        assert!(layer_histogram([1.0], 0.0, 1.0, 0).is_empty());
        assert!(layer_histogram([1.0], 1.0, 1.0, 3).is_empty());
        assert!(layer_histogram([1.0], 0.0, f64::NAN, 3).is_empty());
        assert_eq!(layer_histogram(Vec::new(), 0.0, 1.0, 3), vec![0, 0, 0]);
    }

    #[test]
    fn bounds_tile_the_range() {
        let b = layer_bounds(-0.01, 0.05, 7);
        assert_eq!(b.len(), 7);
        assert_eq!(b[0].0, -0.01);
        assert_eq!(b[6].1, 0.05);
        for w in b.windows(2) {
            assert_eq!(w[0].1, w[1].0);
        }
        for (lo, hi) in &b {
            assert!((hi - lo - 0.06 / 7.0).abs() < 1e-15);
        }
        // Layer centres map to their own layer.
        for (i, (lo, hi)) in b.iter().enumerate() {
            assert_eq!(layer_index(0.5 * (lo + hi), -0.01, 0.05, 7), Some(i));
        }
        assert!(layer_bounds(0.0, 1.0, 0).is_empty());
        assert_eq!(layer_index(f64::NAN, 0.0, 1.0, 3), None);
    }

    #[test]
    fn uniform_radial_expansion() {
        let c = 0.01;
        let axis = [0.3, -0.2];
        let mut pts = Vec::new();
        for k in 0..40 {
            let z = 0.0025 + 0.005 * k as f64; // 0 .. 0.2, 10 layers of 0.02
            for j in 0..12 {
                let r = 0.01 + 0.002 * ((j + k) % 7) as f64;
                let a = 0.5 * j as f64 + 0.1 * k as f64;
                let (dx, dy) = (r * a.cos(), r * a.sin());
                // Radial c r plus a tangential and a vertical part, which must not count.
                let u = [c * dx - 0.003 * dy, c * dy + 0.003 * dx, -0.001 * z];
                pts.push(([axis[0] + dx, axis[1] + dy, z], u));
            }
        }
        pts.push(([axis[0], axis[1], 0.1], [1.0, 1.0, 0.0])); // on the axis: skipped
        pts.push(([f64::NAN, 0.0, 0.1], [1.0, 1.0, 0.0])); // non-finite: skipped
        let prof = radial_profile(pts.iter().copied(), axis, 0.0, 0.2, 10);
        assert_eq!(prof.len(), 10);
        for (i, l) in prof.iter().enumerate() {
            assert_eq!(l.count, 48, "layer {i}");
            let r = l.mean_radius.unwrap();
            let u = l.mean_radial_displacement.unwrap();
            assert!((u - c * r).abs() < 1e-15, "layer {i}: {u} {r}");
            assert!((l.z_lo - 0.02 * i as f64).abs() < 1e-15);
        }
        // Mean radius per layer computed directly.
        let direct: f64 = pts[..48]
            .iter()
            .map(|(x, _)| (x[0] - axis[0]).hypot(x[1] - axis[1]))
            .sum::<f64>()
            / 48.0;
        assert!((prof[0].mean_radius.unwrap() - direct).abs() < 1e-15);
        // Empty layers report no means.
        let prof = radial_profile(pts[..48].iter().copied(), axis, 0.0, 0.2, 10);
        assert_eq!(prof[1].count, 0);
        assert_eq!(prof[1].mean_radial_displacement, None);
        assert!(radial_profile(pts, axis, 0.0, 0.2, 0).is_empty());
    }
}

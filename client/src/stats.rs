//! Sample statistics shared by the studies.

/// Mean and sample standard deviation (n − 1 in the denominator) of `v`;
/// `None` for fewer than two values.
pub fn mean_and_sd(v: &[f64]) -> Option<(f64, f64)> {
    if v.len() < 2 {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
    Some((mean, var.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_sd_of_a_known_series() {
        // Deviations −4, 2, 4, −2 about 0: variance 40 / 3.
        let (m, s) = mean_and_sd(&[-4.0, 2.0, 4.0, -2.0]).expect("four values");
        assert!(m.abs() < 1e-15);
        assert!((s - (40.0f64 / 3.0).sqrt()).abs() < 1e-12, "{s}");
        assert_eq!(mean_and_sd(&[1.0]), None);
        assert_eq!(mean_and_sd(&[]), None);
    }
}

//! `falcon-companion bench`: figures measured beside their baseline in the same run, so a
//! user can run them on their own companion computer and see the ratio.

pub mod adapt;
pub mod link;
pub mod policy;
pub mod sim;
pub mod train;

pub use sim::{SIM_TARGET_REALTIME_FACTOR, SimBench, sim};

/// The `p`-quantile (0..=1) of `values`, which it sorts.
pub fn quantile(values: &mut [f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let index = ((values.len() - 1) as f64 * p).round() as usize;
    values[index]
}

#[cfg(test)]
mod tests {
    #[test]
    fn quantiles_of_a_small_sample() {
        let mut v = vec![5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(super::quantile(&mut v, 0.5), 3.0);
        assert_eq!(super::quantile(&mut v, 1.0), 5.0);
        assert_eq!(super::quantile(&mut v, 0.0), 1.0);
    }
}

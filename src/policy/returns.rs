//! What an imagined trajectory is worth: lambda-returns bootstrapped from the critic, and
//! the scale that normalises them (DreamerV3: the range between the 5th and 95th
//! percentile, tracked by an exponential moving average, never below 1, so that a task
//! whose returns are small is not amplified into noise).

use burn::tensor::Tensor;

/// Lambda-returns `[B, T]` from rewards `r_t` (`[B, 1]` each, `T` of them, the reward of
/// the step from `t` to `t + 1`) and the values `v_{t+1}` of the states they lead to
/// (`T` of them: the start's own value bootstraps nothing):
/// `R_t = r_t + discount ((1 - lambda) v_{t+1} + lambda R_{t+1})`, with `R_T = v_T`.
/// Differentiable in both (the actor's gradient runs through the rewards and the
/// critic's bootstrap).
pub fn lambda_returns(
    rewards: &[Tensor<2>],
    next_values: &[Tensor<2>],
    discount: f64,
    lambda: f64,
) -> Tensor<2> {
    assert_eq!(
        next_values.len(),
        rewards.len(),
        "one value per state reached"
    );
    let mut next = next_values[rewards.len() - 1].clone();
    let mut returns = Vec::with_capacity(rewards.len());
    for (reward, value) in rewards.iter().zip(next_values).rev() {
        let bootstrap = value.clone() * (1.0 - lambda) + next * lambda;
        next = reward.clone() + bootstrap * discount;
        returns.push(next.clone());
    }
    returns.reverse();
    Tensor::cat(returns, 1)
}

/// [`lambda_returns`] on plain numbers, step-major (row `r` of step `t` at `t * b + r`):
/// `rewards` `[T * b]`, `values` the critic's values of every state from the start's
/// (`[(T + 1) * b]`; the start's bootstraps nothing). Returns `[T * b]`.
pub fn lambda_returns_rows(
    rewards: &[f32],
    values: &[f32],
    b: usize,
    discount: f32,
    lambda: f32,
) -> Vec<f32> {
    let horizon = rewards.len() / b.max(1);
    let mut returns = vec![0.0; horizon * b];
    for r in 0..b {
        let mut next = values[horizon * b + r];
        for t in (0..horizon).rev() {
            let bootstrap = values[(t + 1) * b + r] * (1.0 - lambda) + next * lambda;
            next = rewards[t * b + r] + bootstrap * discount;
            returns[t * b + r] = next;
        }
    }
    returns
}

/// The gradient of [`lambda_returns_rows`]'s inputs when every return's is `unit`: the
/// rewards' `[T * b]` and the values' `[(T + 1) * b]` (the start's zero). Each return
/// carries into the one before it, so the gradient runs forward in time.
pub fn lambda_returns_rows_backward(
    unit: f32,
    horizon: usize,
    b: usize,
    discount: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mut rewards = vec![0.0; horizon * b];
    let mut values = vec![0.0; (horizon + 1) * b];
    for r in 0..b {
        let mut carried = 0.0;
        for t in 0..horizon {
            carried = unit + discount * lambda * carried;
            rewards[t * b + r] = carried;
            values[(t + 1) * b + r] += discount * (1.0 - lambda) * carried;
        }
        values[horizon * b + r] += discount * lambda * carried;
    }
    (rewards, values)
}

/// The `q` quantile (0..=1) of `values`, interpolated linearly between order statistics
/// (NumPy's default, which DreamerV3's `jnp.quantile` is). `NaN` for no values.
pub fn quantile(values: &[f32], q: f64) -> f64 {
    let mut sorted: Vec<f64> = values.iter().map(|&v| f64::from(v)).collect();
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted.sort_by(f64::total_cmp);
    let at = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (low, high) = (at.floor() as usize, at.ceil() as usize);
    sorted[low] + (sorted[high] - sorted[low]) * (at - low as f64)
}

/// The returns' scale: moving averages of their 5th and 95th percentiles.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReturnScale {
    pub low: f64,
    pub high: f64,
    /// Weight of each new batch in the averages (DreamerV3: 0.01).
    pub rate: f64,
}

impl ReturnScale {
    /// Both averages start at zero, as DreamerV3's do.
    pub fn new(rate: f64) -> Self {
        Self {
            low: 0.0,
            high: 0.0,
            rate,
        }
    }

    /// Takes in a batch of returns.
    pub fn update(&mut self, returns: &[f32]) {
        let (low, high) = (quantile(returns, 0.05), quantile(returns, 0.95));
        if low.is_finite() && high.is_finite() {
            self.low += self.rate * (low - self.low);
            self.high += self.rate * (high - self.high);
        }
    }

    /// What returns are divided by: the range, at least 1.
    pub fn divisor(&self) -> f64 {
        (self.high - self.low).max(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn column(v: f32) -> Tensor<2> {
        Tensor::from_data(TensorData::new(vec![v], [1, 1]), &crate::model::device())
    }

    #[test]
    fn lambda_returns_are_the_hand_computed_ones() {
        // R_1 = 2 + 0.9 * v_2 = 3.8; R_0 = 1 + 0.9 * (0.5 * 1.0 + 0.5 * 3.8) = 3.16.
        let rewards = [column(1.0), column(2.0)];
        let values = [column(1.0), column(2.0)];
        let returns = lambda_returns(&rewards, &values, 0.9, 0.5)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!((returns[0] - 3.16).abs() < 1e-6, "{returns:?}");
        assert!((returns[1] - 3.8).abs() < 1e-6, "{returns:?}");
        // lambda 0 is the one-step bootstrap, lambda 1 the discounted sum to the end.
        let one_step = lambda_returns(&rewards, &values, 0.9, 0.0)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!((one_step[0] - 1.9).abs() < 1e-6, "{one_step:?}");
        let monte_carlo = lambda_returns(&rewards, &values, 0.9, 1.0)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!((monte_carlo[0] - (1.0 + 0.9 * 2.0 + 0.81 * 2.0)).abs() < 1e-5);
    }

    #[test]
    fn the_rows_returns_are_the_tensor_ones() {
        // Two rows, two steps: the hand-computed case above and one with other numbers.
        let rewards = [1.0, -0.5, 2.0, 0.25];
        let values = [9.0, 9.0, 1.0, 3.0, 2.0, -1.0];
        let returns = lambda_returns_rows(&rewards, &values, 2, 0.9, 0.5);
        assert!((returns[0] - 3.16).abs() < 1e-6 && (returns[2] - 3.8).abs() < 1e-6);
        let column = |v: [f32; 2]| v.map(column);
        let tensor = lambda_returns(&column([-0.5, 0.25]), &column([3.0, -1.0]), 0.9, 0.5)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!((returns[1] - tensor[0]).abs() < 1e-6 && (returns[3] - tensor[1]).abs() < 1e-6);
        // Each reward's gradient is the sum of the discounted weights it reaches a return
        // with: R_0 holds r_0; R_0 and R_1 hold r_1, R_0 through 0.9 * 0.5.
        let (reward_grad, value_grad) = lambda_returns_rows_backward(1.0, 2, 2, 0.9, 0.5);
        assert!((reward_grad[0] - 1.0).abs() < 1e-6 && (reward_grad[2] - 1.45).abs() < 1e-6);
        // v_1 enters R_0 as 0.9 * 0.5; v_2 enters R_1 as 0.9 and R_0 as 0.9 * 0.5 * 0.9.
        assert!((value_grad[2] - 0.45).abs() < 1e-6, "{value_grad:?}");
        assert!(
            (value_grad[4] - (0.9 + 0.405)).abs() < 1e-6,
            "{value_grad:?}"
        );
        assert_eq!(value_grad[0], 0.0);
    }

    #[test]
    fn percentiles_and_their_average_are_the_hand_computed_ones() {
        let returns: Vec<f32> = (0..=100).map(|v| v as f32).collect();
        assert!((quantile(&returns, 0.05) - 5.0).abs() < 1e-9);
        assert!((quantile(&returns, 0.95) - 95.0).abs() < 1e-9);
        assert!((quantile(&[1.0, 2.0], 0.25) - 1.25).abs() < 1e-9);
        // From zero, one batch at rate 0.01: 0.05 and 0.95; a range of 0.9 divides by 1.
        let mut scale = ReturnScale::new(0.01);
        scale.update(&returns);
        assert!((scale.low - 0.05).abs() < 1e-9 && (scale.high - 0.95).abs() < 1e-9);
        assert_eq!(scale.divisor(), 1.0);
        // At rate 1 the range is the batch's own.
        let mut scale = ReturnScale::new(1.0);
        scale.update(&returns);
        assert!((scale.divisor() - 90.0).abs() < 1e-9);
        scale.update(&[]);
        assert!((scale.divisor() - 90.0).abs() < 1e-9, "no returns leave it");
    }
}

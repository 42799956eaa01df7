//! What a sortie flies: the pilot's choice (`[serve] task`, `FC_TASK`), and in `auto` the
//! interleaving of excitation sorties among the policy's.

/// What the service flies when handed the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Chirps on the body rates, every sortie: the data the world models learn from.
    Excite,
    /// The promoted policy flies the command schedule (chirps until one is promoted).
    Policy,
    /// Chirps until a policy is promoted, then the policy with a share of chirp sorties
    /// (`excite_fraction`), so the world models keep learning where the policy flies.
    #[default]
    Auto,
}

impl Task {
    /// As `FC_TASK` carries it: 0 excite, 1 policy, 2 auto.
    pub fn index(self) -> f64 {
        match self {
            Self::Excite => 0.0,
            Self::Policy => 1.0,
            Self::Auto => 2.0,
        }
    }

    /// The task `FC_TASK` = `value` names (a whole number 0..=2, checked by its range).
    pub fn from_index(value: f64) -> Self {
        match value.round() as i64 {
            0 => Self::Excite,
            1 => Self::Policy,
            _ => Self::Auto,
        }
    }
}

/// What one sortie flew.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Flown {
    Excite,
    Policy,
}

/// What sortie `number` (1, 2, ... over the service's life) flies under `task`, with
/// `excite_fraction` of the sorties in `auto` chirps, and a policy promoted or not. In
/// `auto` the chirp sorties are spread evenly: sortie n excites when n x fraction passes
/// a whole number (at 0.25, sorties 4, 8, 12 ...).
pub fn choose(task: Task, number: u32, excite_fraction: f64, policy: bool) -> Flown {
    let share = |n: u32| (f64::from(n) * excite_fraction).floor();
    match task {
        _ if !policy => Flown::Excite,
        Task::Excite => Flown::Excite,
        Task::Policy => Flown::Policy,
        Task::Auto if number > 0 && share(number) > share(number - 1) => Flown::Excite,
        Task::Auto => Flown::Policy,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_excites_until_a_policy_is_promoted_then_interleaves_its_share() {
        let flown = |task, policy| -> Vec<Flown> {
            (1..=8).map(|n| choose(task, n, 0.25, policy)).collect()
        };
        assert!(flown(Task::Auto, false).iter().all(|f| *f == Flown::Excite));
        assert!(
            flown(Task::Policy, false)
                .iter()
                .all(|f| *f == Flown::Excite)
        );
        let auto = flown(Task::Auto, true);
        let chirps: Vec<u32> = (1..=8)
            .filter(|&n| auto[n as usize - 1] == Flown::Excite)
            .collect();
        assert_eq!(chirps, [4, 8]);
        assert!(
            flown(Task::Policy, true)
                .iter()
                .all(|f| *f == Flown::Policy)
        );
        assert!(
            flown(Task::Excite, true)
                .iter()
                .all(|f| *f == Flown::Excite)
        );
        // Every sortie a chirp at 1, none at 0.
        assert!((1..=8).all(|n| choose(Task::Auto, n, 1.0, true) == Flown::Excite));
        assert!((1..=8).all(|n| choose(Task::Auto, n, 0.0, true) == Flown::Policy));
    }

    #[test]
    fn fc_task_round_trips_each_task() {
        for task in [Task::Excite, Task::Policy, Task::Auto] {
            assert_eq!(Task::from_index(task.index()), task);
        }
    }
}

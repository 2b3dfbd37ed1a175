//! The outer loop's step accounting (BASELINES.md §3.8, EVALUATION.md §3.2).
//!
//! ```text
//! EVALUATE → step 0;  seeding episode (random actions, not counted)
//! for g in T, 2T, 3T, …  while g < total_time_steps:
//!     learn = g > learning_starts
//!     one episode (learned actions if learn, else uniform random)
//!     if learn: G gradient steps
//!     if g mod (eval_every_episodes·T) == 0: EVALUATE → step g
//! ```
//!
//! Each episode counts `T` steps although it simulates `T+1` transitions; the belief
//! filter and DualSMC's planner simulations are never counted.

use serde::{Deserialize, Serialize};

/// The counters of the baselines' training loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Schedule {
    /// Horizon `T` (steps counted per episode).
    pub horizon: u64,
    /// Loop bound: episodes run while the counter is strictly below it.
    pub total_time_steps: u64,
    /// Learning (and policy actions) start once the counter exceeds it.
    pub learning_starts: u64,
    /// Evaluate every this many episodes (at multiples of `eval_every_episodes·T`).
    pub eval_every_episodes: u64,
    /// Gradient steps per learning episode (`G`).
    pub gradient_steps_per_episode: u64,
}

/// What the loop does for one counted episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodePlan {
    /// 1-based index of the counted episode (the seeding episode is not counted).
    pub episode: u64,
    /// The step counter `g` after this episode.
    pub global_step: u64,
    /// Whether the policy acts and the networks are trained after the episode.
    pub learn: bool,
    /// Whether an evaluation follows.
    pub evaluate: bool,
}

/// Totals of a whole run (the table of BASELINES.md §3.8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScheduleSummary {
    /// Counted loop episodes.
    pub loop_episodes: u64,
    /// Episodes with uniform random actions, including the seeding episode.
    pub random_episodes: u64,
    /// Episodes collected with the learned policy.
    pub learning_episodes: u64,
    /// Counter value of the first learning episode (`None` if learning never starts).
    pub first_learning_step: Option<u64>,
    /// Total gradient steps.
    pub gradient_steps: u64,
    /// Evaluations including the one at step 0.
    pub evaluations: u64,
    /// Step of the last evaluation.
    pub last_evaluation_step: u64,
    /// Transitions simulated (`T+1` per episode, seeding included).
    pub transitions: u64,
}

impl Schedule {
    /// The counted episodes in order.
    pub fn episodes(&self) -> impl Iterator<Item = EpisodePlan> + '_ {
        let horizon = self.horizon.max(1);
        let every = self.eval_every_episodes.max(1) * horizon;
        (1..)
            .map(move |k| (k, k * horizon))
            .take_while(move |&(_, g)| g < self.total_time_steps)
            .map(move |(episode, global_step)| EpisodePlan {
                episode,
                global_step,
                learn: global_step > self.learning_starts,
                evaluate: global_step % every == 0,
            })
    }

    /// The run's totals.
    pub fn summary(&self) -> ScheduleSummary {
        let mut s = ScheduleSummary {
            loop_episodes: 0,
            random_episodes: 1,
            learning_episodes: 0,
            first_learning_step: None,
            gradient_steps: 0,
            evaluations: 1,
            last_evaluation_step: 0,
            transitions: self.horizon + 1,
        };
        for p in self.episodes() {
            s.loop_episodes += 1;
            s.transitions += self.horizon + 1;
            if p.learn {
                s.learning_episodes += 1;
                s.gradient_steps += self.gradient_steps_per_episode;
                s.first_learning_step.get_or_insert(p.global_step);
            } else {
                s.random_episodes += 1;
            }
            if p.evaluate {
                s.evaluations += 1;
                s.last_evaluation_step = p.global_step;
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_table_of_section_3_8() {
        // (T, loop, random incl. seeding, learning, first learning step, SLAC grad
        //  steps, DVRL/DSMC grad steps, evaluations incl. 0, last evaluation step,
        //  transitions)
        let table = [
            (
                100, 4_999, 51, 4_949, 5_100, 4_949, 39_592, 250, 498_000, 505_000,
            ),
            (
                30, 16_666, 167, 16_500, 5_010, 16_500, 132_000, 834, 499_800, 516_677,
            ),
            (
                50, 9_999, 101, 9_899, 5_050, 9_899, 79_192, 500, 499_000, 510_000,
            ),
        ];
        for (t, lp, rnd, learn, first, slac, dvrl, evals, last, trans) in table {
            for (g, grads) in [(1, slac), (8, dvrl)] {
                let s = Schedule {
                    horizon: t,
                    total_time_steps: 500_000,
                    learning_starts: 5_000,
                    eval_every_episodes: 20,
                    gradient_steps_per_episode: g,
                }
                .summary();
                assert_eq!(s.loop_episodes, lp, "T={t}");
                assert_eq!(s.random_episodes, rnd, "T={t}");
                assert_eq!(s.learning_episodes, learn, "T={t}");
                assert_eq!(s.first_learning_step, Some(first), "T={t}");
                assert_eq!(s.gradient_steps, grads, "T={t}, G={g}");
                assert_eq!(s.evaluations, evals, "T={t}");
                assert_eq!(s.last_evaluation_step, last, "T={t}");
                assert_eq!(s.transitions, trans, "T={t}");
            }
        }
    }

    #[test]
    fn one_million_budget_of_evaluation_md() {
        // EVALUATION.md §3.4: 9 999 episodes for T = 100, 33 333 for T = 30.
        for (t, episodes) in [(100, 9_999), (30, 33_333), (50, 19_999)] {
            let s = Schedule {
                horizon: t,
                total_time_steps: 1_000_000,
                learning_starts: 5_000,
                eval_every_episodes: 20,
                gradient_steps_per_episode: 1,
            };
            assert_eq!(s.summary().loop_episodes, episodes);
            let first = s.episodes().next().unwrap();
            assert_eq!(
                (first.episode, first.global_step, first.learn),
                (1, t, false)
            );
        }
    }
}

//! Episode collection (BASELINES.md §3.2), shared by all three baselines.
//!
//! One episode runs the true simulator for `T+1` decisions `t = 0..T` while the
//! known-model bootstrap filter (`envs`' [`Beliefs`], systematic adaptive resampling at
//! `ESS < 0.75·M`) tracks the belief. Each decision emits one record
//! `(t, z_t, b_t, a_t, r_t, z_{t+1}, b_{t+1}, d_t)` with the baselines' reward
//! convention `r_t = R(s_t, a_t, t)` (the true state *before* the transition and the
//! action just chosen) and `d_t = 1[t == T]`. The simulation goes one step past the
//! horizon (`z_{T+1}`, `b_{T+1}`); the done flag masks it.
//!
//! Only the [`Actor`] differs between the methods: uniform random actions during
//! warm-up ([`RandomActor`]), then each method's learned behaviour policy.

use crate::error::BaselineError;
use crate::replay::{Episode, Layout, Record};
use envs::pomdp::MAX_DIM;
use envs::{Belief, Beliefs, Pomdp, Resampler, Rng};
use rand::RngExt;

/// Chooses the behaviour action of one episode, step by step.
pub trait Actor {
    /// Called once at the start of every episode (reset recurrent state).
    fn reset(&mut self);
    /// Write the normalised action `a_t ∈ [−1, 1]^{d_a}` chosen at time `t` after
    /// observing `z_t`, whose filter belief is `belief` (the unmodified `b_t`).
    fn act(
        &mut self,
        t: usize,
        obs: &[f64],
        belief: Belief<'_>,
        rng: &mut Rng,
        action: &mut [f64],
    ) -> Result<(), BaselineError>;
}

/// Uniform random actions `a_t ~ U[−1, 1]^{d_a}` (warm-up and the seeding episode).
#[derive(Debug, Clone, Copy, Default)]
pub struct RandomActor;

impl Actor for RandomActor {
    fn reset(&mut self) {}
    fn act(
        &mut self,
        _t: usize,
        _obs: &[f64],
        _belief: Belief<'_>,
        rng: &mut Rng,
        action: &mut [f64],
    ) -> Result<(), BaselineError> {
        for a in action.iter_mut() {
            *a = rng.random_range(-1.0..1.0);
        }
        Ok(())
    }
}

/// Run one episode of `T+1` decisions on `task` with `particles` belief particles.
///
/// The true system and the belief filter draw from `env_rng`, the actor from `act_rng`,
/// so the same environment noise can be replayed under different actors.
pub fn collect_episode<P, A>(
    task: &P,
    particles: usize,
    actor: &mut A,
    env_rng: &mut Rng,
    act_rng: &mut Rng,
) -> Result<Episode, BaselineError>
where
    P: Pomdp + ?Sized,
    A: Actor + ?Sized,
{
    if particles == 0 {
        return Err(BaselineError::InvalidConfig(
            "episode collection needs at least one belief particle".into(),
        ));
    }
    let layout = Layout::for_task(task, particles);
    let (ds, da, dz, horizon) = (
        task.state_dim(),
        task.action_dim(),
        task.obs_dim(),
        task.horizon(),
    );
    let width = layout.width();
    let mut data = vec![0.0f32; (horizon + 1) * width];

    let mut state = [0.0; MAX_DIM];
    let mut next_state = [0.0; MAX_DIM];
    let mut obs = [0.0; MAX_DIM];
    let mut next_obs = [0.0; MAX_DIM];
    task.sample_init(env_rng, &mut state[..ds]);
    task.sample_obs(&state[..ds], env_rng, &mut obs[..dz]);
    let mut belief = Beliefs::new(1, particles, ds);
    belief
        .get_mut(0)
        .init(task, &obs[..dz], env_rng)
        .map_err(|e| e.at(|| "collection, slot 0".into()))?;
    let mut next_belief = belief.clone();

    actor.reset();
    let mut action = vec![0.0; da];
    let mut episode_return = 0.0;
    // f32 scratch for one record.
    let mut a32 = vec![0.0f32; da];
    let (mut z32, mut zn32) = (vec![0.0f32; dz], vec![0.0f32; dz]);
    let (mut x32, mut xn32) = (vec![0.0f32; particles * ds], vec![0.0f32; particles * ds]);
    let (mut w32, mut wn32) = (vec![0.0f32; particles], vec![0.0f32; particles]);
    let mut w64 = vec![0.0f64; particles];

    for t in 0..=horizon {
        actor.act(t, &obs[..dz], belief.get(0), act_rng, &mut action)?;
        if let Some((i, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(envs::EnvError::NonFiniteAction {
                rollout: 0,
                step: t,
                component: i,
                value,
            }
            .into());
        }
        let reward = task.reward(&state[..ds], &action, t);
        episode_return += reward;
        task.sample_trans(&state[..ds], &action, env_rng, &mut next_state[..ds]);
        task.sample_obs(&next_state[..ds], env_rng, &mut next_obs[..dz]);
        next_belief.get_mut(0).copy_from(belief.get(0));
        next_belief
            .get_mut(0)
            .step(
                task,
                &action,
                &next_obs[..dz],
                Resampler::Systematic,
                env_rng,
            )
            .map_err(|e| e.at(|| format!("collection, slot {}", t + 1)))?;

        to_f32(&action, &mut a32);
        to_f32(&obs[..dz], &mut z32);
        to_f32(&next_obs[..dz], &mut zn32);
        to_f32(belief.get(0).particles, &mut x32);
        to_f32(next_belief.get(0).particles, &mut xn32);
        belief.get(0).weights(&mut w64);
        to_f32(&w64, &mut w32);
        next_belief.get(0).weights(&mut w64);
        to_f32(&w64, &mut wn32);
        let rec = Record {
            t,
            done: if t == horizon { 1.0 } else { 0.0 },
            reward: reward as f32,
            action: &a32,
            obs: &z32,
            next_obs: &zn32,
            particles: &x32,
            weights: &w32,
            next_particles: &xn32,
            next_weights: &wn32,
        };
        layout.write(&rec, &mut data[t * width..(t + 1) * width]);

        state = next_state;
        obs = next_obs;
        std::mem::swap(&mut belief, &mut next_belief);
    }
    Ok(Episode {
        layout,
        data,
        episode_return,
    })
}

fn to_f32(src: &[f64], dst: &mut [f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::{Task, stream};

    /// The same action at every step.
    struct Constant(Vec<f64>);
    impl Actor for Constant {
        fn reset(&mut self) {}
        fn act(
            &mut self,
            _t: usize,
            _obs: &[f64],
            _b: Belief<'_>,
            _rng: &mut Rng,
            a: &mut [f64],
        ) -> Result<(), BaselineError> {
            a.copy_from_slice(&self.0);
            Ok(())
        }
    }

    #[test]
    fn episodes_have_t_plus_one_records_done_only_last() {
        for name in [
            "pendulum",
            "light-dark-2d",
            "triangulation",
            "cartpole",
            "linear-2d",
        ] {
            let task = Task::from_name(name).unwrap();
            let (mut er, mut ar) = (stream(1, &[0]), stream(1, &[1]));
            let ep = collect_episode(&task, 32, &mut RandomActor, &mut er, &mut ar).unwrap();
            let horizon = task.horizon();
            assert_eq!(ep.len(), horizon + 1, "{name}");
            let (ds, da) = (task.state_dim(), task.action_dim());
            for t in 0..=horizon {
                let r = ep.record(t);
                assert_eq!(r.t, t);
                assert_eq!(r.done, if t == horizon { 1.0 } else { 0.0 });
                assert_eq!(r.particles.len(), 32 * ds);
                assert_eq!(r.action.len(), da);
                assert!(r.action.iter().all(|a| (-1.0..=1.0).contains(a)));
                for w in [r.weights, r.next_weights] {
                    let s: f32 = w.iter().sum();
                    assert!((s - 1.0).abs() < 1e-5, "{name} t={t}: weights sum {s}");
                }
                if t < horizon {
                    // Consecutive records chain: b_{t+1} and z_{t+1} of record t are
                    // b_t and z_t of record t+1.
                    let n = ep.record(t + 1);
                    assert_eq!(r.next_obs, n.obs);
                    assert_eq!(r.next_particles, n.particles);
                    assert_eq!(r.next_weights, n.weights);
                }
            }
        }
    }

    #[test]
    fn rewards_follow_the_baseline_convention() {
        // Replay the environment stream by hand: s_0, z_0, the filter's draws, then per
        // step the reward R(s_t, a_t, t) before the transition.
        let task = Task::from_name("light-dark-2d").unwrap();
        let a = vec![0.4, -0.7];
        let m = 8;
        let ep = collect_episode(
            &task,
            m,
            &mut Constant(a.clone()),
            &mut stream(9, &[0]),
            &mut stream(9, &[1]),
        )
        .unwrap();

        let mut rng = stream(9, &[0]);
        let (ds, dz) = (task.state_dim(), task.obs_dim());
        let mut s = vec![0.0; ds];
        let mut z = vec![0.0; dz];
        task.sample_init(&mut rng, &mut s);
        task.sample_obs(&s, &mut rng, &mut z);
        let mut b = Beliefs::new(1, m, ds);
        b.get_mut(0).init(&task, &z, &mut rng).unwrap();
        let mut total = 0.0;
        for t in 0..=task.horizon() {
            let r = task.reward(&s, &a, t);
            total += r;
            assert_eq!(ep.record(t).reward, r as f32, "t = {t}");
            assert_eq!(ep.record(t).obs[0], z[0] as f32);
            let mut s2 = vec![0.0; ds];
            task.sample_trans(&s, &a, &mut rng, &mut s2);
            s = s2;
            task.sample_obs(&s, &mut rng, &mut z);
            b.get_mut(0)
                .step(&task, &a, &z, Resampler::Systematic, &mut rng)
                .unwrap();
        }
        assert!((ep.episode_return - total).abs() < 1e-12);
    }
}

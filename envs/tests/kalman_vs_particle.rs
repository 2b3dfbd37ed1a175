//! The particle belief filter against the exact Kalman filter on linear-2d.
//!
//! One observation sequence is simulated from the true system under a fixed action
//! sequence; the particle filter (M = 2048, systematic adaptive resampling) is run 50
//! times on it with independent seeds. At every slot, the average of the 50 filtered
//! means must agree with the Kalman mean within 3 standard errors, and the 50
//! log-likelihood estimates must average to the Kalman log-likelihood within 3 standard
//! errors. Because Ẑ (not log Ẑ) is unbiased, the average of `Ẑ/Z` is checked against 1 too.
//!
//! The standard error of the 50-run average is the empirical one (sample std across runs
//! over √50). The "ideal" error √(Σ_KF/(R·ESS)) of independent posterior draws
//! underestimates it by up to 5× here: the velocity is observed only through the
//! positions, so resampling noise accumulates across steps. A global check — the mean of
//! the squared z-scores is ≈ 1 — guards against a tolerance that is too loose, and the
//! run-to-run error must be a small fraction (< 5 %) of the Kalman posterior std.

use envs::lqg::{Gaussian, Linear2dSystem};
use envs::{Beliefs, Pomdp, Resampler, Task, stream};
use nalgebra::{SVector, Vector2};

const RUNS: usize = 50;
const M: usize = 2048;

#[test]
fn particle_filter_agrees_with_kalman_filter() {
    let task = Task::from_name("linear-2d").unwrap();
    let sys = Linear2dSystem::linear_2d();
    let horizon = task.horizon();

    // One true trajectory and its observations, under actions u_t = 2 sin(0.2 t).
    let mut rng = stream(2024, &[0]);
    let mut s = [0.0; 2];
    task.sample_init(&mut rng, &mut s);
    let actions: Vec<f64> = (0..horizon).map(|t| 2.0 * (0.2 * t as f64).sin()).collect();
    let mut obs = Vec::with_capacity(horizon + 1);
    let mut z = [0.0];
    task.sample_obs(&s, &mut rng, &mut z);
    obs.push(z[0]);
    for &u in &actions {
        let mut next = [0.0; 2];
        task.sample_trans(&s, &[u], &mut rng, &mut next);
        s = next;
        task.sample_obs(&s, &mut rng, &mut z);
        obs.push(z[0]);
    }

    // Kalman filter from the prior.
    let mut kf_means = Vec::new();
    let mut kf_vars = Vec::new();
    let mut g = Gaussian {
        mean: sys.init_mean,
        cov: sys.init_cov,
    };
    let mut kf_loglik = 0.0;
    for t in 0..=horizon {
        if t > 0 {
            g = sys.predict(&g, &SVector::<f64, 1>::new(actions[t - 1]));
        }
        let (post, ll) = sys.update(&g, &SVector::<f64, 1>::new(obs[t])).unwrap();
        g = post;
        kf_loglik += ll;
        kf_means.push(Vector2::new(g.mean[0], g.mean[1]));
        kf_vars.push(Vector2::new(g.cov[(0, 0)], g.cov[(1, 1)]));
    }

    // 50 particle filters.
    let mut pf_means = vec![vec![Vector2::zeros(); RUNS]; horizon + 1];
    let mut pf_loglik = vec![0.0; RUNS];
    for r in 0..RUNS {
        let mut rng = stream(7, &[envs::rng::tag::FILTER, r as u64]);
        let mut beliefs = Beliefs::new(1, M, 2);
        let mut b = beliefs.get_mut(0);
        let mut ll = b.init(&task, &[obs[0]], &mut rng).unwrap();
        for t in 0..=horizon {
            if t > 0 {
                ll += b
                    .step(
                        &task,
                        &[actions[t - 1]],
                        &[obs[t]],
                        Resampler::Systematic,
                        &mut rng,
                    )
                    .unwrap();
            }
            let mut mu = [0.0; 2];
            b.as_ref().mean(&mut mu);
            pf_means[t][r] = Vector2::new(mu[0], mu[1]);
        }
        pf_loglik[r] = ll;
    }

    let mut worst = (0.0f64, 0, 0);
    let mut sum_z2 = 0.0;
    for t in 0..=horizon {
        let avg: Vector2<f64> = pf_means[t].iter().sum::<Vector2<f64>>() / RUNS as f64;
        for i in 0..2 {
            let comp: Vec<f64> = pf_means[t].iter().map(|v| v[i]).collect();
            let (_, se) = envs::stats::mean_sem(&comp);
            // The PF error is a small fraction of the posterior spread.
            assert!(
                se < 0.05 * kf_vars[t][i].sqrt(),
                "slot {t}: PF run-to-run error too large"
            );
            let z = (avg[i] - kf_means[t][i]) / se;
            sum_z2 += z * z;
            if z.abs() > worst.0 {
                worst = (z.abs(), t, i);
            }
            assert!(
                z.abs() < 3.0,
                "slot {t}, component {i}: PF mean {:.6} vs Kalman {:.6}: {z:.2} standard errors (se {se:.2e})",
                avg[i],
                kf_means[t][i]
            );
        }
    }
    let mean_z2 = sum_z2 / (2.0 * (horizon + 1) as f64);
    println!(
        "worst |z| = {:.2} at slot {}, component {}; mean z² = {mean_z2:.3}",
        worst.0, worst.1, worst.2
    );
    assert!(
        mean_z2 > 0.3 && mean_z2 < 2.0,
        "mean squared z-score {mean_z2:.3} should be ≈ 1"
    );

    let (ll_mean, ll_sem) = envs::stats::mean_sem(&pf_loglik);
    println!("log-likelihood: PF {ll_mean:.5} ± {ll_sem:.5}, Kalman {kf_loglik:.5}");
    assert!(
        (ll_mean - kf_loglik).abs() < 3.0 * ll_sem,
        "PF log-likelihood {ll_mean:.5} ± {ll_sem:.5} vs Kalman {kf_loglik:.5}"
    );
    let ratios: Vec<f64> = pf_loglik.iter().map(|l| (l - kf_loglik).exp()).collect();
    let (r_mean, r_sem) = envs::stats::mean_sem(&ratios);
    println!("Ẑ/Z: {r_mean:.5} ± {r_sem:.5}");
    assert!(
        (r_mean - 1.0).abs() < 3.0 * r_sem,
        "E[Ẑ/Z] = {r_mean:.5} ± {r_sem:.5}, expected 1"
    );
}

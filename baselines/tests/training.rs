//! End-to-end runs of the outer loop on tiny budgets: the report schedule, finite
//! diagnostics once learning starts, and bit-reproducibility for a seed.

use baselines::{Dsmc, DsmcConfig, Dvrl, DvrlConfig, Method, SacConfig, Slac, SlacConfig, train};
use burn::prelude::*;
use envs::{Report, Task};
use p3o::nets::checkpoint::SavedRun;

fn tiny(sac: &mut SacConfig, horizon: u64) {
    sac.total_time_steps = 7 * horizon; // 6 counted episodes
    sac.learning_starts = 2 * horizon; // learning from episode 3
    sac.eval_every_episodes = 2;
    sac.eval_rollouts = 8;
    sac.buffer_size = 100;
}

fn run<M: Method>(method: &mut M, seed: u64) -> Vec<Report> {
    let mut seen = Vec::new();
    let summary = train(method, seed, &mut |r: &Report| seen.push(r.clone())).unwrap();
    // Reports hold NaN diagnostics before learning: compare their printed form.
    assert_eq!(format!("{:?}", summary.reports), format!("{seen:?}"));
    assert_eq!(summary.episodes, 6);
    seen
}

fn check(reports: &[Report], horizon: u64, grads_per_episode: f64) {
    let steps: Vec<u64> = reports.iter().map(|r| r.step).collect();
    assert_eq!(steps, vec![0, 2 * horizon, 4 * horizon, 6 * horizon]);
    for r in reports {
        assert!(r.average_return.is_finite());
        let diag = |k: &str| r.diagnostics.iter().find(|(n, _)| *n == k).unwrap().1;
        assert!(diag("eval_time_s") > 0.0, "every report evaluates");
        if r.step > 0 {
            assert!(diag("collect_time_s") > 0.0, "episodes were collected");
        }
        if r.step <= 2 * horizon {
            assert!(
                diag("critic_loss").is_nan(),
                "no learning before learning_starts"
            );
            assert_eq!(diag("update_time_s"), 0.0);
        } else {
            // Episodes 3,4 (resp. 5,6) learn: two episodes of G steps between reports.
            assert_eq!(diag("gradient_steps"), 2.0 * grads_per_episode);
            assert!(diag("update_time_s") > 0.0);
            for k in ["critic_loss", "actor_loss", "entropy", "mean_q", "alpha"] {
                assert!(diag(k).is_finite(), "{k} at step {}", r.step);
            }
        }
    }
}

fn strip(mut r: Vec<Report>) -> Vec<Report> {
    for x in &mut r {
        x.wall_time_s = 0.0;
        for (name, v) in &mut x.diagnostics {
            if name.ends_with("_time_s") {
                *v = 0.0;
            }
        }
    }
    r
}

#[test]
fn dvrl_runs_and_is_reproducible() {
    let task = Task::from_name("triangulation").unwrap();
    let mut config = DvrlConfig::default();
    tiny(&mut config.sac, 30);
    config.batch_size = 16;
    config.num_batches = 2;
    let d = Device::flex().autodiff();
    let a = run(&mut Dvrl::new(task.clone(), config, 3, &d).unwrap(), 3);
    check(&a, 30, 2.0);
    let b = run(&mut Dvrl::new(task, config, 3, &d).unwrap(), 3);
    assert_eq!(format!("{:?}", strip(a)), format!("{:?}", strip(b)));
}

#[test]
fn dsmc_runs_with_the_planner() {
    let task = Task::from_name("light-dark-2d").unwrap();
    let mut config = DsmcConfig::paper();
    tiny(&mut config.sac, 30);
    config.batch_size = 16;
    config.num_batches = 2;
    config.num_planner_steps = 2;
    let d = Device::flex().autodiff();
    let a = run(&mut Dsmc::new(task, config, 4, &d).unwrap(), 4);
    check(&a, 30, 2.0);
}

#[test]
fn slac_runs_on_whole_episodes() {
    let task = Task::from_name("triangulation").unwrap();
    let mut config = SlacConfig::default();
    tiny(&mut config.sac, 30);
    config.batch_size = 2;
    let d = Device::flex().autodiff();
    let a = run(&mut Slac::new(task.clone(), config, 5, &d).unwrap(), 5);
    check(&a, 30, 1.0);
    // `num_batches`: G fresh batches, G gradient steps per learning episode.
    config.num_batches = 3;
    let b = run(&mut Slac::new(task, config, 5, &d).unwrap(), 5);
    check(&b, 30, 3.0);
}

#[test]
fn repeated_steps_on_one_batch_fit_the_critic_and_improve_the_actor() {
    use baselines::collect::{RandomActor, collect_episode};
    use baselines::dvrl::{DvrlInputs, DvrlNoise, dvrl_actor_loss, dvrl_critic_loss};
    use baselines::replay::TransitionBuffer;
    use baselines::sac::{scalar, tensor2};
    use envs::stream;
    let task = Task::from_name("light-dark-2d").unwrap();
    let d = Device::flex().autodiff();
    let config = DvrlConfig::default();
    let mut dvrl = Dvrl::new(task.clone(), config, 11, &d).unwrap();
    let ep = collect_episode(
        &task,
        32,
        &mut RandomActor,
        &mut stream(12, &[0]),
        &mut stream(12, &[1]),
    )
    .unwrap();
    let mut buf = TransitionBuffer::new(ep.layout, 100).unwrap();
    buf.push_episode(&ep).unwrap();
    let batch = buf.sample(&mut stream(13, &[]), 32).unwrap();
    let noise = DvrlNoise::draw(&batch, 2, &mut stream(14, &[]));
    let inputs = DvrlInputs::new(&task, &batch, &d);
    let losses = |dv: &Dvrl<Task>| {
        let e = |v: &Vec<f32>| tensor2(v.clone(), 32, 2, &d);
        let q = dvrl_critic_loss(
            &inputs,
            &dv.actor,
            &dv.critic,
            &dv.target,
            e(&noise.next),
            0.99,
            0.2,
        );
        let a = dvrl_actor_loss(&inputs, &dv.actor, &dv.critic, e(&noise.actor), 0.2, false);
        (scalar(&q.loss), scalar(&a.loss))
    };
    let (q0, _) = losses(&dvrl);
    let initial_actor = dvrl.actor.clone();
    for _ in 0..150 {
        dvrl.update_with(&batch, &noise).unwrap();
    }
    let (q1, _) = losses(&dvrl);
    assert!(q1 < 0.2 * q0, "critic loss {q0} → {q1}");
    // Under the final critic, the trained actor beats the initial one.
    let actor_loss_of = |actor: &baselines::belief_actor::BeliefActor| {
        let e = tensor2(noise.actor.clone(), 32, 2, &d);
        scalar(&dvrl_actor_loss(&inputs, actor, &dvrl.critic, e, 0.2, false).loss)
    };
    let (before, after) = (actor_loss_of(&initial_actor), actor_loss_of(&dvrl.actor));
    assert!(
        after < before,
        "actor loss under the final critic: {before} → {after}"
    );
}

/// Evaluating on a thread beside training reports exactly what the sequential loop
/// reports (time columns aside), in the same order, with non-decreasing wall times.
#[test]
fn overlapped_evaluation_reports_what_the_loop_reports() {
    let d = Device::flex().autodiff();
    let task = Task::from_name("triangulation").unwrap();
    let runs = [false, true].map(|overlap| {
        let mut c = DvrlConfig::default();
        tiny(&mut c.sac, 30);
        (c.batch_size, c.num_batches) = (16, 2);
        c.sac.overlap_evaluation = overlap;
        let dvrl = run(&mut Dvrl::new(task.clone(), c, 11, &d).unwrap(), 11);
        check(&dvrl, 30, 2.0);
        assert!(
            dvrl.windows(2)
                .all(|w| w[0].wall_time_s <= w[1].wall_time_s)
        );
        let mut c = SlacConfig::default();
        tiny(&mut c.sac, 30);
        c.batch_size = 2;
        c.sac.overlap_evaluation = overlap;
        let slac = run(&mut Slac::new(task.clone(), c, 12, &d).unwrap(), 12);
        check(&slac, 30, 1.0);
        format!("{:?}", (strip(dvrl), strip(slac)))
    });
    assert_eq!(runs[0], runs[1]);
}

/// The same seed gives the same run with one rayon thread and with two: the parallel
/// parts (evaluation rollouts, the planner's two critic passes) split work, never random
/// streams.
#[test]
fn training_is_identical_for_any_thread_count() {
    let in_pool = |threads: usize, f: &(dyn Fn() -> Vec<Report> + Sync)| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(f)
    };
    let d = Device::flex().autodiff();
    let task = Task::from_name("light-dark-2d").unwrap();
    let dvrl = || {
        let mut c = DvrlConfig::default();
        tiny(&mut c.sac, 30);
        c.batch_size = 16;
        c.num_batches = 2;
        strip(run(&mut Dvrl::new(task.clone(), c, 8, &d).unwrap(), 8))
    };
    let dsmc = || {
        let mut c = DsmcConfig::paper();
        tiny(&mut c.sac, 30);
        c.batch_size = 16;
        c.num_batches = 2;
        c.num_planner_steps = 2;
        strip(run(&mut Dsmc::new(task.clone(), c, 9, &d).unwrap(), 9))
    };
    let slac = || {
        let mut c = SlacConfig::default();
        tiny(&mut c.sac, 30);
        c.batch_size = 2;
        strip(run(&mut Slac::new(task.clone(), c, 10, &d).unwrap(), 10))
    };
    for (name, f) in [
        ("dvrl", &dvrl as &(dyn Fn() -> Vec<Report> + Sync)),
        ("dualsmc", &dsmc),
        ("slac", &slac),
    ] {
        let (one, two) = (in_pool(1, f), in_pool(2, f));
        assert_eq!(format!("{one:?}"), format!("{two:?}"), "{name}");
    }
}

/// Reports without their time columns and evaluations' rollouts (a resumed run's
/// earlier reports come from its checkpoint, which keeps neither), in printed form
/// (diagnostics are NaN before learning).
fn plain(reports: &[Report]) -> String {
    let mut r = strip(reports.to_vec());
    r.iter_mut().for_each(|x| x.evaluation = None);
    format!("{r:?}")
}

/// Saving a checkpoint at every evaluation changes nothing in the run; a fresh learner
/// that goes on from any of them (through their CBOR bytes) reports what the straight
/// run reports, every report in order, with the same final evaluation, episodes and
/// gradient steps, and its training time going on from the checkpoint's.
fn resumes_exactly<M: Method>(make: &dyn Fn() -> M, seed: u64, checkpoints: usize) {
    use baselines::{Checkpoint, Checkpoints, train_with};
    use std::time::Duration;
    let straight = train(&mut make(), seed, &mut |_: &Report| {}).unwrap();
    let mut saved = Vec::new();
    let mut save = |c: &Checkpoint| saved.push(c.to_bytes());
    let with = train_with(
        &mut make(),
        seed,
        &mut |_: &Report| {},
        Some(Checkpoints {
            build: BUILD.into(),
            every: Duration::ZERO,
            resume: None,
            save: &mut save,
        }),
    )
    .unwrap();
    assert_eq!(plain(&with.reports), plain(&straight.reports));
    assert_eq!(
        saved.len(),
        checkpoints,
        "one per evaluation after the first"
    );
    for (k, bytes) in saved.iter().enumerate() {
        let c = Checkpoint::from_bytes(bytes).unwrap();
        assert_eq!(c.reports(), k + 1);
        let taken_at = c.wall_time_s();
        let mut seen = Vec::new();
        let resumed = train_with(
            &mut make(),
            seed,
            &mut |r: &Report| seen.push(r.clone()),
            Some(Checkpoints {
                build: BUILD.into(),
                every: Duration::MAX,
                resume: Some(c),
                save: &mut |_: &Checkpoint| panic!("no checkpoint is due"),
            }),
        )
        .unwrap();
        assert_eq!(
            plain(&seen),
            plain(&straight.reports),
            "from checkpoint {k}"
        );
        assert_eq!(plain(&resumed.reports), plain(&seen));
        assert_eq!(
            format!("{:?}", resumed.final_evaluation),
            format!("{:?}", straight.final_evaluation)
        );
        assert_eq!(
            (resumed.episodes, resumed.gradient_steps),
            (straight.episodes, straight.gradient_steps)
        );
        assert_eq!(seen[k + 1].wall_time_s, taken_at);
        assert!(
            seen[k + 1..]
                .windows(2)
                .all(|w| w[0].wall_time_s <= w[1].wall_time_s)
        );
    }
}

#[test]
fn a_run_resumed_from_a_checkpoint_reports_what_the_run_reports() {
    let d = Device::flex().autodiff();
    let task = Task::from_name("triangulation").unwrap();
    // A buffer of 100 transitions (SLAC: 3 episodes) is full and wrapped by the first
    // checkpoint; learning starts between the first and second.
    let mut dvrl = DvrlConfig::default();
    tiny(&mut dvrl.sac, 30);
    (dvrl.batch_size, dvrl.num_batches) = (16, 2);
    resumes_exactly(&|| Dvrl::new(task.clone(), dvrl, 3, &d).unwrap(), 3, 3);
    dvrl.sac.overlap_evaluation = true;
    resumes_exactly(&|| Dvrl::new(task.clone(), dvrl, 3, &d).unwrap(), 3, 3);
    let mut slac = SlacConfig::default();
    tiny(&mut slac.sac, 30);
    slac.batch_size = 2;
    slac.sac.auto_alpha = true;
    resumes_exactly(&|| Slac::new(task.clone(), slac, 5, &d).unwrap(), 5, 3);
    let light_dark = Task::from_name("light-dark-2d").unwrap();
    let mut dsmc = DsmcConfig::paper();
    tiny(&mut dsmc.sac, 30);
    (dsmc.batch_size, dsmc.num_batches, dsmc.num_planner_steps) = (16, 2, 2);
    resumes_exactly(
        &|| Dsmc::new(light_dark.clone(), dsmc, 4, &d).unwrap(),
        4,
        3,
    );
}

/// A checkpoint goes only into the run it was taken from, and broken bytes are refused
/// with a message.
#[test]
fn a_checkpoint_of_another_run_is_refused() {
    use baselines::{BaselineError, Checkpoint, Checkpoints, train_with};
    use std::time::Duration;
    let d = Device::flex().autodiff();
    let task = Task::from_name("triangulation").unwrap();
    let mut config = DvrlConfig::default();
    tiny(&mut config.sac, 30);
    (config.batch_size, config.num_batches) = (16, 2);
    let mut first = None;
    let mut save = |c: &Checkpoint| {
        first.get_or_insert_with(|| c.clone());
    };
    let every = Duration::ZERO;
    let checkpoints = Some(Checkpoints {
        build: BUILD.into(),
        every,
        resume: None,
        save: &mut save,
    });
    let dvrl = || Dvrl::new(task.clone(), config, 3, &d).unwrap();
    train_with(&mut dvrl(), 3, &mut |_: &Report| {}, checkpoints).unwrap();
    let first = first.unwrap();
    assert_eq!(
        (first.method(), first.seed(), first.episode(), first.step()),
        ("dvrl", 3, 2, 60)
    );
    let resume = |method: &mut dyn FnMut(Option<Checkpoints<'_>>) -> Result<(), BaselineError>| {
        let mut save = |_: &Checkpoint| {};
        method(Some(Checkpoints {
            build: BUILD.into(),
            every,
            resume: Some(first.clone()),
            save: &mut save,
        }))
        .unwrap_err()
        .to_string()
    };
    // Refused before anything is reported.
    let none = |_: &Report| panic!("a refused checkpoint reports nothing");
    let other_seed = resume(&mut |c| train_with(&mut dvrl(), 4, &mut none.clone(), c).map(drop));
    assert!(
        other_seed.contains("of a dvrl run with seed 3, not of a dvrl run with seed 4"),
        "{other_seed}"
    );
    let mut other = config;
    other.batch_size = 8;
    let other_settings = resume(&mut |c| {
        let mut m = Dvrl::new(task.clone(), other, 3, &d).unwrap();
        train_with(&mut m, 3, &mut none.clone(), c).map(drop)
    });
    assert!(
        other_settings.contains("other settings"),
        "{other_settings}"
    );
    let mut slac = SlacConfig::default();
    tiny(&mut slac.sac, 30);
    let other_method = resume(&mut |c| {
        let mut m = Slac::new(task.clone(), slac, 3, &d).unwrap();
        train_with(&mut m, 3, &mut none.clone(), c).map(drop)
    });
    assert!(other_method.contains("of a dvrl run"), "{other_method}");
    let bytes = first.to_bytes();
    let e = Checkpoint::from_bytes(&bytes[..bytes.len() / 2])
        .unwrap_err()
        .to_string();
    assert!(e.contains("it was cut short"), "{e}");
    let e = first
        .fits(&dvrl(), 3, "another build")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("it was written by test build, and this is another build"),
        "{e}"
    );
}

/// The build name the tests' checkpoints carry.
const BUILD: &str = "test build";

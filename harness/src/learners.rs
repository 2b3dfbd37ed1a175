//! The learners compiled into the harness: each algorithm's [`Learner`] implementation,
//! mapping the harness's preset sources to the learner crate's own presets and the run's
//! budget to its step counter.

use crate::algo::{Learner, RunSpec, TrainResult};
use crate::config::PresetSource;
use envs::{Reporter, TaskName};
use p3o::train::{P3oConfig, PolicyKind};

/// P3O with the recurrent GRU history policy (`p3o`).
pub struct P3oRecurrent;

/// P3O with the attention belief-set policy (`p3o-attention`).
pub struct P3oAttention;

fn p3o_preset(source: PresetSource, policy: PolicyKind) -> P3oConfig {
    let name = match (source, policy) {
        (PresetSource::ConfigDefaults, PolicyKind::Recurrent) => "default",
        (PresetSource::ConfigDefaults, _) => "attention-default",
        (PresetSource::LightDarkReadme, PolicyKind::Recurrent) => "light-dark-readme",
        (PresetSource::LightDarkReadme, _) => "light-dark-attention",
    };
    P3oConfig::preset(name).expect("the harness maps only to registered P3O presets")
}

fn p3o_train(spec: &RunSpec, config: &P3oConfig, reporter: &mut Reporter<'_>) -> TrainResult {
    let config = P3oConfig {
        total_time_steps: spec.budget,
        ..config.clone()
    };
    Ok(Some(
        p3o::train(&spec.task, &config, spec.seed, reporter)?.final_evaluation,
    ))
}

impl Learner for P3oRecurrent {
    type Config = P3oConfig;
    fn preset(source: PresetSource, _task: TaskName) -> P3oConfig {
        p3o_preset(source, PolicyKind::Recurrent)
    }
    fn train(spec: &RunSpec, config: &P3oConfig, reporter: &mut Reporter<'_>) -> TrainResult {
        p3o_train(spec, config, reporter)
    }
}

impl Learner for P3oAttention {
    type Config = P3oConfig;
    fn preset(source: PresetSource, _task: TaskName) -> P3oConfig {
        p3o_preset(source, PolicyKind::Attention)
    }
    fn train(spec: &RunSpec, config: &P3oConfig, reporter: &mut Reporter<'_>) -> TrainResult {
        p3o_train(spec, config, reporter)
    }
}

/// SLAC (`slac`).
pub struct Slac;

/// DVRL (`dvrl`).
pub struct Dvrl;

/// DualSMC (`dualsmc`).
pub struct DualSmc;

macro_rules! baseline_learner {
    ($learner:ty, $config:ty, $method:ty) => {
        impl Learner for $learner {
            type Config = $config;
            fn preset(source: PresetSource, _task: TaskName) -> $config {
                match source {
                    PresetSource::ConfigDefaults => <$config>::default(),
                    PresetSource::LightDarkReadme => <$config>::paper(),
                }
            }
            fn train(spec: &RunSpec, config: &$config, reporter: &mut Reporter<'_>) -> TrainResult {
                let mut config = config.clone();
                config.sac.total_time_steps = spec.budget;
                let device = burn::prelude::Device::flex().autodiff();
                let mut method = <$method>::new(spec.task.clone(), config, spec.seed, &device)?;
                Ok(Some(
                    baselines::train(&mut method, spec.seed, reporter)?.final_evaluation,
                ))
            }
        }
    };
}

baseline_learner!(Slac, baselines::SlacConfig, baselines::Slac<envs::Task>);
baseline_learner!(Dvrl, baselines::DvrlConfig, baselines::Dvrl<envs::Task>);
baseline_learner!(DualSmc, baselines::DsmcConfig, baselines::Dsmc<envs::Task>);

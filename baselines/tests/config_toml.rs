//! Configurations load from TOML and override only the keys they name.

use baselines::{DsmcConfig, DvrlConfig, SacConfig, SlacConfig};

#[test]
fn partial_toml_overrides_per_key() {
    let c: DsmcConfig = toml::from_str(
        "num_planner_steps = 5\n[sac]\nalpha = 0.1\n[quirks]\nreference_compat = true\n",
    )
    .unwrap();
    assert_eq!(c.num_planner_steps, 5);
    assert_eq!(c.sac.alpha, 0.1);
    assert_eq!(c.sac.gamma, 0.99, "unnamed keys keep their defaults");
    assert_eq!(c.batch_size, 256);
    assert!(c.quirks.dsmc_unnormalised_planner_init());

    let s: SlacConfig = toml::from_str("[sac]\ntotal_time_steps = 500000\n").unwrap();
    assert_eq!(s.batch_size, 16);
    assert_eq!(s.sac.total_time_steps, 500_000);

    let empty: DvrlConfig = toml::from_str("").unwrap();
    assert_eq!(empty, DvrlConfig::default());

    // A round trip through TOML is lossless.
    let text = toml::to_string(&SacConfig::paper()).unwrap();
    let back: SacConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, SacConfig::paper());

    // SLAC's gradient steps per episode: 1 (the reference) is the default and is not
    // written out, so resolved configurations from before the option existed still match;
    // any other value round-trips.
    assert_eq!(s.num_batches, 1);
    assert!(
        !toml::to_string(&SlacConfig::paper())
            .unwrap()
            .contains("num_batches")
    );
    let g8: SlacConfig = toml::from_str("num_batches = 8\n").unwrap();
    assert_eq!(g8.num_batches, 8);
    let text = toml::to_string(&g8).unwrap();
    assert_eq!(toml::from_str::<SlacConfig>(&text).unwrap(), g8);

    // Unknown keys are rejected, so typos do not pass silently.
    assert!(toml::from_str::<DvrlConfig>("num_batch = 4\n").is_err());
}

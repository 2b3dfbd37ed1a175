//! Size and wall-clock cost of a baseline checkpoint at the light-dark README sizes: a
//! DVRL learner (paper configuration, 500 000-transition replay buffer) whose buffer is
//! filled with copies of one random episode; then its state is saved, encoded as a
//! checkpoint is (`p3o::nets::checkpoint::to_cbor`: CBOR and the header's CRC-32),
//! written to a file and synced, read back, checked and decoded, and restored into a
//! fresh learner.
//! Run with `cargo run --release -p baselines --example checkpoint_timing [DIR]` (the
//! file goes to DIR, default the system's temporary directory, and is removed after).

use baselines::collect::{RandomActor, collect_episode};
use baselines::sac::LearnerState;
use baselines::{Dvrl, DvrlConfig, Method};
use burn::prelude::*;
use envs::{Task, stream};
use p3o::nets::checkpoint::{from_cbor, to_cbor};
use std::io::Write;
use std::time::Instant;

fn main() {
    p3o::nets::denormals::with_denormals_flushed(run)
}

fn run() {
    let dir = std::env::args()
        .nth(1)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let task = Task::from_name("light-dark-2d").unwrap();
    let device = Device::flex().autodiff();
    let config = DvrlConfig::paper();
    let mut dvrl = Dvrl::new(task.clone(), config, 0, &device).unwrap();
    let m = config.sac.num_belief_particles;
    let episode = collect_episode(
        &task,
        m,
        &mut RandomActor,
        &mut stream(1, &[0]),
        &mut stream(1, &[1]),
    )
    .unwrap();
    while dvrl.buffer().len() < config.sac.buffer_size {
        dvrl.store(&episode).unwrap();
    }
    println!(
        "buffer: {} transitions of {} f32 values",
        dvrl.buffer().len(),
        dvrl.buffer().layout().width()
    );
    let time = |label: &str, t: Instant| {
        println!("{label:<40} {:>8.2} s", t.elapsed().as_secs_f64());
    };
    let t = Instant::now();
    let state = dvrl.save_state();
    time("save_state", t);
    let t = Instant::now();
    let bytes = to_cbor(&state, 0);
    time("encoding (CBOR, CRC-32)", t);
    println!("encoded size {:.1} MB", bytes.len() as f64 / 1e6);
    let path = dir.join(format!("checkpoint-timing-{}.cbor", std::process::id()));
    let t = Instant::now();
    let mut f = std::fs::File::create(&path).unwrap();
    f.write_all(&bytes).unwrap();
    f.sync_all().unwrap();
    time("write + fsync", t);
    drop((f, bytes, state));
    let t = Instant::now();
    let bytes = std::fs::read(&path).unwrap();
    time("read", t);
    let t = Instant::now();
    let state: LearnerState = from_cbor(&bytes, 0).unwrap();
    time("checking and decoding", t);
    let mut fresh = Dvrl::new(task, config, 0, &device).unwrap();
    let t = Instant::now();
    fresh.restore_state(&state).unwrap();
    time("restore_state", t);
    assert_eq!(fresh.buffer().len(), dvrl.buffer().len());
    std::fs::remove_file(&path).unwrap();
}

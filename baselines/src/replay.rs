//! The replay buffers of the SAC baselines (BASELINES.md §3.7).
//!
//! Brax's `UniformSamplingQueue`, without its cost: a FIFO of fixed capacity with
//! uniform sampling **with replacement**. When a new item does not fit, the oldest is
//! dropped. Unlike the reference (which copies the whole buffer on every insert and
//! every sample), [`Ring`] is a ring buffer: `O(width)` per insert and `O(batch·width)`
//! per sample at any capacity, with storage grown lazily up to the capacity.
//!
//! Items are flat `f32` rows (the baselines run in float32, BASELINES.md §0 and Q6).
//! One transition record has the fixed [`Layout`]
//! `(t, d, r, a_t, z_t, z_{t+1}, X_t, w_t, X_{t+1}, w_{t+1})`; beliefs are stored as
//! computed at collection time (particles plus *normalised* weights) and never
//! re-filtered.
//!
//! * [`TransitionBuffer`] (DVRL, DualSMC): one item per transition, capacity
//!   `buffer_size` transitions; a batch holds `B` independent transitions.
//! * [`EpisodeBuffer`] (SLAC): one item per whole episode (`T+1` records), capacity
//!   `⌊buffer_size / T⌋` episodes; a batch holds `B` episodes aligned at `t = 0`,
//!   laid out time-major (row `t·B + b`).

use crate::error::BaselineError;
use envs::Rng;
use p3o::nets::checkpoint::{CheckpointError, Floats};
use rand::RngExt;

/// A FIFO ring of fixed-width `f32` rows with uniform sampling with replacement.
#[derive(Debug, Clone)]
pub struct Ring {
    width: usize,
    capacity: usize,
    data: Vec<f32>,
    len: usize,
    /// Slot the next row is written to once the ring is full (the oldest row).
    head: usize,
    inserted: u64,
}

impl Ring {
    /// An empty ring of `capacity` rows of `width` values. Errors if either is zero.
    pub fn new(capacity: usize, width: usize) -> Result<Self, BaselineError> {
        if capacity == 0 || width == 0 {
            return Err(BaselineError::InvalidConfig(format!(
                "a replay buffer needs a positive capacity and row width (got capacity = {capacity}, width = {width})"
            )));
        }
        Ok(Self {
            width,
            capacity,
            data: Vec::new(),
            len: 0,
            head: 0,
            inserted: 0,
        })
    }

    /// Values per row.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Maximum number of rows kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Rows currently stored.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Rows inserted since creation (including those already dropped).
    pub fn inserted(&self) -> u64 {
        self.inserted
    }

    /// Append `row` at the end, dropping the oldest row if the ring is full.
    pub fn push(&mut self, row: &[f32]) -> Result<(), BaselineError> {
        if row.len() != self.width {
            return Err(BaselineError::RowWidth {
                expected: self.width,
                got: row.len(),
            });
        }
        if self.len < self.capacity {
            self.data.extend_from_slice(row);
            self.len += 1;
        } else {
            let w = self.width;
            self.data[self.head * w..(self.head + 1) * w].copy_from_slice(row);
            self.head = (self.head + 1) % self.capacity;
        }
        self.inserted += 1;
        Ok(())
    }

    /// Row `i` in insertion order: `0` is the oldest stored row, `len − 1` the newest.
    ///
    /// # Panics
    /// If `i >= len()`.
    pub fn get(&self, i: usize) -> &[f32] {
        assert!(i < self.len, "row {i} out of range (len {})", self.len);
        let slot = if self.len < self.capacity {
            i
        } else {
            (self.head + i) % self.capacity
        };
        &self.data[slot * self.width..(slot + 1) * self.width]
    }

    /// `n` indices drawn uniformly with replacement from `0..len()` (insertion order).
    pub fn sample_indices(&self, rng: &mut Rng, n: usize) -> Result<Vec<usize>, BaselineError> {
        if self.len == 0 {
            return Err(BaselineError::EmptyBuffer);
        }
        Ok((0..n).map(|_| rng.random_range(0..self.len)).collect())
    }
}

/// A [`Ring`]'s contents as a checkpoint stores them ([`Ring::save`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedRing {
    width: usize,
    capacity: usize,
    len: usize,
    head: usize,
    inserted: u64,
    /// The stored rows in slot order.
    data: Floats,
}

impl Ring {
    /// Everything the ring holds, to restore into a ring of the same shape.
    pub fn save(&self) -> SavedRing {
        SavedRing {
            width: self.width,
            capacity: self.capacity,
            len: self.len,
            head: self.head,
            inserted: self.inserted,
            data: Floats::from_f32(&self.data),
        }
    }

    /// Replace the contents by `saved` ([`Ring::save`] of a ring of the same width and
    /// capacity). Errors, leaving the ring unchanged, on any inconsistency.
    pub fn restore(&mut self, saved: &SavedRing) -> Result<(), CheckpointError> {
        if (saved.width, saved.capacity) != (self.width, self.capacity) {
            return Err(CheckpointError(format!(
                "the replay buffer holds {} rows of {} values, the checkpoint's {} rows of {}",
                self.capacity, self.width, saved.capacity, saved.width
            )));
        }
        let data = saved.data.to_f32("replay buffer")?;
        let full = saved.len == saved.capacity;
        if saved.len > saved.capacity
            || data.len() != saved.len * saved.width
            || (saved.head != 0 && !(full && saved.head < saved.capacity))
            || saved.inserted < saved.len as u64
        {
            return Err(CheckpointError(format!(
                "the replay buffer's checkpoint is inconsistent ({} rows, {} values, head {}, {} inserted)",
                saved.len,
                data.len(),
                saved.head,
                saved.inserted
            )));
        }
        (self.len, self.head, self.inserted, self.data) =
            (saved.len, saved.head, saved.inserted, data);
        Ok(())
    }
}

/// The field layout of one transition record (all `f32`):
/// `t, d, r, a_t (d_a), z_t (d_z), z_{t+1} (d_z), X_t (M·d_s), w_t (M), X_{t+1} (M·d_s),
/// w_{t+1} (M)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Action dimension `d_a`.
    pub action_dim: usize,
    /// Observation dimension `d_z`.
    pub obs_dim: usize,
    /// State dimension `d_s`.
    pub state_dim: usize,
    /// Belief particles `M`.
    pub particles: usize,
}

impl Layout {
    /// The layout for `task` with `particles` belief particles.
    pub fn for_task<P: envs::Pomdp + ?Sized>(task: &P, particles: usize) -> Self {
        Self {
            action_dim: task.action_dim(),
            obs_dim: task.obs_dim(),
            state_dim: task.state_dim(),
            particles,
        }
    }
    /// Values per transition record.
    pub fn width(&self) -> usize {
        3 + self.action_dim + 2 * self.obs_dim + 2 * self.particles * (self.state_dim + 1)
    }
    fn offsets(&self) -> [usize; 10] {
        let (da, dz, mx, m) = (
            self.action_dim,
            self.obs_dim,
            self.particles * self.state_dim,
            self.particles,
        );
        let mut o = [0usize; 10];
        let sizes = [1, 1, 1, da, dz, dz, mx, m, mx, m];
        for i in 1..10 {
            o[i] = o[i - 1] + sizes[i - 1];
        }
        o
    }
    /// Read the fields of the record stored in `row`.
    pub fn view<'a>(&self, row: &'a [f32]) -> Record<'a> {
        debug_assert_eq!(row.len(), self.width());
        let o = self.offsets();
        let w = self.width();
        Record {
            t: row[o[0]] as usize,
            done: row[o[1]],
            reward: row[o[2]],
            action: &row[o[3]..o[4]],
            obs: &row[o[4]..o[5]],
            next_obs: &row[o[5]..o[6]],
            particles: &row[o[6]..o[7]],
            weights: &row[o[7]..o[8]],
            next_particles: &row[o[8]..o[9]],
            next_weights: &row[o[9]..w],
        }
    }
    /// Write a record into `row` (which must be `width()` long).
    pub fn write(&self, rec: &Record<'_>, row: &mut [f32]) {
        debug_assert_eq!(row.len(), self.width());
        let o = self.offsets();
        let w = self.width();
        row[o[0]] = rec.t as f32;
        row[o[1]] = rec.done;
        row[o[2]] = rec.reward;
        row[o[3]..o[4]].copy_from_slice(rec.action);
        row[o[4]..o[5]].copy_from_slice(rec.obs);
        row[o[5]..o[6]].copy_from_slice(rec.next_obs);
        row[o[6]..o[7]].copy_from_slice(rec.particles);
        row[o[7]..o[8]].copy_from_slice(rec.weights);
        row[o[8]..o[9]].copy_from_slice(rec.next_particles);
        row[o[9]..w].copy_from_slice(rec.next_weights);
    }
}

/// One transition record `(t, z_t, b_t, a_t, r_t, z_{t+1}, b_{t+1}, d_t)` (BASELINES.md
/// §3.2), borrowed from a replay row or an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record<'a> {
    /// Time index `t ∈ 0..=T`.
    pub t: usize,
    /// Done flag `d_t = 1[t == T]`.
    pub done: f32,
    /// Reward `r_t = R(s_t, a_t, t)`.
    pub reward: f32,
    /// Action `a_t` (normalised, `d_a`).
    pub action: &'a [f32],
    /// Observation `z_t` (`d_z`).
    pub obs: &'a [f32],
    /// Observation `z_{t+1}` (`d_z`).
    pub next_obs: &'a [f32],
    /// Belief particles `X_t` (`M × d_s`, row-major).
    pub particles: &'a [f32],
    /// Normalised belief weights `w_t` (`M`).
    pub weights: &'a [f32],
    /// Belief particles `X_{t+1}`.
    pub next_particles: &'a [f32],
    /// Normalised belief weights `w_{t+1}`.
    pub next_weights: &'a [f32],
}

/// A batch of records in struct-of-arrays form, ready to become tensors.
///
/// Transition batches have `rows = B`; episode batches are time-major with
/// `rows = (T+1)·B` and row `t·B + b` holding time `t` of episode `b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// The record layout.
    pub layout: Layout,
    /// Number of records.
    pub rows: usize,
    /// Episodes in the batch (episode batches) or `rows` (transition batches).
    pub batch: usize,
    /// Time indices `t`.
    pub t: Vec<usize>,
    /// Done flags.
    pub done: Vec<f32>,
    /// Rewards.
    pub reward: Vec<f32>,
    /// Actions, `rows × d_a`.
    pub action: Vec<f32>,
    /// Observations `z_t`, `rows × d_z`.
    pub obs: Vec<f32>,
    /// Observations `z_{t+1}`, `rows × d_z`.
    pub next_obs: Vec<f32>,
    /// Particles `X_t`, `rows × M × d_s`.
    pub particles: Vec<f32>,
    /// Weights `w_t`, `rows × M`.
    pub weights: Vec<f32>,
    /// Particles `X_{t+1}`, `rows × M × d_s`.
    pub next_particles: Vec<f32>,
    /// Weights `w_{t+1}`, `rows × M`.
    pub next_weights: Vec<f32>,
}

impl Batch {
    fn with_capacity(layout: Layout, rows: usize, batch: usize) -> Self {
        let (da, dz, mx, m) = (
            layout.action_dim,
            layout.obs_dim,
            layout.particles * layout.state_dim,
            layout.particles,
        );
        Self {
            layout,
            rows,
            batch,
            t: Vec::with_capacity(rows),
            done: Vec::with_capacity(rows),
            reward: Vec::with_capacity(rows),
            action: Vec::with_capacity(rows * da),
            obs: Vec::with_capacity(rows * dz),
            next_obs: Vec::with_capacity(rows * dz),
            particles: Vec::with_capacity(rows * mx),
            weights: Vec::with_capacity(rows * m),
            next_particles: Vec::with_capacity(rows * mx),
            next_weights: Vec::with_capacity(rows * m),
        }
    }
    fn push(&mut self, r: &Record<'_>) {
        self.t.push(r.t);
        self.done.push(r.done);
        self.reward.push(r.reward);
        self.action.extend_from_slice(r.action);
        self.obs.extend_from_slice(r.obs);
        self.next_obs.extend_from_slice(r.next_obs);
        self.particles.extend_from_slice(r.particles);
        self.weights.extend_from_slice(r.weights);
        self.next_particles.extend_from_slice(r.next_particles);
        self.next_weights.extend_from_slice(r.next_weights);
    }
    /// Build a transition batch from records (for tests and hand-made batches).
    pub fn from_records(layout: Layout, records: &[Record<'_>]) -> Self {
        let mut b = Self::with_capacity(layout, records.len(), records.len());
        for r in records {
            b.push(r);
        }
        b
    }
    /// Record `i` of the batch.
    pub fn record(&self, i: usize) -> Record<'_> {
        let (da, dz, mx, m) = (
            self.layout.action_dim,
            self.layout.obs_dim,
            self.layout.particles * self.layout.state_dim,
            self.layout.particles,
        );
        Record {
            t: self.t[i],
            done: self.done[i],
            reward: self.reward[i],
            action: &self.action[i * da..(i + 1) * da],
            obs: &self.obs[i * dz..(i + 1) * dz],
            next_obs: &self.next_obs[i * dz..(i + 1) * dz],
            particles: &self.particles[i * mx..(i + 1) * mx],
            weights: &self.weights[i * m..(i + 1) * m],
            next_particles: &self.next_particles[i * mx..(i + 1) * mx],
            next_weights: &self.next_weights[i * m..(i + 1) * m],
        }
    }
}

/// A collected episode: `T+1` transition records in one flat `f32` block.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The record layout.
    pub layout: Layout,
    /// `(T+1) × layout.width()` values.
    pub data: Vec<f32>,
    /// Undiscounted return `Σ_{t=0}^{T} r_t` in f64 (a diagnostic).
    pub episode_return: f64,
}

impl Episode {
    /// Number of records (`T+1`).
    pub fn len(&self) -> usize {
        self.data.len() / self.layout.width()
    }
    /// Whether the episode has no records.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
    /// Record `t`.
    pub fn record(&self, t: usize) -> Record<'_> {
        let w = self.layout.width();
        self.layout.view(&self.data[t * w..(t + 1) * w])
    }
}

/// Replay of single transitions (DVRL, DualSMC): capacity `buffer_size` transitions.
#[derive(Debug, Clone)]
pub struct TransitionBuffer {
    layout: Layout,
    ring: Ring,
}

impl TransitionBuffer {
    /// An empty buffer of `capacity` transitions.
    pub fn new(layout: Layout, capacity: usize) -> Result<Self, BaselineError> {
        Ok(Self {
            layout,
            ring: Ring::new(capacity, layout.width())?,
        })
    }
    /// The record layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }
    /// The underlying ring.
    pub fn ring(&self) -> &Ring {
        &self.ring
    }
    /// The underlying ring, to restore a checkpoint into.
    pub(crate) fn ring_mut(&mut self) -> &mut Ring {
        &mut self.ring
    }
    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.ring.len()
    }
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }
    /// Insert every record of `episode` (the episode is flattened).
    pub fn push_episode(&mut self, episode: &Episode) -> Result<(), BaselineError> {
        check_layout(self.layout, episode.layout)?;
        for row in episode.data.chunks_exact(self.layout.width()) {
            self.ring.push(row)?;
        }
        Ok(())
    }
    /// `batch` transitions drawn uniformly with replacement.
    pub fn sample(&self, rng: &mut Rng, batch: usize) -> Result<Batch, BaselineError> {
        let idx = self.ring.sample_indices(rng, batch)?;
        let mut out = Batch::with_capacity(self.layout, batch, batch);
        for i in idx {
            out.push(&self.layout.view(self.ring.get(i)));
        }
        Ok(out)
    }
}

/// Replay of whole episodes (SLAC): capacity `⌊buffer_size / T⌋` episodes.
#[derive(Debug, Clone)]
pub struct EpisodeBuffer {
    layout: Layout,
    steps: usize,
    ring: Ring,
}

impl EpisodeBuffer {
    /// An empty buffer of `capacity` episodes of `steps = T+1` records each.
    pub fn new(layout: Layout, steps: usize, capacity: usize) -> Result<Self, BaselineError> {
        Ok(Self {
            layout,
            steps,
            ring: Ring::new(capacity, steps * layout.width())?,
        })
    }
    /// SLAC's capacity rule: `⌊buffer_size / T⌋` episodes (BASELINES.md §3.7 divides by
    /// `T`, not `T+1`).
    pub fn capacity_for(buffer_size: usize, horizon: usize) -> usize {
        buffer_size / horizon.max(1)
    }
    /// The record layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }
    /// Records per episode (`T+1`).
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// The underlying ring.
    pub fn ring(&self) -> &Ring {
        &self.ring
    }
    /// The underlying ring, to restore a checkpoint into.
    pub(crate) fn ring_mut(&mut self) -> &mut Ring {
        &mut self.ring
    }
    /// Episodes stored.
    pub fn len(&self) -> usize {
        self.ring.len()
    }
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }
    /// Insert one episode.
    pub fn push_episode(&mut self, episode: &Episode) -> Result<(), BaselineError> {
        check_layout(self.layout, episode.layout)?;
        if episode.len() != self.steps {
            return Err(BaselineError::InvalidConfig(format!(
                "episode has {} records but the buffer stores episodes of {}",
                episode.len(),
                self.steps
            )));
        }
        self.ring.push(&episode.data)
    }
    /// `batch` episodes drawn uniformly with replacement, time-major (row `t·B + b`).
    pub fn sample(&self, rng: &mut Rng, batch: usize) -> Result<Batch, BaselineError> {
        let idx = self.ring.sample_indices(rng, batch)?;
        let w = self.layout.width();
        let mut out = Batch::with_capacity(self.layout, self.steps * batch, batch);
        for t in 0..self.steps {
            for &i in &idx {
                let ep = self.ring.get(i);
                out.push(&self.layout.view(&ep[t * w..(t + 1) * w]));
            }
        }
        Ok(out)
    }
}

fn check_layout(buffer: Layout, episode: Layout) -> Result<(), BaselineError> {
    if buffer == episode {
        Ok(())
    } else {
        Err(BaselineError::InvalidConfig(format!(
            "episode layout {episode:?} does not match the buffer's {buffer:?}"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::stream;

    #[test]
    fn ring_wraps_in_fifo_order() {
        let mut r = Ring::new(3, 2).unwrap();
        assert!(r.is_empty());
        for k in 0..7 {
            r.push(&[k as f32, -(k as f32)]).unwrap();
            let expect_len = (k + 1).min(3);
            assert_eq!(r.len(), expect_len);
            // Oldest first: the last `expect_len` inserted rows, in order.
            for i in 0..expect_len {
                let v = (k + 1 - expect_len + i) as f32;
                assert_eq!(r.get(i), &[v, -v]);
            }
        }
        assert_eq!(r.inserted(), 7);
        assert_eq!(r.capacity(), 3);
        assert!(matches!(
            r.push(&[1.0]),
            Err(BaselineError::RowWidth {
                expected: 2,
                got: 1
            })
        ));
    }

    #[test]
    fn ring_never_returns_a_row_that_was_not_inserted() {
        let mut rng = stream(1, &[]);
        let mut r = Ring::new(50, 1).unwrap();
        assert!(matches!(
            r.sample_indices(&mut rng, 1),
            Err(BaselineError::EmptyBuffer)
        ));
        for k in 0..137u32 {
            r.push(&[k as f32]).unwrap();
            let live_from = (k + 1).saturating_sub(50);
            for i in r.sample_indices(&mut rng, 64).unwrap() {
                let v = r.get(i)[0] as u32;
                assert!(
                    v >= live_from && v <= k,
                    "sampled {v}, live {live_from}..={k}"
                );
            }
        }
    }

    #[test]
    fn ring_samples_uniformly() {
        // Chi-square goodness of fit over the 10 live rows of a wrapped ring.
        let mut r = Ring::new(10, 1).unwrap();
        for k in 0..23 {
            r.push(&[k as f32]).unwrap();
        }
        let mut rng = stream(2, &[]);
        let n = 200_000;
        let mut counts = [0usize; 10];
        for i in r.sample_indices(&mut rng, n).unwrap() {
            let v = r.get(i)[0] as usize;
            assert!((13..23).contains(&v));
            counts[v - 13] += 1;
        }
        let e = n as f64 / 10.0;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        // 9 degrees of freedom: P(χ² > 27.88) = 0.001.
        assert!(chi2 < 27.88, "chi-square {chi2}, counts {counts:?}");
    }

    fn record_row(layout: &Layout, tag: f32) -> Vec<f32> {
        (0..layout.width())
            .map(|j| tag * 1000.0 + j as f32)
            .collect()
    }

    #[test]
    fn layout_round_trips_and_batches_are_time_major() {
        let layout = Layout {
            action_dim: 2,
            obs_dim: 3,
            state_dim: 4,
            particles: 5,
        };
        assert_eq!(layout.width(), 3 + 2 + 6 + 2 * 5 * 5);
        let row = record_row(&layout, 0.0);
        let rec = layout.view(&row);
        let mut back = vec![0.0; layout.width()];
        layout.write(&rec, &mut back);
        assert_eq!(back, row);
        assert_eq!(rec.next_weights.len(), 5);
        assert_eq!(rec.particles.len(), 20);

        // Episodes of 3 records whose t field is the time and whose reward tags the
        // episode.
        let steps = 3;
        let mut buf = EpisodeBuffer::new(layout, steps, 2).unwrap();
        for e in 0..4 {
            let mut data = Vec::new();
            for t in 0..steps {
                let mut row = record_row(&layout, e as f32);
                row[0] = t as f32;
                row[2] = e as f32;
                data.extend(row);
            }
            buf.push_episode(&Episode {
                layout,
                data,
                episode_return: 0.0,
            })
            .unwrap();
        }
        assert_eq!(buf.len(), 2);
        let mut rng = stream(3, &[]);
        let b = buf.sample(&mut rng, 8).unwrap();
        assert_eq!((b.rows, b.batch), (24, 8));
        for t in 0..steps {
            for j in 0..8 {
                let r = b.record(t * 8 + j);
                assert_eq!(r.t, t);
                // Same episode across time for column j; only episodes 2 and 3 live.
                assert_eq!(r.reward, b.reward[j]);
                assert!(r.reward == 2.0 || r.reward == 3.0);
            }
        }
        assert_eq!(EpisodeBuffer::capacity_for(500_000, 30), 16_666);
        assert_eq!(EpisodeBuffer::capacity_for(500_000, 100), 5_000);
    }

    #[test]
    fn transition_buffer_flattens_episodes_and_drops_the_oldest() {
        let layout = Layout {
            action_dim: 1,
            obs_dim: 1,
            state_dim: 1,
            particles: 2,
        };
        let mut buf = TransitionBuffer::new(layout, 5).unwrap();
        for e in 0..3 {
            let mut data = Vec::new();
            for t in 0..3 {
                let mut row = record_row(&layout, 0.0);
                row[0] = t as f32;
                row[2] = (10 * e + t) as f32;
                data.extend(row);
            }
            buf.push_episode(&Episode {
                layout,
                data,
                episode_return: 0.0,
            })
            .unwrap();
        }
        // Rewards 10·e + t in insertion order: 0,1,2,10,11,12,20,21,22. Capacity 5
        // keeps the last five.
        let live = [11.0, 12.0, 20.0, 21.0, 22.0];
        for (i, &want) in live.iter().enumerate() {
            assert_eq!(layout.view(buf.ring().get(i)).reward, want);
        }
        let mut rng = stream(4, &[]);
        let b = buf.sample(&mut rng, 100).unwrap();
        assert!(b.reward.iter().all(|r| live.contains(r)));
    }
}

//! Replay buffers in `f32`: one ring buffer per task, uniform sampling of training batches and of
//! context batches, a hard memory bound, and a byte format for checkpoints.
//!
//! A transition is `(s, a, r, s', terminal)`. `terminal` marks a true end of the episode (the
//! Bellman target drops `V(s')`); a time-limit cut is *not* terminal.

use burn::Tensor;
use burn::tensor::Device;
use thiserror::Error;

use crate::rng::Rng;
use crate::tensor::matrix;

#[derive(Debug, Error, PartialEq)]
pub enum ReplayError {
    #[error(
        "replay buffers would need {need} bytes ({tasks} tasks x {capacity} transitions x {per} bytes), over the bound of {bound} bytes; lower the capacity or raise the bound"
    )]
    OverBound {
        need: u128,
        tasks: usize,
        capacity: usize,
        per: usize,
        bound: u128,
    },
    #[error("replay buffer capacity must be positive")]
    ZeroCapacity,
    #[error("corrupt replay buffer bytes: {0}")]
    Corrupt(String),
}

/// Ring buffer of one task's transitions. Storage grows with the data up to `capacity`, then the
/// oldest transitions are overwritten.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    /// Next slot to write once full.
    head: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    terminal: Vec<f32>,
}

/// A batch on the host, rows are transitions.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub len: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub rew: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminal: Vec<f32>,
}

/// A batch as tensors: `obs`, `next_obs` `[n, obs_dim]`, `act` `[n, act_dim]`, `rew`, `terminal`
/// `[n, 1]`.
#[derive(Clone, Debug)]
pub struct BatchTensors {
    pub obs: Tensor<2>,
    pub act: Tensor<2>,
    pub rew: Tensor<2>,
    pub next_obs: Tensor<2>,
    pub terminal: Tensor<2>,
}

impl Batch {
    /// A batch of no rows, to append to.
    pub fn empty(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            len: 0,
            obs_dim,
            act_dim,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            next_obs: Vec::new(),
            terminal: Vec::new(),
        }
    }

    pub fn to_tensors(&self, device: &Device) -> BatchTensors {
        let n = self.len;
        BatchTensors {
            obs: matrix(self.obs.clone(), n, self.obs_dim, device),
            act: matrix(self.act.clone(), n, self.act_dim, device),
            rew: matrix(self.rew.clone(), n, 1, device),
            next_obs: matrix(self.next_obs.clone(), n, self.obs_dim, device),
            terminal: matrix(self.terminal.clone(), n, 1, device),
        }
    }

    /// Context rows `[s, a, r, s']` (width `2 obs + act + 1`), the encoder's input.
    pub fn context(&self, device: &Device) -> Tensor<2> {
        let w = 2 * self.obs_dim + self.act_dim + 1;
        let mut rows = Vec::with_capacity(self.len * w);
        for i in 0..self.len {
            rows.extend_from_slice(&self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]);
            rows.extend_from_slice(&self.act[i * self.act_dim..(i + 1) * self.act_dim]);
            rows.push(self.rew[i]);
            rows.extend_from_slice(&self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim]);
        }
        matrix(rows, self.len, w, device)
    }
}

impl ReplayBuffer {
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Result<Self, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        Ok(Self {
            obs_dim,
            act_dim,
            capacity,
            head: 0,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            next_obs: Vec::new(),
            terminal: Vec::new(),
        })
    }

    /// Bytes one stored transition takes.
    pub fn bytes_per_transition(obs_dim: usize, act_dim: usize) -> usize {
        (2 * obs_dim + act_dim + 2) * std::mem::size_of::<f32>()
    }

    /// Bytes held when full.
    pub fn max_bytes(&self) -> usize {
        self.capacity * Self::bytes_per_transition(self.obs_dim, self.act_dim)
    }

    pub fn len(&self) -> usize {
        self.rew.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rew.is_empty()
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn push(&mut self, obs: &[f32], act: &[f32], rew: f32, next_obs: &[f32], terminal: bool) {
        assert_eq!(obs.len(), self.obs_dim, "observation width");
        assert_eq!(act.len(), self.act_dim, "action width");
        assert_eq!(next_obs.len(), self.obs_dim, "next observation width");
        let t = if terminal { 1.0 } else { 0.0 };
        if self.len() < self.capacity {
            self.obs.extend_from_slice(obs);
            self.act.extend_from_slice(act);
            self.rew.push(rew);
            self.next_obs.extend_from_slice(next_obs);
            self.terminal.push(t);
        } else {
            let i = self.head;
            let (o, a) = (self.obs_dim, self.act_dim);
            self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
            self.act[i * a..(i + 1) * a].copy_from_slice(act);
            self.rew[i] = rew;
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(next_obs);
            self.terminal[i] = t;
            self.head = (self.head + 1) % self.capacity;
        }
    }

    /// Appends every row of `batch` in order, as [`Self::push`] would one by one.
    pub fn push_batch(&mut self, batch: &Batch) {
        let (od, ad) = (batch.obs_dim, batch.act_dim);
        for i in 0..batch.len {
            self.push(
                &batch.obs[i * od..(i + 1) * od],
                &batch.act[i * ad..(i + 1) * ad],
                batch.rew[i],
                &batch.next_obs[i * od..(i + 1) * od],
                batch.terminal[i] > 0.5,
            );
        }
    }

    /// Forgets all transitions (PEARL's encoder buffer keeps only recent data).
    pub fn clear(&mut self) {
        self.head = 0;
        self.obs.clear();
        self.act.clear();
        self.rew.clear();
        self.next_obs.clear();
        self.terminal.clear();
    }

    /// The same buffer (rows, order, ring position and capacity) with `suffix` appended to every
    /// observation and next observation: a task-blind run's data as a task-aware agent observes
    /// it, when `suffix` is the task's description.
    pub fn with_obs_suffix(&self, suffix: &[f32]) -> Self {
        let widen = |rows: &[f32]| -> Vec<f32> {
            let mut out = Vec::with_capacity(
                rows.len() / self.obs_dim.max(1) * (self.obs_dim + suffix.len()),
            );
            for row in rows.chunks_exact(self.obs_dim) {
                out.extend_from_slice(row);
                out.extend_from_slice(suffix);
            }
            out
        };
        Self {
            obs_dim: self.obs_dim + suffix.len(),
            obs: widen(&self.obs),
            next_obs: widen(&self.next_obs),
            ..self.clone()
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn append_row(&self, i: usize, out: &mut Batch) {
        let (o, a) = (self.obs_dim, self.act_dim);
        out.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
        out.act.extend_from_slice(&self.act[i * a..(i + 1) * a]);
        out.rew.push(self.rew[i]);
        out.next_obs
            .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
        out.terminal.push(self.terminal[i]);
        out.len += 1;
    }

    /// `n` transitions drawn uniformly with replacement (as rlkit does).
    pub fn sample(&self, n: usize, rng: &mut Rng) -> Batch {
        assert!(!self.is_empty(), "sampling from an empty replay buffer");
        let mut out = Batch::empty(self.obs_dim, self.act_dim);
        self.sample_into(n, rng, &mut out);
        out
    }

    fn sample_into(&self, n: usize, rng: &mut Rng, out: &mut Batch) {
        for _ in 0..n {
            let i = rng.index(self.len());
            self.append_row(i, out);
        }
    }

    /// `n` transitions drawn uniformly with replacement from the `window` most recently pushed
    /// ones (all of them when fewer are stored; `window = 0` means all).
    pub fn sample_recent(&self, n: usize, window: usize, rng: &mut Rng) -> Batch {
        assert!(!self.is_empty(), "sampling from an empty replay buffer");
        let mut out = Batch::empty(self.obs_dim, self.act_dim);
        self.sample_recent_into(n, window, rng, &mut out);
        out
    }

    fn sample_recent_into(&self, n: usize, window: usize, rng: &mut Rng, out: &mut Batch) {
        let len = self.len();
        if window == 0 || window >= len {
            return self.sample_into(n, rng, out);
        }
        // The newest row sits just before `head` once the ring is full, at `len - 1` before.
        let newest = if len < self.capacity {
            len - 1
        } else {
            (self.head + self.capacity - 1) % self.capacity
        };
        for _ in 0..n {
            let back = rng.index(window);
            self.append_row((newest + len - back) % len, out);
        }
    }

    /// Every transition in insertion order (oldest first).
    pub fn all(&self) -> Batch {
        let mut out = Batch::empty(self.obs_dim, self.act_dim);
        let n = self.len();
        let start = if n < self.capacity { 0 } else { self.head };
        for k in 0..n {
            self.append_row((start + k) % n.max(1), &mut out);
        }
        out
    }

    /// Little-endian bytes: header `[obs_dim, act_dim, capacity, head, len]` as `u64`, then the
    /// five arrays.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(
            40 + self.len() * Self::bytes_per_transition(self.obs_dim, self.act_dim),
        );
        for v in [
            self.obs_dim,
            self.act_dim,
            self.capacity,
            self.head,
            self.len(),
        ] {
            out.extend_from_slice(&(v as u64).to_le_bytes());
        }
        for arr in [
            &self.obs,
            &self.act,
            &self.rew,
            &self.next_obs,
            &self.terminal,
        ] {
            for x in arr.iter() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ReplayError> {
        let bad = |m: &str| ReplayError::Corrupt(m.to_string());
        if bytes.len() < 40 {
            return Err(bad("short header"));
        }
        let h: Vec<usize> = bytes[..40]
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()) as usize)
            .collect();
        let (o, a, capacity, head, len) = (h[0], h[1], h[2], h[3], h[4]);
        if capacity == 0 || len > capacity || head >= capacity.max(1) {
            return Err(bad("inconsistent header"));
        }
        let floats = len * (2 * o + a + 2);
        if bytes.len() != 40 + 4 * floats {
            return Err(bad("length does not match header"));
        }
        let mut vals = bytes[40..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()));
        let mut take = |k: usize| -> Vec<f32> { vals.by_ref().take(k).collect() };
        Ok(Self {
            obs_dim: o,
            act_dim: a,
            capacity,
            head,
            obs: take(len * o),
            act: take(len * a),
            rew: take(len),
            next_obs: take(len * o),
            terminal: take(len),
        })
    }
}

/// One replay buffer per task, with a bound on the memory all of them may take when full.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskBuffers {
    pub buffers: Vec<ReplayBuffer>,
}

impl TaskBuffers {
    /// `tasks` buffers of `capacity` transitions each; refuses if they could exceed `max_bytes`.
    pub fn new(
        tasks: usize,
        obs_dim: usize,
        act_dim: usize,
        capacity: usize,
        max_bytes: u64,
    ) -> Result<Self, ReplayError> {
        let per = ReplayBuffer::bytes_per_transition(obs_dim, act_dim);
        let need = tasks as u128 * capacity as u128 * per as u128;
        if need > max_bytes as u128 {
            return Err(ReplayError::OverBound {
                need,
                tasks,
                capacity,
                per,
                bound: max_bytes as u128,
            });
        }
        let buffers = (0..tasks)
            .map(|_| ReplayBuffer::new(obs_dim, act_dim, capacity))
            .collect::<Result<_, _>>()?;
        Ok(Self { buffers })
    }

    pub fn task(&self, t: usize) -> &ReplayBuffer {
        &self.buffers[t]
    }

    pub fn task_mut(&mut self, t: usize) -> &mut ReplayBuffer {
        &mut self.buffers[t]
    }

    pub fn len(&self) -> usize {
        self.buffers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buffers.is_empty()
    }

    /// Transitions stored over all tasks.
    pub fn total(&self) -> usize {
        self.buffers.iter().map(ReplayBuffer::len).sum()
    }

    /// `n` transitions drawn uniformly with replacement from the union of all tasks' data
    /// (each stored transition equally likely, whichever task holds it), for an agent that
    /// pools the tasks (the multi-task SAC references).
    pub fn sample_pooled(&self, n: usize, rng: &mut Rng) -> Batch {
        let total = self.total();
        assert!(total > 0, "sampling from empty replay buffers");
        let first = &self.buffers[0];
        let mut out = Batch::empty(first.obs_dim, first.act_dim);
        // Where each task's rows end in the pooled order: a row is found by binary search,
        // not by a walk over every task (thousands of them in the many-task references).
        let ends: Vec<usize> = self
            .buffers
            .iter()
            .scan(0, |end, b| {
                *end += b.len();
                Some(*end)
            })
            .collect();
        for _ in 0..n {
            let i = rng.index(total);
            let t = ends.partition_point(|&e| e <= i);
            let start = if t == 0 { 0 } else { ends[t - 1] };
            self.buffers[t].append_row(i - start, &mut out);
        }
        out
    }

    /// A meta-batch: `n` uniform transitions from each listed task, task-major (rows
    /// `k n .. (k+1) n` belong to `tasks[k]`), so that reshaping to `[tasks, n, width]` groups
    /// them by task.
    pub fn sample_tasks(&self, tasks: &[usize], n: usize, rng: &mut Rng) -> Batch {
        self.sample_tasks_recent(tasks, n, 0, rng)
    }

    /// As [`TaskBuffers::sample_tasks`], each task's rows drawn from its `window` most recent
    /// transitions ([`ReplayBuffer::sample_recent`]).
    pub fn sample_tasks_recent(
        &self,
        tasks: &[usize],
        n: usize,
        window: usize,
        rng: &mut Rng,
    ) -> Batch {
        let first = &self.buffers[tasks[0]];
        let mut out = Batch::empty(first.obs_dim, first.act_dim);
        for &t in tasks {
            assert!(
                !self.buffers[t].is_empty(),
                "sampling from task {t}'s empty replay buffer"
            );
            self.buffers[t].sample_recent_into(n, window, rng, &mut out);
        }
        out
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = (self.buffers.len() as u64).to_le_bytes().to_vec();
        for b in &self.buffers {
            let bytes = b.to_bytes();
            out.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
            out.extend_from_slice(&bytes);
        }
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ReplayError> {
        let bad = |m: &str| ReplayError::Corrupt(m.to_string());
        let u64_at = |i: usize| -> Result<usize, ReplayError> {
            bytes
                .get(i..i + 8)
                .map(|c| u64::from_le_bytes(c.try_into().unwrap()) as usize)
                .ok_or_else(|| bad("truncated"))
        };
        let n = u64_at(0)?;
        let mut pos = 8;
        let mut buffers = Vec::with_capacity(n.min(1 << 20));
        for _ in 0..n {
            let len = u64_at(pos)?;
            pos += 8;
            let chunk = bytes.get(pos..pos + len).ok_or_else(|| bad("truncated"))?;
            buffers.push(ReplayBuffer::from_bytes(chunk)?);
            pos += len;
        }
        if pos != bytes.len() {
            return Err(bad("trailing bytes"));
        }
        Ok(Self { buffers })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::to_vec;

    fn filled(cap: usize, n: usize) -> ReplayBuffer {
        let mut b = ReplayBuffer::new(2, 1, cap).unwrap();
        for i in 0..n {
            let x = i as f32;
            b.push(&[x, -x], &[0.5 * x], x, &[x + 1.0, -x - 1.0], i % 7 == 6);
        }
        b
    }

    #[test]
    fn ring_overwrites_the_oldest_and_keeps_order() {
        let b = filled(5, 8);
        assert_eq!(b.len(), 5);
        assert_eq!(b.all().rew, vec![3.0, 4.0, 5.0, 6.0, 7.0]);
        assert_eq!(b.all().terminal, vec![0.0, 0.0, 0.0, 1.0, 0.0]);
    }

    /// A suffix widens every observation and keeps the ring: the same rows in the same order,
    /// the same draws, and later pushes overwrite the same oldest row.
    #[test]
    fn suffix_widens_rows_and_keeps_the_ring() {
        let b = filled(5, 8);
        let mut w = b.with_obs_suffix(&[9.0, -9.0]);
        assert_eq!((w.obs_dim(), w.len(), w.capacity()), (4, 5, 5));
        let (all, wall) = (b.all(), w.all());
        assert_eq!(wall.rew, all.rew);
        assert_eq!(wall.obs[..8], [3.0, -3.0, 9.0, -9.0, 4.0, -4.0, 9.0, -9.0]);
        assert_eq!(wall.next_obs[..4], [4.0, -4.0, 9.0, -9.0]);
        let (s, sw) = (
            b.sample(20, &mut Rng::new(4, 0)),
            w.sample(20, &mut Rng::new(4, 0)),
        );
        assert_eq!(s.rew, sw.rew);
        w.push(&[1.0, 1.0, 9.0, -9.0], &[0.0], 100.0, &[1.0; 4], false);
        assert_eq!(w.all().rew, vec![4.0, 5.0, 6.0, 7.0, 100.0]);
    }

    #[test]
    fn recent_samples_come_from_the_newest_rows_only() {
        let rews = |b: &ReplayBuffer, w| {
            let mut r = b.sample_recent(200, w, &mut Rng::new(3, 0)).rew;
            r.sort_by(f32::total_cmp);
            r.dedup();
            r
        };
        let wrapped = filled(5, 8);
        assert_eq!(rews(&wrapped, 2), vec![6.0, 7.0]);
        assert_eq!(rews(&wrapped, 0), vec![3.0, 4.0, 5.0, 6.0, 7.0]);
        let growing = filled(100, 30);
        assert_eq!(rews(&growing, 3), vec![27.0, 28.0, 29.0]);
        assert_eq!(rews(&growing, 1000).len(), 30);
        let mut tasks = TaskBuffers::new(2, 2, 1, 100, 1 << 20).unwrap();
        for i in 0..10 {
            let x = i as f32;
            tasks.task_mut(1).push(&[x, x], &[x], x, &[x, x], false);
        }
        let batch = tasks.sample_tasks_recent(&[1], 50, 4, &mut Rng::new(0, 0));
        assert!(batch.rew.iter().all(|&r| r >= 6.0), "{:?}", batch.rew);
    }

    #[test]
    fn samples_are_stored_transitions_and_reproducible() {
        let b = filled(100, 30);
        let s1 = b.sample(64, &mut Rng::new(1, 0));
        let s2 = b.sample(64, &mut Rng::new(1, 0));
        assert_eq!(s1, s2);
        for i in 0..s1.len {
            let r = s1.rew[i];
            assert_eq!(s1.obs[2 * i], r);
            assert_eq!(s1.next_obs[2 * i], r + 1.0);
            assert_eq!(s1.act[i], 0.5 * r);
        }
        // Uniform: over many draws every stored transition appears.
        let big = b.sample(3000, &mut Rng::new(2, 0));
        let mut seen = [false; 30];
        big.rew.iter().for_each(|&r| seen[r as usize] = true);
        assert!(seen.iter().all(|&s| s));
        let t = s1.to_tensors(&default_device());
        assert_eq!(t.obs.dims(), [64, 2]);
        assert_eq!(t.rew.dims(), [64, 1]);
        let c = s1.context(&default_device());
        assert_eq!(c.dims(), [64, 6]);
        let row0 = &to_vec(c)[..6];
        assert_eq!(
            row0,
            &[
                s1.obs[0],
                s1.obs[1],
                s1.act[0],
                s1.rew[0],
                s1.next_obs[0],
                s1.next_obs[1]
            ]
        );
    }

    #[test]
    fn memory_bound_is_enforced() {
        let per = ReplayBuffer::bytes_per_transition(24, 6);
        assert_eq!(per, (48 + 6 + 2) * 4);
        // The authors' 120 tasks x 1M transitions would need 26.9 GB: refused under 8 GB.
        let err = TaskBuffers::new(120, 24, 6, 1_000_000, 8 << 30).unwrap_err();
        assert!(matches!(err, ReplayError::OverBound { .. }));
        assert!(err.to_string().contains("over the bound"));
        assert!(TaskBuffers::new(120, 24, 6, 100_000, 8 << 30).is_ok());
        // Storage grows with the data, never past capacity.
        let b = filled(10, 1000);
        assert_eq!(b.obs.capacity().max(b.obs.len()), b.obs.capacity());
        assert_eq!(b.len(), 10);
        assert!(b.obs.len() * 4 <= b.max_bytes());
    }

    #[test]
    fn bytes_round_trip_and_meta_batch_layout() {
        let mut tb = TaskBuffers::new(3, 2, 1, 8, 1 << 20).unwrap();
        tb.buffers[0] = filled(8, 12);
        tb.buffers[2] = filled(8, 3);
        let back = TaskBuffers::from_bytes(&tb.to_bytes()).unwrap();
        assert_eq!(back, tb);
        let mb = tb.sample_tasks(&[2, 0], 4, &mut Rng::new(0, 0));
        assert_eq!(mb.len, 8);
        assert!(mb.rew[..4].iter().all(|&r| r < 3.0));
        assert!(TaskBuffers::from_bytes(&tb.to_bytes()[..20]).is_err());
    }

    /// Pooled sampling weighs every stored transition alike: a task holding 3 of 11 rows
    /// gives about 3/11 of the draws, an empty task none.
    #[test]
    fn pooled_samples_weigh_transitions_not_tasks() {
        let mut tb = TaskBuffers::new(3, 2, 1, 8, 1 << 20).unwrap();
        tb.buffers[0] = filled(8, 12);
        let mut small = ReplayBuffer::new(2, 1, 8).unwrap();
        for _ in 0..3 {
            small.push(&[0.0, 0.0], &[0.0], -1.0, &[0.0, 0.0], false);
        }
        tb.buffers[2] = small;
        let b = tb.sample_pooled(11_000, &mut Rng::new(4, 0));
        assert_eq!(b.len, 11_000);
        let from_small = b.rew.iter().filter(|&&r| r == -1.0).count() as f64 / 11_000.0;
        assert!((from_small - 3.0 / 11.0).abs() < 0.02, "{from_small}");
        assert_eq!(b, tb.sample_pooled(11_000, &mut Rng::new(4, 0)));
    }
}

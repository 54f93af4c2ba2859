//! The replay buffer: a ring of transitions, sampled uniformly with replacement (SB3's
//! `ReplayBuffer.sample`, `np.random.randint(0, size, batch)`).
//!
//! It grows with the data instead of being allocated at capacity: a 1,000,000-transition
//! buffer of the 56-dimensional robot observation is ~480 MB, most runs never fill it, and
//! two runs share the machine.

/// Transitions in structure-of-arrays form, row `i` of each array belonging together.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Replay {
    pub capacity: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1 for a real termination (no bootstrap), 0 otherwise (also for truncations).
    pub terminal: Vec<u8>,
    /// Where the next transition goes once the buffer is full.
    pub pos: usize,
}

impl Replay {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Replay {
        Replay {
            capacity,
            obs_dim,
            act_dim,
            obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            terminal: Vec::new(),
            pos: 0,
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// Stores one transition (slices of the right lengths, checked by the caller).
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminal: bool) {
        if self.len() < self.capacity {
            self.obs.extend_from_slice(obs);
            self.action.extend_from_slice(action);
            self.reward.push(reward);
            self.next_obs.extend_from_slice(next_obs);
            self.terminal.push(terminal as u8);
            self.pos = self.len() % self.capacity;
            return;
        }
        let (i, o, a) = (self.pos, self.obs_dim, self.act_dim);
        self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
        self.action[i * a..(i + 1) * a].copy_from_slice(action);
        self.reward[i] = reward;
        self.next_obs[i * o..(i + 1) * o].copy_from_slice(next_obs);
        self.terminal[i] = terminal as u8;
        self.pos = (i + 1) % self.capacity;
    }

    /// Gathers rows `idx` (all `< len()`): observations into `obs` and next observations into
    /// `next_obs` (`[idx.len(), obs_dim]` each), actions, rewards and `1 - terminal`.
    pub fn gather(&self, idx: &[usize], out: Gather<'_>) {
        let (o, a) = (self.obs_dim, self.act_dim);
        for (r, &i) in idx.iter().enumerate() {
            out.obs[r * o..(r + 1) * o].copy_from_slice(&self.obs[i * o..(i + 1) * o]);
            out.next_obs[r * o..(r + 1) * o].copy_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            out.action[r * a..(r + 1) * a].copy_from_slice(&self.action[i * a..(i + 1) * a]);
            out.reward[r] = self.reward[i];
            out.not_done[r] = 1.0 - self.terminal[i] as f32;
        }
    }
}

/// Destinations of [`Replay::gather`].
pub(crate) struct Gather<'a> {
    pub obs: &'a mut [f32],
    pub next_obs: &'a mut [f32],
    pub action: &'a mut [f32],
    pub reward: &'a mut [f32],
    pub not_done: &'a mut [f32],
}

//! A simulated radio link in one direction: latency, random loss and scheduled outages, deterministic
//! for a seed. Each packet is one MAVLink frame (as UDP carries them).

use crate::scene::Rng;
use std::collections::VecDeque;

#[derive(Debug, Clone, PartialEq)]
pub struct LinkModel {
    pub latency_us: u64,
    pub loss: f64,
    /// Outages: [start, end) in microseconds; nothing gets through.
    pub outages_us: Vec<(u64, u64)>,
}

impl LinkModel {
    pub const PERFECT: LinkModel = LinkModel { latency_us: 0, loss: 0.0, outages_us: Vec::new() };

    pub fn down_at(&self, now_us: u64) -> bool {
        self.outages_us.iter().any(|&(a, b)| now_us >= a && now_us < b)
    }
}

pub struct Pipe {
    pub model: LinkModel,
    rng: Rng,
    queue: VecDeque<(u64, Vec<u8>)>,
    pub sent: u64,
    pub lost: u64,
}

impl Pipe {
    pub fn new(model: LinkModel, seed: u64) -> Self {
        Self { model, rng: Rng::new(seed ^ 0x11D_CAFE), queue: VecDeque::new(), sent: 0, lost: 0 }
    }

    pub fn send(&mut self, now_us: u64, packet: Vec<u8>) {
        self.sent += 1;
        if self.model.down_at(now_us) || (self.model.loss > 0.0 && self.rng.uniform() < self.model.loss) {
            self.lost += 1;
            return;
        }
        self.queue.push_back((now_us + self.model.latency_us, packet));
    }

    /// Packets due by `now_us`, in order.
    pub fn recv(&mut self, now_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        while self.queue.front().is_some_and(|(t, _)| *t <= now_us) {
            if let Some((_, p)) = self.queue.pop_front() {
                out.push(p);
            }
        }
        out
    }
}

//! Code sampling for Pose GPT: top-k, then a temperature softmax, from a seeded PCG32 stream (deterministic
//! for tests and reproducible renders). top_k 1 or temperature <= 0 is greedy (lowest index on ties), which
//! matches the toolkit's `sample_logits` exactly; random draws differ from numpy's generator by design.

/// PCG32 (O'Neill), XSH-RR output.
#[derive(Debug, Clone)]
pub struct Pcg32 {
    state: u64,
    inc: u64,
}

impl Pcg32 {
    pub fn new(seed: u64) -> Pcg32 {
        let mut r = Pcg32 {
            state: 0,
            inc: (0xda3e_39cb_94b9_5bdb_u64 << 1) | 1,
        };
        r.next_u32();
        r.state = r.state.wrapping_add(seed);
        r.next_u32();
        r
    }

    pub fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(self.inc);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        xorshifted.rotate_right(rot)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        let hi = (self.next_u32() as u64) << 21;
        let lo = (self.next_u32() >> 11) as u64;
        ((hi | lo) as f64) / (1u64 << 53) as f64
    }
}

pub struct Sampler {
    pub temperature: f32,
    pub top_k: usize,
    rng: Pcg32,
    seed: u64,
    order: Vec<usize>,
    probs: Vec<f64>,
}

impl Sampler {
    pub fn new(temperature: f32, top_k: usize, seed: u64) -> Sampler {
        Sampler {
            temperature,
            top_k,
            rng: Pcg32::new(seed),
            seed,
            order: Vec::new(),
            probs: Vec::new(),
        }
    }

    pub fn reset(&mut self) {
        self.rng = Pcg32::new(self.seed);
    }

    /// Picks a code from `logits`; non-finite logits never win.
    pub fn sample(&mut self, logits: &[f32]) -> usize {
        let score = |v: f32| if v.is_finite() { v } else { f32::NEG_INFINITY };
        if self.top_k == 1 || self.temperature <= 0.0 {
            let mut best = 0;
            for (i, &v) in logits.iter().enumerate() {
                if score(v) > score(logits[best]) {
                    best = i;
                }
            }
            return best;
        }
        let k = if self.top_k == 0 {
            logits.len()
        } else {
            self.top_k.min(logits.len())
        };
        self.order.clear();
        self.order.extend(0..logits.len());
        // Stable: equal logits keep index order, like numpy's stable argsort.
        self.order
            .sort_by(|&a, &b| score(logits[b]).total_cmp(&score(logits[a])));
        self.order.truncate(k);
        let t = self.temperature as f64;
        let top = score(logits[self.order[0]]) as f64 / t;
        self.probs.clear();
        let mut sum = 0.0;
        for &i in &self.order {
            let p = ((score(logits[i]) as f64 / t) - top).exp();
            let p = if p.is_finite() { p } else { 0.0 };
            sum += p;
            self.probs.push(sum);
        }
        if sum <= 0.0 {
            return self.order[0];
        }
        let u = self.rng.next_f64() * sum;
        let j = self.probs.iter().position(|&c| u < c).unwrap_or(k - 1);
        self.order[j]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_and_top_k_respect_the_rules() {
        let logits = [0.1f32, 3.0, 3.0, -1.0, f32::NAN, 2.5];
        assert_eq!(Sampler::new(1.0, 1, 0).sample(&logits), 1);
        assert_eq!(Sampler::new(0.0, 10, 0).sample(&logits), 1);
        let mut s = Sampler::new(1.0, 2, 7);
        let mut seen = [0usize; 6];
        for _ in 0..2000 {
            seen[s.sample(&logits)] += 1;
        }
        // Only the two best (1 and 2, tied) are ever drawn, about equally.
        assert_eq!(seen[0] + seen[3] + seen[4] + seen[5], 0);
        assert!(seen[1] > 800 && seen[2] > 800, "{seen:?}");
    }

    #[test]
    fn same_seed_same_codes() {
        let logits: Vec<f32> = (0..64).map(|i| ((i * 37) % 11) as f32 * 0.3).collect();
        let run = |seed| {
            let mut s = Sampler::new(0.9, 8, seed);
            (0..50).map(|_| s.sample(&logits)).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }
}

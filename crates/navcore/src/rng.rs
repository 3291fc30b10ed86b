//! Counter-based random numbers: a draw is a pure function of (seed, stream name, event counter).
//!
//! The processes of the stack handle events in whatever order the bus delivers them, and an experiment runs
//! missions in parallel. A sequential generator would make a frame's noise depend on how many draws other
//! frames made before it; here the noise of frame 17 on link `beacon→auv2` is the same whichever process asks
//! first, on whichever thread, so a run is reproducible from its seed alone.
//!
//! Construction: a stream's key is a keyed hash of the seed and the stream's name (splitmix64 of the seed,
//! mixed with FNV-1a of the name); a draw hashes the key with the counter through the splitmix64 finalizer
//! (a bijection on 64 bits with full avalanche), in the style of counter-based generators such as Random123.
//! This is not cryptographic, and need not be: it only has to look independent to a simulation.

/// The splitmix64 increment (2⁶⁴ / φ, odd): spreads consecutive counters over the whole 64-bit space.
const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// Separates the keys of child streams from the words of draws (an arbitrary odd constant).
const CHILD_DOMAIN: u64 = 0xd1b5_4a32_d192_ed03;

/// Separates the lanes (independent words of one counter) of a draw (an arbitrary odd constant).
const LANE_GAMMA: u64 = 0xaef1_7502_108e_f2d9;

/// FNV-1a 64-bit offset basis and prime.
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// 2⁻⁵³: turns the top 53 bits of a word into a uniform in [0, 1).
const INV_2_POW_53: f64 = 1.0 / (1u64 << 53) as f64;

/// The splitmix64 finalizer (Stafford's "Mix13"): a bijection on u64 in which every input bit affects
/// every output bit with probability ≈ ½.
#[inline]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// FNV-1a of a name's bytes: a cheap, stable (across platforms and Rust versions) string hash.
#[inline]
fn fnv1a(name: &str) -> u64 {
    name.bytes().fold(FNV_OFFSET, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(FNV_PRIME)
    })
}

/// One named random stream of a mission: draws from it are pure functions of a counter, so that results
/// do not depend on the order in which events are handled.
///
/// Give each source of randomness its own stream (by name, or as a [`Self::child`] per link or per AUV)
/// and its own counter (a frame or step number); never reuse a (stream, counter) pair for two purposes
/// that must be independent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RandomStream {
    key: u64,
}

impl RandomStream {
    /// The stream `name` of the mission seeded with `seed` (e.g. `"channel"`, `"dr-noise"`).
    pub fn new(seed: u64, name: &str) -> Self {
        Self {
            key: mix(mix(seed.wrapping_add(GOLDEN_GAMMA)) ^ fnv1a(name)),
        }
    }

    /// A stream derived from this one and `label` (a link, an AUV, a purpose), independent of this stream
    /// and of its other children.
    pub fn child(&self, label: u64) -> Self {
        Self {
            key: mix(mix(self.key ^ CHILD_DOMAIN) ^ mix(label.wrapping_mul(GOLDEN_GAMMA))),
        }
    }

    /// Lane `lane` of the draw at `counter`: 64 random bits. Lanes give one counter several independent
    /// words (Box–Muller needs two), distinct from the words of other counters.
    #[inline]
    fn word(&self, counter: u64, lane: u64) -> u64 {
        let z = mix(self.key ^ mix(counter.wrapping_mul(GOLDEN_GAMMA)));
        mix(z ^ lane.wrapping_mul(LANE_GAMMA))
    }

    /// A uniform number in [0, 1) with 53 random bits (every multiple of 2⁻⁵³ equally likely).
    #[inline]
    pub fn uniform(&self, counter: u64) -> f64 {
        (self.word(counter, 0) >> 11) as f64 * INV_2_POW_53
    }

    /// A standard normal number, by Box–Muller from two uniforms of `counter` (lanes independent of
    /// [`Self::uniform`] at the same counter). Always finite: the radius's uniform is taken in (0, 1], so
    /// the logarithm never sees 0, and |result| ≤ sqrt(−2 ln 2⁻⁵³) ≈ 8.57.
    #[inline]
    pub fn normal(&self, counter: u64) -> f64 {
        let u_radius = ((self.word(counter, 1) >> 11) + 1) as f64 * INV_2_POW_53; // (0, 1]
        let u_angle = (self.word(counter, 2) >> 11) as f64 * INV_2_POW_53; // [0, 1)
        (-2.0 * u_radius.ln()).sqrt() * (std::f64::consts::TAU * u_angle).cos()
    }

    /// True with probability `p`: `uniform(counter) < p` (never for p ≤ 0 or NaN, always for p ≥ 1).
    #[inline]
    pub fn bernoulli(&self, counter: u64, p: f64) -> bool {
        self.uniform(counter) < p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: u64 = 200_000;

    fn mean_and_variance(xs: impl Iterator<Item = f64>) -> (f64, f64) {
        let (mut n, mut sum, mut sum_sq) = (0.0, 0.0, 0.0);
        for x in xs {
            n += 1.0;
            sum += x;
            sum_sq += x * x;
        }
        let mean = sum / n;
        (mean, sum_sq / n - mean * mean)
    }

    #[test]
    fn same_inputs_give_same_outputs() {
        let a = RandomStream::new(42, "channel");
        let b = RandomStream::new(42, "channel");
        assert_eq!(a, b);
        assert_eq!(a.child(7), b.child(7));
        for c in [0, 1, 2, 1000, u64::MAX] {
            assert_eq!(a.uniform(c).to_bits(), b.uniform(c).to_bits());
            assert_eq!(a.normal(c).to_bits(), b.normal(c).to_bits());
            assert_eq!(a.bernoulli(c, 0.3), b.bernoulli(c, 0.3));
        }
    }

    #[test]
    fn counters_streams_seeds_and_children_differ() {
        let s = RandomStream::new(1, "channel");
        let others = [
            RandomStream::new(2, "channel"),
            RandomStream::new(1, "channel2"),
            RandomStream::new(1, "Channel"),
            RandomStream::new(1, ""),
            s.child(0),
            s.child(1),
            s.child(0).child(0),
        ];
        for (i, o) in others.iter().enumerate() {
            assert_ne!(s, *o, "stream {i}");
            assert_ne!(s.uniform(0), o.uniform(0), "stream {i}");
            for (j, p) in others.iter().enumerate().skip(i + 1) {
                assert_ne!(o, p, "streams {i} and {j}");
            }
        }
        let mut seen: Vec<u64> = (0..10_000).map(|c| s.word(c, 0)).collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 10_000, "words of distinct counters collide");
        assert_ne!(s.word(5, 0), s.word(5, 1));
        assert_ne!(s.word(5, 1), s.word(5, 2));
    }

    #[test]
    fn uniform_is_in_unit_interval_with_mean_one_half() {
        let s = RandomStream::new(3, "uniform");
        assert!((0..N).all(|c| (0.0..1.0).contains(&s.uniform(c))));
        let (mean, var) = mean_and_variance((0..N).map(|c| s.uniform(c)));
        assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.002, "variance {var}");
    }

    #[test]
    fn normal_is_finite_with_mean_zero_and_variance_one() {
        let s = RandomStream::new(4, "normal");
        assert!((0..N).all(|c| s.normal(c).is_finite()));
        let (mean, var) = mean_and_variance((0..N).map(|c| s.normal(c)));
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
        // About 4.55 % of a standard normal lies beyond 2σ.
        let tail = (0..N).filter(|&c| s.normal(c).abs() > 2.0).count() as f64 / N as f64;
        assert!((tail - 0.0455).abs() < 0.003, "tail beyond 2σ {tail}");
    }

    #[test]
    fn normal_is_finite_at_the_extreme_radius() {
        // The largest radius comes from u = 2⁻⁵³ (the word's top bits all zero); check the formula there.
        let u: f64 = INV_2_POW_53;
        let r = (-2.0 * u.ln()).sqrt();
        assert!(r.is_finite() && r < 8.6);
    }

    #[test]
    fn uniform_and_normal_of_one_counter_are_uncorrelated() {
        let s = RandomStream::new(5, "lanes");
        let cov: f64 = (0..N)
            .map(|c| (s.uniform(c) - 0.5) * s.normal(c))
            .sum::<f64>()
            / N as f64;
        // σ of the estimate: sqrt(1/12 / N) ≈ 6.5e-4.
        assert!(cov.abs() < 0.003, "covariance {cov}");
    }

    #[test]
    fn bernoulli_frequency_is_p() {
        let s = RandomStream::new(6, "bernoulli");
        for p in [0.0, 0.01, 0.3, 0.5, 0.9, 1.0] {
            let f = (0..N).filter(|&c| s.bernoulli(c, p)).count() as f64 / N as f64;
            assert!((f - p).abs() < 0.005, "p {p}: frequency {f}");
        }
        assert!(!(0..1000).any(|c| s.bernoulli(c, f64::NAN)));
        assert!((0..1000).all(|c| s.bernoulli(c, 1.5)));
    }

    #[test]
    fn children_are_independent_of_their_parent() {
        let s = RandomStream::new(7, "parent");
        let k = s.child(1);
        let cov: f64 = (0..N).map(|c| s.normal(c) * k.normal(c)).sum::<f64>() / N as f64;
        assert!(cov.abs() < 0.01, "covariance {cov}");
    }
}

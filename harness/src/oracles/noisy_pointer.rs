//! The oracle pointer with a VLM's mistakes.

use capstan_robots::{Observation, Pixel};
use capstan_sim::truth::TruthHandle;
use capstan_vlm::{Pointer, Result, VlmError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::pointer::{frame_of, id_of, names_in_view, visible_centre};

/// How a simulated VLM errs when pointing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointingNoise {
    /// Standard deviation of the pixel error, px (default 4).
    pub pixel_sigma_px: f64,
    /// Probability of pointing at a distractor when one is visible (default 0.02).
    pub wrong_object_base: f64,
    /// Added to that probability for each further visible distractor (default 0.02); the total
    /// is capped at 0.9.
    pub wrong_object_per_distractor: f64,
}

impl Default for PointingNoise {
    fn default() -> Self {
        Self { pixel_sigma_px: 4.0, wrong_object_base: 0.02, wrong_object_per_distractor: 0.02 }
    }
}

impl PointingNoise {
    /// The probability of pointing at a distractor with `n` distractors in view.
    pub fn wrong_object_probability(&self, n: usize) -> f64 {
        if n == 0 {
            return 0.0;
        }
        #[allow(clippy::cast_precision_loss)]
        let p = self.wrong_object_base + self.wrong_object_per_distractor * (n - 1) as f64;
        p.clamp(0.0, 0.9)
    }
}

/// The oracle pointer with a VLM's mistakes: pixel noise, and sometimes the wrong object, more
/// often when more distractors are in view. Seeded, so a run is reproducible.
#[derive(Debug, Clone)]
pub struct NoisyOraclePointer {
    truth: TruthHandle,
    noise: PointingNoise,
    rng: ChaCha8Rng,
}

impl NoisyOraclePointer {
    /// A pointer of the simulator `truth` reads, with a noise model and a seed.
    pub fn new(truth: TruthHandle, noise: PointingNoise, seed: u64) -> Self {
        Self { truth, noise, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    fn gaussian(&mut self) -> f64 {
        capstan_sim::util::gaussian(&mut self.rng)
    }
}

impl Pointer for NoisyOraclePointer {
    fn name(&self) -> &str {
        "noisy-oracle"
    }

    fn point(&mut self, observation: &Observation, target: &str) -> Result<Pixel> {
        let sim = frame_of(&self.truth, observation)?;
        let target_id = id_of(&sim, target)?;
        // Distractors: other loose objects in view.
        let visible: Vec<u16> = sim
            .objects
            .iter()
            .map(|o| o.id)
            .filter(|id| *id != target_id && sim.segmentation.as_slice().contains(id))
            .collect();
        let p_wrong = self.noise.wrong_object_probability(visible.len());
        let id = if !visible.is_empty() && self.rng.random_bool(p_wrong) {
            visible[self.rng.random_range(0..visible.len())]
        } else {
            target_id
        };
        let centre = visible_centre(observation, &sim.segmentation, id)
            .ok_or_else(|| VlmError::NotVisible { name: target.to_string() })?;
        let k = &observation.intrinsics;
        let (du, dv) = (self.gaussian() * self.noise.pixel_sigma_px, self.gaussian() * self.noise.pixel_sigma_px);
        Ok(Pixel::new(
            (centre.u + du).clamp(0.0, f64::from(k.width) - 0.5),
            (centre.v + dv).clamp(0.0, f64::from(k.height) - 0.5),
        ))
    }

    fn describe(&mut self, observation: &Observation) -> Result<Vec<String>> {
        Ok(names_in_view(frame_of(&self.truth, observation)?.as_ref()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::oracles::OraclePointer;
    use crate::oracles::pointer::fixture;

    /// A 64x48 image with the target (id 10) on the left and `n` distractors in a row on the right.
    fn scene(n: u16) -> (Observation, TruthHandle) {
        let ids: Vec<u16> = (10..=10 + n).collect();
        fixture::scene(64, 48, &ids, |id, u, v| {
            let u0 = if id == 10 { 4 } else { 20 + 4 * u32::from(id - 11) };
            (20..26).contains(&v) && (u0..u0 + 3).contains(&u)
        })
    }

    #[test]
    fn without_noise_it_is_the_oracle() {
        let (obs, truth) = scene(3);
        let quiet = PointingNoise { pixel_sigma_px: 0.0, wrong_object_base: 0.0, wrong_object_per_distractor: 0.0 };
        let a = NoisyOraclePointer::new(truth.clone(), quiet, 1).point(&obs, "object 10").unwrap();
        let b = OraclePointer::new(truth).point(&obs, "object 10").unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn the_same_seed_points_the_same_way() {
        let (obs, truth) = scene(3);
        let run = |seed| {
            let mut p = NoisyOraclePointer::new(truth.clone(), PointingNoise::default(), seed);
            (0..20).map(|_| p.point(&obs, "object 10").unwrap()).collect::<Vec<_>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    #[test]
    fn more_distractors_mean_more_wrong_objects() {
        let noise = PointingNoise { pixel_sigma_px: 0.0, wrong_object_base: 0.05, wrong_object_per_distractor: 0.1 };
        let wrong_share = |n: u16| {
            let (obs, truth) = scene(n);
            let seg = truth.latest_frame().unwrap().segmentation.clone();
            let mut p = NoisyOraclePointer::new(truth, noise, 9);
            let wrong = (0..2000)
                .filter(|_| {
                    let (u, v) = p.point(&obs, "object 10").unwrap().index().unwrap();
                    seg.at(u, v) != Some(10)
                })
                .count();
            f64::from(u32::try_from(wrong).unwrap()) / 2000.0
        };
        assert_eq!(wrong_share(0), 0.0);
        let (one, five) = (wrong_share(1), wrong_share(5));
        assert!((one - 0.05).abs() < 0.02, "{one}");
        assert!((five - 0.45).abs() < 0.04, "{five}");
    }

    #[test]
    fn pixel_noise_has_the_asked_spread_and_stays_in_the_image() {
        let (obs, truth) = scene(0);
        let noise = PointingNoise { pixel_sigma_px: 3.0, ..PointingNoise::default() };
        let mut p = NoisyOraclePointer::new(truth.clone(), noise, 2);
        let centre = OraclePointer::new(truth.clone()).point(&obs, "object 10").unwrap();
        let d: Vec<f64> = (0..4000).map(|_| p.point(&obs, "object 10").unwrap().u - centre.u).collect();
        let mean = d.iter().sum::<f64>() / 4000.0;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 4000.0).sqrt();
        assert!((sd - 3.0).abs() < 0.3, "{sd}");
        let wild = NoisyOraclePointer::new(truth, PointingNoise { pixel_sigma_px: 500.0, ..noise }, 3)
            .point(&obs, "object 10")
            .unwrap();
        assert!(obs.intrinsics.contains(wild));
    }
}

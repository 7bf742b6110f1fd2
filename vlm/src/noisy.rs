use capstan_robots::{Observation, Pixel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::oracle::{ground_truth_id, visible_centre};
use crate::{Pointer, Result, VlmError};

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
    noise: PointingNoise,
    rng: ChaCha8Rng,
}

impl NoisyOraclePointer {
    /// A pointer with a noise model and a seed.
    pub fn new(noise: PointingNoise, seed: u64) -> Self {
        Self { noise, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    fn gaussian(&mut self) -> f64 {
        // Box-Muller; `1 - u` keeps the logarithm finite.
        let u: f64 = 1.0 - self.rng.random::<f64>();
        let v: f64 = self.rng.random::<f64>();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

impl Pointer for NoisyOraclePointer {
    fn name(&self) -> &str {
        "noisy-oracle"
    }

    fn point(&mut self, observation: &Observation, target: &str) -> Result<Pixel> {
        let (sim, target_id) = ground_truth_id(observation, target)?;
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::OraclePointer;
    use capstan_robots::{CameraIntrinsics, DepthConvention, DepthImage, Image, PrivilegedObject, PrivilegedSimData};
    use nalgebra::{Isometry3, Point3, Vector3};

    /// A 64x48 image with the target (id 10) on the left and `n` distractors in a row on the right.
    fn scene(n: u16) -> Observation {
        let mut seg = Image::filled(64, 48, 0u16);
        let mut objects = Vec::new();
        for id in 10..=10 + n {
            let u0 = if id == 10 { 4 } else { 20 + 4 * u32::from(id - 11) };
            for v in 20..26 {
                for u in u0..u0 + 3 {
                    seg.get_mut(u, v).unwrap()[0] = id;
                }
            }
            objects.push(PrivilegedObject {
                id,
                name: format!("object {id}"),
                world_from_object: Isometry3::identity(),
                half_extents_m: Vector3::repeat(0.02),
                grasp_center_object: Point3::origin(),
                grasp_closing_axis_object: Vector3::x(),
                world_aabb_min_m: Point3::origin(),
                world_aabb_max_m: Point3::origin(),
            });
        }
        let depth = DepthImage { depth_m: Image::filled(64, 48, 0.5), convention: DepthConvention::ZDepth };
        let k = CameraIntrinsics::iphone_resized(64, 48);
        Observation::new(Image::filled(64, 48, 0), depth, k, Isometry3::identity(), 1.0, 0.0).with_privileged(
            PrivilegedSimData {
                segmentation: seg,
                objects,
                target_id: Some(10),
                articulations: vec![],
                places: vec![],
                finger_contacts: vec![],
            },
        )
    }

    #[test]
    fn without_noise_it_is_the_oracle() {
        let obs = scene(3);
        let quiet = PointingNoise { pixel_sigma_px: 0.0, wrong_object_base: 0.0, wrong_object_per_distractor: 0.0 };
        let a = NoisyOraclePointer::new(quiet, 1).point(&obs, "object 10").unwrap();
        let b = OraclePointer::new().point(&obs, "object 10").unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn the_same_seed_points_the_same_way() {
        let obs = scene(3);
        let run = |seed| {
            let mut p = NoisyOraclePointer::new(PointingNoise::default(), seed);
            (0..20).map(|_| p.point(&obs, "object 10").unwrap()).collect::<Vec<_>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    #[test]
    fn more_distractors_mean_more_wrong_objects() {
        let noise = PointingNoise { pixel_sigma_px: 0.0, wrong_object_base: 0.05, wrong_object_per_distractor: 0.1 };
        let wrong_share = |n: u16| {
            let obs = scene(n);
            let seg = &obs.privileged().unwrap().segmentation;
            let mut p = NoisyOraclePointer::new(noise, 9);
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
        let obs = scene(0);
        let noise = PointingNoise { pixel_sigma_px: 3.0, ..PointingNoise::default() };
        let mut p = NoisyOraclePointer::new(noise, 2);
        let centre = OraclePointer::new().point(&obs, "object 10").unwrap();
        let d: Vec<f64> = (0..4000).map(|_| p.point(&obs, "object 10").unwrap().u - centre.u).collect();
        let mean = d.iter().sum::<f64>() / 4000.0;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 4000.0).sqrt();
        assert!((sd - 3.0).abs() < 0.3, "{sd}");
        let wild = NoisyOraclePointer::new(PointingNoise { pixel_sigma_px: 500.0, ..noise }, 3)
            .point(&obs, "object 10")
            .unwrap();
        assert!(obs.intrinsics.contains(wild));
    }
}

//! Renderer speed on the reference views: `cargo bench -p capstan-sim --bench render`.
//!
//! Prints milliseconds per frame (RGB, depth and segmentation together) for each view and the
//! mean over them, at 224 x 224 and at 448 x 448, the median of several timed rounds so that a
//! busy moment on the machine does not decide the figure.

use std::time::Instant;

use capstan_robots::CameraIntrinsics;
use capstan_sim::reference_views::reference_views;
use capstan_sim::world::SimParams;

const ROUNDS: usize = 7;
const FRAMES_PER_ROUND: usize = 40;

fn main() {
    for size in [224u32, 448] {
        let params = SimParams { intrinsics: CameraIntrinsics::iphone_resized(size, size), ..SimParams::default() };
        let mut views = reference_views(&params).expect("reference views");
        let mut means = Vec::new();
        println!("{size} x {size}");
        for (name, world) in &mut views {
            let _ = world.render();
            let mut rounds: Vec<f64> = (0..ROUNDS)
                .map(|_| {
                    let t0 = Instant::now();
                    for _ in 0..FRAMES_PER_ROUND {
                        std::hint::black_box(world.render());
                    }
                    #[allow(clippy::cast_precision_loss)]
                    let ms = 1e3 * t0.elapsed().as_secs_f64() / FRAMES_PER_ROUND as f64;
                    ms
                })
                .collect();
            rounds.sort_by(f64::total_cmp);
            let median = rounds[ROUNDS / 2];
            println!("  {name:<18} {median:.3} ms/frame");
            means.push(median);
        }
        #[allow(clippy::cast_precision_loss)]
        let mean = means.iter().sum::<f64>() / means.len() as f64;
        println!("  {:<18} {mean:.3} ms/frame", "mean");
    }
}

//! A fixed set of camera views over the simulator's scenes, for the renderer's golden images and
//! its benchmark: pick tables from their start pose and from close by, doors and drawers from the
//! start pose and half way to the handle, and a mission kitchen from the Stretch's start.
//!
//! The views are placed without rendering anything (scene start poses, and poses aimed at a
//! target from the scene's truth), so that a change in the renderer cannot move the camera.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use crate::articulated::{ArticulatedSceneConfig, ArticulatedTask, generate_articulated_scene};
use crate::mission::{SceneFile, generate_mission_scene};
use crate::world::{SimParams, SimWorld, WorldSpec};
use crate::{PickSceneConfig, Result, generate_pick_scene};

/// A camera at `eye` looking at `target`, optical y as close to world down as it can be.
fn looking_at(eye: Point3<f64>, target: Point3<f64>) -> Isometry3<f64> {
    Isometry3::face_towards(&eye, &target, &-Vector3::z())
}

/// Pick scenes with four distractors: the view of seed `seed` from close by, the target large
/// and the table clipped by the near plane.
pub fn pick_close_view(seed: u64) -> Result<(crate::PickScene, Isometry3<f64>)> {
    let config = PickSceneConfig { distractors_min: 4, distractors_max: 4, ..PickSceneConfig::default() };
    let scene = generate_pick_scene(seed, &config)?;
    let target = Point3::from(scene.target().world_from_object.translation.vector);
    let camera = looking_at(target + Vector3::new(-0.1, 0.02, 0.12), target);
    Ok((scene, camera))
}

/// Every reference view, named, as a world whose [`SimWorld::render`] draws it.
pub fn reference_views(params: &SimParams) -> Result<Vec<(String, SimWorld)>> {
    let mut out = Vec::new();
    for seed in [0u64, 1, 2, 3] {
        let (scene, close) = pick_close_view(seed)?;
        let mut spec = scene.world_spec();
        out.push((format!("pick-{seed}-start"), SimWorld::new(&spec, params.clone())));
        spec.world_from_camera_start = close;
        out.push((format!("pick-{seed}-close"), SimWorld::new(&spec, params.clone())));
    }
    for (seed, task) in [(0u64, ArticulatedTask::Open), (1, ArticulatedTask::Open), (2, ArticulatedTask::Close)] {
        let scene = generate_articulated_scene(seed, &ArticulatedSceneConfig::new(task))?;
        let mut spec = scene.world_spec();
        out.push((format!("cabinet-{seed}-start"), SimWorld::new(&spec, params.clone())));
        spec.world_from_camera_start *= Translation3::new(0.0, 0.0, 0.15);
        out.push((format!("cabinet-{seed}-close"), SimWorld::new(&spec, params.clone())));
    }
    let scene = generate_mission_scene(&SceneFile::builtin("kitchen")?, 0)?;
    let camera = scene.build_stretch(params.clone())?.world().world_from_camera();
    let spec = WorldSpec {
        table: scene.table.as_ref(),
        floor_material: scene.floor_material,
        objects: &scene.objects,
        cabinets: &scene.cabinets,
        counter: scene.counter.as_ref(),
        bin: scene.bin.as_ref(),
        world_from_camera_start: camera,
        lighting: scene.lighting,
    };
    out.push(("kitchen-0-start".to_string(), SimWorld::new(&spec, params.clone())));
    Ok(out)
}

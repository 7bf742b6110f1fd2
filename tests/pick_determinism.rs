//! Same seed, same episode: bit for bit, and whatever the number of worker threads.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use capstan_harness::eval::{PolicyKind, run_episode, run_eval};
use capstan_skills::CancelToken;

fn trace(policy: &PolicyKind, index: usize) -> (Vec<[f64; 8]>, capstan_harness::eval::EpisodeResult) {
    let cfg = common::config(policy.clone(), index + 1, (0, 4), 7);
    let mut steps = Vec::new();
    let result = run_episode(index, &cfg, &CancelToken::new(), &mut |ev, _| {
        let p = ev.observation.world_from_camera;
        let t = p.translation.vector;
        let q = p.rotation.coords;
        steps.push([t.x, t.y, t.z, q.x, q.y, q.z, q.w, ev.observation.gripper_aperture]);
    })
    .unwrap();
    (steps, result)
}

#[test]
fn same_seed_gives_a_bit_identical_episode() {
    for (policy, index) in [(PolicyKind::Geometric, 3), (PolicyKind::Expert, 5)] {
        let (a, ra) = trace(&policy, index);
        let (b, rb) = trace(&policy, index);
        assert!(!a.is_empty());
        assert_eq!(a, b, "{policy:?} episode {index} diverged");
        // Everything but the wall-clock timings must match.
        let untimed = |r: capstan_harness::eval::EpisodeResult| capstan_harness::eval::EpisodeResult {
            physics_s: 0.0,
            render_s: 0.0,
            ..r
        };
        assert_eq!(untimed(ra), untimed(rb));
    }
}

#[test]
fn different_seeds_give_different_episodes() {
    let (a, _) = trace(&PolicyKind::Geometric, 1);
    let (b, _) = trace(&PolicyKind::Geometric, 2);
    assert_ne!(a.first(), b.first());
}

#[test]
fn results_do_not_depend_on_the_number_of_workers() {
    let mut cfg = common::config(PolicyKind::Geometric, 6, (0, 4), 11);
    let (one, s1) = run_eval(&cfg, &CancelToken::new(), &|_, _| {}).unwrap();
    cfg.jobs = 2;
    let (two, s2) = run_eval(&cfg, &CancelToken::new(), &|_, _| {}).unwrap();
    let strip = |v: &[capstan_harness::eval::EpisodeResult]| {
        v.iter().map(|r| (r.index, r.seed, r.outcome, r.max_lift_m.map(f64::to_bits), r.steps)).collect::<Vec<_>>()
    };
    assert_eq!(strip(&one), strip(&two));
    assert_eq!(s1.tally.failure_modes, s2.tally.failure_modes);
    assert_eq!(s1.tally.success_rate, s2.tally.success_rate);
}

#[test]
fn a_cancelled_eval_returns_what_finished_and_says_so() {
    let cfg = common::config(PolicyKind::Expert, 50, (0, 0), 1);
    let cancel = CancelToken::new();
    let c = cancel.clone();
    let (results, summary) = run_eval(&cfg, &cancel, &move |done, _| {
        if done == 2 {
            c.cancel();
        }
    })
    .unwrap();
    assert!(summary.interrupted);
    assert!(results.len() >= 2 && results.len() < 50);
    assert_eq!(summary.episodes, results.len());
}

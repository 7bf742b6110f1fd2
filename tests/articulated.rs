//! Open and Close: the experts validate the physics, the geometric policies work on doors hinged
//! on either side and on drawers without being told which, and a task that is already done is
//! reported as such.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use capstan_harness::eval::{EvalConfig, PolicyKind, run_episode, run_eval};
use capstan_sim::furniture::{HingeSide, PartFilter};
use capstan_skills::{CancelToken, CapTask};

fn config(task: CapTask, policy: PolicyKind, episodes: usize, seed: u64) -> EvalConfig {
    EvalConfig { episodes, seed, policy, ..EvalConfig::new(task) }
}

#[test]
fn experts_open_and_close_doors_and_drawers() {
    for task in [CapTask::Open, CapTask::Close] {
        let (results, summary) =
            run_eval(&config(task, PolicyKind::Expert, 12, 3), &CancelToken::new(), &|_, _| {}).unwrap();
        // Pinned: the experts do all 12 of these seeded episodes.
        assert_eq!(results.iter().filter(|r| r.success()).count(), 12, "{task:?} expert: {results:?}");
        assert!(
            summary.tally.by_kind.contains_key("door") && summary.tally.by_kind.contains_key("drawer"),
            "{:?}",
            summary.tally.by_kind
        );
    }
}

#[test]
fn geometric_policies_handle_both_hinge_sides_and_drawers() {
    for task in [CapTask::Open, CapTask::Close] {
        let mut doors = config(task, PolicyKind::Geometric, 16, 8);
        doors.part_filter = PartFilter::Door;
        let (results, _) = run_eval(&doors, &CancelToken::new(), &|_, _| {}).unwrap();
        // Regression: a re-grasp at the fingertips once made the approach plan NaN.
        assert!(results.iter().all(|r| r.error.is_none()), "{:?}", results.iter().find(|r| r.error.is_some()));
        // Pinned per side: (successes, episodes) of these seeded doors. Close on the right went
        // from 8 to 7 of 10 with the finer physics step (120 substeps; the held-out Close
        // evaluation went from 96.4% to 97.8%).
        let pinned = match task {
            CapTask::Open => [(5, 6), (9, 10)],
            _ => [(6, 6), (7, 10)],
        };
        for (side, want) in [HingeSide::Left, HingeSide::Right].into_iter().zip(pinned) {
            let on_side: Vec<_> = results.iter().filter(|r| r.hinge_side == Some(side)).collect();
            let ok = on_side.iter().filter(|r| r.success()).count();
            assert_eq!((ok, on_side.len()), want, "{task:?} {side:?}");
        }
        let mut drawers = config(task, PolicyKind::Geometric, 8, 9);
        drawers.part_filter = PartFilter::Drawer;
        let (results, _) = run_eval(&drawers, &CancelToken::new(), &|_, _| {}).unwrap();
        assert_eq!(results.iter().filter(|r| r.success()).count(), 8, "{task:?} drawers: {results:?}");
    }
}

#[test]
fn an_already_done_task_is_reported_as_such_not_as_a_failure() {
    for (task, label) in [(CapTask::Open, "already_open"), (CapTask::Close, "already_closed")] {
        let mut cfg = config(task, PolicyKind::Geometric, 4, 5);
        cfg.already_done_probability = 1.0;
        let (results, summary) = run_eval(&cfg, &CancelToken::new(), &|_, _| {}).unwrap();
        assert!(results.iter().all(|r| r.outcome.label() == label), "{results:?}");
        assert_eq!(summary.tally.already_done, 4);
        assert_eq!(summary.tally.failure_modes[label], 4);
        // Nothing needed doing, so nothing failed.
        assert!(summary.tally.by_kind.values().all(|b| b.episodes == 0));
    }
}

#[test]
fn open_episodes_are_deterministic() {
    let cfg = config(CapTask::Open, PolicyKind::Geometric, 3, 2);
    let a = run_episode(2, &cfg, &CancelToken::new(), &mut |_, _| {}).unwrap();
    let b = run_episode(2, &cfg, &CancelToken::new(), &mut |_, _| {}).unwrap();
    assert_eq!((a.final_fraction, a.steps, a.outcome), (b.final_fraction, b.steps, b.outcome));
}

//! Verifier-driven retries: a failed verdict sends the robot back to a perturbed start to point
//! and try again; a lying verifier changes what happens, and the summary says how.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use capstan_harness::eval::{PointerKind, PolicyKind, VerifierKind, run_eval};
use capstan_harness::oracles::PointingNoise;
use capstan_skills::CancelToken;
use capstan_verifier::{BetweenAttempts, RetryPolicy, Verdict};

fn noisy_pointer(attempts: usize) -> capstan_harness::eval::EvalConfig {
    let mut cfg = common::config(PolicyKind::Geometric, 12, (3, 4), 4);
    // A pointer that often picks a distractor, so that first attempts fail.
    cfg.pointer = PointerKind::Noisy(PointingNoise {
        pixel_sigma_px: 2.0,
        wrong_object_base: 0.4,
        wrong_object_per_distractor: 0.1,
    });
    cfg.retry = RetryPolicy { max_attempts: attempts, between: BetweenAttempts::PerturbStart };
    cfg
}

#[test]
fn retries_recover_from_bad_contact_points() {
    let (_, one) = run_eval(&noisy_pointer(1), &CancelToken::new(), &|_, _| {}).unwrap();
    let (results, five) = run_eval(&noisy_pointer(5), &CancelToken::new(), &|_, _| {}).unwrap();
    assert!(
        five.tally.success_rate > one.tally.success_rate,
        "retries {:.2} vs single {:.2}",
        five.tally.success_rate,
        one.tally.success_rate
    );
    assert!(five.tally.mean_attempts > 1.0);
    for r in &results {
        assert_eq!(r.judgements.len(), r.attempts);
        // The ground-truth verifier stops at the first pass and only there.
        let passes = r.judgements.iter().filter(|j| j.judgement.verdict == Verdict::Pass).count();
        assert!(passes <= 1 && (passes == 0 || r.judgements.last().unwrap().judgement.verdict == Verdict::Pass));
    }
}

#[test]
fn a_verifier_that_always_says_yes_stops_retries_and_is_blamed() {
    let mut cfg = noisy_pointer(5);
    cfg.verifier = VerifierKind::Noisy { false_positive_rate: 1.0, false_negative_rate: 0.0 };
    let (results, summary) = run_eval(&cfg, &CancelToken::new(), &|_, _| {}).unwrap();
    assert!(results.iter().all(|r| r.attempts == 1));
    let failed = results.iter().filter(|r| !r.success()).count();
    assert_eq!(summary.tally.failures_from_false_positives, failed);
    assert!(failed > 0, "the sample should contain failures to blame");
}

#[test]
fn a_verifier_that_always_says_no_uses_every_attempt() {
    let mut cfg = noisy_pointer(3);
    cfg.episodes = 3;
    cfg.verifier = VerifierKind::Noisy { false_positive_rate: 0.0, false_negative_rate: 1.0 };
    let (results, summary) = run_eval(&cfg, &CancelToken::new(), &|_, _| {}).unwrap();
    assert!(results.iter().all(|r| r.attempts == 3), "{results:?}");
    assert_eq!(summary.tally.failures_from_false_positives, 0);
}
